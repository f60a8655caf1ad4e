"""A rotary Delta end to end over real DDS, as the Orthoglide: every node its own process with
mechanism:=delta, services called from an outside client; then the bag identified offline,
the validation bag re-validated offline, the run replayed into a fresh calibrator, and a
node started with a bad mechanism file.

One live run (configuration 1, C3, 18 poses, 3 chains, faster-than-real-time simulation),
the truth seed fixed. The bounds are statistical (F and t quantiles at 99.99 %, as
test_e2e's) or an order of magnitude wide (the positioning error: 3.4 mm a priori, 0.1 mm
true after calibration in `orthocal demo --mechanism delta --fast`, seed 0)."""
import subprocess
import sys

import numpy as np
import pytest
from scipy import stats

pytestmark = pytest.mark.ros

SEED = 4
MECHANISM = "delta"


@pytest.fixture(scope="module")
def suite(tmp_path_factory):
    from orthocal_ros.demo import Client, Suite, suite_params
    d = tmp_path_factory.mktemp("delta_e2e")
    params = suite_params(configuration=1, criterion="C3", poses=18, seed=SEED, restarts=3,
                          bag_dir=d / "bags", output_dir=d / "results", fast=True,
                          planner={"tempering_walks": 0}, mechanism=MECHANISM)
    s = Suite(params)
    client = Client("delta_e2e_client")
    yield s, client, d
    client.close()
    s.stop()


@pytest.fixture(scope="module")
def live(suite):
    from orthocal_ros.records.results import load_result
    s, client, d = suite
    client.set_params("calibrator", {"run_name": "live"})
    res = client.call("plan_poses", timeout=120)
    assert res.success, res.message
    st = client.calibrate_until_done(timeout=240)
    assert st.values["state"] == "done", st
    runs = {"status": st, "result": load_result(st.values["result"]), "bag": st.values["bag"],
            "result_path": st.values["result"]}
    for title, model_file in (("a_priori", ""), ("calibrated", st.values["result"])):
        for node in ("calibrator", "encoder_sim"):
            bad = [r.reason for r in client.set_params(node, {"model_file": model_file})
                   if not r.successful]
            assert not bad, (node, bad)
        v = client.run_until_end("validate", timeout=240)
        assert v.values["state"] == "validated", v
        runs[title] = {"result": load_result(v.values["result"]), "bag": v.values["bag"],
                       "path": v.values["result"]}
    return runs


def test_the_run_is_a_delta_run(live):
    res = live["result"]
    assert res["mechanism"] == MECHANISM and res["settings"]["mechanism"] == MECHANISM
    assert res["units"]["joint"] == "rad"
    assert list(res["parameters"]) == ["arm_1", "arm_2", "arm_3"]
    assert live["status"].values["joint_names"] == "arm_1,arm_2,arm_3"
    assert len(res["pose_set"]["samples"]) == 18 and res["pose_set"]["skipped"] == []
    # the camera's 0.13-0.23 mm through dq/dX of an arm of 0.12 m: a few mrad at most
    assert res["residual_rms_rad"] < 5e-3


def test_identified_parameters_within_covariance_bounds(live):
    from orthocal_ros.records.results import parameters_array
    from orthocal_ros.study.truth_report import truth_params
    res = live["result"]
    P, truth = parameters_array(res), truth_params(SEED, 1.0, MECHANISM)
    order = res["identification"]["parameter_order"]
    p = len(order)
    dof = len(res["pose_set"]["samples"]) - p
    z = []
    for j, c in enumerate(res["parameters"]):
        cov = np.array(res["identification"]["chains"][c]["covariance"])
        d = P[j] - truth[j]
        m2 = float(d @ np.linalg.solve(cov, d))       # m2 / p ~ F(p, N - p)
        assert m2 < p * stats.f.ppf(0.9999, p, dof), (c, m2)
        z += list(np.abs(d) / np.sqrt(np.diag(cov)))
    assert max(z) < stats.t.ppf(1 - 0.0001 / (2 * len(z)), dof), z


def test_calibration_cuts_the_held_out_positioning_error(live):
    a = live["a_priori"]["result"]["report"]
    b = live["calibrated"]["result"]["report"]
    assert a["n_poses"] == b["n_poses"] == 10
    assert a["rms_m"] > 1e-3                       # the seeded truth is millimetres off
    assert b["rms_m"] < 0.2 * a["rms_m"] and b["rms_m"] < 0.6e-3, (a["rms_m"], b["rms_m"])


