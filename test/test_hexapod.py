"""The Gough-Stewart hexapod (model/hexapod.py): Jacobians vs central differences (the
orientation part against a small rotation of the board), frames, direct model, joint limits,
the rank rule's verdict on its 7 parameters a leg with and without orientation change, and
identification and pose selection from 6-D board poses through the core."""
import numpy as np
import pytest

from orthocal_ros.design.criteria import pose_data, report
from orthocal_ros.design.planning import plan_poses
from orthocal_ros.errors import InvalidInputError
from orthocal_ros.estimate.identify import IdentificationProblem, solve
from orthocal_ros.model import load_mechanism, rank
from orthocal_ros.model.geometry import MECHANISM_DIR, mechanism_from_dict
from orthocal_ros.model.hexapod_kinematics import (chain_inverse_unchecked, rotation_matrix,
                                                   rotation_vector)
from orthocal_ros.model.scaling import extremal_scaling
from orthocal_ros.model.workspace import box_poses
from orthocal_ros.noise import configurations
from orthocal_ros.noise.measurement import EncoderNoiseModel

SIGMA = np.array([2e-3] * 6 + [1e-3])           # A, B, l0 [m]


@pytest.fixture(scope="module")
def hexapod():
    return load_mechanism("hexapod")


def perturbed(m, seed):
    rng = np.random.default_rng(seed)
    return m.with_params(m.params + rng.standard_normal(m.params.shape) * SIGMA)


def random_poses(m, rng, n, tilt=None):
    tilt = m.orientation_range if tilt is None else tilt
    P = rng.uniform(*m.workspace_box, (n, 3))
    r = rng.uniform(-tilt, tilt, (n, 3))
    return m.base_to_camera(np.concatenate([P, r], axis=1))


def rotated(X, d_theta):
    """X with the board turned by the small rotation d_theta in the camera frame."""
    R = rotation_matrix(d_theta) @ rotation_matrix(X[..., 3:6])
    return np.concatenate([X[..., :3], rotation_vector(R)], axis=-1)


def test_jacobians_match_central_differences(hexapod):
    """Every parameter, the position and the orientation (a rotation exp([h e_k]) R on the
    left, the Jacobian's own orientation error) at 300 poses, each with its own perturbed
    parameter set: central differences (h = 1e-6) agree to 1e-6 of the row norm."""
    rng = np.random.default_rng(3)
    n = 300
    xi = hexapod.params + rng.standard_normal((n, 6, 7)) * SIGMA
    X = random_poses(hexapod, rng, n)[:, None, :]
    q, dq_dxi, dq_dX = hexapod.chain_jacobians(0, xi, X)
    assert q.shape == (n, 6) and dq_dxi.shape == (n, 6, 7) and dq_dX.shape == (n, 6, 6)
    h = 1e-6

    def fd(f, k):
        return np.stack([(f(+h * e) - f(-h * e)) / (2 * h) for e in np.eye(k)], -1)

    def rel(a, b):
        return np.max(np.abs(a - b) / np.linalg.norm(b, axis=-1, keepdims=True))

    assert rel(fd(lambda d: chain_inverse_unchecked(xi + d, X)[0], 7), dq_dxi) < 1e-6
    dp = fd(lambda d: chain_inverse_unchecked(xi, X + np.concatenate([d, np.zeros(3)]))[0], 3)
    assert rel(dp, dq_dX[..., :3]) < 1e-6
    dth = fd(lambda d: chain_inverse_unchecked(xi, rotated(X, np.broadcast_to(d, X.shape[:-1]
                                                                             + (3,))))[0], 3)
    assert rel(dth, dq_dX[..., 3:]) < 1e-6


def test_frames_home_and_direct_model(hexapod):
    rng = np.random.default_rng(4)
    X = random_poses(hexapod, rng, 200)
    np.testing.assert_allclose(hexapod.base_to_camera(hexapod.camera_to_base(X)), X,
                               atol=1e-12)
    home = hexapod.base_to_camera(hexapod.home_base)
    np.testing.assert_allclose(hexapod.inverse(home), 0.0, atol=1e-12)   # q = 0 at home
    np.testing.assert_allclose(hexapod.params[:, 6], 0.0254 * 29.7466, atol=2e-5)
    q = hexapod.inverse(X)
    np.testing.assert_allclose(hexapod.direct(q), X, atol=1e-9)


