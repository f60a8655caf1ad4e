"""Progress of long steps: a bar redrawn in place on a terminal; in a log or CI (no TTY), plain
lines, one per tenth of the work and one at the end, so a log shows the work is alive without
a flood of carriage returns."""
import sys
import time

LINE_STEPS = 10                  # plain lines per step (one per tenth), plus the last


class Progress:
    """`with Progress(total, "Monte Carlo") as p: ... p.update(k)`.

    enabled None: shown (a bar on a TTY, plain lines otherwise); False: silent; True: shown.
    bar None: a bar exactly when the stream is a TTY."""

    def __init__(self, total, label, stream=None, enabled=None, bar=None):
        self.total, self.label = max(int(total), 1), label
        self.stream = sys.stderr if stream is None else stream
        self.enabled = True if enabled is None else bool(enabled)
        self.bar = _isatty(self.stream) if bar is None else bool(bar)
        self.done, self._t0, self._last = 0, time.perf_counter(), 0.0
        self._said = -1                  # the last tenth a plain line was written for
        self._said_at = -1               # and the count it said

    def update(self, n=1):
        self.done = min(self.done + n, self.total)
        if not self.enabled:
            return
        now = time.perf_counter()
        if self.bar:
            if now - self._last > 0.1 or self.done == self.total:
                self._last = now
                frac = self.done / self.total
                self.stream.write(f"\r{self.label:<28} [{'#' * int(30 * frac):<30}] "
                                  f"{self.done}/{self.total} {now - self._t0:6.1f}s")
                self.stream.flush()
            return
        tenth = self.done * LINE_STEPS // self.total
        if tenth > self._said:
            self._said = tenth
            self._line(now)

    def _line(self, now):
        self._said_at = self.done
        self.stream.write(f"{self.label}: {self.done}/{self.total} "
                          f"({100 * self.done // self.total} %), {now - self._t0:.1f} s\n")
        self.stream.flush()

    def callback(self, done, total):
        """Adapter for functions that report (done, total)."""
        self.total = max(int(total), 1)
        self.update(done - self.done)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        if not self.enabled:
            return
        if self.bar:
            self.stream.write("\n")
            self.stream.flush()
        elif self.done < self.total and self._said_at != self.done:   # stopped early: where
            self._line(time.perf_counter())


def _isatty(stream):
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):           # no isatty, or a closed stream
        return False
