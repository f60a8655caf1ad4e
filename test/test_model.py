"""The Orthoglide model (paper eq. 15-17): Jacobians, frames, direct model, refusals,
transmission."""
import numpy as np
import pytest

from orthocal_ros.errors import DegenerateParameterizationError, InfeasiblePoseError
from orthocal_ros.model import Orthoglide, chain_inverse, chain_jacobians, cube_grid
from orthocal_ros.model.orthoglide import CUBE_HIGH, CUBE_LOW

N_POSES = 400


@pytest.fixture(scope="module")
def nominal():
    return Orthoglide.nominal()


def perturbed_params(model, rng, shape=(), length=1e-3, angle=np.radians(1.0)):
    """Nominal params plus Gaussian errors, (*shape, 3, 6)."""
    d = rng.standard_normal(shape + (3, 6))
    d[..., :4] *= length
    d[..., 4:] *= angle
    return model.params + d


def random_cube_poses(model, rng, n):
    """n uniform poses in the prototype cube, camera frame."""
    return model.base_to_camera(rng.uniform(CUBE_LOW, CUBE_HIGH, (n, 3)))


@pytest.fixture(scope="module")
def sample(nominal):
    rng = np.random.default_rng(20240601)
    xi = perturbed_params(nominal, rng, (N_POSES,))          # (n, 3, 6): own params per pose
    X = random_cube_poses(nominal, rng, N_POSES)              # (n, 3)
    return xi, X


def rel_err(fd, an):
    """Error relative to the size of each Jacobian row (entries can vanish, rows do not)."""
    return np.max(np.abs(fd - an) / np.linalg.norm(an, axis=-1, keepdims=True))


def test_dq_dxi_matches_central_differences(sample):
    xi, X = sample
    q, dq_dxi, _ = chain_jacobians(xi, X[:, None, :])
    assert q.shape == (N_POSES, 3) and dq_dxi.shape == (N_POSES, 3, 6)
    h = 1e-6                                                   # m for lengths, rad for angles
    fd = np.empty_like(dq_dxi)
    for k in range(6):
        dp = np.zeros(6)
        dp[k] = h
        fd[..., k] = (chain_inverse(xi + dp, X[:, None, :])
                      - chain_inverse(xi - dp, X[:, None, :])) / (2 * h)
    assert rel_err(fd, dq_dxi) < 1e-6


def test_dq_dX_matches_central_differences(sample):
    xi, X = sample
    _, _, dq_dX = chain_jacobians(xi, X[:, None, :])
    h = 1e-6
    fd = np.empty_like(dq_dX)
    for k in range(3):
        dX = np.zeros(3)
        dX[k] = h
        fd[..., k] = (chain_inverse(xi, (X + dX)[:, None, :])
                      - chain_inverse(xi, (X - dX)[:, None, :])) / (2 * h)
    assert rel_err(fd, dq_dX) < 1e-6


def test_model_jacobians_agree_with_chain_functions(nominal, sample):
    _, X = sample
    m = nominal.with_params(perturbed_params(nominal, np.random.default_rng(3)))
    q, dq_dxi, dq_dX = m.jacobians(X)
    assert (q.shape == (N_POSES, 3) and dq_dxi.shape == (N_POSES, 3, 6)
            and dq_dX.shape == (N_POSES, 3, 3))
    np.testing.assert_allclose(q, m.inverse(X), rtol=0, atol=1e-15)
    for j in range(3):
        qj, dj, dXj = chain_jacobians(m.params[j], X)
        np.testing.assert_array_equal(q[:, j], qj)
        np.testing.assert_array_equal(dq_dxi[:, j], dj)
        np.testing.assert_array_equal(dq_dX[:, j], dXj)