def test_joint_limits(hexapod):
    """The shipped box and tilts are inside the stroke and the joints' cones; a 45 deg tilt
    or a 0.3 m lift is not (the 30 deg cones, the 0.2 m stroke)."""
    X = hexapod.base_to_camera(box_poses(hexapod, 5))
    assert np.all(hexapod.reachable(X))
    far = hexapod.base_to_camera(np.array([[0, 0, 0, np.radians(45), 0, 0],
                                           [0, 0, 0.3, 0, 0, 0]]))
    assert not np.any(hexapod.reachable(far))


def test_rank_seven_a_leg_with_orientation_four_without(hexapod):
    """On the box poses every leg has full rank 7 by the rank rule; with the orientation held
    at home (positions only), A + B and l0 are all that is left: rank 4 (B - A enters as one
    vector p + B - A when R = I)."""
    X = hexapod.base_to_camera(box_poses(hexapod, 5))
    s = extremal_scaling(hexapod, X, tuple(range(6)))
    _, dq, _ = hexapod.jacobians(X)
    rows = rank.scaled_rows(dq, s)
    assert rank.deficient_chains(rows) == []
    still = X[::7]                                  # box_poses: home orientation first
    _, dq0, _ = hexapod.jacobians(still)
    rows0 = rank.scaled_rows(dq0, s)
    assert rank.deficient_chains(rows0) == list(range(6))
    for j in range(6):
        sv = np.linalg.svd(rows0[:, j], compute_uv=False)
        assert np.sum(sv > rank.RANK_RCOND * sv[0]) == 4


def test_identification_from_board_poses(hexapod):
    """Exact 6-D measurements of a perturbed hexapod on 40 poses: the 42 parameters from the
    nominal start (scaled error below 1e-9); with the configuration's pose noise and the
    6 x 6 covariances, the weighted fit's parameters lie within 5 sigma of the truth."""
    cfg, s = configurations.context(1, tuple(range(6)), "hexapod")
    rng = np.random.default_rng(5)
    X = cfg.candidates_cam[rng.choice(len(cfg.candidates_cam), 40, replace=False)]
    truth = perturbed(hexapod, 6)
    res = solve(IdentificationProblem(hexapod, X, truth.inverse(X), scaling=s))
    assert res.success and res.params.shape == (6, 7)
    assert np.max(np.abs((res.params - truth.params) * s)) < 1e-9
    Xn = cfg.camera_noise.sample(X, rng)
    res = solve(IdentificationProblem(hexapod, Xn, truth.inverse(X), scaling=s,
                                      X_cov=cfg.camera_noise.covariance(X), encoder_sigma=1e-5))
    assert res.success and res.weighted
    assert np.all(np.abs(res.params - truth.params) < 5 * res.std)


def test_pose_noise_draws_have_the_models_covariance(hexapod):
    cfg, _ = configurations.context(1, tuple(range(6)), "hexapod")
    X = np.repeat(cfg.candidates_cam[:1], 20000, axis=0)
    d = cfg.camera_noise.sample(X, np.random.default_rng(1))
    dth = rotation_vector(rotation_matrix(d[:, 3:]) @ rotation_matrix(X[:, 3:]).swapaxes(1, 2))
    err = np.concatenate([d[:, :3] - X[:, :3], dth], axis=1)
    C = cfg.camera_noise.covariance(X[0])
    np.testing.assert_allclose(np.diag(C), cfg.camera_noise.sigma(X[0]) ** 2)
    z = err / np.sqrt(np.diag(C))             # whitened: covariance I (sd of each entry 0.007)
    np.testing.assert_allclose(np.cov(z.T), np.eye(6), atol=0.04)


def test_c3_over_six_components_and_a_plan(hexapod):
    """C3's camera term has the orientation part (the same pose set with orientation noise
    off gives a smaller bound), and DETMAX (and tempering after it) plans an 8-pose set for one
    leg from 6-D candidates."""
    cfg, s = configurations.context(1, (0,), "hexapod")
    enc = EncoderNoiseModel()
    data = pose_data(hexapod, cfg.candidates_base, cfg.camera_noise, enc, (0,), s)
    from orthocal_ros.noise.pose_noise import PoseNoiseModel, RotationNoiseModel
    no_rot = PoseNoiseModel(cfg.camera_noise.position, RotationNoiseModel(1e-12, 0.0))
    data0 = pose_data(hexapod, cfg.candidates_base, no_rot, enc, (0,), s)
    assert np.all(data.noise > data0.noise)
    X, idx, rep = plan_poses(hexapod, cfg.candidates_base, cfg.camera_noise, enc, (0,), 8,
                             "C3", s, restarts=2, seed=0)
    assert X.shape == (8, 6) and len(set(idx.tolist())) == 8
    assert np.isfinite(rep["C3"]) and rep["C3"] == pytest.approx(report(data, idx)["C3"])
    # tempering walks over 6-D candidates from the same restarts never end worse
    _, _, rep_t = plan_poses(hexapod, cfg.candidates_base, cfg.camera_noise, enc, (0,), 8,
                             "C3", s, restarts=2, seed=0, tempering_steps=100,
                             tempering_walks=1)
    assert rep_t["C3"] <= rep["C3"] * (1 + 1e-12)


