"""calibrator: calibration runs and noise qualification; a thin rclpy shell over runs.py.

Services (std_srvs/Trigger), all returning at once:
  calibrate      start a run (refused while a run or a qualification is going, or with no plan)
  identify       identify from the samples collected so far (publishes `calibration`)
  qualify_noise  qualify the camera noise (runs.QualificationRun) and write the model YAML to
                 `noise_model_file` (default output_dir/noise_model.yaml); not recorded in a bag
Topics: subscribes `planned_poses` (latched), `joint_states`, `board_pose` (raw CDR, recorded
as received); publishes `target` (PointStamped, base), `calibration_status` and `calibration`
(DiagnosticStatus, transient local). Every run records a rosbag2 MCAP folder bag_dir/RUN with
planned_poses, target, joint_states, board_pose, calibration_status and calibration (and the
vision-mode camera's topics when published), and writes output_dir/RUN.yaml (results.py).
The run logic (runs.CalibrationRun: poses, samples, skips, timeouts, online estimates) has no
ROS in it: this node declares the parameters, decodes each message once, feeds the run and
carries out the actions it returns (publishing, bag writes, file writes).

`calibration_status` values (cumulative, so the latest message alone describes the run):
state (idle, moving, done, error), run, bag, result, samples_collected, samples_planned,
pose_index, skipped ("i,j,..."), reason, setting.* (session.RunSettings), and the last
sample's window (sample.K.t_settle_ns, .t_first_ns, .t_last_ns, .n). During a qualification:
state qualifying -> qualified (or error), qualify.pose_index / poses / measured / skipped,
then qualify.file, qualify.{x,y,z}.intercept / slope / r2 / chi2_dof, qualify.z_over_xy_mean
/ _std / _min / _max, qualify.x_over_y_mean, qualify.power.{x,y,z}.

follow_targets:=true (replaying a bag into a fresh calibrator) makes the run follow the
`target` messages it receives instead of publishing its own; everything else is the same.
tick_hz takes effect when set; the run settings and follow_targets are refused during a run.
"""
import os
import time
from dataclasses import fields
from datetime import datetime
from pathlib import Path

from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PointStamped, PoseArray, PoseWithCovarianceStamped
from rclpy.node import Node
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import CameraInfo, Image, JointState
from std_srvs.srv import Trigger

from msg_bridge import convert
from msg_bridge.bag import BagRecorder
from orthocal_ros.errors import OrthocalError
from orthocal_ros.parameters import (chain_list, check_values, choice, flag, integer,
                                     non_empty, real, text)
from orthocal_ros.runs import (CalibrationRun, Estimate, Finish, Log, Prebuffer,
                               QualificationRun, Status, Target, WriteFile,
                               qualification_poses, unique_run_name)
from orthocal_ros.session import RunSettings, check_settings

from .common import NAMESPACE, TOPICS, declare, merged, run, validating_callback


def _plain_name(name, v):
    if v and (os.sep in v or v in (".", "..")):
        return f"{name} must be a plain name, not {v!r}"
    return None


S = RunSettings                   # the run settings' defaults are RunSettings' own
PARAMS = {
    "configuration": choice(S.configuration, "measurement configuration (1 or 2): a-priori "
                                             "model and scaling", (1, 2)),
    "chains": chain_list(S.chains, "chains to identify (0 x_axis, 1 y_axis, 2 z_axis)"),
    "samples_per_pose": integer(S.samples_per_pose, "board_pose samples averaged per pose",
                                low=1),
    "settle_time": real(S.settle_time, "joints within settle_tolerance of the command for "
                                       "this long [s]", low=0),
    "settle_tolerance": real(S.settle_tolerance, "settle tolerance per joint [m]", low=0,
                             open_low=True),
    "move_timeout": real(15.0, "a pose not settled after this long is skipped [s]", low=0,
                         open_low=True),
    "topic_timeout": real(3.0, "no joint_states/board_pose for this long ends the run [s]",
                          low=0, open_low=True),
    "bag_dir": text("bags", "folder of the run bags", non_empty),
    "output_dir": text("results", "folder of the result YAML files", non_empty),
    "run_name": text("", "name of the next run (bag folder and result file); empty: a "
                         "timestamp", _plain_name),
    "follow_targets": flag(False, "follow received `target` messages instead of publishing "
                                  "them"),
    "tick_hz": real(50.0, "rate at which the run checks its streams [Hz]", low=0,
                    open_low=True),
    "qualify_count": integer(8, "qualify_noise: static poses spread over the workspace (>= 3)",
                             low=3),
    "qualify_samples": integer(20, "qualify_noise: board_pose measurements per static pose "
                                   "(>= 5)", low=5),
    "noise_model_file": text("", "qualify_noise output YAML; empty: "
                                 "output_dir/noise_model.yaml"),
    "record_images": flag(True, "record image_raw, camera_info, camera_status (vision-mode "
                                "camera) in the run bag when they are published"),
}
SETTING_NAMES = tuple(f.name for f in fields(RunSettings))
RUN_FIXED = set(SETTING_NAMES) | {"follow_targets"}
QUALIFY_FIXED = {"configuration", "qualify_count", "qualify_samples", "noise_model_file"}
RECORDED = ("planned_poses", "target", "joint_states", "board_pose", "calibration_status",
            "calibration")
