"""The mechanism through the suite, ROS-free: configurations, run settings, results, the
simulator and the planner follow the `mechanism` (a shipped name or a file), and the
Orthoglide's candidates, scaling and simulated truth are what they were before it existed."""
import hashlib

import numpy as np
import pytest

from orthocal_ros.errors import InvalidInputError
from orthocal_ros.model.geometry import MECHANISM_DIR, MECHANISM_PARAM, SHIPPED
from orthocal_ros.model.perturbation import ANGLE_SIGMA, LENGTH_SIGMA, parameter_error
from orthocal_ros.noise import configurations
from orthocal_ros.samples.settings import RunSettings


def _digest(*arrays):
    return hashlib.sha1(b"".join(np.ascontiguousarray(a).tobytes() for a in arrays)).hexdigest()


def test_orthoglide_configurations_are_unchanged():
    """The candidates, the reachable set and the scaling of both configurations, bit for bit
    as before the mechanism parameter (digests taken on the code before it)."""
    want = {1: (1331, "ac7b79a27486"), 2: (6731, "d5d6230587d9")}
    for k, (n, digest) in want.items():
        cfg, s = configurations.context(k, (0, 1, 2))
        r = configurations.reachable_candidates(cfg)
        assert len(cfg.candidates_base) == len(r) == n
        assert _digest(cfg.candidates_base, r, s)[:12] == digest


def test_orthoglide_truth_draw_is_unchanged():
    """The simulator's truth: the same Gaussian draw as the six-parameter formula it was."""
    rng = np.random.default_rng(7)
    old = rng.standard_normal((3, 6)) * np.array([LENGTH_SIGMA] * 4 + [ANGLE_SIGMA] * 2)
    np.testing.assert_array_equal(parameter_error(7), old)


@pytest.mark.parametrize("name", ["delta", "linear_delta"])
def test_configurations_of_other_mechanisms(name):
    """Both configurations for a Delta: every candidate reachable within the joint limits,
    away from the singularities by the configuration's margins, connected to home."""
    for k in (1, 2):
        cfg, s = configurations.context(k, (0, 1, 2), name)
        X = cfg.candidates_cam
        assert len(cfg.candidates_base) > 500
        assert np.all(cfg.model.reachable(X))
        assert np.all(np.isfinite(s)) and s.shape == (3, cfg.model.n_params)
        lo, hi = cfg.sigma_range_xy()
        assert 0.12e-3 < lo < hi
        if k == 2:
            margin = np.cos(np.radians(configurations.SERIAL_MARGIN_DEG))
            assert np.all(cfg.model.leg_cosines(X) >= margin)
            # a larger volume than the prototype's box, since it is bounded by singularities
            box = configurations.context(1, (0, 1, 2), name)[0].candidates_base
            assert np.ptp(cfg.candidates_base, axis=0).min() > np.ptp(box, axis=0).min()
        assert len(configurations.reachable_candidates(cfg)) > 0.9 * len(cfg.candidates_base)


def test_run_settings_record_the_mechanism_and_old_bags_read_as_orthoglide():
    s = RunSettings(mechanism="delta", configuration=2, chains=(0,))
    kv = s.to_strings()
    assert kv["setting.mechanism"] == "delta"
    assert RunSettings.from_strings(kv) == s
    del kv["setting.mechanism"]                  # a bag recorded before the parameter existed
    assert RunSettings.from_strings(kv).mechanism == "orthoglide"
    with pytest.raises(InvalidInputError, match="mechanism"):
        RunSettings(mechanism="")


