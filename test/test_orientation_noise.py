"""Issue 19, item 2 (ROS-free part): the board orientation's noise. The mean of a window's
orientations (noise/orientation.py) against component-wise averaging, its covariance against
Monte Carlo; the rotation qualification (noise/qualify_rotation.py) recovering anisotropic,
distance-dependent sigmas drawn through the simulated camera (sim/camera.py); noise files with
a rotation part round trip, older ones load, broken rotation fields are refused in one line
(test_file_checks' NOISE_CASES sweep them through the planner too)."""
import numpy as np
import pytest
from scipy import stats
from scipy.spatial.transform import Rotation

from orthocal_ros.errors import InvalidInputError
from orthocal_ros.noise.measurement import CameraNoiseModel
from orthocal_ros.noise.pose_noise import (PerAxisRotationNoise, PoseNoiseModel,
                                           RotationNoiseModel)
from orthocal_ros.noise.qualify import QualifiedNoiseModel, load_noise_model, save_noise_model
from orthocal_ros.noise.qualify_rotation import qualify_rotation
from orthocal_ros.noise.orientation import mean_orientation
from orthocal_ros.sim.camera import CameraSim, pose_reading

ROTATION = RotationNoiseModel.through(0.4, np.radians(0.02), 1.0, np.radians(0.08))
POSE_NOISE = PoseNoiseModel(CameraNoiseModel(2e-5, 1e-4, 3.0), ROTATION)


def _readings(X, n, rng, reader=False):
    """n quaternions of the board at X: through the simulated camera's pose_reading, or (the
    Monte Carlo loops) the same PoseNoiseModel draw batched."""
    if reader:
        return np.array([pose_reading(X, POSE_NOISE, rng)[1] for _ in range(n)])
    return Rotation.from_rotvec(POSE_NOISE.sample(np.broadcast_to(X, (n, 6)), rng)[:, 3:]
                                ).as_quat()


def _board_pose(d, rng):
    """A board pose at distance d in front of the camera, tilted up to 20 deg."""
    direction = np.array([0.1, -0.05, 1.0]) + rng.uniform(-0.1, 0.1, 3)
    return np.concatenate([d * direction / np.linalg.norm(direction),
                           rng.uniform(-0.35, 0.35, 3)])


@pytest.mark.parametrize("seed", range(4))
def test_mean_orientation_is_sign_free_and_its_covariance_holds(seed):
    """Readings of one pose with random quaternion signs: the mean is the one of unflipped
    readings (a component-wise mean is not); over 400 windows of 20 readings the mean's error
    under its covariance is chi-square(3) (KS p > 0.001) and the readings' covariance is the
    model's diag(sigma^2) within 10 %."""
    rng = np.random.default_rng(seed)
    X = _board_pose(0.8, rng)
    R_true = Rotation.from_rotvec(X[3:])
    q = _readings(X, 20, rng)
    flips = rng.permutation(np.repeat([1.0, -1.0], 10))   # half the readings as -q
    m, mf = mean_orientation(q), mean_orientation(q * flips[:, None])
    np.testing.assert_allclose(mf.quaternion, m.quaternion, atol=1e-12)
    naive = (q * flips[:, None]).mean(0)
    naive_err = (Rotation.from_quat(naive / np.linalg.norm(naive)) * R_true.inv()).magnitude()
    mean_err = (Rotation.from_quat(m.quaternion) * R_true.inv()).magnitude()
    assert mean_err < 5 * np.linalg.norm(ROTATION.sigma(X)) / np.sqrt(20) and naive_err > 0.1
    z2, covs = [], []
    for _ in range(400):
        w = mean_orientation(_readings(X, 20, rng))
        e = (Rotation.from_quat(w.quaternion) * R_true.inv()).as_rotvec()
        S = POSE_NOISE.rotation.sigma(X) ** 2 / 20          # the model's, not the estimate's
        z2.append(np.sum(e ** 2 / S))
        covs.append(w.covariance)
    assert stats.kstest(z2, stats.chi2(3).cdf).pvalue > 1e-3
    np.testing.assert_allclose(np.diag(np.mean(covs, 0)), ROTATION.sigma(X) ** 2, rtol=0.1)


@pytest.mark.parametrize("bad, says", [
    (np.full((3, 4), np.nan), "not finite"),
    (np.ones((3, 3)), "expected (n, 4)"),
    (np.zeros((0, 4)), "expected (n, 4)"),
    (np.array([[0, 0, 0, 2.0]]), "norm 2"),
    (np.array([[0, 0, 0, 0.0]]), "norm 0"),
])
def test_mean_orientation_refuses_bad_readings_in_one_line(bad, says):
    with pytest.raises(InvalidInputError, match=None) as err:
        mean_orientation(bad)
    assert says in str(err.value) and "\n" not in str(err.value)


