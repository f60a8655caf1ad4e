"""Samples of a calibration run: extraction from the streams, averaging, the sample store.

A calibration run visits pose k: the calibrator publishes `target` (stamp T_k, point P_k in
`base`), the robot moves, and the calibrator takes one *sample* per pose. Everything a sample
is made of is a pure function of three recorded message streams (streams.py: targets, joints,
boards, stamps in integer ns) and of the run settings (settings.py, recorded on
`calibration_status` when the run starts). The live calibrator feeds the messages as they
arrive; `orthocal identify --bag` feeds the same messages from the bag; both call
`try_extract` below, so offline == live to the last bit.

Rules:
  * settle and window (settle.py: `settle_stamp`, `board_window`): the first joint reading t_s
    at which the robot has stood within settle_tolerance of the commanded joints for
    settle_time, and the first `samples_per_pose` board poses stamped after it.
  * time alignment (align.py, `interpolate_joints`): the joints at each board stamp.
  * averaging: X_cam = mean of the window's board positions, q = mean of the aligned joints,
    X_cov = weights.window_covariance of the window's per-frame covariances (the covariance
    of the mean; what weighted identification uses).
A sample is final only once a joint reading at or after its last board stamp exists, so
messages arriving later can never change it (each topic arrives in order from one publisher).
"""
from dataclasses import dataclass, field

import numpy as np

from ..errors import InvalidInputError, OrthocalError
from ..estimate.weights import window_covariance
from .align import interpolate_joints
from .settle import board_window, settle_stamp
from .streams import BOARD_WIDTH, NS


@dataclass
class Sample:
    """One pose's averaged measurement and where it came from."""

    index: int                 # pose index in the plan
    target_base: np.ndarray    # (3,) commanded point, base frame [m]
    t_target: int              # ns, stamp of the target message
    t_settle: int              # ns, stamp of the joint reading that completed the settle test
    t_first: int               # ns, first board stamp of the window
    t_last: int                # ns, last board stamp of the window
    n: int                     # board poses averaged
    X_cam: np.ndarray          # (3,) mean board position, camera frame [m]
    q: np.ndarray              # (3,) mean time-aligned joints [m]
    X_std: np.ndarray = field(default_factory=lambda: np.zeros(3))  # per-axis spread of the window
    q_std: np.ndarray = field(default_factory=lambda: np.zeros(3))
    # (3, 3) covariance of X_cam (of the mean, weights.window_covariance) [m^2], camera
    # frame; None when a board pose of the window carried none
    X_cov: np.ndarray = None

    def as_dict(self):
        d = {"index": self.index, "target_base": self.target_base.tolist(),
             "t_target_ns": int(self.t_target), "t_settle_ns": int(self.t_settle),
             "t_first_ns": int(self.t_first), "t_last_ns": int(self.t_last), "n": int(self.n),
             "X_cam": self.X_cam.tolist(), "q": self.q.tolist(),
             "X_std": self.X_std.tolist(), "q_std": self.q_std.tolist()}
        if self.X_cov is not None:
            d["X_cov"] = np.asarray(self.X_cov, float).tolist()
        return d

    @classmethod
    def from_dict(cls, d):
        """Inverse of `as_dict`; a sample of a result written before X_cov existed has none."""
        try:
            return cls(index=int(d["index"]), target_base=np.array(d["target_base"], float),
                       t_target=int(d["t_target_ns"]), t_settle=int(d["t_settle_ns"]),
                       t_first=int(d["t_first_ns"]), t_last=int(d["t_last_ns"]), n=int(d["n"]),
                       X_cam=np.array(d["X_cam"], float), q=np.array(d["q"], float),
                       X_std=np.array(d.get("X_std", [0.0] * 3), float),
                       q_std=np.array(d.get("q_std", [0.0] * 3), float),
                       X_cov=None if d.get("X_cov") is None else
                       np.array(d["X_cov"], float).reshape(3, 3))
        except (KeyError, TypeError, ValueError) as err:
            raise InvalidInputError(f"a sample lacks a field or has a bad one ({err!r})") from None

    def window_strings(self):
        """The window and the sample as DiagnosticStatus key/values (published on
        calibration_status): its stamps, and its target, X_cam and q (floats via repr), so a
        viewer draws the sample against the model's prediction (nodes/visualizer)."""
        k = f"sample.{self.index}"
        return {f"{k}.t_settle_ns": str(self.t_settle), f"{k}.t_first_ns": str(self.t_first),
                f"{k}.t_last_ns": str(self.t_last), f"{k}.n": str(self.n),
                **{f"{k}.{n}": ",".join(repr(float(x)) for x in np.ravel(v)) for n, v in (
                    ("target_base", self.target_base), ("X_cam", self.X_cam), ("q", self.q))}}


