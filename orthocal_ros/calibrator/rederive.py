"""A run's final check: a result is `done` only if its own bag re-derives it.

The calibrator records every stream message before feeding it to the run (services.stream:
Record, then the reading; a failed write ends the run) and records no refused message
(intake.py), so the run's streams are the bag's streams. What remains to prove is that the
offline rule (store.extract_samples, what `orthocal identify --bag` runs) makes the samples
the live run used from them. Each sample is proven when it is decided (`prove_sample`: the
offline rule, settle_stamp from the target on, on the same streams; bit for bit), which is
what lets the streams forget what came before the next target (`forget_before`: memory stays
one pose's worth); the end (`rederive_refusal`) adds that every target was decided, sampled
or skipped, as offline walks them. No bag is read; the cost is in docs/faults.md.
"""
import numpy as np

from ..samples.store import try_extract

FIELDS = ("t_settle", "t_first", "t_last", "n")


def _differs(a, b):
    """The first field in which samples a (live) and b (offline rule) differ, or None."""
    if b is None:
        return "the offline rule decides no sample from the recorded messages"
    for f in FIELDS:
        if getattr(a, f) != getattr(b, f):
            return f"{f} {getattr(a, f)} live, {getattr(b, f)} from the bag"
    for f in ("X_cam", "q"):
        if not np.array_equal(getattr(a, f), getattr(b, f)):
            return f"{f} {getattr(a, f).tolist()} live, {getattr(b, f).tolist()} from the bag"
    return None


def prove_sample(run, s, t_target, P):
    """Re-derive the live sample `s` of `run`'s pending pose (target stamp t_target, point P)
    by the offline rule; a difference goes to run.unproven [(pose, why)]."""
    again = try_extract(s.index, t_target, P, run.q_cmd, run.joints, run.boards, run.settings)
    why = _differs(s, again)
    if why:
        run.unproven.append((s.index, why))


def forget_before(run, t_ns):
    """A new pose begins at target stamp t_ns: the readings before it serve no later sample
    (settle_stamp looks after the target, the window after the settle), so they go."""
    run.joints.drop_before(t_ns)
    run.boards.drop_before(t_ns)


def rederive_refusal(run):
    """None if the bag re-derives `run`'s samples, else why not (the run ends ERROR)."""
    if run.unproven:
        k, why = run.unproven[0]
        more = f" (and {len(run.unproven) - 1} more)" if len(run.unproven) > 1 else ""
        return f"the bag cannot re-derive this result: pose {k}'s sample: {why}{more}"
    decided = {s.index for s in run.store.samples} | {int(i) for i in run.skipped}
    open_ = [k for _, k, _ in run.targets if k not in decided]
    if open_:
        return (f"the bag cannot re-derive this result: pose {open_[0]} was left undecided, "
                "so identify --bag would stop there")
    return None
