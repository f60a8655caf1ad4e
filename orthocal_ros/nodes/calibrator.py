"""calibrator: runs a calibration over the planned poses; a thin shell over session/results.

Services (std_srvs/Trigger):
  calibrate  start a run and return at once (refused while a run is going or with no plan)
  identify   identify from the samples collected so far (publishes `calibration`)
Topics: subscribes `planned_poses` (latched), `joint_states`, `board_pose` (raw CDR, recorded
as received); publishes `target` (PointStamped, base), `calibration_status` and `calibration`
(DiagnosticStatus, transient local). Every run records a rosbag2 MCAP folder bag_dir/RUN with
planned_poses, target, joint_states, board_pose, calibration_status and calibration, and
writes output_dir/RUN.yaml (results.py schema).

A run, pose by pose: publish target k; wait until session.try_extract decides sample k
(settle test on the joints, then samples_per_pose time-aligned board/joint samples averaged);
store it; once >= 7 samples identify all chains (session.identifiability: 6 parameters per
chain + one redundant pose, full rank) and publish the running estimate on `calibration`.
A pose not settled within move_timeout is skipped (WARN; the robot refused or cannot reach
it), recorded in the status' `skipped`. No joint_states or board_pose for topic_timeout
ends the run with ERROR and the reason; the bag is closed and keeps what was collected.

`calibration_status` values (cumulative, so the latest message alone describes the run):
state (idle, moving, done, error), run, bag, result, samples_collected, samples_planned,
pose_index, skipped ("i,j,..."), reason, setting.* (session.RunSettings), and the last
sample's window (sample.K.t_settle_ns, .t_first_ns, .t_last_ns, .n).

Noise qualification (issue 4), service `qualify_noise` (std_srvs/Trigger), non-blocking like
calibrate: visits `qualify_count` static poses spread over the configuration's reachable
candidates (session.spread_poses: farthest-point sampling, so near and far poses are both
visited), waits for the settle test, takes `qualify_samples` consecutive board_pose positions
at each (not averaged), fits sigma_axis(d) = a + b d per camera axis (vision.qualify.qualify,
with the per-pose mean as the position: the calibrator never knows the truth) and writes the
model YAML (vision.qualify.save_noise_model) to `noise_model_file` (default
output_dir/noise_model.yaml). Progress and the result on calibration_status: state
qualifying -> qualified (or error), qualify.pose_index / poses / skipped, then
qualify.file, qualify.{x,y,z}.intercept / slope / r2 / chi2_dof, qualify.z_over_xy_mean /
_min / _max, qualify.x_over_y_mean, qualify.power.{x,y,z}. A pose with no full window within
move_timeout (robot refused, board not detected) is skipped; fewer than 3 measured poses ends
with ERROR. Set the planner's noise_model_file to that file to plan C3 with it. Refused while
a calibration or another qualification runs. Not recorded in a bag.

follow_targets:=true (replaying a bag into a fresh calibrator) makes the run follow the
`target` messages it receives instead of publishing its own; everything else is the same.
"""
import math
import os
import time
from datetime import datetime
from pathlib import Path

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PointStamped, PoseArray, PoseWithCovarianceStamped
from rclpy.node import Node
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import CameraInfo, Image, JointState
from std_srvs.srv import Trigger

from msg_bridge import convert
from msg_bridge.bag import BagRecorder
from orthocal_ros import configurations, results
from orthocal_ros.errors import OrthocalError
from orthocal_ros.session import (RunSettings, SampleStore, Stream, check_settings,
                                  identifiability, spread_poses, try_extract,
                                  try_static_window)

from .common import NAMESPACE, TOPICS, declare, merged, run, validating_callback

