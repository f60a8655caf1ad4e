"""The calibrator's joint command: a JointTrajectory on trajectory_topic, or a
FollowJointTrajectory goal on trajectory_action (command_interface), a thin rclpy shell.

What a goal's response and result mean for the pose is calibrator/motion.GoalGate's: the run
consults it (planned.CalibrationRun.motion). A goal still running when a run ends (done,
failed, cancelled) is cancelled on the controller; a new pose's goal replaces the last one
(the controller preempts it).
"""
import time

from builtin_interfaces.msg import Duration
from control_msgs.action import FollowJointTrajectory
from control_msgs.msg import JointTolerance
from rclpy.action import ActionClient
from trajectory_msgs.msg import JointTrajectory

from msg_bridge.cdr import joint_trajectory_cdr
from msg_bridge.joints import joint_trajectory_to_msg
from ..calibrator.motion import TOPIC, GoalGate
from ..calibrator.settings import TRAJECTORY_TOPIC
from .common import TOPICS
from .server_log import ServerLog

NS_PER_S = 1_000_000_000
REASON_WAIT_S = 0.5      # a rejection's reason may come on /rosout after the rejection


class JointCommand:
    def __init__(self, node, p):
        self.node, self.p = node, p
        self.pub = node.create_publisher(JointTrajectory, p["trajectory_topic"],
                                         TOPICS[TRAJECTORY_TOPIC][1])
        self.action = p["command_interface"] == "action"
        self.client = (ActionClient(node, FollowJointTrajectory, p["trajectory_action"])
                       if self.action else None)
        name = self.client and f"{node.get_namespace().rstrip('/')}/{p['trajectory_action']}"
        self.gate = GoalGate(name) if self.action else TOPIC
        self.log = ServerLog(node, name) if self.action else None
        self.sent_at = {}                # t_ns -> monotonic time its goal was sent
        self.handle = None               # the latest accepted goal's handle
        self.t_sent = self.t_ended = None    # the latest goal's stamp; the latest at a run's end

    def refusals(self, p):
        """Why no run can start: with the action, no server to send the goals to (a run
        following someone else's targets sends none)."""
        if not self.action or p["follow_targets"] or self.client.server_is_ready():
            return []
        return [f"command_interface action: no FollowJointTrajectory server on "
                f"{self.gate.action} (is the controller running?)"]

    def send(self, t_ns, q, p, run, record):
        """Command pose `q` for target t_ns of `run`; `record(name, raw)`: the run bag's. The
        bag's trajectory topic holds the joints commanded either way (a goal's trajectory
        too: ros2 bag records no action), so that `orthocal identify --bag` equals the run."""
        msg = joint_trajectory_to_msg(t_ns, q, p["move_duration"], p["joint_names"])
        try:
            record("trajectory", joint_trajectory_cdr(msg))
        finally:
            if not self.action:
                self.pub.publish(msg)
        if not self.action:
            return
        if run is not None:
            self.gate.attach(run)
        self.gate.sent(t_ns)
        self.t_sent, self.sent_at = t_ns, {t_ns: time.monotonic()}
        if not self.client.server_is_ready():
            return self.gate.unsent(t_ns, "the action server is gone")
        names = list(p["joint_names"])
        sec, nanosec = divmod(int(round(p["goal_time_tolerance"] * NS_PER_S)), NS_PER_S)
        goal = FollowJointTrajectory.Goal(
            trajectory=msg,
            path_tolerance=[JointTolerance(name=n, position=p["path_tolerance"]) for n in names],
            goal_tolerance=[JointTolerance(name=n, position=p["goal_tolerance"]) for n in names],
            goal_time_tolerance=Duration(sec=sec, nanosec=nanosec))
        self.client.send_goal_async(goal).add_done_callback(
            lambda f: self._response(t_ns, f))

    def _response(self, t_ns, future):
        handle = future.result()
        if not handle.accepted:
            return self._rejected(t_ns)
        self.gate.response(t_ns, True)
        if self.t_ended is not None and t_ns <= self.t_ended:
            handle.cancel_goal_async()           # its run ended before the controller answered
            return
        self.handle = handle
        handle.get_result_async().add_done_callback(lambda f: self._result(t_ns, f))

    def _rejected(self, t_ns):
        """The pose fails with the controller's logged reason, waiting REASON_WAIT_S for it."""
        since = self.sent_at.get(t_ns, time.monotonic())
        timer = None

        def decide():
            if timer is not None:
                self.node.destroy_timer(timer)
            self.gate.response(t_ns, False, self.log.words_since(since))
            self.node.get_logger().warning(self.gate.verdict(t_ns)[1])
        if self.log.words_since(since):
            return decide()
        timer = self.node.create_timer(REASON_WAIT_S, decide)

    def _result(self, t_ns, future):
        res = future.result()
        self.gate.result(t_ns, res.status, res.result.error_code, res.result.error_string)
        why = self.gate.verdict(t_ns)[1]
        if why:
            self.node.get_logger().warning(why)

    def cancel(self):
        """Cancel the latest goal on the controller if it still runs (a run ended); one not
        answered yet is cancelled once accepted."""
        handle, self.handle, self.t_ended = self.handle, None, self.t_sent
        if handle is not None and handle.status not in (4, 5, 6):   # GoalStatus: not ended
            handle.cancel_goal_async()
