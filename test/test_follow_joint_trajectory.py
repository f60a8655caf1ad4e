"""The FollowJointTrajectory action through real nodes: encoder_sim serves it as
joint_trajectory_controller does, the calibrator (command_interface action) sends each pose
as a goal and counts it only on SUCCESSFUL; rejected and aborted goals fail their pose with
the controller's words; a cancelled run cancels its goal on the server."""
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.ros

SEED = 2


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


def test_a_run_over_the_action_is_done(suite):
    _, client = suite
    st, seen = _run(client)
    assert st.values["state"] == "done", st.message
    assert st.values["skipped"] == "", st.message
    assert int(st.values["samples_collected"]) == 12


def test_rejected_goals_fail_their_poses_with_the_rejection(suite):
    _, client = suite
    st, seen = _run(client, encoder={"position_limit": 1e-6})
    assert st.values["state"] == "error", st.message
    assert int(st.values["samples_collected"]) == 0
    assert any("goal rejected by /orthocal/joint_trajectory_controller/follow_joint_trajectory"
               in m for m in seen), seen


@pytest.mark.parametrize("calibrator, words", [
    ({"goal_tolerance": 1e-4}, "GOAL_TOLERANCE_VIOLATED: Aborted due to goal_time_tolerance"),
    ({"path_tolerance": 5e-4}, "PATH_TOLERANCE_VIOLATED: Aborted due to path tolerance "
                               "violation"),
])
def test_aborted_goals_fail_their_poses_with_the_controllers_words(suite, calibrator, words):
    _, client = suite
    st, seen = _run(client, encoder={"tracking_error": 1e-3}, calibrator=calibrator)
    assert st.values["state"] == "error", st.message
    assert int(st.values["samples_collected"]) == 0
    assert any(words in m and "x_axis: position error 0.001" in m for m in seen), seen


def test_cancel_cancels_the_goal_on_the_server(suite):
    s, client = suite
    cancelled = []

    def cancel():
        if not cancelled:
            client.spin_for(1.0)             # the robot is on its way (0.005 m/s)
            cancelled.append(client.call("cancel"))
    st, _ = _run(client, encoder={"max_speed": 0.005}, calibrator={"move_timeout": 30.0},
                 on_moving=cancel)
    assert st.values["state"] == "cancelled", st.message
    assert cancelled[0].success, cancelled[0].message
    log = Path(s.log.name)
    end = time.monotonic() + 10
    while "follow_joint_trajectory goal cancelled" not in log.read_text():
        assert time.monotonic() < end, "encoder_sim never cancelled the goal"
        time.sleep(0.2)


def test_no_action_server_refuses_the_start(tmp_path):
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
    assert not res.success
    assert res.message == ("refused: command_interface action: no FollowJointTrajectory server "
                           "on /orthocal/joint_trajectory_controller/follow_joint_trajectory "
                           "(is the controller running?)"), res.message
