"""The FollowJointTrajectory action through real nodes: encoder_sim serves it as
joint_trajectory_controller does, the calibrator (command_interface action) sends each pose
as a goal and counts it only on SUCCESSFUL; rejected and aborted goals fail their pose with
the controller's words; a cancelled run cancels its goal on the server."""
import time
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.ros

SEED = 2


@pytest.mark.fault
def test_no_action_server_refuses_the_start(tmp_path, fault):
    """First: before the module's suite (whose encoder_sim serves the action) starts."""
    from orthocal_ros.demo import Client, Suite, suite_params
    params = suite_params(bag_dir=tmp_path / "bags", output_dir=tmp_path / "results",
                          fast=True)
    params["/orthocal/calibrator"]["ros__parameters"]["command_interface"] = "action"
    with Suite(params, nodes=["calibrator"]):
        client = Client("fjt_refusal_client")
        try:
            res = client.call("calibrate", timeout=60)
        finally:
            client.close()
    fault("command_interface action with no FollowJointTrajectory server", "calibrator "
          "without encoder_sim", f"calibrate {res.message}")
    assert not res.success
    assert res.message == ("refused: command_interface action: no FollowJointTrajectory server "
                           "on /orthocal/joint_trajectory_controller/follow_joint_trajectory "
                           "(is the controller running?)"), res.message


@pytest.fixture(scope="module")
def suite(tmp_path_factory):
    from orthocal_ros.demo import Client, Suite, suite_params
    d = tmp_path_factory.mktemp("fjt")
    params = suite_params(configuration=1, criterion="C3", poses=12, seed=SEED,
                          restarts=1, bag_dir=d / "bags", output_dir=d / "results", fast=True,
                          planner={"tempering_walks": 0})
    params["/orthocal/calibrator"]["ros__parameters"].update(command_interface="action",
                                                    move_duration=0.2)
    s = Suite(params)
    client = Client("fjt_client")
    res = client.call("plan_poses", timeout=120)
    assert res.success, res.message
    yield s, client
    client.close()
    s.stop()


def _run(client, encoder=None, calibrator=None, on_moving=None):
    """One calibrate run with encoder_sim / calibrator parameters set first; returns the
    final status and every status message seen."""
    client.set_params("encoder_sim", {"position_limit": 0.0, "tracking_error": 0.0,
                                      "max_speed": 1.0, **(encoder or {})})
    client.set_params("calibrator", {"path_tolerance": 0.0, "goal_tolerance": 1e-4,
                                     "goal_time_tolerance": 0.5, "move_timeout": 3.0,
                                     **(calibrator or {})})
    seen = []

    def progress(st):
        seen.append(st.message)
        if on_moving and st.values.get("state") == "moving" and len(seen) > 1:
            on_moving()

    return client.calibrate_until_done(timeout=240, progress=progress), seen


@pytest.fixture(scope="module")
def done(suite):
    _, client = suite
    st, _ = _run(client)
    return st


def _commanded(bag):
    """Each pose's commanded joints, from the run bag's trajectory topic."""
    from msg_bridge.bag import read_bag
    return [np.array(m.msg.points[-1].positions) for m in read_bag(bag)
            if m.topic.endswith("joint_trajectory")]


def _statuses(bag):
    """Every calibration_status text of the run, as its bag recorded them."""
    from msg_bridge.bag import read_bag
    return [m.msg.message for m in read_bag(bag) if m.topic.endswith("calibration_status")]


def _offline_equals_live(st, tmp_path):
    from orthocal_ros.records import offline
    from orthocal_ros.records.results import load_result, parameters_array
    out = tmp_path / "offline.yaml"
    assert offline.main(["--bag", st.values["bag"], "--out", str(out)]) == 0
    a, b = load_result(out), load_result(st.values["result"])
    assert np.max(np.abs(parameters_array(a) - parameters_array(b))) <= 1e-9
    assert a["pose_set"]["samples"] == b["pose_set"]["samples"]


