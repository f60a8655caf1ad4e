"""A minimal progress bar for long steps: drawn on a terminal, silent when piped or in CI."""
import sys
import time


class Progress:
    """`with Progress(total, "Monte Carlo") as p: ... p.update(k)`; draws only on a TTY."""

    def __init__(self, total, label, stream=None, enabled=None):
        self.total, self.label = max(int(total), 1), label
        self.stream = sys.stderr if stream is None else stream
        self.enabled = self.stream.isatty() if enabled is None else enabled
        self.done, self._t0, self._last = 0, time.perf_counter(), 0.0

    def update(self, n=1):
        self.done = min(self.done + n, self.total)
        now = time.perf_counter()
        if self.enabled and (now - self._last > 0.1 or self.done == self.total):
            self._last = now
            frac = self.done / self.total
            bar = "#" * int(30 * frac)
            self.stream.write(f"\r{self.label:<28} [{bar:<30}] {self.done}/{self.total} "
                              f"{now - self._t0:6.1f}s")
            self.stream.flush()

    def callback(self, done, total):
        """Adapter for functions that report (done, total)."""
        self.total = max(int(total), 1)
        self.update(done - self.done)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        if self.enabled:
            self.stream.write("\n")
            self.stream.flush()