def test_nominal_is_identity_at_the_isotropic_point(nominal):
    X0 = nominal.base_to_camera(np.zeros(3))
    q, _, J_cam = nominal.jacobians(X0)
    np.testing.assert_allclose(q, 0.0, atol=1e-15)             # encoder zero there
    J_base = J_cam @ nominal.R_bc.T                            # dq/dX_base = dq/dX_cam R_bc^T
    np.testing.assert_allclose(J_base, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(nominal.R_bc.T @ nominal.R_bc, np.eye(3), atol=1e-15)
    assert np.linalg.det(nominal.R_bc) == pytest.approx(1.0)


def test_frames_round_trip(nominal):
    Xb = cube_grid(5, CUBE_LOW, CUBE_HIGH)
    np.testing.assert_allclose(nominal.camera_to_base(nominal.base_to_camera(Xb)), Xb,
                               rtol=0, atol=1e-15)


@pytest.mark.parametrize("perturb", [False, True])
def test_direct_model_inverts_the_inverse_model_over_the_cube(nominal, perturb):
    m = nominal
    if perturb:
        m = nominal.with_params(perturbed_params(nominal, np.random.default_rng(11)))
    X = m.base_to_camera(cube_grid(11, CUBE_LOW, CUBE_HIGH))
    X_back = m.direct(m.inverse(X))
    np.testing.assert_allclose(X_back, X, rtol=0, atol=1e-9)


def test_unreachable_pose_raises(nominal):
    far = nominal.base_to_camera(np.array([[0.0, 0.0, 0.0], [0.9, 0.9, 0.9]]))
    with pytest.raises(InfeasiblePoseError, match="pose"):
        nominal.inverse(far)
    with pytest.raises(InfeasiblePoseError, match="pose index"):
        chain_inverse(nominal.params[0], far)
    with pytest.raises(InfeasiblePoseError):
        nominal.direct(np.array([2.0, 2.0, 2.0]))              # beyond every leg's reach


@pytest.mark.parametrize("theta", [0.0, 1e-3, np.pi - 1e-3])
def test_actuator_along_optical_axis_is_refused(nominal, theta):
    p = nominal.params.copy()
    p[1, 5] = theta                                            # psi of chain y unidentifiable
    with pytest.raises(DegenerateParameterizationError, match="psi"):
        Orthoglide(p)
    with pytest.raises(DegenerateParameterizationError):
        nominal.with_params(p)


def test_cube_velocity_transmission_between_half_and_two(nominal):
    """Singular values of dq/dX_base over the prototype cube lie in [1/2, 2] and reach both."""
    Xb = cube_grid(11, CUBE_LOW, CUBE_HIGH)
    _, _, J_cam = nominal.jacobians(nominal.base_to_camera(Xb))
    sv = np.linalg.svd(J_cam @ nominal.R_bc.T, compute_uv=False)
    assert sv.min() >= 0.5 - 1e-2 and sv.max() <= 2.0 + 1e-2
    assert sv.min() == pytest.approx(0.5, abs=1e-2)
    assert sv.max() == pytest.approx(2.0, abs=1e-2)


def test_base_frame_is_nominal_for_nominal_and_follows_a_rigid_motion():
    """The identified base frame (what /tf_static carries after a run): the nominal transform
    for the nominal model, and exactly the motion of a robot moved rigidly in front of the
    camera (a rotation about its encoder-zero point and a shift)."""
    from orthocal_ros.model.kinematics import actuator_direction, angles_from_direction
    from orthocal_ros.vision.geometry import axis_angle
    nom = Orthoglide.nominal()
    c, R = nom.base_frame(nom)
    np.testing.assert_allclose(c, nom.camera_centre, atol=1e-12)
    np.testing.assert_allclose(R, nom.R_bc, atol=1e-12)
    Q = axis_angle([0.3, -0.5, 0.8], np.radians(1.5))      # camera frame
    shift = np.array([2e-3, -1e-3, 3e-3])
    z = nom.direct(np.zeros(3))
    moved = nom.params.copy()
    for j in range(3):
        moved[j, 1:4] = Q @ (nom.params[j, 1:4] - z) + z + shift
        u = actuator_direction(nom.params[j, 4], nom.params[j, 5])[0]
        moved[j, 4:6] = angles_from_direction(Q @ u)
    robot = nom.with_params(moved)
    c2, R2 = robot.base_frame(nom)
    np.testing.assert_allclose(R2, nom.R_bc @ Q.T, atol=1e-12)
    X_base = np.array([[0.05, -0.02, 0.01], [-0.08, 0.04, -0.06]])
    X_cam_robot = robot.direct(nom.inverse(nom.base_to_camera(X_base)))   # same joints
    np.testing.assert_allclose(X_cam_robot @ R2.T + c2, X_base, atol=1e-9)
    np.testing.assert_allclose(R2.T @ R2, np.eye(3), atol=1e-12)