def test_a_run_over_the_action_is_done(done, tmp_path):
    assert done.values["state"] == "done", done.message
    assert done.values["skipped"] == "", done.message
    assert int(done.values["samples_collected"]) == 12
    assert len(_commanded(done.values["bag"])) == 12     # the goals' trajectories, recorded
    from msg_bridge.bag import read_bag
    from msg_bridge.diagnostics import diagnostic_status_from_msg
    outcomes = {v["goal.stamp_ns"]: v["goal.outcome"] for v in (
        diagnostic_status_from_msg(m.msg).values for m in read_bag(done.values["bag"])
        if m.topic.endswith("calibration_status")) if "goal.outcome" in v}
    assert len(outcomes) == 12 and set(outcomes.values()) == {
        "succeeded SUCCESSFUL: Goal successfully reached!"}     # each goal's end, in the bag
    _offline_equals_live(done, tmp_path)


@pytest.mark.fault
def test_a_rejected_goal_fails_its_pose_with_the_controllers_words(suite, done, tmp_path, fault):
    """position_limit just below the largest joint reach of the plan's poses: those at that
    reach (the plan has several at the actuator's end) are rejected, the others taken."""
    _, client = suite
    reach = np.array([np.max(np.abs(q)) for q in _commanded(done.values["bag"])])
    top = reach.max()
    limit = 0.5 * (top + reach[reach < top - 1e-6].max())
    out = [k for k, r in enumerate(reach) if r > limit]
    st, seen = _run(client, encoder={"position_limit": limit})
    fault("FollowJointTrajectory goals the controller rejects", "encoder_sim position_limit "
          "below the plan's largest joint reach", f"{st.values['state']}: poses "
          f"{st.values['skipped']} skipped with the controller's logged reason, the others "
          "taken")
    assert st.values["state"] == "done", st.message
    assert st.values["skipped"] == ",".join(map(str, out)), st.message
    assert int(st.values["samples_collected"]) == len(reach) - len(out)
    seen = _statuses(st.values["bag"])
    for k in out:
        assert any(f"pose {k} skipped: goal rejected by /orthocal/joint_trajectory_controller/"
                   "follow_joint_trajectory: follow_joint_trajectory goal rejected: point 0: "
                   f"joint " in m and f"is outside its limit +-{limit:.9g}" in m
                   for m in seen), (k, seen)
    _offline_equals_live(st, tmp_path)


def test_rejected_goals_everywhere_end_the_run_in_error(suite):
    _, client = suite
    st, seen = _run(client, encoder={"position_limit": 1e-6})
    assert st.values["state"] == "error", st.message
    assert int(st.values["samples_collected"]) == 0
    assert any("goal rejected by" in m and "is outside its limit +-1e-06" in m for m in seen)


@pytest.mark.fault
@pytest.mark.parametrize("calibrator, words", [
    ({"goal_tolerance": 1e-4}, "GOAL_TOLERANCE_VIOLATED: Aborted due to goal_time_tolerance"),
    ({"path_tolerance": 5e-4}, "PATH_TOLERANCE_VIOLATED: Aborted due to path tolerance "
                               "violation"),
])
def test_aborted_goals_fail_their_poses_with_the_controllers_words(suite, calibrator, words,
                                                                  fault):
    _, client = suite
    st, seen = _run(client, encoder={"tracking_error": 1e-3}, calibrator=calibrator)
    fault(f"FollowJointTrajectory goals aborted: {words.split(':')[0]}",
          f"encoder_sim tracking_error 1 mm, calibrator {calibrator}",
          f"{st.values['state']}: every pose skipped at once with the controller's "
          "error_string, 0 samples taken")
    assert st.values["state"] == "error", st.message
    assert int(st.values["samples_collected"]) == 0
    assert any(words in m and "x_axis: position error 0.001" in m for m in seen), seen


@pytest.mark.fault
def test_cancel_cancels_the_goal_on_the_server(suite, fault):
    s, client = suite
    cancelled = []

    def cancel():
        if not cancelled:
            client.spin_for(1.0)             # the robot is on its way (0.005 m/s)
            cancelled.append(client.call("cancel"))
    st, _ = _run(client, encoder={"max_speed": 0.005}, calibrator={"move_timeout": 30.0},
                 on_moving=cancel)
    fault("a run cancelled mid-goal (FollowJointTrajectory)", "calibrator cancel service "
          "while the robot moves", f"{st.values['state']}; the goal cancelled on the server, "
          "the joints held")
    assert st.values["state"] == "cancelled", st.message
    assert cancelled[0].success, cancelled[0].message
    log = Path(s.log.name)
    end = time.monotonic() + 10
    while "follow_joint_trajectory goal cancelled" not in log.read_text():
        assert time.monotonic() < end, "encoder_sim never cancelled the goal"
        time.sleep(0.2)