def test_offline_identify_and_validate_equal_live(live, tmp_path):
    from orthocal_ros.records import offline
    from orthocal_ros.records.results import load_result, parameters_array
    out = tmp_path / "offline.yaml"
    assert offline.main(["--bag", live["bag"], "--out", str(out),
                         "--compare", live["result_path"]]) == 0
    assert np.max(np.abs(parameters_array(load_result(out))
                         - parameters_array(live["result"]))) <= 1e-9
    assert load_result(out)["mechanism"] == MECHANISM
    v = tmp_path / "validation.yaml"
    assert offline.validate_main(["--bag", live["calibrated"]["bag"], "--out", str(v),
                                  "--compare", live["calibrated"]["path"]]) == 0


def test_replay_into_a_fresh_delta_calibrator_equals_live(live, tmp_path):
    from pathlib import Path

    from orthocal_ros.records.results import parameters_array
    from replay_check import replay_diff, replay_into_fresh_calibrator
    ra, rep = replay_into_fresh_calibrator(Path(live["bag"]), tmp_path,
                                           params=[f"mechanism:={MECHANISM}"])
    assert ra["mechanism"] == MECHANISM
    assert np.max(np.abs(parameters_array(ra) - parameters_array(live["result"]))) <= 1e-9, \
        replay_diff(ra, live["result"], rep, tmp_path)


def test_a_bad_mechanism_file_is_refused_at_start_with_one_line(tmp_path):
    from orthocal_ros.model.geometry import MECHANISM_DIR
    bad = tmp_path / "delta_bad.yaml"
    bad.write_text((MECHANISM_DIR / "delta.yaml").read_text()
                   .replace("arm_length: 0.120", "arm_length: 0.0"))
    for node in ("planner", "encoder_sim"):
        r = subprocess.run([sys.executable, "-m", f"orthocal_ros.nodes.{node}", "--ros-args",
                            "-p", f"mechanism:={bad}"], capture_output=True, text=True,
                           timeout=60)
        lines = [x for x in r.stderr.splitlines() if x.strip()]
        assert r.returncode == 2 and len(lines) == 1, r.stderr
        assert lines[0].startswith(f"orthocal {node}: bad parameter mechanism: mechanism file")
        assert "'geometry.arm_length' must be a positive length" in lines[0]


def values(client):
    return {} if client.status is None else client.status.values


@pytest.fixture(scope="module")
def adaptive(suite, live):
    from orthocal_ros.records.results import load_result
    s, client, d = suite
    for node in ("calibrator", "encoder_sim"):
        assert all(r.successful for r in client.set_params(node, {"model_file": ""}))
    res = client.set_params("calibrator", {"run_mode": "adaptive", "target_accuracy": 0.5e-3,
                                           "max_poses": 40, "run_name": "adaptive"})
    assert all(r.successful for r in res), res
    st = client.calibrate_until_done(timeout=300)
    return {"status": st, "result": load_result(st.values["result"]), "bag": st.values["bag"],
            "path": st.values["result"]}


def test_adaptive_delta_run_reaches_its_target_and_the_planner_answers_next_pose(suite,
                                                                                adaptive):
    from orthocal_ros.calibrator.adaptive import next_pose_query
    from orthocal_ros.records.offline import identify_bag
    from orthocal_ros.records.results import parameters_array
    s, client, d = suite
    v = adaptive["status"].values
    assert v["state"] == "done" and v["kind"] == "adaptive" and v["adaptive.reached"] == "true"
    assert 9 <= int(v["adaptive.poses_used"]) < 40
    assert float(v["adaptive.predicted_bound_m"]) <= 0.5e-3
    off = identify_bag(adaptive["bag"])
    assert np.max(np.abs(parameters_array(off) - parameters_array(adaptive["result"]))) <= 1e-9
    assert all(r.successful for r in client.set_params(
        "planner", {"next_pose_from": adaptive["path"]}))
    ans = client.call("next_pose")
    assert ans.success, ans.message
    local = next_pose_query(adaptive["path"], 1, mechanism=MECHANISM)
    assert f"(candidate {local['index']}," in ans.message


