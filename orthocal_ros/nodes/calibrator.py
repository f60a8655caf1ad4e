"""calibrator: calibration, validation and noise qualification runs; a thin rclpy shell.

Services (std_srvs/Trigger, returning at once): calibrate, identify, validate, cancel,
qualify_noise. Subscribes planned_poses, joint_states, board_pose (raw, recorded as received;
reliability matched to the publishers': common.MatchedSubscriptions; a board_pose outside
camera_frame, a plan or target outside base_frame is refused); publishes target, the joint
command (JointTrajectory on trajectory_topic: the model in use's inverse of the target),
calibration_status and calibration. Each run records bag_dir/RUN (MCAP) and output_dir/RUN.yaml.
`run_mode` chooses what calibrate starts: the planned poses, an adaptive run or a monitoring
session (online_runs).
The decisions are ROS-free (calibrator_services: which run, refusals, the model in use; runs:
poses, samples, reports): this node declares the parameters, decodes each message once, feeds
the active run and carries out the actions it returns. Status values: README "Interfaces".
"""
import time
from datetime import datetime

from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PointStamped, PoseArray, PoseWithCovarianceStamped
from rclpy.node import Node
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import CameraInfo, Image, JointState
from std_srvs.srv import Trigger
from tf2_msgs.msg import TFMessage
from trajectory_msgs.msg import JointTrajectory

from msg_bridge import convert
from msg_bridge.bag import BagRecorder
from msg_bridge.cdr import joint_trajectory_cdr
from msg_bridge.qos import tf_static_qos, to_rclpy_qos
from orthocal_ros.calibrator_services import (PARAMS, TRAJECTORY_TOPIC, CalibratorServices,
                                              check_params, frame_refusal)
from orthocal_ros.errors import OrthocalError
from orthocal_ros.runs import Estimate, Finish, Log, Prebuffer, Status, Target, WriteFile

from .common import (NAMESPACE, TOPICS, MatchedSubscriptions, declare, log, merged, run,
                     validating_callback)

RECORDED = ("planned_poses", "target", "trajectory", "joint_states", "board_pose",
            "calibration_status", "calibration")
