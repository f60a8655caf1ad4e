"""calibrator: calibration, validation and noise qualification runs; a thin rclpy shell.

Services (std_srvs/Trigger, answering at once): calibrate, identify, validate, cancel,
qualify_noise. Subscribes planned_poses, joint_states, board_pose (raw, recorded as received);
publishes target, the joint command (joint_command.py: JointTrajectory on trajectory_topic, or
a FollowJointTrajectory goal), calibration_status, calibration, /tf_static. Every decision is
ROS-free (calibrator/services.py): each callback hands its decoded message or request to it in
one call and carries out the actions returned.
"""
import os
import socket
from datetime import datetime

from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PointStamped, PoseArray, PoseWithCovarianceStamped
from rclpy.node import Node
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import CameraInfo, Image, JointState
from tf2_msgs.msg import TFMessage

from msg_bridge.diagnostics import OK, diagnostic_status_to_msg
from msg_bridge.poses import (point_stamped_from_msg, point_stamped_to_msg, pose_array_from_msg,
                              pose_array_to_msg)
from msg_bridge.stamps import stamp_ns
from msg_bridge.qos import tf_static_qos, to_rclpy_qos
from msg_bridge.tf import TF_MESSAGE_TYPE, TF_STATIC_TOPIC, camera_tf_static
from ..calibrator.actions import (Estimate, Finish, Log, Record, RecordPlan, Status, Target,
                                  carry_out)
from ..calibrator.history_hook import HistoryHook
from ..calibrator.intake import decode
from ..calibrator.readings import Message
from ..calibrator.recording import RunBag
from ..calibrator.services import CalibratorServices, NodeView
from ..calibrator.settings import PARAMS, TRAJECTORY_TOPIC, check_params
from ..calibrator.sources import Sources
from ..errors import BridgeError, OrthocalError
from ..files import data_root
from .joint_command import JointCommand
from .common import (NAMESPACE, TOPICS, MatchedSubscriptions, PolledGroup,
                     declare_for_mechanism, log, merged, run, take_all, trigger_service,
                     validating_callback)
from .clock import clock_refusal, clock_started, log_ns, now_s, receive_ns, wall_clock

RECORDED = ("planned_poses", "target", "trajectory", "joint_states", "board_pose",
            "calibration_status", "calibration")
CAMERA_RECORDED = ("image_raw", "camera_info", "camera_status")   # vision mode, when published
ADAPTIVE = ("joint_states", "board_pose", "image_raw")   # reliability matched to the publishers
STATUS_NAME, CALIBRATION_NAME = "orthocal/calibrator", "orthocal/calibration"
STREAMS = {"joint_states": JointState, "board_pose": PoseWithCovarianceStamped}
POLL_S = 0.01     # joint_states / board_pose are taken in batches this often (PolledGroup)
# their subscriptions' history: 10 s at 2 kHz (100 s at 200 Hz), so a starved or briefly
# blocked calibrator (an identification, a bag closing) catches up instead of losing them
STREAM_DEPTH = 20000
CLASSES = {"image_raw": Image, "camera_info": CameraInfo, "camera_status": DiagnosticStatus,
           "planned_poses": PoseArray, "target": PointStamped, **STREAMS}