PARAMS = {
    "configuration": (1, "measurement configuration (1 or 2): a-priori model and scaling"),
    "chains": ([0, 1, 2], "chains to identify (0 x_axis, 1 y_axis, 2 z_axis)"),
    "samples_per_pose": (10, "board_pose samples averaged per pose"),
    "settle_time": (0.2, "joints within settle_tolerance of the command for this long [s]"),
    "settle_tolerance": (5.0e-5, "settle tolerance per joint [m]"),
    "move_timeout": (15.0, "a pose not settled after this long is skipped [s]"),
    "topic_timeout": (3.0, "no joint_states/board_pose for this long ends the run [s]"),
    "bag_dir": ("bags", "folder of the run bags"),
    "output_dir": ("results", "folder of the result YAML files"),
    "run_name": ("", "name of the next run (bag folder and result file); empty: a timestamp"),
    "follow_targets": (False, "follow received `target` messages instead of publishing them"),
    "tick_hz": (50.0, "rate at which the run checks its streams [Hz]"),
    "qualify_count": (8, "qualify_noise: static poses spread over the workspace (>= 3)"),
    "qualify_samples": (20, "qualify_noise: board_pose measurements per static pose (>= 5)"),
    "noise_model_file": ("", "qualify_noise output YAML; empty: output_dir/noise_model.yaml"),
    "record_images": (True, "record image_raw, camera_info, camera_status (vision-mode camera) "
                            "in the run bag when they are published"),
}
SETTING_NAMES = ("configuration", "chains", "samples_per_pose", "settle_time", "settle_tolerance")
RECORDED = ("planned_poses", "target", "joint_states", "board_pose", "calibration_status",
            "calibration")
# camera_sim vision mode's topics: recorded when someone publishes them at run start
CAMERA_RECORDED = ("image_raw", "camera_info", "camera_status")
CAMERA_LATCHED = ("camera_info", "camera_status")
STATUS_NAME = "orthocal/calibrator"
PREBUFFER_NS = 3_000_000_000
CALIBRATION_NAME = "orthocal/calibration"


def settings_from(p):
    return RunSettings(**{k: (tuple(p[k]) if k == "chains" else p[k]) for k in SETTING_NAMES})


def check_params(p):
    try:
        check_settings(settings_from(p))
    except (OrthocalError, TypeError, ValueError) as err:
        return str(err)
    for k in ("move_timeout", "topic_timeout", "tick_hz"):
        if not (isinstance(p[k], (int, float)) and math.isfinite(p[k]) and p[k] > 0):
            return f"{k} must be a positive number, not {p[k]!r}"
    for k in ("bag_dir", "output_dir"):
        if not p[k]:
            return f"{k} must be a folder path"
    if p["run_name"] and (os.sep in p["run_name"] or p["run_name"] in (".", "..")):
        return f"run_name must be a plain name, not {p['run_name']!r}"
    if not isinstance(p["qualify_count"], int) or p["qualify_count"] < 3:
        return f"qualify_count must be an integer >= 3, not {p['qualify_count']!r}"
    if not isinstance(p["qualify_samples"], int) or p["qualify_samples"] < 5:
        return f"qualify_samples must be an integer >= 5, not {p['qualify_samples']!r}"
    if not isinstance(p["noise_model_file"], str):
        return "noise_model_file must be a path (string)"
    return None


class Qualification:
    """State of one noise qualification (plain data; the node drives it)."""

    def __init__(self, poses, samples, path):
        self.poses, self.samples, self.path = poses, samples, path
        self.joints, self.boards = Stream(3), Stream(3)
        self.k = -1
        self.t_target = None
        self.q_cmd = None
        self.t_pose = None
        self.measured = []               # (mean position (3,), samples (n, 3)), camera frame
        self.skipped = []
        self.state = "qualifying"
        self.level = convert.OK
        self.reason = ""
        self.result = {}
        self.active = True


class Run:
    """State of one calibration run (plain data; the node drives it)."""

    def __init__(self, name, settings, planned, bag, bag_path, result_path):
        self.name, self.settings, self.planned = name, settings, planned
        self.bag, self.bag_path, self.result_path = bag, bag_path, result_path
        self.store = SampleStore()
        self.joints, self.boards = Stream(3), Stream(3)
        self.k = -1                      # current pose index
        self.targets = []                # (t_ns, index, P)
        self.skipped = []
        self.state = "starting"
        self.reason = ""
        self.level = convert.OK
        self.t_pose = None               # monotonic time the current pose began
        self.q_cmd = None
        self.last_rx = {"joint_states": time.monotonic(), "board_pose": time.monotonic()}
        self.ident = None
        self.active = True
        self.last_sample = None
        self.camera_topics = ()
        self.pending = []                # follow mode: received targets not begun yet (t_ns, P)


