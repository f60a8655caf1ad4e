"""The rotary Delta (model/delta.py): Jacobians vs central differences, the working assembly,
direct model, singularity margins, joint limits, the rank rule's verdict on its parameters and
identification of a perturbed Delta through the core."""
import numpy as np
import pytest

from orthocal_ros.errors import InfeasiblePoseError
from orthocal_ros.estimate.identify import IdentificationProblem, solve
from orthocal_ros.model import load_mechanism, rank
from orthocal_ros.model.delta_kinematics import (axis_frame, chain_inverse_unchecked,
                                                chain_vectors, wrap)
from orthocal_ros.model.workspace import cube_grid
from orthocal_ros.model.scaling import extremal_scaling

N_POSES = 300
SIGMA = np.array([1e-3, 1e-3, 1e-3, 1e-3, 1e-3, 1e-2, 1e-2, 1e-2])   # m, m, ..., rad


@pytest.fixture(scope="module")
def delta():
    return load_mechanism("delta")


def perturbed(m, seed):
    rng = np.random.default_rng(seed)
    return m.with_params(m.params + rng.standard_normal(m.params.shape) * SIGMA)


def box_poses(m, rng, n):
    return m.base_to_camera(rng.uniform(*m.workspace_box, (n, 3)))


def rel_err(fd, an):
    """Error relative to the size of each Jacobian row (entries can vanish, rows do not)."""
    return np.max(np.abs(fd - an) / np.linalg.norm(an, axis=-1, keepdims=True))


def test_jacobians_match_central_differences(delta):
    """Every parameter and dq/dX, 300 points, each with its own perturbed parameter set:
    central differences (h = 1e-6) agree to 1e-6 of the row norm."""
    rng = np.random.default_rng(7)
    xi = delta.params + rng.standard_normal((N_POSES, 3, 8)) * SIGMA
    X = box_poses(delta, rng, N_POSES)[:, None, :]
    q, dq_dxi, dq_dX = delta.chain_jacobians(0, xi, X)
    assert q.shape == (N_POSES, 3) and dq_dxi.shape == (N_POSES, 3, 8)
    h = 1e-6
    fd = np.stack([(chain_inverse_unchecked(xi + h * e, X)[0]
                    - chain_inverse_unchecked(xi - h * e, X)[0]) / (2 * h)
                   for e in np.eye(8)], -1)
    assert rel_err(fd, dq_dxi) < 1e-6
    fdX = np.stack([(chain_inverse_unchecked(xi, X + h * e)[0]
                     - chain_inverse_unchecked(xi, X - h * e)[0]) / (2 * h)
                    for e in np.eye(3)], -1)
    assert rel_err(fdX, dq_dX) < 1e-6
    qm, dm, dXm = delta.jacobians(X[:, 0])
    np.testing.assert_array_equal(qm, delta.inverse(X[:, 0]))
    assert dm.shape == (N_POSES, 3, 8) and dXm.shape == (N_POSES, 3, 3)


def test_the_trigonometry_free_solution_is_the_textbook_one(delta):
    """q from cos/sin phi in closed form (delta_kinematics._solve) equals the module
    docstring's phi = atan2(v2, v1) - acos(G / rho) minus q0 to 1e-12 rad, perturbed
    parameters, 300 box points."""
    rng = np.random.default_rng(11)
    xi = delta.params + rng.standard_normal((N_POSES, 3, 8)) * SIGMA
    X = box_poses(delta, rng, N_POSES)[:, None, :]
    _, e1, e2 = axis_frame(xi[..., 5], xi[..., 6])
    v = X - xi[..., 2:5]
    v1, v2 = np.sum(e1 * v, -1), np.sum(e2 * v, -1)
    La, Lb = xi[..., 0], xi[..., 1]
    G = (np.sum(v * v, -1) + La ** 2 - Lb ** 2) / (2 * La)
    ref = wrap(np.arctan2(v2, v1) - np.arccos(G / np.hypot(v1, v2)) - xi[..., 7])
    q, _ = chain_inverse_unchecked(xi, X)
    np.testing.assert_allclose(q, ref, rtol=0, atol=1e-12)


def test_the_working_assembly_is_elbow_out(delta):
    """The arm points away from the axis of symmetry (its radial component is positive)."""
    P = cube_grid(5, *delta.workspace_box)
    a, _, _, _ = chain_vectors(delta.params, delta.base_to_camera(P)[:, None, :])
    a_base = a @ delta.R_bc.T
    for j, al in enumerate(np.radians([0.0, 120.0, 240.0])):
        assert np.all(a_base[:, j] @ np.array([np.cos(al), np.sin(al), 0.0]) > 0.3)


def test_home_and_encoder_zero(delta):
    q = delta.inverse(delta.base_to_camera(delta.home_base))
    np.testing.assert_allclose(q, q[0], atol=1e-12)           # symmetric home
    np.testing.assert_allclose(np.degrees(q[0]), 18.0, atol=0.1)