def test_mechanism_parameter_refuses_a_bad_name_or_file_with_one_line(tmp_path):
    assert MECHANISM_PARAM.read_only and MECHANISM_PARAM.default == "orthoglide"
    for name in SHIPPED:
        assert MECHANISM_PARAM.reason("mechanism", name) is None
    assert MECHANISM_PARAM.reason("mechanism", str(MECHANISM_DIR / "delta.yaml")) is None
    why = MECHANISM_PARAM.reason("mechanism", "scara")
    assert why.startswith("mechanism: mechanism 'scara': neither a shipped name")
    bad = tmp_path / "bad.yaml"
    bad.write_text((MECHANISM_DIR / "delta.yaml").read_text()
                   .replace("forearm_length: 0.305", "forearm_length: -0.305"))
    why = MECHANISM_PARAM.reason("mechanism", str(bad))
    assert "'geometry.forearm_length' must be a positive length" in why and "\n" not in why


def test_a_result_of_another_mechanism_is_refused(tmp_path):
    """A Delta's calibration is no model for an Orthoglide (and the reverse)."""
    from orthocal_ros.calibrator.settings import model_file_check
    from orthocal_ros.estimate.identify import IdentificationProblem, solve
    from orthocal_ros.records import results
    from orthocal_ros.samples.store import Sample, SampleStore
    from orthocal_ros.sim.robot import true_model
    settings = RunSettings(mechanism="delta")
    cfg, s = configurations.context(1, (0, 1, 2), "delta")
    truth = true_model(3, 1.0, cfg.model)
    P = cfg.candidates_base[::70]
    X = truth.base_to_camera(P)
    q = truth.inverse(X)
    store = SampleStore()
    for i in range(len(P)):
        store.add(Sample(index=i, target_base=P[i], t_target=i, t_settle=i, t_first=i,
                         t_last=i, n=1, X_cam=X[i], q=q[i]))
    ident = solve(IdentificationProblem(cfg.model, X, q, scaling=s))
    assert ident.joint_unit == "rad" and ident.success
    res = results.build_result(ident, store, settings, P)
    assert res["mechanism"] == "delta" and res["units"]["joint"] == "rad"
    assert "residual_rms_rad" in res and "residual_rms_m" not in res
    np.testing.assert_allclose(results.parameters_array(res), truth.params, atol=1e-9)
    path = tmp_path / "delta.yaml"
    results.write_result(path, res)
    assert model_file_check("model_file", str(path), "delta") is None
    why = model_file_check("model_file", str(path))
    assert "is a calibration of the mechanism 'delta', not of 'orthoglide'" in why


def test_planner_and_calibrator_ask_for_the_mechanisms_pose_count():
    """9 poses for a rotary Delta (8 parameters + 1), 7 for the Orthoglide."""
    pytest.importorskip("rclpy")
    from orthocal_ros.calibrator import settings as cal
    from orthocal_ros.nodes import planner
    from orthocal_ros.parameters import defaults
    p = defaults(planner.PARAMS)
    assert planner.check_plan_params({**p, "num_poses": 7}) is None
    why = planner.check_plan_params({**p, "num_poses": 8, "mechanism": "delta"})
    assert why.startswith("num_poses must be at least 9 for the mechanism delta")
    assert planner.check_plan_params({**p, "num_poses": 9, "mechanism": "delta"}) is None
    c = defaults(cal.PARAMS)
    assert cal.check_params({**c, "max_poses": 8, "mechanism": "delta"}).startswith(
        "max_poses must be at least 9")


def test_the_simulated_delta_homes_and_moves_within_its_joint_limits():
    from orthocal_ros.errors import InfeasiblePoseError
    from orthocal_ros.sim.robot import RobotSim
    nominal = configurations.nominal("delta")
    robot = RobotSim(seed=1, nominal=nominal)
    np.testing.assert_allclose(robot.q, nominal.inverse(nominal.base_to_camera(np.zeros(3))))
    cand = configurations.context(2, (0, 1, 2), "delta")[0].candidates_base
    robot.command(cand[0], 0.0)
    robot.advance(60.0)
    np.testing.assert_allclose(robot.q, nominal.inverse(nominal.base_to_camera(cand[0])),
                               atol=1e-12)
    with pytest.raises(InfeasiblePoseError, match="joint limits|reach|singular"):
        robot.command(np.array([0.0, 0.0, -0.25]), 61.0)     # below the arms' reach
