"""A real cell's graph over DDS: outside publishers, foreign frames, joint commands, the model in
use, validate and cancel.

encoder_sim and camera_sim publish on raw/*; this test's relay republishes them as a driver
would, with the sensor-data QoS (best effort) and the camera's own frame name, so the
calibrator must match the QoS and be told the frame. The plan is published here (8 spread
poses), so no planner runs. Every node its own process; fast simulation.
"""
import os
import signal
import subprocess
import sys

import numpy as np
import pytest
import yaml

pytestmark = pytest.mark.ros

SEED = 5
FRAME = "cam_optical"
NS = "/orthocal"


def _start(module, params_file, log, *ros_args):
    return subprocess.Popen(
        [sys.executable, "-m", f"orthocal_ros.nodes.{module}", "--ros-args",
         "--params-file", str(params_file), *ros_args],
        stdout=log, stderr=subprocess.STDOUT, start_new_session=True, env=dict(os.environ))


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    from geometry_msgs.msg import PoseArray, PoseWithCovarianceStamped
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import JointState
    from msg_bridge.poses import pose_array_to_msg
    from orthocal_ros.demo import Client, suite_params
    from orthocal_ros.nodes.common import TOPICS
    from orthocal_ros.calibrator.qualification import qualification_poses
    d = tmp_path_factory.mktemp("cell")
    params = suite_params(seed=SEED, bag_dir=d / "bags", output_dir=d / "results", fast=True)
    params[f"{NS}/calibrator"]["ros__parameters"].update(topic_timeout=1.5, validate_count=8)
    pfile = d / "params.yaml"
    pfile.write_text(yaml.safe_dump(params))
    log = open(d / "nodes.log", "w")
    procs = [_start("encoder_sim", pfile, log, "-r", "joint_states:=raw/joint_states"),
             _start("camera_sim", pfile, log, "-r", "board_pose:=raw/board_pose"),
             _start("calibrator", pfile, log)]
    client = Client("cell_client")
    node = client.node
    pubs = {"joint_states": node.create_publisher(JointState, "joint_states",
                                                  qos_profile_sensor_data),
            "board_pose": node.create_publisher(PoseWithCovarianceStamped, "board_pose",
                                                qos_profile_sensor_data)}

    def relay_board(m):
        m.header.frame_id = FRAME
        pubs["board_pose"].publish(m)
    node.create_subscription(JointState, "raw/joint_states", pubs["joint_states"].publish,
                             TOPICS["joint_states"][1])
    node.create_subscription(PoseWithCovarianceStamped, "raw/board_pose", relay_board,
                             TOPICS["board_pose"][1])
    plan = qualification_poses(1, 8)
    plan_pub = node.create_publisher(PoseArray, "planned_poses", TOPICS["planned_poses"][1])
    plan_pub.publish(pose_array_to_msg(plan))
    try:
        client.wait_for(lambda: all(p.get_subscription_count() >= 1 for p in pubs.values())
                        and plan_pub.get_subscription_count() >= 1, 60,
                        "the calibrator to subscribe the relayed streams and the plan")
        yield {"client": client, "dir": d, "plan": plan, "log": d / "nodes.log"}
    finally:
        client.close()
        for p in procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGINT)
        for p in procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
        log.close()


def setp(client, node, **values):
    for r in client.set_params(node, values):
        assert r.successful, (node, values, r.reason)


def run_to_end(client, service, timeout=120, during=None):
    """Call `service` (calibrate / validate), wait for its run's final status."""
    res = client.call(service)
    assert res.success, res.message
    run = res.message.split()[2].rstrip(":")
    seen = {}

    def ended():
        s = client.status
        if s is None or s.values.get("run") != run:
            return False
        if during is not None and "did" not in seen and during(s):
            seen["did"] = True
        return s.values.get("state") in ("done", "validated", "cancelled", "error")
    client.wait_for(ended, timeout, f"{service} run {run} to end")
    return client.status


@pytest.fixture(scope="module")
def calibrated(cell):
    """A foreign board_pose frame is refused naming camera_frame; once set, the relayed
    best-effort streams drive a calibration to done."""
    from orthocal_ros.records.results import load_result
    client = cell["client"]
    refused = run_to_end(client, "calibrate", timeout=60)
    setp(client, "calibrator", camera_frame=FRAME, run_name="cal")
    st = run_to_end(client, "calibrate")
    return {"refused": refused, "status": st, "result": load_result(st.values["result"])}


def test_foreign_frame_is_refused_with_the_parameter_to_set(calibrated):
    st = calibrated["refused"]
    assert st.values["state"] == "error"
    assert f"camera_frame:={FRAME}" in st.values["reason"], st.values["reason"]