# camera_sim vision mode's topics: recorded when someone publishes them at run start
CAMERA_RECORDED = ("image_raw", "camera_info", "camera_status")
CAMERA_LATCHED = ("camera_info", "camera_status")
STATUS_NAME = "orthocal/calibrator"
CALIBRATION_NAME = "orthocal/calibration"
# topic -> (message class, decoder, field of the decoded tuple)
STREAMS = {
    "joint_states": (JointState, convert.joint_state_from_msg, "positions"),
    "board_pose": (PoseWithCovarianceStamped, convert.pose_with_covariance_from_msg, "position"),
}


def settings_from(p):
    return RunSettings(**{k: p[k] for k in SETTING_NAMES})


def check_params(p):
    why = check_values(PARAMS, p)
    if why:
        return why
    try:
        check_settings(settings_from(p))
    except (OrthocalError, TypeError, ValueError) as err:
        return str(err)
    return None


def _active(r):
    return r is not None and r.active


class Calibrator(Node):
    def __init__(self, **kw):
        super().__init__("calibrator", namespace=kw.pop("namespace", NAMESPACE), **kw)
        p = declare(self, PARAMS)
        why = check_params(p)
        if why:
            raise ValueError(why)
        validating_callback(self, self._validate)
        self.add_post_set_parameters_callback(self._apply)
        self.plan = self.plan_raw = None     # (N, 3) base; (bytes, t_ns) of its message
        self.run = self.qual = None          # the current (or last) run and qualification
        self.bag, self.camera_topics = None, ()   # the run's open BagRecorder, camera topics
        self.prebuffer = Prebuffer()         # follow mode: recent streams before a run
        self.latched_raw = {}                # camera_info / camera_status: latest (raw, t_ns)
        self.pubs = {n: self.create_publisher(c, n, TOPICS[n][1]) for n, c in (
            ("target", PointStamped), ("calibration_status", DiagnosticStatus),
            ("calibration", DiagnosticStatus))}
        cbs = {n: (lambda raw, n=n: self._on_camera(n, raw)) for n in CAMERA_RECORDED}
        cbs.update({n: (lambda raw, n=n: self._on_stream(n, raw)) for n in STREAMS})
        cbs.update(planned_poses=self._on_plan, target=self._on_target)
        classes = {"image_raw": Image, "camera_info": CameraInfo,
                   "camera_status": DiagnosticStatus, "planned_poses": PoseArray,
                   "target": PointStamped, **{n: s[0] for n, s in STREAMS.items()}}
        self.subs = {n: self.create_subscription(classes[n], n, cb, TOPICS[n][1], raw=True)
                     for n, cb in cbs.items()}
        self.create_service(Trigger, "calibrate", self._on_calibrate)
        self.create_service(Trigger, "identify", self._on_identify)
        self.create_service(Trigger, "qualify_noise", self._on_qualify)
        self.timer = self.create_timer(1.0 / p["tick_hz"], self._tick)
        self.pubs["calibration_status"].publish(convert.diagnostic_status_to_msg(
            convert.OK, STATUS_NAME, "idle", {"state": "idle"}))

    # -- parameters -------------------------------------------------------------------
    def _validate(self, new):
        if _active(self.qual) and set(new) & QUALIFY_FIXED:
            return "a noise qualification is in progress; change its settings after it ends"
        if _active(self.run) and set(new) & RUN_FIXED:
            return "a run is in progress; change the run settings after it ends"
        return check_params(merged(self, PARAMS, new))

    def _apply(self, params):
        """What acts at run time: the running timeouts and settle test, the tick rate."""
        p = self._params()
        if self.run is not None:
            self.run.move_timeout, self.run.topic_timeout = p["move_timeout"], p["topic_timeout"]
        if self.qual is not None:
            self.qual.move_timeout = p["move_timeout"]
            self.qual.settle_time, self.qual.settle_tolerance = (p["settle_time"],
                                                                 p["settle_tolerance"])
        if "tick_hz" in {x.name for x in params}:
            self.destroy_timer(self.timer)
            self.timer = self.create_timer(1.0 / p["tick_hz"], self._tick)

    def _params(self):
        return merged(self, PARAMS, {})

    def _follow(self):
        return self.get_parameter("follow_targets").value

    def _topic(self, name):
        return (self.pubs.get(name) or self.subs[name]).topic_name

    def _stamp(self):
        return self.get_clock().now().nanoseconds

    # -- receiving ----------------------------------------------------------------------
    def _record(self, name, raw, t_ns=None):
        """Write a received message to the open run bag (raises OSError)."""
        if self.bag is not None:
            self.bag.write(self._topic(name), raw, time.time_ns() if t_ns is None else t_ns)

    def _record_input(self, name, raw, t_ns=None):
        try:
            self._record(name, raw, t_ns)
        except OSError as err:
            self._carry_out(self.run, self.run.io_error(None, err, []))

    def _on_camera(self, name, raw):
        """Vision-mode camera topics: only recorded (nothing is computed from them)."""
        if name in CAMERA_LATCHED:
            self.latched_raw[name] = (raw, time.time_ns())
        if name in self.camera_topics:
            self._record_input(name, raw)

    def _on_plan(self, raw):
        try:
            self.plan = convert.pose_array_from_msg(deserialize_message(raw, PoseArray))
        except OrthocalError as err:
            self.get_logger().error(f"ignoring a bad planned_poses message: {err}")
            return
        self.plan_raw = (raw, time.time_ns())
        if self.run is not None:
            self.run.set_plan(self.plan)
        self._record_input("planned_poses", raw)

    def _on_stream(self, name, raw):
        """joint_states / board_pose, decoded once: to the qualification, the run (and its
        bag) or, in follow mode before a run, the prebuffer."""
        r = self.qual if _active(self.qual) else self.run if _active(self.run) else None
        if r is None and not self._follow():
            return
        cls, decode, field = STREAMS[name]
        try:
            s = decode(deserialize_message(raw, cls))
        except OrthocalError as err:
            self.get_logger().error(f"ignoring a bad {name} message: {err}",
                                    throttle_duration_sec=1.0)
            return
        value = getattr(s, field)
        if r is None:
            self.prebuffer.add(name, s.stamp_ns, value, (raw, time.time_ns()))
            return
        if r is self.run:
            self._record_input(name, raw)
        feed = r.joint_reading if name == "joint_states" else r.board_pose
        self._carry_out(r, feed(s.stamp_ns, value, time.monotonic()))

    def _on_target(self, raw):
        """Only in follow_targets mode: someone else (a bag replay) drives the poses."""
        if not self._follow():
            return
        if not _active(self.run) and not self._start_run()[0]:     # a replay starts a run
            return
        try:
            t = convert.point_stamped_from_msg(deserialize_message(raw, PointStamped),
                                               frame_id=convert.FRAME_BASE)
        except OrthocalError as err:
            self.get_logger().error(f"ignoring a bad target message: {err}")
            return
        self._record_input("target", raw)
        self._carry_out(self.run, self.run.target(t.stamp_ns, t.point, time.monotonic()))

    def _tick(self):
        r = self.qual if _active(self.qual) else self.run if _active(self.run) else None
        if r is not None:
            self._carry_out(r, r.tick(time.monotonic(), self._stamp()))

    # -- carrying out the runs' actions ---------------------------------------------------
    def _carry_out(self, r, actions):
        """Do the actions in order; when one raises OSError, the run says what to do instead
        of the rest."""
        todo = list(actions)
        while todo:
            a = todo.pop(0)
            try:
                self._do(a)
            except OSError as err:
                todo = r.io_error(a, err, todo)

    def _do(self, a):
        if isinstance(a, Target):
            self._send("target", convert.point_stamped_to_msg(a.stamp_ns, a.point,
                                                              convert.FRAME_BASE))
        elif isinstance(a, Status):
            self._send("calibration_status", self._status_msg(a))
        elif isinstance(a, Estimate):
            self._send("calibration", convert.diagnostic_status_to_msg(
                a.level, CALIBRATION_NAME, a.text, a.values, hardware_id=a.hardware_id))
        elif isinstance(a, WriteFile):
            a.writer(a.path, a.content)
        elif isinstance(a, Log):
            log = self.get_logger()
            log = {"info": log.info, "warn": log.warning, "error": log.error}[a.severity]
            log(a.text, **({"throttle_duration_sec": a.throttle_s} if a.throttle_s else {}))
        elif isinstance(a, Finish):
            # The final status goes into the bag, the bag is closed, and only then the world
            # hears the end: whoever reacts to it (stopping the suite) finds a complete bag.
            msg, bag, self.bag = self._status_msg(a.status), self.bag, None
            try:
                if bag is not None:
                    try:
                        bag.write(self._topic("calibration_status"), serialize_message(msg),
                                  time.time_ns())
                    finally:
                        bag.close()
            finally:
                self.pubs["calibration_status"].publish(msg)
        else:
            raise TypeError(f"unknown run action {a!r}")

    def _send(self, name, msg):
        """Publish; own messages go into the bag as rclpy serializes them."""
        try:
            self._record(name, serialize_message(msg))
        finally:
            self.pubs[name].publish(msg)

    @staticmethod
    def _status_msg(a):
        return convert.diagnostic_status_to_msg(a.level, STATUS_NAME, a.text, a.values,
                                                hardware_id=a.hardware_id)

    # -- services -----------------------------------------------------------------------
    @staticmethod
    def _answer(response, ok, message):
        response.success, response.message = ok, message
        return response

    def _on_calibrate(self, request, response):
        r = self.run
        if _active(self.qual):
            return self._answer(response, False, "refused: a noise qualification is in "
                                                 "progress; wait for it to end")
        if _active(r):
            return self._answer(response, False, f"refused: run {r.name} is in progress (pose "
                                                 f"{r.k + 1}/{r.n_planned}, {len(r.store)} "
                                                 "samples); wait for it to end")
        if (self.plan is None or len(self.plan) == 0) and not self._follow():
            return self._answer(response, False, f"refused: no planned poses received on "
                                                 f"{self._topic('planned_poses')}; call "
                                                 "plan_poses first")
        return self._answer(response, *self._start_run())

    def _start_run(self):
        """Open the bag and begin; (ok, message)."""
        p = self._params()
        try:
            settings = settings_from(p)
            name = unique_run_name(p["bag_dir"], p["output_dir"], p["run_name"] or
                                   datetime.now().strftime("orthocal_%Y%m%d_%H%M%S"))
            bag_path = Path(p["bag_dir"]) / name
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
        now = time.monotonic()
        r = self.run = CalibrationRun(
            name, settings, self.plan, now, follow=p["follow_targets"],
            move_timeout=p["move_timeout"], topic_timeout=p["topic_timeout"], bag=bag_path,
            result_path=Path(p["output_dir"]) / f"{name}.yaml",
            topics={t: self._topic(t) for t in STREAMS})
        self.bag, self.camera_topics = bag, camera
        if self.plan_raw is not None:
            self._record_input("planned_poses", *self.plan_raw)
        for t in camera:                 # the intrinsics are latched: record the latest
            if t in self.latched_raw:
                self._record_input(t, *self.latched_raw[t])
        for topic, stamp, value, (raw, t_ns) in self.prebuffer.drain():   # follow mode
            self._record_input(topic, raw, t_ns)
            feed = r.joint_reading if topic == "joint_states" else r.board_pose
            self._carry_out(r, feed(stamp, value, now))
        self._carry_out(r, r.start(now, self._stamp()))
        msg = (f"started run {name}: {r.n_planned} poses, bag {bag_path}; "
               f"progress on {self._topic('calibration_status')}")
        self.get_logger().info(msg)
        return True, msg

    def _on_identify(self, request, response):
        if self.run is None:
            return self._answer(response, False, "refused: no samples yet; call calibrate")
        ok, message, actions = self.run.identify_request()
        self._carry_out(self.run, actions)
        return self._answer(response, ok, message)

    def _on_qualify(self, request, response):
        if _active(self.run):
            return self._answer(response, False, f"refused: calibration run {self.run.name} "
                                                 "is in progress")
        if _active(self.qual):
            return self._answer(response, False, "refused: a noise qualification is in progress"
                                                 f" (pose {self.qual.k + 1}/"
                                                 f"{len(self.qual.poses)})")
        p = self._params()
        try:
            poses = qualification_poses(p["configuration"], p["qualify_count"])
            path = Path(p["noise_model_file"] or Path(p["output_dir"]) / "noise_model.yaml")
            path.parent.mkdir(parents=True, exist_ok=True)
        except (OrthocalError, OSError) as err:
            return self._answer(response, False, f"refused: {err}")
        qu = self.qual = QualificationRun(poses, p["qualify_samples"], path, p["configuration"],
                                          p["settle_time"], p["settle_tolerance"],
                                          p["move_timeout"])
        self._carry_out(qu, qu.start(time.monotonic(), self._stamp()))
        msg = (f"started noise qualification: {len(poses)} static poses x {qu.samples} "
               f"board_pose samples, model file {path}; progress on "
               f"{self._topic('calibration_status')}")
        self.get_logger().info(msg)
        return self._answer(response, True, msg)

    def close(self):
        """On shutdown: close an open bag so it is complete."""
        bag, self.bag = self.bag, None
        if bag is not None:
            try:
                bag.close()
            except OSError:
                pass


def main(argv=None):
    return run(Calibrator, argv)


if __name__ == "__main__":
    raise SystemExit(main())
