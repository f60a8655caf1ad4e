"""A robot's history through the real nodes: a short simulated calibration, a validation of
its result taken as model_file history:last, and a monitoring session from the same, each
leave a row in data_root/orthocal.db under the calibrator's robot_id, the final statuses say
where, and `orthocal history` (a separate process, as a user types it) lists them."""
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.ros

ROBOT = "cell_7"
REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    from orthocal_ros.demo import Client, Suite, suite_params
    d = tmp_path_factory.mktemp("history_e2e")
    params = suite_params(configuration=1, poses=8, restarts=1, fast=True, seed=3,
                          bag_dir=d / "bags", output_dir=d / "results",
                          planner={"tempering_walks": 0})
    params["/orthocal/calibrator"]["ros__parameters"].update(robot_id=ROBOT, run_name="cal")
    s = Suite(params)
    client = Client("history_e2e_client")
    try:
        assert client.call("plan_poses", timeout=120).success
        cal = client.calibrate_until_done(timeout=240)
        assert cal.values["state"] == "done", cal
        for node, model in (("calibrator", "history:last"), ("encoder_sim", cal.values["result"])):
            bad = [r.reason for r in client.set_params(node, {"model_file": model})
                   if not r.successful]
            assert not bad, (node, bad)
        val = client.run_until_end("validate", timeout=240)
        assert val.values["state"] == "validated", val
        bad = [r.reason for r in client.set_params("calibrator", {
            "run_mode": "monitor", "monitor_poses": 6, "monitor_window": 3, "run_name": "mon"})
            if not r.successful]
        assert not bad, bad
        mon = client.calibrate_until_done(timeout=240)
        assert mon.values["state"] == "done", mon
        yield {"dir": d, "cal": cal, "val": val, "mon": mon}
    finally:
        client.close()
        s.stop()


def test_each_run_has_its_row_and_its_final_status_says_where(session):
    from orthocal_ros.records import history
    db = session["dir"] / "orthocal.db"
    rows = history.rows(db, ROBOT)
    assert [(r["kind"], r["run"], r["state"]) for r in rows] == [
        ("calibration", "cal", "done"), ("validation", "cal_validation", "validated"),
        ("monitoring", "mon", "done")]
    cal, val, mon = rows
    assert cal["result_path"] == session["cal"].values["result"]
    assert 0 < cal["residual_rms"] < 2e-4 and cal["n_samples"] == 8
    assert history.parameters_of(cal)["x_axis"]["L"] > 0
    # history:last was the calibration just recorded: the validation and the monitor used it
    assert val["model_in_use"] == mon["model_in_use"] == cal["result_path"]
    assert session["val"].values["validate.model"] == cal["result_path"]
    assert 0 < val["validated_rms_m"] < 1e-3 and val["n_samples"] >= 2
    assert mon["drifting"] == 0 and mon["n_samples"] >= 1
    for key, row in (("cal", cal), ("val", val), ("mon", mon)):
        st = session[key]
        assert st.values["history"] == f"{db} row {row['id']} (robot {ROBOT})", st.values
        assert "history" not in st.message                   # no problem to report


def test_orthocal_history_lists_them(session):
    d = session["dir"]
    r = subprocess.run([sys.executable, "-m", "orthocal_ros.cli", "history", "--robot", ROBOT],
                       capture_output=True, text=True, cwd=d, timeout=60,
                       env={**os.environ, "PYTHONPATH": str(REPO)})
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert [ln.split()[3:6] for ln in lines[1:]] == [
        [ROBOT, "calibration", "cal"], [ROBOT, "validation", "cal_validation"],
        [ROBOT, "monitoring", "mon"]]
    assert "residual RMS" in lines[1] and "validated RMS" in lines[2] and "no drift" in lines[3]
    out = d / "rms.png"
    r = subprocess.run([sys.executable, "-m", "orthocal_ros.cli", "history", "--plot", "rms",
                        "--out", str(out)], capture_output=True, text=True, cwd=d, timeout=60,
                       env={**os.environ, "PYTHONPATH": str(REPO)})
    assert r.returncode == 0, r.stderr
    assert out.read_bytes()[:4] == b"\x89PNG"
