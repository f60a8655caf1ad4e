"""calibrator: calibration, validation and noise qualification runs; a thin rclpy shell.

Services (std_srvs/Trigger), all returning at once: calibrate (start a run over the plan),
identify (from the samples so far), validate (held-out poses commanded with the model in use;
positioning error), cancel (end the run, validation or qualification: bag closed, samples
kept, state cancelled), qualify_noise (camera noise model to `noise_model_file`).
Topics: subscribes `planned_poses`, `joint_states`, `board_pose` (raw CDR, recorded as
received; reliability matched to the publishers', see _match_qos), publishes `target`
(PointStamped, base_frame), the joint command (trajectory_msgs/JointTrajectory on
`trajectory_topic`, joints `joint_names`, the model in use's inverse of the target, reached in
`move_duration`), `calibration_status` and `calibration` (DiagnosticStatus, transient local).
Every run records a rosbag2 MCAP folder bag_dir/RUN and writes output_dir/RUN.yaml.

The decisions (calibrator_services: which run, refusals, the model in use; runs: poses,
samples, timeouts, reports) have no ROS in them: this node declares the parameters, checks
the frames, decodes each message once, feeds the run and carries out the actions it returns.

`calibration_status` values (cumulative): state (idle, moving, done, validated, cancelled,
error), kind (validation), run, bag, result, samples_collected, samples_planned, pose_index,
skipped, reason, base_frame, camera_frame, joint_names, model_file, setting.*, the last
sample's window (sample.K.*), validate.* (validation.report_strings), qualify.* (runs.py).
follow_targets:=true makes a run follow received `target` messages (a bag replay).
"""
import time
from datetime import datetime
from pathlib import Path

from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PointStamped, PoseArray, PoseWithCovarianceStamped
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import CameraInfo, Image, JointState
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory

from msg_bridge import convert
from msg_bridge.bag import BagRecorder
from msg_bridge.qos import matching_reliability
from orthocal_ros.calibrator_services import (PARAMS, TRAJECTORY_TOPIC, CalibratorServices,
                                              check_params, unique_name)
from orthocal_ros.errors import OrthocalError
from orthocal_ros.runs import Estimate, Finish, Log, Prebuffer, Status, Target, WriteFile

from .common import NAMESPACE, TOPICS, declare, merged, run, validating_callback

RECORDED = ("planned_poses", "target", "trajectory", "joint_states", "board_pose",
            "calibration_status", "calibration")
CAMERA_RECORDED = ("image_raw", "camera_info", "camera_status")   # vision mode, when published
CAMERA_LATCHED = ("camera_info", "camera_status")
ADAPTIVE = ("joint_states", "board_pose", "image_raw")   # reliability matched to the publishers
STATUS_NAME, CALIBRATION_NAME = "orthocal/calibrator", "orthocal/calibration"
STREAMS = {"joint_states": JointState, "board_pose": PoseWithCovarianceStamped}
CLASSES = {"image_raw": Image, "camera_info": CameraInfo, "camera_status": DiagnosticStatus,
           "planned_poses": PoseArray, "target": PointStamped, **STREAMS}


# rclpy fixes a call site's severity and throttle at its first call: one site each
_LOGS = {("info", False): lambda log, t: log.info(t),
         ("warn", False): lambda log, t: log.warning(t),
         ("error", False): lambda log, t: log.error(t),
         ("info", True): lambda log, t: log.info(t, throttle_duration_sec=1.0),
         ("warn", True): lambda log, t: log.warning(t, throttle_duration_sec=1.0),
         ("error", True): lambda log, t: log.error(t, throttle_duration_sec=1.0)}


def _trajectory_cdr(msg):
    """CDR bytes of a JointTrajectory (rclpy message) serialized by rosbags' typestore."""
    import numpy as np
    from msg_bridge.bag.typesys import typestore
    ts = typestore()
    T = ts.types

    def arr(v):
        return np.asarray(list(v), float)
    pts = [T["trajectory_msgs/msg/JointTrajectoryPoint"](
        positions=arr(p.positions), velocities=arr(p.velocities),
        accelerations=arr(p.accelerations), effort=arr(p.effort),
        time_from_start=T["builtin_interfaces/msg/Duration"](
            sec=p.time_from_start.sec, nanosec=p.time_from_start.nanosec)) for p in msg.points]
    header = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](
        sec=msg.header.stamp.sec, nanosec=msg.header.stamp.nanosec), frame_id=msg.header.frame_id)
    out = T["trajectory_msgs/msg/JointTrajectory"](header=header, joint_names=list(msg.joint_names),
                                                   points=pts)
    return bytes(ts.serialize_cdr(out, "trajectory_msgs/msg/JointTrajectory"))