CAMERA_RECORDED = ("image_raw", "camera_info", "camera_status")   # vision mode, when published
CAMERA_LATCHED = ("camera_info", "camera_status")
ADAPTIVE = ("joint_states", "board_pose", "image_raw")   # reliability matched to the publishers
STATUS_NAME, CALIBRATION_NAME = "orthocal/calibrator", "orthocal/calibration"
STREAMS = {"joint_states": JointState, "board_pose": PoseWithCovarianceStamped}
CLASSES = {"image_raw": Image, "camera_info": CameraInfo, "camera_status": DiagnosticStatus,
           "planned_poses": PoseArray, "target": PointStamped, **STREAMS}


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
        self.pubs["tf_static"] = self.create_publisher(
            TFMessage, convert.TF_STATIC_TOPIC, to_rclpy_qos([tf_static_qos()]))
        self.tf_raw = None                   # (bytes, t_ns) of the latest /tf_static message
        cbs = {n: (lambda raw, n=n: self._on_camera(n, raw)) for n in CAMERA_RECORDED}
        cbs.update({n: (lambda raw, n=n: self._on_stream(n, raw)) for n in STREAMS})
        cbs.update(planned_poses=self._on_plan, target=self._on_target)
        self.subs = {n: self.create_subscription(CLASSES[n], n, cbs[n], TOPICS[n][1], raw=True)
                     for n in cbs if n not in ADAPTIVE}
        self.matched = MatchedSubscriptions(self, {n: (CLASSES[n], cbs[n]) for n in ADAPTIVE})
        self.subs.update(self.matched.subs)
        for name, cb in (("calibrate", self._on_calibrate), ("identify", self._on_identify),
                         ("validate", self._on_validate), ("cancel", self._on_cancel),
                         ("qualify_noise", self._on_qualify)):
            self.create_service(Trigger, name, cb)
        self.timer = self.create_timer(1.0 / p["tick_hz"], self._tick)
        self.qos_timer = self.create_timer(1.0, self._match_qos)
        self.pubs["calibration_status"].publish(convert.diagnostic_status_to_msg(
            convert.OK, STATUS_NAME, "idle", {"state": "idle"}))
        self._publish_frame()

    def _publish_frame(self, params=None):
        """base_frame -> camera_frame on /tf_static (latched; recorded in the open bag): the
        model in use's, or an identification's (`params`) once a run is done."""
        c, R = self.sv.camera_frame(params)
        msg = convert.tf_message_to_msg([convert.camera_transform_to_msg(
            c, R, self._stamp(), self.p["base_frame"], self.p["camera_frame"])])
        self.tf_raw = (convert.to_cdr(msg, convert.TF_MESSAGE_TYPE), time.time_ns())
        try:
            self._record("tf_static", *self.tf_raw)
        finally:
            self.pubs["tf_static"].publish(msg)

    # -- parameters, QoS ------------------------------------------------------------------
    def _match_qos(self):
        self.matched.match()
        self.subs.update(self.matched.subs)

    def _apply(self, params):
        names = {x.name for x in params}
        self.p = merged(self, PARAMS, {})
        self.sv.apply(self.p, names)
        if names & {"model_file", "configuration", "base_frame", "camera_frame"}:
            self.get_logger().info(f"model in use: {self.p['model_file'] or 'a-priori'}")
            self._publish_frame()
        if "tick_hz" in names:
            self.destroy_timer(self.timer)
            self.timer = self.create_timer(1.0 / self.p["tick_hz"], self._tick)

    def _follow(self):
        return self.p["follow_targets"]

    def _topic(self, name):
        return (self.pubs.get(name) or self.subs[name]).topic_name

    def _stamp(self):
        return self.get_clock().now().nanoseconds

    def _in_frame(self, r, topic, msg, param):
        """Whether msg is in the frame `param` names; if not, the refusal goes to the run (its
        timeout reason names it) or the log."""
        why = frame_refusal(topic, msg.header.frame_id, param, self.p)
        if why and r is not None and hasattr(r, "refuse"):
            self._carry_out(r, r.refuse(topic, why))
        elif why:
            log(self, "error", f"ignoring a {topic} message: {why}", throttled=True)
        return why is None

    def _offered(self, name):
        """(type, QoS) a bag records for a topic: a matched stream's publishers' offers (as
        `ros2 bag record` stores them), else the table's profile."""
        typ, qos = TOPICS[TRAJECTORY_TOPIC if name == "trajectory" else name]
        offers = [i.qos_profile for i in self.get_publishers_info_by_topic(self._topic(name))
                  ] if name in ADAPTIVE else []
        return typ, offers or qos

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
        if not self._in_frame(None, "planned_poses", msg, "base_frame"):
            return
        try:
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
        if name == "board_pose" and not self._in_frame(r, name, msg, "camera_frame"):
            return
        try:
            if name == "board_pose":
                s = convert.pose_with_covariance_from_msg(msg, frame_id=None)
                stamp, value = s.stamp_ns, s.position
            else:
                s = convert.joint_state_from_msg(msg, tuple(self.p["joint_names"]))
                stamp, value = s.stamp_ns, s.positions
        except OrthocalError as err:
            log(self, "error", f"ignoring a bad {name} message: {err}", throttled=True)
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
        if not (r is not None and r.active):                # a replay starts a run
            if self.sv.busy() or not self._start(False)[0]:
                return
            r = self.sv.run
        msg = deserialize_message(raw, PointStamped)
        if not self._in_frame(None, "target", msg, "base_frame"):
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
        of the rest. A calibration that ends `done` first puts its identified frame on
        /tf_static (and in its bag)."""
        todo = list(actions)
        while todo:
            a = todo.pop(0)
            try:
                if (isinstance(a, Finish) and a.state == "done" and getattr(r, "identifies", True)
                        and getattr(r, "ident", None) is not None):
                    self._publish_frame(r.ident.params)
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
            log(self, a.severity, a.text, a.throttle_s > 0)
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
            self._record(name, joint_trajectory_cdr(msg) if name == "trajectory" else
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
        why = self.sv.calibrate_refusal(self._follow(), self._topic("planned_poses"), self.p)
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
        streams, prev = {t: self._topic(t) for t in STREAMS}, (self.sv.run, self.sv.val)
        try:
            name, bag_path, poses = self.sv.prepare(
                p, validation, datetime.now().strftime("orthocal_%Y%m%d_%H%M%S"))
            r = (self.sv.new_validation(p, poses, name, bag_path, now, streams) if validation
                 else self.sv.new_run(p, name, bag_path, now, streams))   # run_mode's run
            camera = tuple(t for t in CAMERA_RECORDED if p["record_images"]
                           and self.count_publishers(self._topic(t)) > 0)
            topics = {self._topic(n): self._offered(n) for n in RECORDED + camera}
            topics[convert.TF_STATIC_TOPIC] = (convert.TF_MESSAGE_TYPE, tf_static_qos())
            bag = BagRecorder(bag_path, topics, custom_data={"orthocal.run": name})
        except (OrthocalError, OSError, ValueError) as err:
            self.sv.run, self.sv.val = prev          # nothing started
            msg = f"refused: cannot start a {'validation' if validation else 'run'}: {err}"
            self.get_logger().error(msg)
            return False, msg
        self.bag, self.camera_topics = bag, camera
        if self.plan_raw is not None and getattr(r, "uses_plan", True):
            self._record_input(r, "planned_poses", *self.plan_raw)
        if self.tf_raw is not None:      # latched: the run's bag holds the frame it ran in
            self._record_input(r, "tf_static", *self.tf_raw)
        for t in camera:                 # the intrinsics are latched: record the latest
            if t in self.latched_raw:
                self._record_input(r, t, *self.latched_raw[t])
        for topic, stamp, value, (raw, t_ns) in self.prebuffer.drain():   # follow mode
            self._record_input(r, topic, raw, t_ns)
            feed = r.joint_reading if topic == "joint_states" else r.board_pose
            self._carry_out(r, feed(stamp, value, now))
        self._carry_out(r, r.start(time.monotonic(), self._stamp()))   # after its set-up
        msg = self.sv.started(r, self._topic("calibration_status"))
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
        msg = self.sv.started(qu, self._topic("calibration_status"))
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
