"""encoder_sim's follow_joint_trajectory server through real rclpy (in this process, over
DDS): every goal the topic path refuses is rejected, with the reason in its log; one out of
the robot's reach aborts with INVALID_GOAL; a good one sends feedback and succeeds; a new
goal preempts the running one; tolerances decide as joint_trajectory_controller does."""
import math

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
from rclpy.parameter import Parameter  # noqa: E402

pytestmark = pytest.mark.ros

ACTION = "/orthocal/joint_trajectory_controller/follow_joint_trajectory"
NAMES = ["x_axis", "y_axis", "z_axis"]


@pytest.fixture(scope="module")
def cell():
    from rclpy.action import ActionClient
    from rclpy.executors import SingleThreadedExecutor
    from control_msgs.action import FollowJointTrajectory
    from orthocal_ros.nodes.encoder_sim import EncoderSim
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    sim = EncoderSim(context=ctx, parameter_overrides=[Parameter("max_speed", value=1.0)])
    client_node = rclpy.create_node("fjt_probe", context=ctx)
    client = ActionClient(client_node, FollowJointTrajectory, ACTION)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(sim)
    ex.add_node(client_node)
    logs = []                                   # the server's words: its /rosout lines
    from rcl_interfaces.msg import Log
    client_node.create_subscription(Log, "/rosout", lambda m: logs.append(m.msg), 100)
    assert client.wait_for_server(timeout_sec=20)

    def spin_until(future, timeout=20.0):
        end = sim.get_clock().now().nanoseconds + timeout * 1e9
        while not future.done():
            ex.spin_once(timeout_sec=0.05)
            assert sim.get_clock().now().nanoseconds < end, "no answer"
        return future.result()

    yield sim, client, spin_until, logs, FollowJointTrajectory
    ex.shutdown()
    sim.destroy_node()
    client_node.destroy_node()
    ctx.try_shutdown()


def _goal(F, q, goal_tol=1e-4, path_tol=0.0, goal_time=0.5, edit=None):
    from msg_bridge.joints import joint_trajectory_to_msg
    from control_msgs.msg import JointTolerance
    from builtin_interfaces.msg import Duration
    g = F.Goal(trajectory=joint_trajectory_to_msg(0, q, 0.2, NAMES))
    g.goal_tolerance = [JointTolerance(name=n, position=goal_tol) for n in NAMES]
    g.path_tolerance = [JointTolerance(name=n, position=path_tol) for n in NAMES]
    g.goal_time_tolerance = Duration(sec=int(goal_time), nanosec=int(goal_time % 1 * 1e9))
    if edit:
        edit(g)
    return g


def _send(cell, goal, feedback=None):
    sim, client, spin_until, logs, F = cell
    handle = spin_until(client.send_goal_async(goal, feedback_callback=feedback))
    if not handle.accepted:
        return None
    return spin_until(handle.get_result_async())


def _near_home(sim, dq=0.01):
    return np.asarray(sim.robot.q, float) + dq


def _nan(g):
    g.trajectory.points[0].positions[1] = math.nan


def _empty(g):
    g.trajectory.points = []


def _effort(g):
    g.trajectory.points[0].effort = [1.0, 1.0, 1.0]


def _moving_end(g):
    g.trajectory.points[0].velocities = [0.1, 0.0, 0.0]


def _tolerance_other_joint(g):
    from control_msgs.msg import JointTolerance
    g.goal_tolerance.append(JointTolerance(name="w_axis", position=1e-3))


@pytest.mark.parametrize("names, edit, words", [
    (["x_axis", "y_axis"], None, "do not match the controller's joints"),
    (["x_axis", "y_axis", "w_axis"], None, "do not match the controller's joints"),
    (NAMES, _empty, "empty trajectory"),
    (NAMES, _nan, "non-finite"),
    (NAMES, _effort, "effort is not a position command"),
    (NAMES, _moving_end, "non-zero velocity"),
    (NAMES, _tolerance_other_joint, "tolerance for joint 'w_axis'"),
])
def test_goals_the_controller_would_refuse_are_rejected_with_the_reason_logged(
        cell, names, edit, words):
    from msg_bridge.joints import joint_trajectory_to_msg
    sim, logs, F = cell[0], cell[3], cell[4]
    g = _goal(F, _near_home(sim), edit=edit)
    if names != NAMES:
        g.trajectory = joint_trajectory_to_msg(0, _near_home(sim)[:len(names)], 0.2, names)
    n = len(logs)
    assert _send(cell, g) is None                            # rejected
    for _ in range(50):                                      # its reason, on /rosout
        if any("follow_joint_trajectory goal rejected" in m and words in m for m in logs[n:]):
            return
        _spin(cell, 0.1)
    raise AssertionError(f"no reason logged: {logs[n:]}")