class Calibrator(Node):
    def __init__(self, **kw):
        super().__init__("calibrator", namespace=kw.pop("namespace", NAMESPACE), **kw)
        p = declare(self, PARAMS)
        why = check_params(p)
        if why:
            raise ValueError(why)
        self.sv = CalibratorServices(p)
        self.p = p
        validating_callback(self, lambda new: self.sv.parameter_refusal(
            new, merged(self, PARAMS, new)))
        self.add_post_set_parameters_callback(self._apply)
        self.plan_raw = None                 # (bytes, t_ns) of the plan's message
        self.bag, self.camera_topics = None, ()
        self.prebuffer = Prebuffer()         # follow mode: recent streams before a run
        self.latched_raw = {}                # camera_info / camera_status: latest (raw, t_ns)
        self.pubs = {n: self.create_publisher(c, n, TOPICS[n][1]) for n, c in (
            ("target", PointStamped), ("calibration_status", DiagnosticStatus),
            ("calibration", DiagnosticStatus))}
        self.pubs["trajectory"] = self.create_publisher(
            JointTrajectory, p["trajectory_topic"], TOPICS[TRAJECTORY_TOPIC][1])
        self.subs, self.reliability = {}, {}
        for n in CLASSES:
            self._subscribe(n, "reliable")
        for name, cb in (("calibrate", self._on_calibrate), ("identify", self._on_identify),
                         ("validate", self._on_validate), ("cancel", self._on_cancel),
                         ("qualify_noise", self._on_qualify)):
            self.create_service(Trigger, name, cb)
        self.timer = self.create_timer(1.0 / p["tick_hz"], self._tick)
        self.qos_timer = self.create_timer(1.0, self._match_qos)
        self.pubs["calibration_status"].publish(convert.diagnostic_status_to_msg(
            convert.OK, STATUS_NAME, "idle", {"state": "idle"}))

    # -- parameters, QoS ------------------------------------------------------------------
    def _apply(self, params):
        """What acts at once: the running timeouts and settle test, the tick rate, the model."""
        p = self.p = merged(self, PARAMS, {})
        names = {x.name for x in params}
        for r in (self.sv.run, self.sv.val):
            if r is not None:
                r.move_timeout, r.topic_timeout = p["move_timeout"], p["topic_timeout"]
        if self.sv.qual is not None:
            q = self.sv.qual
            q.move_timeout, q.settle_time, q.settle_tolerance = (
                p["move_timeout"], p["settle_time"], p["settle_tolerance"])
        if names & {"model_file", "configuration"}:
            self.sv.load_model(p)
            self.get_logger().info(f"model in use: {p['model_file'] or 'a-priori (nominal)'}")
        if "tick_hz" in names:
            self.destroy_timer(self.timer)
            self.timer = self.create_timer(1.0 / p["tick_hz"], self._tick)

    def _subscribe(self, name, reliability):
        """(Re)create a raw subscription with the table's QoS and `reliability`."""
        if name in self.subs:
            self.destroy_subscription(self.subs[name])
        base = TOPICS[name][1]
        qos = QoSProfile(history=base.history, depth=base.depth, durability=base.durability,
                         reliability=ReliabilityPolicy.BEST_EFFORT
                         if reliability == "best_effort" else ReliabilityPolicy.RELIABLE)
        cb = {"planned_poses": self._on_plan, "target": self._on_target}.get(name) or (
            (lambda raw, n=name: self._on_stream(n, raw)) if name in STREAMS else
            (lambda raw, n=name: self._on_camera(n, raw)))
        self.subs[name] = self.create_subscription(CLASSES[name], name, cb, qos, raw=True)
        self.reliability[name] = reliability

    def _match_qos(self):
        """Streams take the reliability their publishers offer, as `ros2 bag record` does
        (msg_bridge.qos.matching_reliability): reliable unless a publisher is best effort,
        re-evaluated every second and at each run start as publishers come and go."""
        for name in ADAPTIVE:
            offers = [i.qos_profile for i in self.get_publishers_info_by_topic(self._topic(name))]
            want = matching_reliability(offers)
            if want != self.reliability[name]:
                self.get_logger().info(f"{self._topic(name)}: subscribing {want} to match its "
                                       f"{len(offers)} publisher(s)")
                self._subscribe(name, want)

    def _follow(self):
        return self.p["follow_targets"]

    def _topic(self, name):
        return (self.pubs.get(name) or self.subs[name]).topic_name

    def _stamp(self):
        return self.get_clock().now().nanoseconds

    def _frame_refusal(self, topic, frame_id, param):
        if frame_id == self.p[param]:
            return None
        return (f"{topic} is in frame {frame_id!r} but the calibrator's {param} is "
                f"{self.p[param]!r}; set {param}:={frame_id} if that frame is meant")

    # -- receiving ----------------------------------------------------------------------
    def _record(self, name, raw, t_ns=None):
        """Write a message to the open run bag (raises OSError)."""
        if self.bag is not None:
            self.bag.write(self._topic(name), raw, time.time_ns() if t_ns is None else t_ns)

    def _record_input(self, r, name, raw, t_ns=None):
        try:
            self._record(name, raw, t_ns)
        except OSError as err:
            self._carry_out(r, r.io_error(None, err, []))

    def _on_camera(self, name, raw):
        """Vision-mode camera topics: only recorded (nothing is computed from them)."""
        if name in CAMERA_LATCHED:
            self.latched_raw[name] = (raw, time.time_ns())
        if name in self.camera_topics:
            self._record_input(self.sv.active(), name, raw)

    def _on_plan(self, raw):
        msg = deserialize_message(raw, PoseArray)
        try:
            why = self._frame_refusal("planned_poses", msg.header.frame_id, "base_frame")
            if why:
                raise OrthocalError(why)
            self.sv.plan = convert.pose_array_from_msg(msg, frame_id=None)
        except OrthocalError as err:
            self.get_logger().error(f"ignoring a planned_poses message: {err}")
            return
        self.plan_raw = (raw, time.time_ns())
        r = self.sv.run
        if r is not None and r.active:
            r.set_plan(self.sv.plan)
            self._record_input(r, "planned_poses", raw)

    def _on_stream(self, name, raw):
        """joint_states / board_pose, decoded once: to the active run (and its bag) or, in
        follow mode before a run, the prebuffer. A message in another frame is refused."""
        r = self.sv.active()
        if r is None and not self._follow():
            return
        msg = deserialize_message(raw, STREAMS[name])
        try:
            if name == "board_pose":
                why = self._frame_refusal(name, msg.header.frame_id, "camera_frame")
                if why:
                    raise OrthocalError(why)
                s = convert.pose_with_covariance_from_msg(msg, frame_id=None)
                stamp, value = s.stamp_ns, s.position
            else:
                s = convert.joint_state_from_msg(msg, tuple(self.p["joint_names"]))
                stamp, value = s.stamp_ns, s.positions
        except OrthocalError as err:
            if r is not None and hasattr(r, "refuse"):
                self._carry_out(r, r.refuse(name, str(err)))
            else:
                self.get_logger().error(f"ignoring a {name} message: {err}",
                                        throttle_duration_sec=2.0)
            return
        if r is None:
            self.prebuffer.add(name, stamp, value, (raw, time.time_ns()))
            return
        if r is not self.sv.qual:
            self._record_input(r, name, raw)
        feed = r.joint_reading if name == "joint_states" else r.board_pose
        self._carry_out(r, feed(stamp, value, time.monotonic()))

    def _on_target(self, raw):
        """Only in follow_targets mode: someone else (a bag replay) drives the poses."""
        if not self._follow():
            return
        r = self.sv.run
        if not (r is not None and r.active):
            ok, _ = self._start(False)                      # a replay starts a run
            if not ok:
                return
            r = self.sv.run
        msg = deserialize_message(raw, PointStamped)
        why = self._frame_refusal("target", msg.header.frame_id, "base_frame")
        if why:
            self.get_logger().error(f"ignoring a target message: {why}")
            return
        t = convert.point_stamped_from_msg(msg)
        self._record_input(r, "target", raw)
        self._carry_out(r, r.target(t.stamp_ns, t.point, time.monotonic()))

    def _tick(self):
        r = self.sv.active()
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
                                                              self.p["base_frame"]))
            if a.joints is not None:     # stamped as its target: the same pose, in joints
                self._send("trajectory", convert.joint_trajectory_to_msg(
                    a.stamp_ns, a.joints, self.p["move_duration"], self.p["joint_names"]))
        elif isinstance(a, Status):
            self._send("calibration_status", self._status_msg(a))
        elif isinstance(a, Estimate):
            self._send("calibration", convert.diagnostic_status_to_msg(
                a.level, CALIBRATION_NAME, a.text, a.values, hardware_id=a.hardware_id))
        elif isinstance(a, WriteFile):
            a.writer(a.path, a.content)
        elif isinstance(a, Log):
            _LOGS[a.severity, bool(a.throttle_s)](self.get_logger(), a.text)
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
        """Publish; own messages go into the bag as rclpy serializes them (a trajectory as
        rosbags does: rclpy leaves its padding bytes uninitialised and appends some)."""
        try:
            self._record(name, _trajectory_cdr(msg) if name == "trajectory" else
                         serialize_message(msg))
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
        why = self.sv.calibrate_refusal(self._follow(), self._topic("planned_poses"))
        return self._answer(response, False, why) if why else self._answer(
            response, *self._start(False))

    def _on_validate(self, request, response):
        why = self.sv.busy()
        return self._answer(response, False, f"refused: {why}") if why else self._answer(
            response, *self._start(True))

    def _start(self, validation):
        """Open the bag and begin a calibration run or a validation; (ok, message)."""
        p, now = self.p, time.monotonic()
        self._match_qos()
        try:
            poses = self.sv.validate_poses(p) if validation else None
            name = unique_name(p, datetime.now().strftime("orthocal_%Y%m%d_%H%M%S"),
                               "_validation" if validation else "")
            bag_path = Path(p["bag_dir"]) / name
            camera = tuple(t for t in CAMERA_RECORDED if p["record_images"]
                           and self.count_publishers(self._topic(t)) > 0)
            types = {n: TOPICS[TRAJECTORY_TOPIC if n == "trajectory" else n]
                     for n in RECORDED + camera}
            topics = {self._topic(n): (typ, qos) for n, (typ, qos) in types.items()}
            bag_path.parent.mkdir(parents=True, exist_ok=True)
            Path(p["output_dir"]).mkdir(parents=True, exist_ok=True)
            bag = BagRecorder(bag_path, topics, custom_data={"orthocal.run": name})
        except (OrthocalError, OSError, ValueError) as err:
            msg = f"refused: cannot start a {'validation' if validation else 'run'}: {err}"
            self.get_logger().error(msg)
            return False, msg
        streams = {t: self._topic(t) for t in STREAMS}
        r = (self.sv.new_validation(p, poses, name, bag_path, now, streams) if validation else
             self.sv.new_run(p, name, bag_path, now, streams))
        self.bag, self.camera_topics = bag, camera
        if self.plan_raw is not None:
            self._record_input(r, "planned_poses", *self.plan_raw)
        for t in camera:                 # the intrinsics are latched: record the latest
            if t in self.latched_raw:
                self._record_input(r, t, *self.latched_raw[t])
        for topic, stamp, value, (raw, t_ns) in self.prebuffer.drain():   # follow mode
            self._record_input(r, topic, raw, t_ns)
            feed = r.joint_reading if topic == "joint_states" else r.board_pose
            self._carry_out(r, feed(stamp, value, now))
        self._carry_out(r, r.start(now, self._stamp()))
        msg = (f"started {'validation' if validation else 'run'} {name}: {r.n_planned} poses, "
               f"model in use {self.sv.model_label or 'a-priori'}, bag {bag_path}; progress on "
               f"{self._topic('calibration_status')}")
        self.get_logger().info(msg)
        return True, msg

    def _on_identify(self, request, response):
        ok, message, r, actions = self.sv.identify()
        self._carry_out(r, actions)
        return self._answer(response, ok, message)

    def _on_cancel(self, request, response):
        ok, message, r, actions = self.sv.cancel()
        self._carry_out(r, actions)
        return self._answer(response, ok, message)

    def _on_qualify(self, request, response):
        qu, why = self.sv.new_qualification(self.p)
        if qu is None:
            return self._answer(response, False, why)
        self._carry_out(qu, qu.start(time.monotonic(), self._stamp()))
        msg = (f"started noise qualification: {len(qu.poses)} static poses x {qu.samples} "
               f"board_pose samples, model file {qu.path}; progress on "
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