class Calibrator(Node):
    def __init__(self, **kw):
        super().__init__("calibrator", namespace=kw.pop("namespace", NAMESPACE), **kw)
        p = declare(self, PARAMS)
        why = check_params(p)
        if why:
            raise ValueError(why)
        validating_callback(self, self._validate)
        self.plan = None                 # (N, 3) base
        self.plan_raw = None             # (bytes, t_ns) of the latest planned_poses
        self.run = None
        self.qual = None                 # noise qualification in progress (or the last one)
        self.prebuffer = []              # follow mode: recent streams before the first target
        self._prebuffer_newest = 0
        pubs = {}
        for name, cls in (("target", PointStamped), ("calibration_status", DiagnosticStatus),
                          ("calibration", DiagnosticStatus)):
            pubs[name] = self.create_publisher(cls, name, TOPICS[name][1])
        self.pubs = pubs
        self.subs = {}
        self.latched_raw = {}            # camera_info / camera_status: latest (raw, t_ns)
        for name, cls in (("image_raw", Image), ("camera_info", CameraInfo),
                          ("camera_status", DiagnosticStatus)):
            self.subs[name] = self.create_subscription(
                cls, name, lambda raw, n=name: self._on_camera(n, raw), TOPICS[name][1], raw=True)
        for name, cls, cb in (("planned_poses", PoseArray, self._on_plan),
                              ("joint_states", JointState, self._on_joints),
                              ("board_pose", PoseWithCovarianceStamped, self._on_board),
                              ("target", PointStamped, self._on_target)):
            self.subs[name] = self.create_subscription(cls, name, cb, TOPICS[name][1], raw=True)
        self.create_service(Trigger, "calibrate", self._on_calibrate)
        self.create_service(Trigger, "identify", self._on_identify)
        self.create_service(Trigger, "qualify_noise", self._on_qualify)
        self.timer = self.create_timer(1.0 / p["tick_hz"], self._tick)
        self._publish_status(idle=True)

    # -- parameters -------------------------------------------------------------------
    def _validate(self, new):
        if self.qual is not None and self.qual.active and set(new) & {
                "configuration", "qualify_count", "qualify_samples", "noise_model_file"}:
            return "a noise qualification is in progress; change its settings after it ends"
        if self.run is not None and self.run.active and set(new) & set(SETTING_NAMES):
            return "a run is in progress; change the run settings after it ends"
        return check_params(merged(self, PARAMS, new))

    def _params(self):
        return merged(self, PARAMS, {})

    def _topic(self, name):
        return (self.pubs.get(name) or self.subs[name]).topic_name

    # -- receiving ----------------------------------------------------------------------
    def _record(self, name, raw, t_ns=None):
        r = self.run
        if r is not None and r.active and r.bag is not None:
            try:
                r.bag.write(self._topic(name), raw, time.time_ns() if t_ns is None else t_ns)
            except OrthocalError as err:
                self.get_logger().error(f"bag write failed: {err}", throttle_duration_sec=1.0)

    def _on_camera(self, name, raw):
        """Vision-mode camera topics: only recorded (nothing is computed from them)."""
        if name in CAMERA_LATCHED:
            self.latched_raw[name] = (raw, time.time_ns())
        r = self.run
        if r is not None and r.active and name in r.camera_topics:
            self._record(name, raw)

    def _on_plan(self, raw):
        try:
            self.plan = convert.pose_array_from_msg(deserialize_message(raw, PoseArray))
            self.plan_raw = (raw, time.time_ns())
            if self.run is not None and self.run.active and self.run.planned is None:
                self.run.planned = self.plan.copy()
        except OrthocalError as err:
            self.get_logger().error(f"ignoring a bad planned_poses message: {err}")
            return
        self._record("planned_poses", raw)

    def _buffer(self, topic, raw, stamp, value):
        """follow mode, no run yet: keep the last PREBUFFER_NS of the streams, by message
        stamp (not arrival time, which a starved CPU stretches or squeezes). A replayed joint
        reading may overtake the replayed target it follows (topics are not ordered with each
        other), and the first sample needs every reading after the target."""
        self.prebuffer.append((topic, raw, time.time_ns(), stamp, value))
        newest = max(stamp, self._prebuffer_newest)
        self._prebuffer_newest = newest
        if self.prebuffer[0][3] < newest - 2 * PREBUFFER_NS:   # prune in batches
            self.prebuffer = [m for m in self.prebuffer if m[3] >= newest - PREBUFFER_NS]

    def _qual_receive(self, raw, cls, name):
        """Feed the qualification's streams (True when it took the message)."""
        qu = self.qual
        if qu is None or not qu.active:
            return False
        try:
            msg = deserialize_message(raw, cls)
            if name == "joint_states":
                s = convert.joint_state_from_msg(msg)
                qu.joints.append(s.stamp_ns, s.positions)
            else:
                s = convert.pose_with_covariance_from_msg(msg)
                qu.boards.append(s.stamp_ns, s.position)
        except OrthocalError as err:
            self.get_logger().error(f"ignoring a bad {name} message: {err}",
                                    throttle_duration_sec=1.0)
        return True

    # topic -> (message class, decoder, field of the decoded tuple, Run stream attribute)
    STREAMS = {
        "joint_states": (JointState, convert.joint_state_from_msg, "positions", "joints"),
        "board_pose": (PoseWithCovarianceStamped, convert.pose_with_covariance_from_msg,
                       "position", "boards"),
    }

    def _on_stream(self, raw, name):
        """A joint_states or board_pose message: to the qualification, the run or the prebuffer."""
        cls, decode, field, attr = self.STREAMS[name]
        if self._qual_receive(raw, cls, name):
            return
        r = self.run
        follow = self._params()["follow_targets"]
        if (r is None or not r.active) and not follow:
            return
        try:
            s = decode(deserialize_message(raw, cls))
        except OrthocalError as err:
            self.get_logger().error(f"ignoring a bad {name} message: {err}",
                                    throttle_duration_sec=1.0)
            return
        value = getattr(s, field)
        if r is None or not r.active:
            self._buffer(name, raw, s.stamp_ns, value)
            return
        self._record(name, raw)
        getattr(r, attr).append(s.stamp_ns, value)
        r.last_rx[name] = time.monotonic()

    def _on_joints(self, raw):
        self._on_stream(raw, "joint_states")

    def _on_board(self, raw):
        self._on_stream(raw, "board_pose")

    def _on_target(self, raw):
        """Only in follow_targets mode: someone else (a bag replay) drives the poses."""
        if not self._params()["follow_targets"]:
            return
        if self.run is None or not self.run.active:
            ok, why = self._start_run()       # a replayed run starts itself
            if not ok:
                return
        r = self.run
        try:
            t = convert.point_stamped_from_msg(deserialize_message(raw, PointStamped),
                                               frame_id=convert.FRAME_BASE)
        except OrthocalError as err:
            self.get_logger().error(f"ignoring a bad target message: {err}")
            return
        self._record("target", raw)
        r.pending.append((t.stamp_ns, t.point))
        self._follow(r)

    def _follow(self, r):
        """follow mode: decide the poses in target order from the stamps alone, as offline does.

        A replayed target is its own topic: under load it overtakes the joint/board backlog
        of the pose before it, so its arrival decides nothing. Pose k is given up only once
        both streams have a message stamped at or after target k+1: the live calibrator
        published target k+1 after deciding pose k from messages stamped before it, so every
        message live used is here by then (each topic arrives in order)."""
        while r.active:
            if r.q_cmd is not None:
                if self._try_sample(r):
                    continue
                if not r.pending:
                    return
                t_next = r.pending[0][0]
                if all((st.last_stamp() or -1) >= t_next for st in (r.joints, r.boards)):
                    self._skip(r, "not settled before the next target's stamp")
                    continue
                return
            if not r.pending:
                return
            t_ns, P = r.pending.pop(0)
            self._begin_pose(r, r.k + 1, P, t_ns)

    # -- publishing ---------------------------------------------------------------------
    def _publish(self, name, msg, send=True):
        # Own messages go into the bag as rclpy serializes them (rosbags decodes these types).
        self._record(name, serialize_message(msg))
        if send:
            self.pubs[name].publish(msg)
        return msg

    def _publish_status(self, idle=False, send=True):
        r = self.run
        if idle or r is None:
            msg = convert.diagnostic_status_to_msg(convert.OK, STATUS_NAME, "idle", {"state": "idle"})
            self.pubs["calibration_status"].publish(msg)
            return
        vals = {"state": r.state, "run": r.name, "bag": str(r.bag_path),
                "result": str(r.result_path) if r.state == "done" else "",
                "samples_collected": len(r.store), "samples_planned": self._n_planned(r),
                "pose_index": r.k, "skipped": ",".join(map(str, r.skipped)), "reason": r.reason}
        vals.update(r.settings.to_strings())
        if r.last_sample is not None:
            vals.update(r.last_sample.window_strings())
        text = (f"{r.state}: {len(r.store)}/{self._n_planned(r)} samples"
                + (f", {len(r.skipped)} skipped" if r.skipped else "")
                + (f" ({r.reason})" if r.reason else ""))
        return self._publish("calibration_status",
                             convert.diagnostic_status_to_msg(r.level, STATUS_NAME, text, vals,
                                                              hardware_id=r.name), send)

    def _publish_calibration(self, r, ident, final):
        vals = results.status_values(ident)
        vals.update({"run": r.name, "final": bool(final)})
        text = (f"{'final' if final else 'online'} estimate from {ident.n_poses} poses, "
                f"residual RMS {vals['residual_rms_m'] * 1e3:.4f} mm")
        self._publish("calibration", convert.diagnostic_status_to_msg(
            convert.OK if ident.converged else convert.WARN, CALIBRATION_NAME, text, vals,
            hardware_id=r.name))

    # -- services -----------------------------------------------------------------------
    def _on_calibrate(self, request, response):
        if self.qual is not None and self.qual.active:
            response.success = False
            response.message = "refused: a noise qualification is in progress; wait for it to end"
            return response
        if self.run is not None and self.run.active:
            r = self.run
            response.success = False
            response.message = (f"refused: run {r.name} is in progress (pose {r.k + 1}/"
                                f"{self._n_planned(r)}, {len(r.store)} samples); wait for it to end")
            return response
        if (self.plan is None or len(self.plan) == 0) and not self._params()["follow_targets"]:
            response.success = False
            response.message = (f"refused: no planned poses received on "
                                f"{self._topic('planned_poses')}; call plan_poses first")
            return response
        response.success, response.message = self._start_run()
        return response

    def _n_planned(self, r):
        return len(r.planned) if r.planned is not None else 0

    def _start_run(self):
        """Open the bag and begin; (ok, message)."""
        p = self._params()
        try:
            settings = settings_from(p)
            name = p["run_name"] or datetime.now().strftime("orthocal_%Y%m%d_%H%M%S")
            bag_path = Path(p["bag_dir"]) / name
            k = 1
            while bag_path.exists() or (Path(p["output_dir"]) / f"{bag_path.name}.yaml").exists():
                bag_path = Path(p["bag_dir"]) / f"{name}_{k}"
                k += 1
            name = bag_path.name
            camera = tuple(t for t in CAMERA_RECORDED if p["record_images"]
                           and self.count_publishers(self._topic(t)) > 0)
            topics = {self._topic(t): (TOPICS[t][0], TOPICS[t][1]) for t in RECORDED + camera}
            bag_path.parent.mkdir(parents=True, exist_ok=True)
            bag = BagRecorder(bag_path, topics, custom_data={"orthocal.run": name})
            Path(p["output_dir"]).mkdir(parents=True, exist_ok=True)
        except (OrthocalError, OSError, ValueError) as err:
            msg = f"refused: cannot start a run: {err}"
            self.get_logger().error(msg)
            return False, msg
        planned = None if self.plan is None else self.plan.copy()
        r = self.run = Run(name, settings, planned, bag, bag_path,
                           Path(p["output_dir"]) / f"{name}.yaml")
        r.camera_topics = camera
        if self.plan_raw is not None:
            self._record("planned_poses", *self.plan_raw)
        for t in camera:                 # the intrinsics are latched: record the latest
            if t in self.latched_raw:
                self._record(t, *self.latched_raw[t])
        for topic, raw, t_ns, stamp, value in self.prebuffer:     # follow mode: see _buffer
            self._record(topic, raw, t_ns)
            (r.joints if topic == "joint_states" else r.boards).append(stamp, value)
        self.prebuffer.clear()
        self._prebuffer_newest = 0
        r.state = "moving"
        self._publish_status()
        if not p["follow_targets"]:
            self._next_pose(r)
        msg = (f"started run {name}: {self._n_planned(r)} poses, bag {bag_path}; "
               f"progress on {self._topic('calibration_status')}")
        self.get_logger().info(msg)
        return True, msg

    def _on_identify(self, request, response):
        r = self.run
        if r is None or len(r.store) == 0:
            response.success, response.message = False, "refused: no samples yet; call calibrate"
            return response
        ident, why = self._identify(r)
        if ident is None:
            response.success, response.message = False, f"refused: {why}"
            return response
        self._publish_calibration(r, ident, final=not r.active and r.state == "done")
        v = results.status_values(ident)
        response.success = True
        response.message = (f"identified from {ident.n_poses} samples: residual RMS "
                            f"{v['residual_rms_m'] * 1e3:.4f} mm, converged {ident.converged}")
        return response

    # -- the run --------------------------------------------------------------------------
    def _identify(self, r):
        cfg, s = configurations.context(r.settings.configuration, r.settings.chains)
        why = identifiability(cfg.model, r.store.X_cam, r.settings.chains, s)
        if why is not None:
            return None, why
        try:
            return results.identify_samples(r.store, r.settings), None
        except OrthocalError as err:
            return None, str(err)

    def _begin_pose(self, r, k, P, t_ns):
        r.k = k
        r.targets.append((t_ns, k, np.asarray(P, float)))
        r.t_pose = time.monotonic()
        try:
            r.q_cmd = configurations.commanded_joints(r.settings.configuration, P)
        except OrthocalError as err:
            r.q_cmd = None
            self._skip(r, f"pose {k} has no a-priori inverse model: {err}")
            return
        r.state = "moving"
        self._publish_status()

    def _next_pose(self, r):
        k = r.k + 1
        if k >= len(r.planned):
            self._finish(r)
            return
        t_ns = self.get_clock().now().nanoseconds
        self._publish("target", convert.point_stamped_to_msg(t_ns, r.planned[k], convert.FRAME_BASE))
        self._begin_pose(r, k, r.planned[k], t_ns)

    def _skip(self, r, why):
        r.skipped.append(r.k)
        r.q_cmd = None
        r.level = convert.WARN
        r.reason = f"pose {r.k} skipped: {why}"
        self.get_logger().warn(r.reason)
        self._publish_status()

    def _try_sample(self, r):
        t_ns, k, P = r.targets[-1]
        s = try_extract(k, t_ns, P, r.q_cmd, r.joints, r.boards, r.settings)
        if s is None:
            return False
        r.store.add(s)
        r.last_sample = s
        r.q_cmd = None
        self._publish_status()
        ident, _ = self._identify(r)
        if ident is not None:
            r.ident = ident
            self._publish_calibration(r, ident, final=False)   # online estimate
        return True

    def _tick(self):
        if self.qual is not None and self.qual.active:
            self._qual_tick(self.qual)
            return
        r = self.run
        if r is None or not r.active:
            return
        follow = self._params()["follow_targets"]
        now = time.monotonic()
        p = self._params()
        for topic in ("joint_states", "board_pose"):
            if now - r.last_rx[topic] > p["topic_timeout"]:
                if follow and r.k >= 0 and len(r.store) + len(r.skipped) >= self._n_planned(r):
                    break
                self._fail(r, f"no {self._topic(topic)} message for {now - r.last_rx[topic]:.1f} s "
                              f"(topic_timeout {p['topic_timeout']:g} s); is the "
                              f"{'encoder_sim' if topic == 'joint_states' else 'camera_sim'} running?")
                return
        if follow:
            self._follow(r)
            # wall-clock move_timeout only for the last received pose (no later stamp decides it)
            if r.active and r.q_cmd is not None and not r.pending \
                    and now - r.t_pose > p["move_timeout"]:
                self._skip(r, f"not settled within move_timeout {p['move_timeout']:g} s "
                              "(target refused or unreachable?)")
        elif r.q_cmd is not None:
            if self._try_sample(r):
                self._next_pose(r)
            elif now - r.t_pose > p["move_timeout"]:
                self._skip(r, f"not settled within move_timeout {p['move_timeout']:g} s "
                              "(target refused or unreachable?)")
                self._next_pose(r)
        elif r.k < len(r.planned) and r.state == "moving":
            self._next_pose(r)
        if (follow and r.q_cmd is None and not r.pending and r.planned is not None
                and r.k + 1 >= len(r.planned) and r.active):
            self._finish(r)

    def _fail(self, r, reason):
        r.state, r.level, r.reason = "error", convert.ERROR, reason
        self.get_logger().error(f"run {r.name}: {reason}")
        self._close(r, state="error")

    def _finish(self, r):
        ident, why = self._identify(r)
        if ident is None:
            self._fail(r, f"identification impossible: {why}")
            return
        r.ident = ident
        r.state = "done"
        self._close(r, state="done")

    def _close(self, r, state):
        """Write the result (when identifiable), publish the end, close the bag."""
        ident = r.ident if state == "done" else self._identify(r)[0]
        if ident is not None:
            planned = r.planned if r.planned is not None else [P for _, _, P in r.targets]
            res = results.build_result(ident, r.store, r.settings, planned, name=r.name,
                                       state=state, reason=r.reason, bag=str(r.bag_path),
                                       skipped=r.skipped)
            try:
                results.write_result(r.result_path, res)
            except OSError as err:
                r.state, r.level = "error", convert.ERROR
                r.reason = f"cannot write the result {r.result_path}: {err}"
            self._publish_calibration(r, ident, final=(state == "done"))
        # The final status goes into the bag, the bag is closed, and only then the world hears
        # "done": whoever reacts to it (stopping the suite) finds a complete bag.
        final = self._publish_status(send=False)
        r.active = False
        try:
            r.bag.close()
        except OrthocalError as err:
            self.get_logger().error(f"closing the bag {r.bag_path} failed: {err}")
        self.pubs["calibration_status"].publish(final)
        self.get_logger().info(f"run {r.name} {r.state}: {len(r.store)} samples, bag {r.bag_path}"
                               + (f", result {r.result_path}" if state == "done" else ""))

    # -- noise qualification (issue 4) ------------------------------------------------------
    def _on_qualify(self, request, response):
        if self.run is not None and self.run.active:
            response.success = False
            response.message = f"refused: calibration run {self.run.name} is in progress"
            return response
        if self.qual is not None and self.qual.active:
            response.success = False
            response.message = (f"refused: a noise qualification is in progress (pose "
                                f"{self.qual.k + 1}/{len(self.qual.poses)})")
            return response
        p = self._params()
        try:
            cfg, _ = configurations.context(p["configuration"], (0, 1, 2))
            cand = cfg.candidates_base[configurations.reachable_candidates(cfg)]
            poses = cand[spread_poses(cand, min(p["qualify_count"], len(cand)))]
            path = Path(p["noise_model_file"] or Path(p["output_dir"]) / "noise_model.yaml")
            path.parent.mkdir(parents=True, exist_ok=True)
        except (OrthocalError, OSError) as err:
            response.success, response.message = False, f"refused: {err}"
            return response
        qu = self.qual = Qualification(poses, p["qualify_samples"], path)
        self._qual_next(qu)
        response.success = True
        response.message = (f"started noise qualification: {len(poses)} static poses x "
                            f"{qu.samples} board_pose samples, model file {path}; progress on "
                            f"{self._topic('calibration_status')}")
        self.get_logger().info(response.message)
        return response

    def _qual_status(self, qu):
        vals = {"state": qu.state, "run": "qualify_noise", "qualify.poses": len(qu.poses),
                "qualify.pose_index": qu.k, "qualify.measured": len(qu.measured),
                "qualify.samples": qu.samples,
                "qualify.skipped": ",".join(map(str, qu.skipped)), "reason": qu.reason}
        vals.update(qu.result)
        text = (f"noise qualification {qu.state}: {len(qu.measured)}/{len(qu.poses)} poses"
                + (f", {len(qu.skipped)} skipped" if qu.skipped else "")
                + (f" ({qu.reason})" if qu.reason else ""))
        if qu.state == "qualified":
            text += (f"; sigma_z/sigma_xy {qu.result['qualify.z_over_xy_mean']:.2f}, R^2 x "
                     f"{qu.result['qualify.x.r2']:.2f} y {qu.result['qualify.y.r2']:.2f} z "
                     f"{qu.result['qualify.z.r2']:.2f}; {qu.path}")
        self.pubs["calibration_status"].publish(convert.diagnostic_status_to_msg(
            qu.level, STATUS_NAME, text, vals, hardware_id="qualify_noise"))

    def _qual_next(self, qu):
        qu.k += 1
        if qu.k >= len(qu.poses):
            self._qual_finish(qu)
            return
        P = qu.poses[qu.k]
        qu.t_target = self.get_clock().now().nanoseconds
        qu.t_pose = time.monotonic()
        try:
            qu.q_cmd = configurations.commanded_joints(self._params()["configuration"], P)
        except OrthocalError as err:
            qu.skipped.append(qu.k)
            qu.reason = f"pose {qu.k} skipped: {err}"
            self._qual_next(qu)
            return
        self.pubs["target"].publish(
            convert.point_stamped_to_msg(qu.t_target, P, convert.FRAME_BASE))
        self._qual_status(qu)

    def _qual_tick(self, qu):
        p = self._params()
        X = try_static_window(qu.t_target, qu.q_cmd, qu.joints, qu.boards, p["settle_time"],
                              p["settle_tolerance"], qu.samples)
        if X is not None:
            qu.measured.append((X.mean(axis=0), X))
            self._qual_next(qu)
        elif time.monotonic() - qu.t_pose > p["move_timeout"]:
            qu.skipped.append(qu.k)
            qu.level = convert.WARN
            qu.reason = (f"pose {qu.k} skipped: no {qu.samples} board_pose samples after settling "
                         f"within move_timeout {p['move_timeout']:g} s (board not detected?)")
            self.get_logger().warn(qu.reason)
            self._qual_next(qu)

    def _qual_finish(self, qu):
        from orthocal_ros.vision.qualify import qualify, save_noise_model
        qu.active = False
        try:
            q = qualify(qu.measured, source=f"calibrator qualify_noise ({len(qu.measured)} "
                                            f"poses x {qu.samples} samples)")
            save_noise_model(qu.path, q.model, q)
        except (OrthocalError, OSError) as err:
            qu.state, qu.level = "error", convert.ERROR
            qu.reason = f"qualification failed: {err}"
            self.get_logger().error(qu.reason)
            self._qual_status(qu)
            return
        a = q.anisotropy
        res = {"qualify.file": str(qu.path),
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
        qu.result = {k: v for k, v in res.items()
                     if not isinstance(v, float) or math.isfinite(v)}
        qu.state = "qualified"
        self.get_logger().info(f"noise qualification written to {qu.path}:\n{q.summary()}")
        self._qual_status(qu)

    def close(self):
        """On shutdown: close an open bag so it is complete."""
        r = self.run
        if r is not None and r.active:
            r.active = False
            try:
                r.bag.close()
            except OrthocalError:
                pass


def main(argv=None):
    return run(Calibrator, argv)


if __name__ == "__main__":
    raise SystemExit(main())
