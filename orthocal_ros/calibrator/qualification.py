"""A noise qualification without ROS: static poses, raw board spreads, a fitted noise model."""
import math
from pathlib import Path

import numpy as np

from ..errors import OrthocalError
from ..noise import configurations
from ..noise.qualify import qualify, save_noise_model
from ..design.spread import spread_poses
from ..samples.settle import try_static_window
from ..samples.streams import Stream
from .actions import CANCELLED, ERROR, OK, WARN, Log, Status, Target, WriteFile
from .loss import LossLedger
from .intake import Refusal
from .readings import STREAM_SOURCES, append_reading
from .refusals import Refusals


class QualificationRun:
    """Noise qualification (issue 4): visit static poses, take `samples` consecutive board
    positions at each once the joints have settled (settle.try_static_window, not averaged),
    then fit the per-axis model (noise.qualify.qualify, with the per-pose mean as the
    position: the calibrator never knows the truth) and write it to `path`. A pose with no
    full window within move_timeout is skipped; fewer than 3 measured poses is an error."""

    def __init__(self, poses, samples, path, configuration, settle_time, settle_tolerance,
                 move_timeout, q_cmd_of=None):
        self.poses, self.samples, self.path = np.asarray(poses, float), int(samples), Path(path)
        self.configuration = int(configuration)
        self.q_cmd_of = q_cmd_of or (lambda P: configurations.commanded_joints(
            self.configuration, P))
        self.settle_time, self.settle_tolerance = float(settle_time), float(settle_tolerance)
        self.move_timeout = float(move_timeout)
        self.joints, self.boards = Stream(3), Stream(3)
        self.k = -1
        self.t_target = self.q_cmd = self.t_pose = None
        self.measured = []               # (mean position (3,), samples (n, 3)), camera frame
        self.skipped = []
        self.state, self.level, self.reason = "qualifying", OK, ""
        self.result = {}
        self.active = True
        self.lost = LossLedger(STREAM_SOURCES)
        self.refusals = Refusals()       # refused messages, by topic and reason (intake.py)

    def messages_lost(self, gap, now):
        """Lost stream messages (loss.Gap): counted on the status, WARN (a qualification
        takes raw spreads, so a shorter window is still a valid one)."""
        if not self.active or not gap.count:
            return []
        say = self.lost.add(gap, now)
        self.level = max(self.level, WARN)
        return [Log("warn", f"noise qualification: {self.lost.text()}", throttle_s=1.0),
                self.status()] if say else []

    def start(self, now, stamp_ns):
        return self._next(now, stamp_ns)

    def joint_reading(self, stamp_ns, q, now):
        return self._receive("joint_states", self.joints, stamp_ns, q)

    def board_pose(self, stamp_ns, X_cam, now, cov=None):
        return self._receive("board_pose", self.boards, stamp_ns, X_cam)   # spreads, not cov

    def tick(self, now, stamp_ns):
        if not self.active:
            return []
        X = try_static_window(self.t_target, self.q_cmd, self.joints, self.boards,
                              self.settle_time, self.settle_tolerance, self.samples)
        if X is not None:
            self.measured.append((X.mean(axis=0), X))
            return self._next(now, stamp_ns)
        if now - self.t_pose > self.move_timeout:
            self.skipped.append(self.k)
            self.level = WARN
            self.reason = (f"pose {self.k} skipped: no {self.samples} board_pose samples after "
                           f"settling within move_timeout {self.move_timeout:g} s (board not "
                           "detected?)")
            return [Log("warn", self.reason)] + self._next(now, stamp_ns)
        return []

    def io_error(self, action, err, rest):
        """What to do instead of `rest` after `action` raised OSError `err`: a model file
        that cannot be written ends the qualification with ERROR."""
        if isinstance(action, WriteFile):
            self.result = {}
            return self._failed(f"qualification failed: cannot write {action.path}: {err}")
        return [Log("error", f"{action!r} failed: {err}", throttle_s=1.0)] + list(rest)

    def status(self):
        vals = {"state": self.state, "run": "qualify_noise", "qualify.poses": len(self.poses),
                "qualify.pose_index": self.k, "qualify.measured": len(self.measured),
                "qualify.samples": self.samples,
                "qualify.skipped": ",".join(map(str, self.skipped)), "reason": self.reason,
                **self.lost.values(), **self.refusals.values()}
        vals.update(self.result)
        text = (f"noise qualification {self.state}: {len(self.measured)}/{len(self.poses)} poses"
                + (f", {len(self.skipped)} skipped" if self.skipped else "")
                + (f" ({self.reason})" if self.reason else "")
                + (f"; {self.lost.text()}" if self.lost else "")
                + (f"; {self.refusals.text()}" if self.refusals else ""))
        if self.state == "qualified":
            r = self.result
            text += (f"; sigma_z/sigma_xy {r['qualify.z_over_xy_mean']:.2f}, R^2 x "
                     f"{r['qualify.x.r2']:.2f} y {r['qualify.y.r2']:.2f} z "
                     f"{r['qualify.z.r2']:.2f}; {self.path}")
        return Status(self.level, text, vals, "qualify_noise")

    def _receive(self, topic, stream, stamp_ns, value):
        return append_reading(topic, stream, stamp_ns, value) if self.active else []

    def _next(self, now, stamp_ns):
        while True:
            self.k += 1
            if self.k >= len(self.poses):
                return self._finish()
            P = self.poses[self.k]
            self.t_target, self.t_pose = int(stamp_ns), now
            try:
                self.q_cmd = np.asarray(self.q_cmd_of(P), float)
            except OrthocalError as err:
                self.skipped.append(self.k)
                self.reason = f"pose {self.k} skipped: {err}"
                continue
            return [Target(self.t_target, P.copy(), self.q_cmd.copy()), self.status()]

    def refuse(self, topic, why):
        """A `topic` message the node refused (intake.Refusal; a text: another frame): counted
        on the status and logged (a qualification measures no reason into a timeout)."""
        why = why if isinstance(why, Refusal) else Refusal("frame", str(why))
        self.refusals.add(topic, why)
        return [Log("error", f"ignoring a {topic} message: {why.text}", throttle_s=1.0)]

    def cancel(self):
        """The `cancel` service: stop, state cancelled, no model written."""
        if not self.active:
            return []
        self.active, self.q_cmd = False, None
        self.state, self.level, self.reason = CANCELLED, WARN, "cancelled on request"
        return [Log("warn", "noise qualification cancelled"), self.status()]

    def fail(self, reason):
        """End now with ERROR and `reason` (no model written)."""
        if not self.active:
            return []
        self.active, self.q_cmd = False, None
        return self._failed(reason)

    def _failed(self, reason):
        self.state, self.level, self.reason = "error", ERROR, reason
        return [Log("error", reason), self.status()]

    def _finish(self):
        self.active = False
        self.q_cmd = None
        try:
            q = qualify(self.measured, source=f"calibrator qualify_noise ({len(self.measured)} "
                                              f"poses x {self.samples} samples)")
        except OrthocalError as err:
            return self._failed(f"qualification failed: {err}")
        a = q.anisotropy
        res = {"qualify.file": str(self.path),
               "qualify.distance_min_m": float(q.distances.min()),
               "qualify.distance_max_m": float(q.distances.max())}
        for ax, f in q.fits.items():
            res.update({f"qualify.{ax}.intercept": f.intercept, f"qualify.{ax}.slope": f.slope,
                        f"qualify.{ax}.r2": f.r2,
                        f"qualify.{ax}.chi2_dof": f.chi2_dof if f.dof > 0 else 0.0})
        for k in ("z_over_xy_mean", "z_over_xy_std", "z_over_xy_min", "z_over_xy_max",
                  "x_over_y_mean"):
            res[f"qualify.{k}"] = a[k]
        for ax, v in (q.extra.get("power_exponent") or {}).items():
            res[f"qualify.power.{ax}"] = v
        self.result = {k: v for k, v in res.items()
                       if not isinstance(v, float) or math.isfinite(v)}
        self.state = "qualified"
        return [WriteFile(self.path, q, lambda path, q: save_noise_model(path, q.model, q)),
                Log("info", f"noise qualification written to {self.path}:\n{q.summary()}"),
                self.status()]


def qualification_poses(configuration, count, mechanism=configurations.DEFAULT_MECHANISM):
    """`count` static poses spread over the configuration's reachable candidates (spread_poses:
    farthest-point sampling, so near and far poses are both visited)."""
    cfg, _ = configurations.context(configuration, (0, 1, 2), mechanism)
    cand = cfg.candidates_base[configurations.reachable_candidates(cfg)]
    return cand[spread_poses(cand, min(count, len(cand)))]