@pytest.mark.parametrize("seed", range(3))
def test_rotation_qualification_recovers_the_anisotropic_lines(seed):
    """8 still poses from 0.3 to 1.0 m, 150 readings each through pose_reading: every axis's
    intercept and slope within 4 standard errors of the truth (tilt axes x, y; the in-plane
    z at 0.3 of them), and the in-plane ratio 0.3 within 0.05."""
    rng = np.random.default_rng(100 + seed)
    poses = []
    for d in np.linspace(0.3, 1.0, 8):
        X = _board_pose(d, rng)
        poses.append((X[:3], _readings(X, 150, rng, reader=True)))
    qual = qualify_rotation(poses)
    for j, ax in enumerate("xyz"):
        f, r = qual.fits[ax], ROTATION.inplane_ratio if ax == "z" else 1.0
        assert abs(f.intercept - r * ROTATION.intercept) < 4 * f.intercept_std, ax
        assert abs(f.slope - r * ROTATION.slope) < 4 * f.slope_std, ax
    assert abs(qual.inplane_ratio.mean() - 0.3) < 0.05
    assert "sigma_theta_x" in qual.summary()


def test_rotation_qualification_refuses_bad_input():
    rng = np.random.default_rng(0)
    X = _board_pose(0.5, rng)
    good = (X[:3], _readings(X, 10, rng))
    for poses, says in [([good, good], "at least 3"), ([good] * 3, "same distance"),
                        ([good, good, (X[:3] * 2, good[1][:3])], "need at least 5"),
                        ([good, good, (X[:3] * 2, good[1] * 2)], "norm 2"),
                        ([good, good, (X[:3] * 2, good[1][:, :3])], "(n, 4) quaternions")]:
        with pytest.raises(InvalidInputError) as err:
            qualify_rotation(poses)
        assert says in str(err.value), (says, err.value)


@pytest.mark.parametrize("rotation", [
    PerAxisRotationNoise((1e-4, 1.2e-4, 3e-5), (5e-4, 6e-4, 1.5e-4), (0.3, 1.0)),
    ROTATION], ids=["per_axis_linear", "xy_inplane_ratio"])
def test_a_noise_file_with_rotation_round_trips_and_older_ones_load(rotation, tmp_path):
    pos = QualifiedNoiseModel((2e-5, 2e-5, 5e-5), (1e-4, 1e-4, 3e-4), (0.3, 1.0), "t")
    path = save_noise_model(tmp_path / "n.yaml", pos.with_(rotation=rotation))
    back = load_noise_model(path)
    assert back.rotation == rotation and back.intercepts == pos.intercepts
    X = np.array([0.1, 0.0, 0.7, 0.1, 0.2, 0.3])
    np.testing.assert_array_equal(back.pose_model().sigma(X),
                                  PoseNoiseModel(pos, rotation).sigma(X))
    np.testing.assert_allclose(back.pose_model().averaged(4).rotation.sigma(X),
                               rotation.sigma(X) / 2, rtol=1e-15)
    old = load_noise_model(save_noise_model(tmp_path / "old.yaml", pos))   # no rotation part
    assert old.rotation is None
    with pytest.raises(InvalidInputError, match="no rotation part"):
        old.pose_model()
    v1 = tmp_path / "v1.yaml"
    v1.write_text("orthocal_noise_model:\n  format_version: 1\n  kind: xy_depth_ratio\n"
                  "  intercept: 5.0e-5\n  slope: 1.0e-4\n  depth_ratio: 3.0\n")
    assert load_noise_model(v1).rotation is None


def test_simulated_camera_draws_the_rotation_model_on_the_left():
    """CameraSim with a rotation model: the orientation's left small rotations about the true
    board orientation have the model's covariance at that distance (within 10 %), and the
    published covariance says so; without one it draws as before (isotropic)."""
    from orthocal_ros.noise import configurations
    cfg = configurations.configuration_1()
    X_base = cfg.candidates_base[0]
    sim = CameraSim(cfg.camera_noise, seed=3, rotation_noise=ROTATION, nominal=cfg.model)
    X_cam = cfg.model.base_to_camera(X_base)
    R_true = Rotation.from_quat(sim.q_board)
    dtheta = []
    for _ in range(4000):
        _, q, cov = sim.measure(X_base)
        dtheta.append((Rotation.from_quat(q) * R_true.inv()).as_rotvec())
    sigma = ROTATION.sigma(X_cam)
    np.testing.assert_allclose(np.std(dtheta, 0), sigma, rtol=0.1)
    np.testing.assert_allclose(np.diag(cov)[3:], sigma ** 2, rtol=1e-12)
    plain = CameraSim(cfg.camera_noise, seed=3, nominal=cfg.model)
    np.testing.assert_allclose(np.diag(plain.measure(X_base)[2])[3:],
                               np.full(3, plain.orientation_sigma ** 2))