def test_best_effort_publishers_with_a_foreign_frame_drive_a_calibration(cell, calibrated):
    from orthocal_ros.records import offline
    from orthocal_ros.records.results import parameters_array
    st = calibrated["status"]
    assert st.values["state"] == "done" and st.values["camera_frame"] == FRAME, st.values
    assert len(calibrated["result"]["pose_set"]["samples"]) == 8
    # the calibrator's subscriptions took the publishers' best effort
    node = cell["client"].node
    for topic in ("joint_states", "board_pose"):
        infos = [i for i in node.get_subscriptions_info_by_topic(f"{NS}/{topic}")
                 if i.node_name == "calibrator"]
        assert [int(i.qos_profile.reliability) for i in infos] == [2], topic   # best effort
    # the bag records the offers it received (best effort), as `ros2 bag record` does
    from msg_bridge.bag import BagReader
    with BagReader(st.values["bag"]) as r:
        qos = {t: [q.reliability.name for q in v.qos] for t, v in r.topics.items()}
    assert qos[f"{NS}/joint_states"] == ["BEST_EFFORT"], qos
    assert qos[f"{NS}/target"] == ["RELIABLE"], qos
    # the bag re-identifies offline to the live result (q_cmd from the recorded trajectory)
    off = offline.identify_bag(st.values["bag"])
    assert np.max(np.abs(parameters_array(off) - parameters_array(calibrated["result"]))) <= 1e-9


def _true_error(seed, samples, q_of):
    """The simulator's truth at the commanded joints: true board position - target (base)."""
    from orthocal_ros.noise.configurations import context
    from orthocal_ros.sim.robot import true_model
    nominal = context(1, (0, 1, 2))[0].model
    truth = true_model(seed)
    P = np.array([s["target_base"] for s in samples])
    X = truth.direct(np.array([q_of(p) for p in P]), X0_cam=nominal.base_to_camera(P))
    e = nominal.camera_to_base(X) - P
    return float(np.sqrt(np.mean(np.sum(e ** 2, axis=1))))


def _check_against_truth(res, q_of):
    rep = res["report"]
    true_rms = _true_error(SEED, res["samples"], q_of)
    lo, hi = rep["rms_corrected_95_m"]
    # the 95 % interval, with its own width again as margin (the test must not fail 1 in 20)
    assert lo - (hi - lo) <= true_rms <= hi + (hi - lo), (true_rms, rep)
    return true_rms


def test_validate_with_the_nominal_then_the_identified_model(cell, calibrated):
    from orthocal_ros.records import offline
    from orthocal_ros.noise.configurations import context
    from orthocal_ros.records.results import load_result, model_from_result
    client = cell["client"]
    setp(client, "calibrator", run_name="nominal")
    st = run_to_end(client, "validate")
    assert st.values["state"] == "validated" and st.values["kind"] == "validation", st.values
    res = load_result(st.values["result"])
    assert res["schema"] == "orthocal.validation/1" and len(res["samples"]) == 8
    poses = np.array(res["poses_base"])
    d = np.linalg.norm(poses[:, None] - cell["plan"][None], axis=-1).min(1)
    assert d.min() >= 0.02                                       # held out: not in the plan
    assert float(st.values["validate.rms_m"]) == res["report"]["rms_m"]
    nominal = context(1, (0, 1, 2))[0].model
    before = _check_against_truth(res, lambda P: nominal.inverse(nominal.base_to_camera(P)))
    assert before > 1e-3                                          # mm before calibration
    # offline from the bag: the same report
    off = offline.validate_bag(st.values["bag"])
    assert off["report"] == res["report"] and off["samples"] == res["samples"]
    assert off["refused"] == res["refused"]                       # issue 22: as the live one
    # the identified model in use. Only the calibrator's: encoder_sim's controller keeps the
    # a-priori model for Cartesian targets, so the poses settle only if it follows the joint
    # trajectory (the identified inverse) rather than the target sent with it
    cal = calibrated["status"].values["result"]
    setp(client, "calibrator", model_file=cal)
    for node in ("calibrator", "encoder_sim"):
        (r,) = client.set_params(node, {"model_file": str(cell["dir"] / "nope.yaml")})
        assert not r.successful and "nope.yaml" in r.reason, node
    setp(client, "calibrator", run_name="calibrated")
    st = run_to_end(client, "validate")
    res2 = load_result(st.values["result"])
    assert st.values["validate.model"] == cal and res2["model_in_use"]["file"] == cal
    assert res2["skipped"] == [] and len(res2["samples"]) == 8
    model = model_from_result(cal, nominal)
    after = _check_against_truth(res2, lambda P: model.inverse(model.base_to_camera(P)))
    assert after < before / 10 and res2["report"]["rms_m"] < before / 5
    setp(client, "calibrator", model_file="")


def test_cancelled_run_keeps_its_samples_and_its_bag_identifies(cell, calibrated):
    from orthocal_ros.records import offline
    from orthocal_ros.records.results import load_result, parameters_array
    client = cell["client"]
    setp(client, "calibrator", run_name="cut")
    cancelled = {}

    def cancel_at_7(s):
        if int(s.values.get("samples_collected", 0)) >= 7 and s.values.get("state") == "moving":
            cancelled["res"] = client.call("cancel")
            return True
        return False
    st = run_to_end(client, "calibrate", during=cancel_at_7)
    assert cancelled["res"].success and "cancelled run" in cancelled["res"].message
    assert st.values["state"] == "cancelled", st.values
    n = int(st.values["samples_collected"])
    assert 7 <= n < 8
    ident = client.call("identify")
    assert ident.success and f"from {n} samples" in ident.message, ident.message
    assert not client.call("cancel").success                       # nothing left to cancel
    live = load_result(st.values["result"])
    off = offline.identify_bag(st.values["bag"])
    assert off["run"]["state"] == "cancelled" and len(off["pose_set"]["samples"]) == n
    assert np.max(np.abs(parameters_array(off) - parameters_array(live))) <= 1e-9