def test_direct_model_round_trip(delta):
    m = perturbed(delta, 3)
    X = box_poses(m, np.random.default_rng(4), 50)
    np.testing.assert_allclose(m.direct(m.inverse(X)), X, atol=1e-10)
    np.testing.assert_allclose(m.inverse(m.direct(m.inverse(X))), m.inverse(X), atol=1e-10)


def test_unreachable_pose_names_the_chain(delta):
    far = delta.base_to_camera(np.array([0.40, 0.0, 0.0]))
    with pytest.raises(InfeasiblePoseError, match="chain arm_"):
        delta.inverse(far)
    assert not delta.reachable(far)
    assert np.all(np.isnan(delta.leg_cosines(far)) | (delta.leg_cosines(far) <= 1))


def test_serial_margin_is_the_inverse_transmission(delta):
    """leg_cosines = 1 / (La |dq_j/dX|) in [0, 1], and falls to 0 towards the boundary."""
    X = box_poses(delta, np.random.default_rng(5), 100)
    _, _, dq_dX = delta.jacobians(X)
    m = delta.leg_cosines(X)
    np.testing.assert_allclose(m, 1 / (delta.params[:, 0] * np.linalg.norm(dq_dX, axis=-1)),
                               rtol=1e-12)
    assert np.all((m > 0.7) & (m <= 1))
    # along a ray out of the box, chains arm_2, arm_3 run to their reach limit: the margin vanishes
    t = np.linspace(0.0, 0.5, 2001)
    ray = delta.base_to_camera(t[:, None] * np.array([1.0, 0.0, -0.6]))
    mr = delta.leg_cosines(ray)
    last = np.flatnonzero(np.all(np.isfinite(mr), axis=1))[-1]
    assert np.min(mr[last]) < 0.05 < np.min(mr[0])


def test_joint_limits(delta):
    """reachable(): the prototype's box is inside the limits; a point that only breaks the
    actuator range, and one that only breaks the skew limit, are refused."""
    X = delta.base_to_camera(cube_grid(7, *delta.workspace_box))
    assert np.all(delta.reachable(X))
    low = delta.base_to_camera(np.array([0.0, 0.0, -0.08]))       # arms 53 deg down
    short = delta.with_params(delta.params)
    short.actuator_range = (np.radians(-40.0), np.radians(50.0))
    assert np.all(delta.inverse(low) > short.actuator_range[1])
    assert delta.reachable(low) and not short.reachable(low)
    tight = delta.with_params(delta.params)
    tight.max_skew = np.radians(5.0)
    side = delta.base_to_camera(np.array([0.0, 0.06, 0.0]))
    assert delta.reachable(side) and not tight.reachable(side)
    skew, elbow = delta.passive_angles(side)
    assert np.max(skew) > np.radians(5.0) and np.all(elbow > delta.elbow_range[0])


def test_rank_rule_full_rank_on_a_reachable_grid(delta):
    """The rank rule (rank.py) on the scaled identification Jacobian of each chain over a
    reachable 5^3 grid: rank 8 = n_params for every chain."""
    X = delta.base_to_camera(cube_grid(5, *delta.workspace_box))
    assert np.all(delta.reachable(X))
    s = extremal_scaling(delta, X)
    _, dq, _ = delta.jacobians(X)
    rows = rank.scaled_rows(dq, s)                                   # (N, 3, 8)
    assert rank.deficient_chains(rows) == []
    lam = rank.gram_spectrum(np.swapaxes(rows, 0, 1))
    assert np.all(lam[:, 0] / lam[:, -1] > 1e4 * rank.RANK_TOL)
    for j in range(3):
        assert np.linalg.matrix_rank(rows[:, j], tol=rank.RANK_RCOND * np.linalg.norm(
            rows[:, j], 2)) == delta.n_params


def test_base_joint_and_platform_offset_separately_are_rank_deficient(delta):
    """A and p enter only through D = A - p: with both (11 parameters) the rank stays 8."""
    X = delta.base_to_camera(cube_grid(5, *delta.workspace_box))
    _, dq, _ = delta.jacobians(X)
    dD = dq[..., 2:5]
    redundant = np.concatenate([dq[..., :2], dD, -dD, dq[..., 5:]], axis=-1)   # A, then p
    s = np.nanmax(np.abs(redundant), axis=0)
    rows = rank.scaled_rows(redundant, s)
    assert rank.deficient_chains(rows) == [0, 1, 2]
    for j in range(3):
        sv = np.linalg.svd(rows[:, j], compute_uv=False)
        assert np.sum(sv > rank.RANK_RCOND * sv[0]) == 8


def test_identification_recovers_a_perturbed_delta(delta):
    """Noise-free measurements of a perturbed Delta on 40 box points: solve() recovers its
    parameters from the nominal start (scaled error below 1e-9)."""
    cand = delta.base_to_camera(cube_grid(7, *delta.workspace_box))
    s = extremal_scaling(delta, cand)
    X = cand[np.random.default_rng(8).choice(len(cand), 40, replace=False)]
    truth = perturbed(delta, 9)
    res = solve(IdentificationProblem(delta, X, truth.inverse(X), scaling=s))
    assert res.success
    assert np.max(np.abs((res.params - truth.params) * s)) < 1e-9
