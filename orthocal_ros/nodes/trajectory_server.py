"""encoder_sim's FollowJointTrajectory server, as joint_trajectory_controller serves it (a thin
rclpy shell around sim/trajectory_goal.py, where the controller's rules are cited).

A goal is rejected (the reason logged, as the controller does) when its trajectory is one the
topic path refuses (joints.joint_trajectory_from_msg: unknown or missing joints, no points,
non-finite values...), when a tolerance names another joint, or when a point is outside
position_limit; accepted, the robot follows it as a topic trajectory (robot.command_joints;
one out of the true robot's reach aborts with INVALID_GOAL and the robot's words), with
feedback at FEEDBACK_HZ while it moves, then a result: SUCCESSFUL, PATH_TOLERANCE_VIOLATED or
GOAL_TOLERANCE_VIOLATED. A new goal preempts the running one (aborted, the controller's
words); a cancel holds the joints where they are.
"""

import numpy as np
from control_msgs.action import FollowJointTrajectory
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.task import Future
from trajectory_msgs.msg import JointTrajectoryPoint

from msg_bridge import joints
from ..errors import BridgeError, OrthocalError
from .clock import now_s
from ..sim.trajectory_goal import (INVALID_GOAL, GoalJudge, joint_tolerances,
                                   limit_refusal)

ACTION = "joint_trajectory_controller/follow_joint_trajectory"
FEEDBACK_HZ = 10.0
PREEMPTED = "Current goal preempted by new incoming action."   # the controller's words
Result = FollowJointTrajectory.Result


class TrajectoryServer:
    def __init__(self, node, robot, setting):
        """`setting(name)`: encoder_sim's parameter now (joint_names, position_limit,
        tracking_error)."""
        self.node, self.robot, self.setting = node, robot, setting
        self.active = None                # (handle, future, judge, q_goal)
        self.t_end = self.t_feedback = None
        self.server = ActionServer(node, FollowJointTrajectory, ACTION,
                                   execute_callback=self._execute, goal_callback=self._goal,
                                   cancel_callback=lambda _: CancelResponse.ACCEPT)

    def _names(self):
        return tuple(self.setting("joint_names"))

    def _checked(self, goal):
        """(JointGoal, path tolerances, goal tolerances) of a goal, or an error raised."""
        names = self._names()
        g = joints.joint_trajectory_from_msg(goal.trajectory, names)
        why = limit_refusal(names, g.positions, float(self.setting("position_limit")))
        if why:
            raise OrthocalError(why)
        return (g, joint_tolerances(names, [(t.name, t.position) for t in goal.path_tolerance]),
                joint_tolerances(names, [(t.name, t.position) for t in goal.goal_tolerance]))

    def _goal(self, goal):
        try:
            self._checked(goal)
        except (OrthocalError, BridgeError) as err:
            self.node.get_logger().error(f"follow_joint_trajectory goal rejected: {err}")
            return GoalResponse.REJECT
        return GoalResponse.ACCEPT

    async def _execute(self, handle):
        if self.active is not None:
            self._end(Result(error_code=Result.SUCCESSFUL, error_string=PREEMPTED), abort=True)
        offset = float(self.setting("tracking_error"))
        try:        # checked again: position_limit or joint_names may have changed since
            g, path_tol, goal_tol = self._checked(handle.request)
            self.robot.command_joints(g.positions + offset, now_s(self.node), g.times)
        except (OrthocalError, BridgeError) as err:
            self.node.get_logger().error(f"follow_joint_trajectory goal aborted: {err}")
            handle.abort()
            return Result(error_code=INVALID_GOAL, error_string=f"{err}")
        t = handle.request.goal_time_tolerance
        judge = GoalJudge(self._names(), path_tol, goal_tol, t.sec + t.nanosec * 1e-9, np.inf)
        future = Future()
        self.active = (handle, future, judge, np.asarray(g.positions[-1], float))
        self.t_end = self.t_feedback = None
        return await future

    def tick(self, now):
        """After the robot advanced to `now` [s]: feedback, cancel, the goal's end."""
        if self.active is None:
            return
        handle, _, judge, q_goal = self.active
        if handle.is_cancel_requested:
            self._hold(now)
            return self._end(Result(error_string="cancelled"), cancel=True)
        moving = self.robot.moving
        offset = float(self.setting("tracking_error"))
        actual = np.asarray(self.robot.q, float)
        desired = actual - offset if moving else q_goal
        if not moving and self.t_end is None:
            self.t_end = judge.t_end = now
        if self.t_feedback is None or now - self.t_feedback >= 1.0 / FEEDBACK_HZ:
            self.t_feedback = now
            fb = FollowJointTrajectory.Feedback(joint_names=list(self._names()))
            fb.header.stamp = self.node.get_clock().now().to_msg()
            fb.desired = JointTrajectoryPoint(positions=desired.tolist())
            fb.actual = JointTrajectoryPoint(positions=actual.tolist())
            fb.error = JointTrajectoryPoint(positions=(desired - actual).tolist())
            handle.publish_feedback(fb)
        verdict = judge.judge(now, moving, desired - actual)
        if verdict is None:
            return
        code, text = verdict
        if code != Result.SUCCESSFUL:
            self._hold(now)
            self.node.get_logger().warning(f"follow_joint_trajectory: {text}")
        self._end(Result(error_code=code, error_string=text), abort=code != Result.SUCCESSFUL)

    def _hold(self, now):
        """Stop the joints where they are (the controller's set_hold_position)."""
        try:
            self.robot.command_joints(np.asarray(self.robot.q, float)[None], now)
        except (OrthocalError, BridgeError) as err:
            self.node.get_logger().error(f"cannot hold the joints: {err}")

    def _end(self, result, abort=False, cancel=False):
        handle, future, _, _ = self.active
        self.active = None
        if cancel:
            self.node.get_logger().info("follow_joint_trajectory goal cancelled: holding")
            handle.canceled()
        elif abort:
            handle.abort()
        else:
            handle.succeed()
        future.set_result(result)
