"""The messages a run refused, counted by topic and reason (intake.Refusal): published on
calibration_status as `refused.<topic>.<reason>` and written in the result, so a run a burst of
bad messages ended says what they were instead of blaming a silent driver."""
from collections import Counter

from .actions import Log
from .intake import CLOCK_REASONS, Refusal, StampGuard


class Refusals:
    """Counts {(topic, reason): n}, each topic's latest refusal text, and the run's writers'
    stamps (intake.StampGuard: each run begins them anew, so a bag replayed twice is taken)."""

    def __init__(self):
        self.stamps = StampGuard()
        self.counts = Counter()
        self.latest = {}                 # topic -> (reason, text)
        self.since_taken = Counter()     # topic -> refusals since its last taken message
        self.jumped = set()              # topics refused for their clock since their last taken

    def add(self, topic, refusal):
        self.counts[(topic, refusal.reason)] += 1
        self.latest[topic] = (refusal.reason, refusal.text)
        self.since_taken[topic] += 1

    def taken(self, topic):
        self.since_taken.pop(topic, None)
        self.jumped.discard(topic)

    def clock_jump_begins(self, topic, refusal):
        """Whether `refusal` is the first of a clock jump (its later ones end no sample: what
        they would have mixed is not in the streams)."""
        if refusal.reason not in CLOCK_REASONS or topic in self.jumped:
            return False
        self.jumped.add(topic)
        return True

    def __bool__(self):
        return bool(self.counts)

    def values(self):
        """{refused.<topic>.<reason>: count} (strings, as the status carries them)."""
        return {f"refused.{t}.{r}": str(n) for (t, r), n in sorted(self.counts.items())}

    def as_dict(self):
        """{topic: {reason: count}} for the result file."""
        out = {}
        for (t, r), n in sorted(self.counts.items()):
            out.setdefault(t, {})[r] = int(n)
        return out

    def text(self):
        """'refused 12 board_pose (position_nonfinite 12)' for the status line."""
        return "; ".join(
            f"refused {sum(n for (t2, _), n in self.counts.items() if t2 == t)} {t} ("
            + ", ".join(f"{r} {n}" for (t2, r), n in sorted(self.counts.items()) if t2 == t)
            + ")" for t in sorted({t for t, _ in self.counts}))

    def quiet_reason(self, topic):
        """Why `topic` went quiet, if refusals did it: '...: all 180 messages since were
        refused (position_nonfinite 180; last: ...)', else None."""
        n = self.since_taken.get(topic, 0)
        if not n:
            return None
        reasons = ", ".join(f"{r} {c}" for (t, r), c in sorted(self.counts.items()) if t == topic)
        reason, text = self.latest[topic]
        return (f"; the {n} message(s) it sent since its last usable one were refused "
                f"(run totals: {reasons}; last: {reason}: {text})")


def refuse_actions(run, topic, why):
    """A run's actions for a `topic` message the node refused (intake.Refusal; a text: another
    frame): counted (the status goes out at a reason's first refusal) and logged; a clock jump
    ends the sample in progress (its pose skipped; a watch session's still window: cut), so
    no window mixes two clocks."""
    why = why if isinstance(why, Refusal) else Refusal("frame", str(why))
    run.refusals.add(topic, why)
    out = [Log("error", f"refusing a {topic} message: {why.text}", throttle_s=1.0)]
    if not run.active:
        return out
    if run.refusals.clock_jump_begins(topic, why):
        said = f"{topic}'s {why.reason.replace('_', ' ')}: {why.text}"
        if run.q_cmd is not None:
            return out + run.skip_pose(said)
        cut = getattr(run, "cut_still_window", None)       # a watch session (monitor.py)
        if cut is not None:
            out += cut(said)
    return out + ([run.status()] if run.refusals.counts[(topic, why.reason)] == 1 else [])