def test_a_bad_hexapod_file_is_refused_with_one_line():
    import yaml
    doc = yaml.safe_load((MECHANISM_DIR / "hexapod.yaml").read_text())
    doc["joints"]["names"] = doc["joints"]["names"][:3]
    with pytest.raises(InvalidInputError, match="'joints.names' must be 6 distinct"):
        mechanism_from_dict(doc, "h.yaml")
    doc = yaml.safe_load((MECHANISM_DIR / "hexapod.yaml").read_text())
    doc["workspace"]["home"] = [0.0, 0.0, 0.0]
    with pytest.raises(InvalidInputError, match="'workspace.home' must be 6 finite numbers"):
        mechanism_from_dict(doc, "h.yaml")
    doc = yaml.safe_load((MECHANISM_DIR / "hexapod.yaml").read_text())
    doc["geometry"]["orientation_range_deg"] = 40.0
    with pytest.raises(InvalidInputError, match="not reachable within the joint limits"):
        mechanism_from_dict(doc, "h.yaml")


def test_adaptive_run_and_drift_monitor_on_board_poses(hexapod):
    """The online modes on 6-D measurements: an adaptive run from its 8-pose start set to a
    0.3 mm predicted positioning bound (the position part only), the true position error
    within it; the drift monitor at the result flags a 1 mm change of leg_3's l0 and names
    it. Seeded truth and noise; the change is 100 encoder sigmas, so a
    window that misses it is not a realistic failure (the monitor's delay: test_drift)."""
    from orthocal_ros.estimate import drift, online
    from orthocal_ros.noise.measurement import averaged
    cfg, s = configurations.context(1, tuple(range(6)), "hexapod")
    cam, enc = averaged(cfg.camera_noise, cfg.encoder_noise, 10)
    rng = np.random.default_rng(11)
    truth = perturbed(hexapod, 12)
    W = cfg.candidates_cam[rng.choice(len(cfg.candidates_cam), 200, replace=False)]
    run = online.AdaptiveRun(hexapod, cfg.candidates_base, cam, enc, s,
                             online.StoppingRule(0.3e-3, 60), W, initial_restarts=2)

    def measure(i):
        X = truth.base_to_camera(cfg.candidates_base[i])   # the true board pose there
        return cam.sample(X, rng), enc.sample(truth.inverse(X), rng)

    for i in run.initial():
        run.record(i, *measure(i))
    assert len(run.X) == 8                                 # 7 parameters + 1 per leg
    stop, _, acc = run.update()
    while not stop:
        i = run.next()
        run.record(i, *measure(i))
        stop, why, acc = run.update()
    assert acc.bound <= 0.3e-3 and len(run.X) < 60, why
    est = run.estimate
    e = truth.direct(est.inverse(W), X0_cam=W) - W        # where the commanded robot goes
    assert np.sqrt(np.mean(np.sum(e[:, :3] ** 2, 1))) < 0.3e-3       # the true position error
    X = np.array(run.X)
    C = online.parameter_covariance(est, X, cam, enc)
    mon = drift.DriftMonitor(est, C, cam, enc, window=10, alpha=1e-4, workspace_cam=W)
    leg = 2
    params = truth.params.copy()
    params[leg, 6] += 1e-3                                  # leg_3's encoder zero moves 1 mm
    drifted = truth.with_params(params)
    status = None
    for k in range(60):
        i = rng.integers(len(cfg.candidates_base))
        Xk = drifted.base_to_camera(cfg.candidates_base[i])
        status = mon.observe(cam.sample(Xk, rng), enc.sample(drifted.inverse(Xk), rng)) or status
        if status is not None and status.drifting:
            break
    assert status is not None and status.drifting, status
    assert status.suspects[0][0].startswith("leg_3"), status.suspects[:3]
