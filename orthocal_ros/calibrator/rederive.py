"""A run's final check: a result is `done` only if its own bag re-derives it.

The calibrator records every stream message before feeding it to the run (services.stream:
Record, then the reading; a failed write ends the run) and records no refused message
(intake.py), so the run's streams are the bag's streams. What remains to prove is that the
offline rule (store.extract_samples, what `orthocal identify --bag` runs) makes the samples
the live run used from them: re-run it on the run's targets and streams and compare sample by
sample, bit for bit. It costs one offline extraction, with no bag read (docs/faults.md).
"""
import numpy as np

from ..errors import OrthocalError
from ..samples.store import extract_samples

FIELDS = ("t_settle", "t_first", "t_last", "n")


def _differs(a, b):
    """The first field in which samples a and b differ, or None."""
    for f in FIELDS:
        if getattr(a, f) != getattr(b, f):
            return f"{f} {getattr(a, f)} live, {getattr(b, f)} from the bag"
    for f in ("X_cam", "q"):
        if not np.array_equal(getattr(a, f), getattr(b, f)):
            return f"{f} {getattr(a, f).tolist()} live, {getattr(b, f).tolist()} from the bag"
    return None


def rederive_refusal(run):
    """None if the recorded messages re-derive `run`'s samples (a CalibrationRun: targets,
    joints, boards, settings, q_cmd_of, skipped, store), else why not (the run ends ERROR)."""
    try:
        again = extract_samples(run.targets, run.joints, run.boards, run.settings,
                                run.q_cmd_of, run.skipped)
    except OrthocalError as err:
        return f"the bag cannot re-derive this result: {err}"
    live = {s.index: s for s in run.store.samples}
    bag = {s.index: s for s in again}
    only_live = sorted(set(live) - set(bag))
    only_bag = sorted(set(bag) - set(live))
    if only_live or only_bag:
        return (f"the bag cannot re-derive this result: poses {only_live} were sampled live "
                f"but not from the recorded messages" + (f", poses {only_bag} only from them"
                                                         if only_bag else ""))
    for k in sorted(live):
        why = _differs(live[k], bag[k])
        if why:
            return f"the bag cannot re-derive this result: pose {k}'s sample differs ({why})"
    return None
