"""The calibrator's service decisions without ROS (calibrator_services): one run at a time,
refusals that say what to do, the model in use, validate poses held out of the plan, cancel."""
import numpy as np
import pytest

from orthocal_ros import calibrator_services as cs
from orthocal_ros import configurations, results
from orthocal_ros.nodes.simcore import true_model
from orthocal_ros.parameters import defaults
from orthocal_ros.runs import Finish, qualification_poses

PLAN = qualification_poses(1, 8)


def params(tmp_path, **kw):
    p = defaults(cs.PARAMS)
    p.update(bag_dir=str(tmp_path / "bags"), output_dir=str(tmp_path / "results"), **kw)
    return p


def identified_result(tmp_path, seed=2):
    """A result YAML whose parameters are a seeded truth (as if identified exactly)."""
    truth = true_model(seed)
    res = {"schema": results.SCHEMA,
           "identification": {"parameter_order": ["L", "mb_x", "mb_y", "mb_z", "psi", "theta"]},
           "parameters": {c: dict(zip(["L", "mb_x", "mb_y", "mb_z", "psi", "theta"],
                                      map(float, truth.params[j])))
                          for j, c in enumerate(("x_axis", "y_axis", "z_axis"))}}
    path = tmp_path / "cal.yaml"
    results.write_result(path, res)
    return path, truth


def test_one_run_at_a_time_and_refusals_say_what_to_do(tmp_path):
    p = params(tmp_path)
    sv = cs.CalibratorServices(p)
    assert "call plan_poses first" in sv.calibrate_refusal(False, "/orthocal/planned_poses")
    assert sv.calibrate_refusal(True, "x") is None               # follow mode needs no plan
    sv.plan = PLAN
    assert sv.calibrate_refusal(False, "x") is None
    run = sv.new_run(p, "r", "bags/r", 0.0, None)
    assert sv.active() is run
    why = sv.calibrate_refusal(False, "x")
    assert "run r is in progress" in why and "cancel" in why
    assert sv.new_qualification(p)[0] is None
    assert "a run is in progress" in sv.parameter_refusal({"model_file": ""}, p)
    assert sv.parameter_refusal({"move_timeout": 2.0}, {**p, "move_timeout": 2.0}) is None
    assert sv.parameter_refusal({"camera_frame": "/cam"}, {**p, "camera_frame": "/cam"})
    ok, msg, r, acts = sv.cancel()
    assert ok and r is run and run.state == "cancelled" and "bag bags/r" in msg
    assert [a for a in acts if isinstance(a, Finish)]
    assert sv.active() is None and not sv.cancel()[0]
    ok, msg, r, _ = sv.identify()
    assert not ok and "no samples yet" in msg


def test_model_file_is_checked_when_set_and_commands_with_its_inverse(tmp_path):
    p = params(tmp_path)
    bad = tmp_path / "bad.yaml"
    bad.write_text("schema: something/else\n")
    why = cs.check_params({**p, "model_file": str(bad)})
    assert why.startswith("model_file:") and "not an orthocal result" in why
    assert "cannot read" in cs.check_params({**p, "model_file": str(tmp_path / "none.yaml")})
    path, truth = identified_result(tmp_path)
    assert cs.check_params({**p, "model_file": str(path)}) is None
    sv = cs.CalibratorServices({**p, "model_file": str(path)})
    P = PLAN[3]
    assert np.allclose(sv.q_cmd_of(P), truth.inverse(truth.base_to_camera(P)), atol=1e-12)
    assert sv.model_label == str(path)
    sv.load_model(p)                                             # back to the a-priori model
    assert np.allclose(sv.q_cmd_of(P), configurations.commanded_joints(1, P), atol=1e-15)


def test_validate_poses_are_held_out_of_the_plan_and_seeded(tmp_path):
    p = params(tmp_path, validate_count=12)
    sv = cs.CalibratorServices(p)
    sv.plan = PLAN
    a, b = sv.validate_poses(p), sv.validate_poses(p)
    assert a.shape == (12, 3) and np.array_equal(a, b)
    assert np.linalg.norm(a[:, None] - PLAN[None], axis=-1).min() >= cs.VALIDATE_MIN_DISTANCE
    assert not np.array_equal(a, sv.validate_poses({**p, "validate_seed": 1}))
    v = sv.new_validation(p, a, "v", "bags/v", 0.0, None)
    assert sv.active() is v and "validation v is in progress" in sv.busy()
    ok, msg, r, _ = sv.cancel()
    assert ok and r is v and "cancelled validation v" in msg


def test_joint_names_and_frames_are_checked():
    p = defaults(cs.PARAMS)
    assert cs.check_params({**p, "joint_names": ["a", "a", "b"]}).startswith("joint_names")
    assert cs.check_params({**p, "joint_names": ["a", "b"]}).startswith("joint_names")
    assert cs.check_params({**p, "base_frame": ""}).startswith("base_frame")
    assert cs.check_params({**p, "camera_frame": "camera_optical_frame"}) is None
    assert cs.PARAMS["trajectory_topic"].read_only


@pytest.mark.parametrize("name", ["run 1", "-rf", ".hidden", "a/b", "..", "x\ny", "é", "a" * 101])
def test_run_name_outside_the_safe_set_is_refused(name):
    from orthocal_ros.calibrator_services import PARAMS, check_params
    from orthocal_ros.parameters import defaults
    why = check_params({**defaults(PARAMS), "run_name": name})
    assert why and why.startswith("run_name must be letters, digits")


def test_safe_run_names_are_accepted():
    from orthocal_ros.calibrator_services import PARAMS, check_params
    from orthocal_ros.parameters import defaults
    for name in ("", "live", "cell_3.run-2", "2026-12-15_run"):
        assert check_params({**defaults(PARAMS), "run_name": name}) is None


def test_a_refused_start_leaves_no_journal(tmp_path):
    """An output_dir that cannot be made (here: a file) refuses the run before its bag is
    opened, so no orphan journal is left in bag_dir."""
    from orthocal_ros.calibrator_services import PARAMS, CalibratorServices
    blocker = tmp_path / "results"
    blocker.write_text("not a folder")
    p = {**defaults(PARAMS), "bag_dir": str(tmp_path / "bags"), "output_dir": str(blocker)}
    sv = CalibratorServices(p)
    with pytest.raises(OSError):
        sv.prepare(p, False, "run")
    assert not any((tmp_path / "bags").glob("*"))