def test_monitor_detects_a_forearm_change_on_the_delta(suite, live):
    """A 0.5 mm longer arm_2 forearm (Lb) is flagged within the monitor's own predicted 99 %
    delay and arm_2 is suspected first. False failure: a false alarm in the first window
    (alpha 1e-4) or an alarm later than the 99 % delay (1e-2), under the linear-Gaussian
    model."""
    from drift_check import end_undrifted
    from orthocal_ros.calibrator.monitor import MonitorRun, calibration_covariance
    from orthocal_ros.noise import configurations
    from orthocal_ros.records import results
    from orthocal_ros.samples.settings import RunSettings
    s, client, d = suite
    path, window, drift = live["result_path"], 10, 0.5e-3
    for node in ("calibrator", "encoder_sim"):
        assert all(r.successful for r in client.set_params(node, {"model_file": path}))
    assert all(r.successful for r in client.set_params("calibrator", {
        "run_mode": "monitor", "monitor_window": window, "monitor_poses": 0,
        "run_name": "monitor"}))
    r = client.call("calibrate")
    assert r.success, r.message
    run = r.message.split()[2].rstrip(":")
    client.wait_for(lambda: values(client).get("run") == run and int(
        values(client).get("monitor.observations", 0)) >= window, 90, "one window")
    assert values(client)["monitor.drifting"] == "false"
    assert all(r.successful for r in client.set_params(
        "encoder_sim", {"drift_leg_m": [0.0, drift, 0.0]}))
    at = int(values(client)["monitor.observations"])
    cfg, _ = configurations.context(1, (0, 1, 2), MECHANISM)
    model = cfg.model.with_params(results.parameters_array(live["result"]))
    C = calibration_covariance(live["result"], model)
    local = MonitorRun("p", RunSettings(mechanism=MECHANISM, samples_per_pose=6), 0.0, model,
                       "", C, window, 1e-4)
    dp = np.zeros((3, model.n_params))
    dp[1, model.param_names.index("Lb")] = drift
    predicted = local.predicted_delay(dp, 0.99)
    try:
        client.wait_for(lambda: values(client).get("monitor.drifting") == "true", 180,
                        "the drift alarm")
        v = dict(values(client))
    finally:
        assert end_undrifted(client).success
    assert int(v["monitor.first_alarm_observation"]) - at <= predicted, (at, predicted, v)
    assert v["monitor.suspects"].split(",")[0].startswith("arm_2"), v["monitor.suspects"]


def test_watch_takes_the_delta_samples_a_program_stops_at(suite, live):
    """Passive: this test moves the robot with JointTrajectory commands (arm_1..3), the
    calibrator only watches; every stop is a sample, none is a target it published."""
    from orthocal_ros.calibrator.adaptive import workspace_space
    from orthocal_ros.noise import configurations
    from orthocal_ros.records import results
    from test_watch_e2e import Program
    s, client, d = suite
    model = configurations.nominal(MECHANISM).with_params(
        results.parameters_array(live["result"]))
    prog = Program(client, model)
    assert all(r.successful for r in client.set_params("calibrator", {
        "run_mode": "watch", "model_file": live["result_path"], "monitor_window": 5,
        "monitor_poses": 8, "run_name": "watch"}))
    r = client.call("calibrate")
    assert r.success, r.message
    seen = prog.targets_seen
    cand, _ = workspace_space(1, MECHANISM)
    for P in cand[np.random.default_rng(3).choice(len(cand), 10, replace=False)]:
        if values(client).get("state") in ("done", "error", "cancelled"):
            break
        prog.go(P)
    client.wait_for(lambda: values(client).get("state") in ("done", "error", "cancelled"), 60,
                    "the watch session's end")
    v = values(client)
    assert v["state"] == "done", v.get("reason")
    assert int(v["samples_collected"]) == 8 and prog.targets_seen == seen
    assert v["monitor.drifting"] == "false"


def test_the_hexapod_is_refused_by_the_nodes_with_one_line():
    """The hexapod loads (the ROS-free core calibrates it) but the nodes carry three-chain,
    position-only streams: a node started with it stops at once and says so."""
    r = subprocess.run([sys.executable, "-m", "orthocal_ros.nodes.planner", "--ros-args",
                        "-p", "mechanism:=hexapod"], capture_output=True, text=True, timeout=60)
    lines = [x for x in r.stderr.splitlines() if x.strip()]
    assert r.returncode == 2 and len(lines) == 1, r.stderr
    assert lines[0].startswith("orthocal planner: bad parameter mechanism: 'hexapod' is "
                               "measured in 6-D with 6 chains"), lines[0]