def _spin(cell, seconds):
    sim, client, spin_until, *_ = cell
    f = rclpy.task.Future()
    t = sim.create_timer(seconds, lambda: f.set_result(True))
    spin_until(f)
    sim.destroy_timer(t)


def test_a_point_beyond_position_limit_is_rejected(cell):
    sim, *_ = cell
    sim.set_parameters([Parameter("position_limit", value=1e-3)])
    try:
        assert _send(cell, _goal(cell[4], _near_home(sim))) is None
    finally:
        sim.set_parameters([Parameter("position_limit", value=0.0)])


def test_a_goal_out_of_reach_aborts_with_invalid_goal_and_the_robots_words(cell):
    sim, *_, F = cell
    r = _send(cell, _goal(F, [0.5, 0.5, 0.5]))
    assert r.status == 6 and r.result.error_code == F.Result.INVALID_GOAL      # ABORTED
    assert "outside the reachable joint space" in r.result.error_string, r.result.error_string


def test_a_good_goal_sends_feedback_and_succeeds_at_the_joints(cell):
    sim, *_, F = cell
    q = _near_home(sim)
    feedback = []
    r = _send(cell, _goal(F, q), feedback=lambda m: feedback.append(m.feedback))
    assert r.status == 4 and r.result.error_code == F.Result.SUCCESSFUL     # SUCCEEDED
    assert r.result.error_string == "Goal successfully reached!"
    assert feedback and feedback[0].joint_names == NAMES
    np.testing.assert_allclose(sim.robot.q, q, atol=1e-12)


@pytest.mark.parametrize("tracking, tol, code, words", [
    (1e-3, {"goal_tol": 1e-4}, -5, "Aborted due to goal_time_tolerance exceeding by"),
    (1e-3, {"path_tol": 5e-4}, -4, "Aborted due to path tolerance violation (x_axis: position "
                                   "error 0.001 > tolerance 0.0005"),
    (1e-3, {"goal_tol": 2e-3}, 0, "Goal successfully reached!"),
    (1e-3, {"goal_tol": 0.0}, 0, "Goal successfully reached!"),        # 0: unchecked
])
def test_tolerances_decide_as_the_controller_does(cell, tracking, tol, code, words):
    sim, *_, F = cell
    sim.set_parameters([Parameter("tracking_error", value=tracking)])
    try:
        r = _send(cell, _goal(F, _near_home(sim, -0.01), **tol))
    finally:
        sim.set_parameters([Parameter("tracking_error", value=0.0)])
    assert r.result.error_code == code and r.status == (4 if code == 0 else 6)
    assert words in r.result.error_string, r.result.error_string


def test_a_new_goal_preempts_the_running_one(cell):
    sim, client, spin_until, logs, F = cell
    sim.set_parameters([Parameter("max_speed", value=0.01)])
    try:
        first = spin_until(client.send_goal_async(_goal(F, _near_home(sim, 0.02))))
        _spin(cell, 0.3)
        sim.set_parameters([Parameter("max_speed", value=1.0)])
        second = spin_until(client.send_goal_async(_goal(F, _near_home(sim, 0.0))))
        r1 = spin_until(first.get_result_async())
        r2 = spin_until(second.get_result_async())
    finally:
        sim.set_parameters([Parameter("max_speed", value=1.0)])
    assert r1.status == 6 and r1.result.error_string == ("Current goal preempted by new "
                                                         "incoming action.")
    assert r2.status == 4 and r2.result.error_code == 0


def test_a_cancelled_goal_holds_the_joints(cell):
    sim, client, spin_until, logs, F = cell
    sim.set_parameters([Parameter("max_speed", value=0.01)])
    try:
        start = np.asarray(sim.robot.q, float).copy()
        target = start + 0.03
        h = spin_until(client.send_goal_async(_goal(F, target)))
        _spin(cell, 0.5)
        spin_until(h.cancel_goal_async())
        r = spin_until(h.get_result_async())
        held = np.asarray(sim.robot.q, float).copy()
        _spin(cell, 0.5)
    finally:
        sim.set_parameters([Parameter("max_speed", value=1.0)])
    assert r.status == 5                                           # CANCELED
    np.testing.assert_allclose(sim.robot.q, held, atol=1e-12)      # it stays
    assert np.all(np.abs(held - start) > 0) and np.all(np.abs(held - target) > 1e-3)