def try_extract(index, t_target, target_base, q_cmd, joints, boards, settings, scan=None):
    """The sample of pose `index` if the streams already decide it, else None (still pending).

    joints, boards: `Stream`s (or objects with .t, .v). Pure: the same messages give the same
    sample, bit for bit, whatever the order they arrived in. `scan`: this pose's SettleScan
    (live runs: the same settle stamp, found incrementally).
    """
    jt, jq = joints.t, joints.v
    ts = (scan(joints) if scan is not None else
          settle_stamp(jt, jq, t_target, q_cmd, int(round(settings.settle_time * NS)),
                       settings.settle_tolerance))
    if ts is None:
        return None
    return window_sample(index, t_target, target_base, ts, joints, boards, settings)


def window_sample(index, t_target, target_base, t_settle, joints, boards, settings):
    """The sample of the robot settled at t_settle: the first samples_per_pose board poses
    after it, the joints interpolated at their stamps, both averaged; None while the streams
    do not decide it (the window is incomplete or its last stamp not bracketed by joints)."""
    jt, jq = joints.t, joints.v
    win = board_window(boards.t, t_settle, settings.samples_per_pose)
    if win is None:
        return None
    bt = boards.t[win]
    if jt[-1] < bt[-1]:
        return None                     # not final yet: the last board stamp is not bracketed
    qa = interpolate_joints(jt, jq, bt)
    if qa is None:
        return None
    rows = boards.v[win]
    X = np.ascontiguousarray(rows[:, :3])
    X_cov = None
    if rows.shape[1] >= BOARD_WIDTH and np.all(np.isfinite(rows[:, 3:BOARD_WIDTH])):
        X_cov = window_covariance([rows[:, 3:BOARD_WIDTH].reshape(-1, 3, 3)])[0]
    return Sample(index=int(index), target_base=np.asarray(target_base, float).copy(),
                  t_target=int(t_target), t_settle=int(t_settle), t_first=int(bt[0]),
                  t_last=int(bt[-1]), n=len(win), X_cam=X.mean(axis=0), q=qa.mean(axis=0),
                  X_std=X.std(axis=0), q_std=qa.std(axis=0), X_cov=X_cov)


class SampleStore:
    """The samples of a run, in visiting order, as the arrays identification wants."""

    def __init__(self):
        self.samples = []

    def add(self, sample):
        self.samples.append(sample)

    def __len__(self):
        return len(self.samples)

    @property
    def X_cam(self):
        return np.array([s.X_cam for s in self.samples]).reshape(-1, 3)

    @property
    def q(self):
        return np.array([s.q for s in self.samples]).reshape(-1, 3)

    @property
    def X_cov(self):
        """(N, 3, 3) covariances of X_cam; InvalidInputError naming the samples without one."""
        missing = [s.index for s in self.samples if s.X_cov is None]
        if missing:
            raise InvalidInputError(
                f"samples of poses {missing} have no camera covariance (their board_pose "
                "messages carried none, or the result predates it): weighted identification "
                "needs one per sample")
        return np.array([s.X_cov for s in self.samples], float).reshape(-1, 3, 3)

    def as_list(self):
        return [s.as_dict() for s in self.samples]


def extract_samples(targets, joints, boards, settings, q_cmd_of, skipped=()):
    """Offline: every sample the recorded streams decide, in target order.

    targets: list of (t_ns, index, target_base (3,)); joints, boards: `Stream`s;
    q_cmd_of: function target_base -> commanded joints (the nominal inverse model).
    Poses in `skipped` (the run skipped them) and poses with no commanded joints (q_cmd_of
    raises OrthocalError: the controller, and so the live run, refused them) give no sample.
    Stops at the first pose the streams do not decide (a run cut short).
    """
    skipped = {int(i) for i in skipped}
    out = []
    for t_ns, index, P in sorted(targets, key=lambda x: x[0]):
        if index in skipped:
            continue
        try:
            q_cmd = q_cmd_of(P)
        except OrthocalError:
            continue
        s = try_extract(index, t_ns, P, q_cmd, joints, boards, settings)
        if s is None:
            break
        out.append(s)
    return out