class Calibrator(Node):
    def __init__(self, **kw):
        super().__init__("calibrator", namespace=kw.pop("namespace", NAMESPACE), **kw)
        self.root = data_root(declare_for_mechanism(self, PARAMS)[0]["data_root"])   # "": cwd
        self.p = p = self._params()
        self.early = []             # followed targets waiting for the first /clock
        why = check_params(p)
        if why:
            raise ValueError(why)
        self.sv = CalibratorServices(p)
        validating_callback(self, lambda new: self.sv.parameter_refusal(new, self._params(new)))
        self.add_post_set_parameters_callback(self._apply)
        self.bag = RunBag(latched=("camera_info", "camera_status"))
        self.pubs = {n: self.create_publisher(c, n, TOPICS[n][1]) for n, c in (
            ("target", PointStamped), ("calibration_status", DiagnosticStatus),
            ("calibration", DiagnosticStatus))}
        self.command = JointCommand(self, p)       # topic or action
        self.pubs["trajectory"] = self.command.pub
        self.pubs["tf_static"] = self.create_publisher(
            TFMessage, TF_STATIC_TOPIC, to_rclpy_qos([tf_static_qos()]))
        self.instance = f"calibrator pid {os.getpid()} on {socket.gethostname()}"
        self.sources = Sources(self.instance, STREAMS)
        self.create_subscription(DiagnosticStatus, "calibration_status", self._on_status,
                                 TOPICS["calibration_status"][1])
        cbs = {n: (lambda raw, n=n: self._on_camera(n, raw)) for n in CAMERA_RECORDED}
        cbs.update({n: (lambda raw, n=n: self._on_stream(n, raw)) for n in STREAMS})
        cbs.update(planned_poses=self._on_plan, target=self._on_target)
        self.subs = {n: self.create_subscription(CLASSES[n], n, cbs[n], TOPICS[n][1], raw=True)
                     for n in cbs if n not in ADAPTIVE}
        self.matched = MatchedSubscriptions(
            self, {n: (CLASSES[n], cbs[n]) for n in ADAPTIVE},
            dict.fromkeys(STREAMS, PolledGroup()),
            before_replace=lambda n, sub: self._take(n, sub) if n in STREAMS else None,
            depths={n: STREAM_DEPTH for n in STREAMS})
        self.subs.update(self.matched.subs)
        for name, serve in (("calibrate", lambda: self.sv.calibrate(self.p, self._view())),
                            ("validate", lambda: self.sv.validate(self.p, self._view())),
                            ("qualify_noise", lambda: self.sv.qualify_noise(self.p, self._view())),
                            ("identify", self.sv.identify), ("cancel", self.sv.cancel)):
            trigger_service(self, name, lambda _, res, f=serve: self._serve(f(), res))
        self.timer = self.create_timer(1.0 / p["tick_hz"], self._tick, clock=wall_clock())
        self.qos_timer = self.create_timer(1.0, self._match_qos, clock=wall_clock())
        self.poll_timer = self.create_timer(POLL_S, lambda: [self._take(n, self.subs[n])
                                                             for n in STREAMS], clock=wall_clock())
        self.pubs["calibration_status"].publish(self._status_msg(
            Status(OK, "idle", {"state": "idle"})))
        self._publish_frame()

    def _params(self, new=None):
        """The parameters with `new` on top, data_root as the absolute root in use."""
        return dict(merged(self, PARAMS, new or {}), data_root=str(self.root.given))

    def _frame_msg(self, params=None):
        """(message, (raw, t_ns)) of the model in use's (or an identification's) frame."""
        msg, raw = camera_tf_static(*self.sv.camera_frame(params), self._stamp(),
                                    self.p["base_frame"], self.p["camera_frame"])
        return msg, (raw, log_ns(self))

    def _publish_frame(self):
        """The model in use's frame on /tf_static (latched; recorded in an open bag)."""
        msg, raw = self._frame_msg()
        self.bag.latch("tf_static", *raw)
        try:
            self._record("tf_static", *raw)
        finally:
            self.pubs["tf_static"].publish(msg)

    def _match_qos(self):
        """Every second: the subscriptions' reliability, and the other sources."""
        self.matched.match()
        self.subs.update(self.matched.subs)
        self._carry_out(*self.sv.sources_changed(self._suite_reasons()))

    def _suite_reasons(self):
        """sources.suite_conflicts on what this node heard and the graph has now."""
        follow = self.p["follow_targets"]
        names = {self._topic(n): [f"{i.node_namespace.rstrip('/')}/{i.node_name}"
                                  for i in self.get_publishers_info_by_topic(self._topic(n))]
                 for n in self.sources.consumed(follow)}
        servers = self.count_services(f"{self.get_namespace().rstrip('/')}/calibrate")
        return self.sources.conflicts(now_s(self), self._topic, names, servers, follow)

    def _view(self):
        """What the services need of this node for a start (services.NodeView)."""
        return NodeView(lambda: clock_refusal(self) + self._suite_reasons()
                        + self.command.refusals(self.p),
                        self._topic("planned_poses"), self._topic("calibration_status"),
                        self._streams, self._open_bag, lambda: (now_s(self), self._stamp()),
                        datetime.now().strftime("orthocal_%Y%m%d_%H%M%S"))

    def _streams(self):
        self._match_qos()
        return {t: self._topic(t) for t in STREAMS}

    def _open_bag(self, path, name):
        """Open the run bag, each topic with its publishers' QoS (as `ros2 bag record`)."""
        camera = tuple(t for t in CAMERA_RECORDED if self.p["record_images"]
                       and self.count_publishers(self._topic(t)) > 0)
        topics = {TF_STATIC_TOPIC: (TF_MESSAGE_TYPE, tf_static_qos())}
        for n in RECORDED + camera:
            typ, qos = TOPICS[TRAJECTORY_TOPIC if n == "trajectory" else n]
            offers = [i.qos_profile for i in self.get_publishers_info_by_topic(
                self._topic(n))] if n in ADAPTIVE else []
            topics[self._topic(n)] = (typ, offers or qos)
        return self.bag.open(path, topics, name, camera, log_ns(self))

    def _on_status(self, msg):
        """calibration_status, ours or another calibrator's (then it has another instance)."""
        self.sources.calibrators.status(next((kv.value for kv in msg.values
                                              if kv.key == "instance"), ""), now_s(self))

    def _apply(self, params):
        names = {x.name for x in params}
        self.p = self._params()
        self._carry_out(None, self.sv.apply(self.p, names))     # a Log when the file broke
        if names & {"model_file", "configuration", "base_frame", "camera_frame"}:
            self.get_logger().info(f"model in use: {self.sv.model_label or 'a-priori'}")
            self._publish_frame()
        if "follow_targets" in names:       # our own targets were in the tracker
            self.sources.trackers["target"].reset()
        if "tick_hz" in names:
            self.destroy_timer(self.timer)
            self.timer = self.create_timer(1.0 / self.p["tick_hz"], self._tick, clock=wall_clock())

    def _topic(self, name):
        return (self.pubs.get(name) or self.subs[name]).topic_name

    def _stamp(self):
        return self.get_clock().now().nanoseconds

    def _record(self, name, raw, t_ns=None):
        self.bag.write(self._topic(name), raw, t_ns or log_ns(self))   # the run bag (OSError)

    def _on_camera(self, name, raw):
        """Vision-mode camera topics: only recorded (nothing is computed from them)."""
        if self.bag.camera_message(name, raw, log_ns(self)):
            self._carry_out(self.sv.active(), [Record(name, raw, log_ns(self))])

    def _on_plan(self, raw, info):
        self.sources.message("planned_poses", info.get("publication_sequence_number"),
                             now_s(self))
        msg = deserialize_message(raw, PoseArray)
        try:
            plan = pose_array_from_msg(msg, frame_id=None)
        except (OrthocalError, BridgeError) as err:
            plan = err
        self._carry_out(*self.sv.plan_received(self.p, msg.header.frame_id, plan, raw,
                                               log_ns(self)))

    def _take(self, name, sub):
        """The messages waiting in a stream subscription, in order, each with its writer's
        sequence number (a second writer? a gap: messages lost), logged at reception."""
        publishers = sub.get_publisher_count()

        def taken(raw, info):
            gap, warn = self.sources.message(name, info.get("publication_sequence_number"),
                                             now_s(self), publishers)
            if warn:
                log(self, "warn", f"{self._topic(name)}: {warn}")
            self._on_stream(name, raw, receive_ns(self, info), gap)
        take_all(sub, taken)

    def _on_stream(self, name, raw, t_ns=None, gap=0):
        """joint_states / board_pose, decoded once, to the services (`gap`: messages lost
        just before it)."""
        if self.sv.active() is None and not self.p["follow_targets"]:
            return
        msg = deserialize_message(raw, STREAMS[name])
        s = decode(name, msg, self.p["joint_names"])     # or why it is refused (intake.py)
        m = Message(name, stamp_ns(msg), msg.header.frame_id, *s, raw, t_ns or log_ns(self))
        self._carry_out(*self.sv.stream(self.p, m, gap, now_s(self)))

    def _on_target(self, raw, info):
        """Only in follow_targets mode: someone else (a bag replay) drives the poses. On sim
        time a target before the first /clock waits for it (its run would start at t = 0)."""
        if self.p["follow_targets"]:
            self.early = (self.early + [(raw, info)])[-1000:]
            self._follow()

    def _follow(self):
        while self.early and clock_started(self):
            raw, info = self.early.pop(0)
            self.sources.message("target", info.get("publication_sequence_number"), now_s(self))
            msg = deserialize_message(raw, PointStamped)
            t = point_stamped_from_msg(msg)
            self._carry_out(*self.sv.target_received(
                self.p, self._view(), msg.header.frame_id, t.stamp_ns, t.point, raw,
                log_ns(self)))

    def _tick(self):
        self._follow()                    # targets that waited for the first /clock
        r = self.sv.active()
        if r is not None:
            self._carry_out(r, r.tick(now_s(self), self._stamp()))

    def _serve(self, answer, response):
        """A service's answer: its actions carried out, then (success, message)."""
        self._carry_out(answer.run, answer.actions)
        response.success, response.message = answer.outcome()
        return response

    def _carry_out(self, r, actions):     # a result written: its row in the robot's history
        carry_out(r, actions, self._do, HistoryHook(self.root.real, self.p["robot_id"]))

    def _do(self, a):
        """One action that needs ROS (actions.carry_out does the rest)."""
        if isinstance(a, Record):
            self._record(a.name, a.raw, a.t_ns)
        elif isinstance(a, RecordPlan):
            self._record("planned_poses", serialize_message(pose_array_to_msg(
                a.poses, a.stamp_ns, self.p["base_frame"])))
        elif isinstance(a, Target):
            self._send("target", point_stamped_to_msg(a.stamp_ns, a.point, self.p["base_frame"]))
            if a.joints is not None:     # stamped as its target: the same pose, in joints
                self.command.send(a.stamp_ns, a.joints, self.p, self.sv.active(), self._record)
        elif isinstance(a, Status):
            self._send("calibration_status", self._status_msg(a))
        elif isinstance(a, Estimate):
            self._send("calibration", diagnostic_status_to_msg(
                a.level, CALIBRATION_NAME, a.text, a.values, hardware_id=a.hardware_id))
        elif isinstance(a, Log):
            log(self, a.severity, a.text, a.throttle_s > 0)
        elif isinstance(a, Finish):
            self._finish(a)
        else:
            raise TypeError(f"unknown run action {a!r}")

    def _finish(self, a):
        """A run's end, as actions.Finish says: the bag finalised, only then the status out."""
        self.command.cancel()                 # a goal still running: the run is over
        msg = self._status_msg(a.status)
        frame = None if a.frame is None else self._frame_msg(a.frame)
        last = [] if frame is None else [(self._topic("tf_static"), *frame[1])]
        self.bag.finish(last + [(self._topic("calibration_status"), serialize_message(msg),
                                 log_ns(self))])
        if frame is not None:
            self.bag.latch("tf_static", *frame[1])
            self.pubs["tf_static"].publish(frame[0])
        self.pubs["calibration_status"].publish(msg)

    def _send(self, name, msg):
        """Publish and record."""
        try:
            self._record(name, serialize_message(msg))
        finally:
            self.pubs[name].publish(msg)

    def _status_msg(self, a):
        """A status as published, with this node's `instance` (other calibrators')."""
        return diagnostic_status_to_msg(
            a.level, STATUS_NAME, a.text, {**a.values, "instance": self.instance}, a.hardware_id)

    def close(self):
        """On shutdown: close an open bag so it is complete."""
        self.bag.close()


def main(argv=None):
    return run(Calibrator, argv)


if __name__ == "__main__":
    raise SystemExit(main())
