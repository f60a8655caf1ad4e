"""What a run asks the node to do: the actions, and the status levels.

Each run is a plain object fed with time-stamped inputs (joint readings, board poses, targets
received in follow mode, and ticks carrying the monotonic time `now` [s] and the clock stamp
`stamp_ns` a published target gets). Every input returns a list of *actions*, which the node
carries out in order: publish (Target, Status, Estimate), write a file (WriteFile), log (Log),
end the run (Finish: record the final status, close the bag, publish it), remove a file
(RemoveFile), record a message in the run's bag (Record, RecordPlan), and compute the next
actions once the ones before are done (Then). The run never does I/O itself. When carrying out
an action raises OSError, the node asks ``run.io_error(action, err, rest)`` what to do instead
of `rest` (the actions still to do). Any I/O error ends a run with ERROR and the reason: a run
is `done` (`validated`, `qualified`) only when its bag was finalised and its result written.
"""
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..estimate.result import joint_text, residual_rms_of
from ..records import results

OK, WARN, ERROR = 0, 1, 2          # diagnostic_msgs/DiagnosticStatus levels
CANCELLED = "cancelled"


@dataclass(frozen=True)
class Target:
    """Publish `target` (base frame) and, when the model in use inverts it, the joint
    trajectory to `joints` (the robot command a joint trajectory controller takes)."""
    stamp_ns: int
    point: np.ndarray
    joints: np.ndarray = None


@dataclass(frozen=True)
class Status:
    """Publish `calibration_status` (cumulative values: the latest one describes the run)."""
    level: int
    text: str
    values: dict
    hardware_id: str = ""


@dataclass(frozen=True)
class Estimate:
    """Publish `calibration`: an online (final False) or the final identification."""
    level: int
    text: str
    values: dict
    hardware_id: str
    final: bool


@dataclass(frozen=True)
class WriteFile:
    """Write `content` to `path` with `writer(path, content)` (may raise OSError)."""
    path: Path
    content: object
    writer: object = field(repr=False)


@dataclass(frozen=True)
class RemoveFile:
    """Remove `path` (a result that claims more than happened and could not be rewritten)."""
    path: Path


@dataclass(frozen=True)
class Log:
    severity: str                  # "info", "warn", "error"
    text: str
    throttle_s: float = 0.0        # > 0: throttled (the node logs those at most once a second)


@dataclass(frozen=True)
class Finish:
    """The run is over: record `status` in the bag, close the bag, then publish `status` (so
    whoever reacts to the end finds a complete bag). `frame`: the identified parameters a done
    calibration puts on /tf_static (and in its bag) first. If the bag cannot take the status
    or be finalised, the node closes it as it is (the journal stays recoverable), publishes
    nothing and asks the run's io_error. With no bag open, only the publish."""
    status: Status
    frame: object = field(default=None, repr=False)

    @property
    def state(self):
        return self.status.values["state"]




@dataclass(frozen=True)
class Record:
    """Record a message received (or latched) as it came, `raw` (CDR) on topic `name` at
    `t_ns` (wall clock, the bag's log time), in the open run bag."""
    name: str
    raw: bytes = field(repr=False)
    t_ns: int


@dataclass(frozen=True)
class RecordPlan:
    """Record `poses` (N, 3) base as the run's planned_poses, stamped `stamp_ns` (the clock's
    now): what a validation visits, at its start (not the calibration's plan of long before)."""
    poses: np.ndarray = field(repr=False)
    stamp_ns: int


@dataclass(frozen=True)
class Then:
    """Compute more actions now, once the ones before were carried out: `more()` returns
    them (a start feeds its run only after the bag holds what came before)."""
    more: object = field(repr=False)


def retarget(rest, finish):
    """`rest` without its end (Finish and the closing log), then `finish`: the end now
    reports what went wrong. A final estimate is no longer final (the run is not done)."""
    kept = [a for a in rest if not isinstance(a, (Finish, Log))]
    kept = [Estimate(a.level, a.text.replace("final estimate", "estimate"),
                     dict(a.values, final=False), a.hardware_id, False)
            if isinstance(a, Estimate) and a.final else a for a in kept]
    return kept + finish



def estimate_of(run_name, ident, final):
    """The Estimate of run `run_name`'s identification `ident` (online, or the final one)."""
    vals = results.status_values(ident)
    vals.update({"run": run_name, "final": bool(final)})
    text = (f"{'final' if final else 'online'} estimate from {ident.n_poses} poses, "
            f"residual RMS {joint_text(*residual_rms_of(vals))}"
            + (", weighted: reduced chi-square " + ", ".join(
                f"{r:.3g}" for r in ident.reduced_chi2) if ident.weighted else ""))
    return Estimate(OK if ident.success else WARN, text, vals, run_name, bool(final))


def carry_out(run, actions, do, after=None):
    """Carry out `actions` in order: Then, WriteFile and RemoveFile here, every other one by
    `do(action)` (the node's: publish, record, log, finish). When one raises OSError, `run`
    says what to do instead of the rest (run.io_error). `after(action, rest)`: what to do
    instead of the rest once a WriteFile or RemoveFile succeeded (history_hook: the file
    first, then its history row)."""
    todo = list(actions)
    while todo:
        a = todo.pop(0)
        try:
            if isinstance(a, Then):
                todo[:0] = a.more()
            elif isinstance(a, WriteFile):
                a.writer(a.path, a.content)
            elif isinstance(a, RemoveFile):
                Path(a.path).unlink(missing_ok=True)
            else:
                do(a)
        except OSError as err:
            todo = run.io_error(a, err, todo)
            continue
        if after is not None and isinstance(a, (WriteFile, RemoveFile)):
            todo = after(a, todo)
