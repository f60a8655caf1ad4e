"""The Mechanism protocol: Jacobians of its implementations, a second mechanism through plan ->
simulated measurements -> identify without touching the core, and one rank rule for the
planner, the identifier and the online gate."""
import numpy as np
import pytest

from orthocal_ros.design import criteria
from orthocal_ros.model import rank
from orthocal_ros.noise.configurations import configuration_1, configuration_2
from orthocal_ros.errors import DegeneratePoseSetError, InfeasiblePoseError
from orthocal_ros.estimate.identify import (BatchIdentificationProblem, IdentificationProblem,
                                            solve, solve_batch)
from orthocal_ros.noise.measurement import CameraNoiseModel, EncoderNoiseModel
from orthocal_ros.model.mechanism import Mechanism, newton_direct, parameter_names
from orthocal_ros.model.orthoglide import Orthoglide, camera_rotation
from orthocal_ros.model.workspace import cube_grid
from orthocal_ros.design.planning import plan_poses
from orthocal_ros.model.scaling import extremal_scaling
from orthocal_ros.estimate.identifiability import identifiability, min_samples_online


class FixedAxisGlide:
    """A second mechanism family, defined here only: three prismatic-actuated legs whose actuator
    directions are known exactly (e.g. ground rails), so a chain has 4 parameters: the leg
    length L and the carriage point MB' (camera frame). q = R + sqrt(R^2 - S), R = u.(MB' - X),
    S = |MB' - X|^2 - L^2 (the leg joins X to MB' - q u)."""

    chain_names = ("a", "b", "c")
    param_names = ("L", "mb_x", "mb_y", "mb_z")
    n_params = 4
    joint_unit = "m"

    def __init__(self, params, u_cam, camera_centre, R_bc, home_base, workspace_box, reach):
        self.params = np.asarray(params, float).reshape(3, 4).copy()
        self.u_cam = np.asarray(u_cam, float)
        self.camera_centre, self.R_bc = np.asarray(camera_centre, float), np.asarray(R_bc, float)
        self.home_base, self.workspace_box, self.reach = home_base, workspace_box, reach

    @classmethod
    def from_geometry(cls, g):
        R_bc = camera_rotation(g["camera_centre"], g["look_at"])
        e = np.asarray(g["actuator_directions"], float)
        e = e / np.linalg.norm(e, axis=1, keepdims=True)
        A0 = np.asarray(g["carriage_points"], float)
        P_cam = (A0 - g["camera_centre"]) @ R_bc
        params = np.column_stack([np.full(3, g["leg_length"]), P_cam])
        return cls(params, -e @ R_bc, g["camera_centre"], R_bc, np.asarray(g["home"], float),
                   tuple(g["workspace_box"]), g["leg_length"])

    def with_params(self, params):
        return FixedAxisGlide(params, self.u_cam, self.camera_centre, self.R_bc, self.home_base,
                              self.workspace_box, self.reach)

    def base_to_camera(self, X_base):
        return (np.asarray(X_base, float) - self.camera_centre) @ self.R_bc

    def camera_to_base(self, X_cam):
        return np.asarray(X_cam, float) @ self.R_bc.T + self.camera_centre

    def _chain(self, u, xi, X):
        xi, X = np.asarray(xi, float), np.asarray(X, float)
        L, d = xi[..., 0], xi[..., 1:4] - X
        R = np.einsum("...k,...k->...", np.broadcast_to(u, d.shape), d)
        with np.errstate(invalid="ignore", divide="ignore"):
            root = np.sqrt(R ** 2 - np.einsum("...k,...k->...", d, d) + L ** 2)
            q = R + root
            leg = d - q[..., None] * u
            dq_dxi = np.concatenate([(L / root)[..., None], -leg / root[..., None]], axis=-1)
            dq_dX = leg / root[..., None]
        return q, dq_dxi, dq_dX

    def chain_jacobians(self, chain, xi, X_cam):
        return self._chain(self.u_cam[chain], xi, X_cam)

    def rounding_scale(self, chain, xi):
        xi = np.asarray(xi, float)
        return np.abs(xi[..., 0]) + np.linalg.norm(xi[..., 1:4], axis=-1)

    def jacobians(self, X_cam, chains=None):
        ch = list(range(3) if chains is None else chains)
        return self._chain(self.u_cam[ch], self.params[ch], np.asarray(X_cam, float)[..., None, :])

    def inverse(self, X_cam, chains=None):
        q = self.jacobians(X_cam, chains)[0]
        if not np.all(np.isfinite(q)):
            raise InfeasiblePoseError("a pose is out of the legs' reach")
        return q

    def leg_cosines(self, X_cam):
        _, _, dq_dX = self.jacobians(X_cam)
        return 1.0 / np.linalg.norm(dq_dX, axis=-1)

    def direct(self, q, X0_cam=None):
        return newton_direct(self, q, X0_cam)

    def base_frame(self, nominal):
        """The rails are known exactly: the base frame is the fixed transform."""
        return self.camera_centre, self.R_bc


# A geometry as data (what a YAML file would hold): tilted rails, longer legs, another camera.
GLIDE = {"leg_length": 0.40,
         "actuator_directions": [[1.0, 0.1, 0.0], [0.0, 1.0, 0.15], [0.1, 0.0, 1.0]],
         "carriage_points": [[0.40, 0.04, 0.0], [0.0, 0.40, 0.06], [0.04, 0.0, 0.40]],
         "camera_centre": [0.45, -0.35, 0.50], "look_at": [-0.02, -0.02, -0.02],
         "home": [0.0, 0.0, 0.0], "workspace_box": (-0.10, 0.06)}
ORTHO_OTHER = {"leg_length": 0.25, "camera_centre": [0.25, -0.32, 0.38],
               "workspace_box": (-0.09, 0.05)}


def mechanisms():
    return {"orthoglide": Orthoglide.nominal(),
            "orthoglide, other geometry": Orthoglide.from_geometry(ORTHO_OTHER),
            "fixed-axis glide": FixedAxisGlide.from_geometry(GLIDE)}


@pytest.fixture(scope="module", params=list(mechanisms()))
def mech(request):
    return mechanisms()[request.param]


def perturbed(m, seed, length=2e-3, angle=np.radians(1.0)):
    rng = np.random.default_rng(seed)
    sig = np.array([length if n in ("L", "mb_x", "mb_y", "mb_z") else angle
                    for n in m.param_names])
    return m.with_params(m.params + rng.standard_normal(m.params.shape) * sig)


def test_implementations_follow_the_protocol(mech):
    assert isinstance(mech, Mechanism)
    assert mech.params.shape == (len(mech.chain_names), mech.n_params)
    assert len(parameter_names(mech)) == mech.params.size
    X = mech.base_to_camera(cube_grid(3, *mech.workspace_box))
    np.testing.assert_allclose(mech.camera_to_base(X), cube_grid(3, *mech.workspace_box),
                               atol=1e-15)


def test_the_nominal_base_frame_is_the_mechanisms_own_transform(mech):
    """Mechanism.base_frame (what /tf_static carries): the nominal model puts the base frame
    where its fixed transform says."""
    c, R = mech.base_frame(mech)
    np.testing.assert_allclose(c, mech.camera_centre, atol=1e-9)
    np.testing.assert_allclose(R, mech.R_bc, atol=1e-9)


def test_protocol_jacobians_match_central_differences(mech):
    m = perturbed(mech, 1)
    X = m.base_to_camera(np.random.default_rng(2).uniform(*m.workspace_box, (50, 3)))
    q, dq_dxi, dq_dX = m.jacobians(X)
    h = 1e-6
    for j in range(len(m.chain_names)):
        qj, dj, dXj = m.chain_jacobians(j, m.params[j], X)
        np.testing.assert_array_equal(qj, q[:, j])
        fd = np.stack([(m.chain_jacobians(j, m.params[j] + h * e, X)[0]
                        - m.chain_jacobians(j, m.params[j] - h * e, X)[0]) / (2 * h)
                       for e in np.eye(m.n_params)], -1)
        assert np.max(np.abs(fd - dj)) < 1e-6 * np.max(np.abs(dj))
        fdX = np.stack([(m.inverse(X + h * e)[:, j] - m.inverse(X - h * e)[:, j]) / (2 * h)
                        for e in np.eye(3)], -1)
        assert np.max(np.abs(fdX - dq_dX[:, j])) < 1e-6 * np.max(np.abs(dq_dX[:, j]))


def test_direct_model_inverts_the_inverse_model(mech):
    m = perturbed(mech, 3)
    X = m.base_to_camera(np.random.default_rng(4).uniform(*m.workspace_box, (20, 3)))
    np.testing.assert_allclose(m.direct(m.inverse(X), X0_cam=X + 1e-3), X, atol=1e-10)


def test_orthoglide_nominal_is_its_geometry_as_data():
    a, b = Orthoglide.nominal(), Orthoglide.from_geometry({})
    np.testing.assert_array_equal(a.params, b.params)
    np.testing.assert_array_equal(a.R_bc, b.R_bc)


@pytest.mark.parametrize("noisy", [False, True])
def test_a_mechanism_goes_through_plan_measure_identify(mech, noisy):
    """Planning (pose_data -> DETMAX) over the mechanism's candidates, measurements of a
    perturbed robot, identification: nothing in the core knows which mechanism it is."""
    cand = cube_grid(7, *mech.workspace_box)
    cam = mech.base_to_camera(cand)
    d = np.linalg.norm(cam, axis=1)
    cnoise = CameraNoiseModel.through(d.min(), 0.05e-3, d.max(), 0.08e-3)
    enoise = EncoderNoiseModel()
    chains = tuple(range(len(mech.chain_names)))
    s = extremal_scaling(mech, cam, chains)
    n = 3 * mech.n_params
    X_base, idx, rep = plan_poses(mech, cand, cnoise, enoise, chains, n, "C3", scaling=s,
                                  restarts=2, seed=0, rounds=0)
    assert X_base.shape == (n, 3) and np.isfinite(rep["C3"]) and len(set(idx)) == n

    truth = perturbed(mech, 5)
    X_true = truth.base_to_camera(X_base)
    q_true = truth.inverse(X_true)
    rng = np.random.default_rng(6)
    X_meas = cnoise.sample(X_true, rng) if noisy else X_true
    q_meas = enoise.sample(q_true, rng) if noisy else q_true
    assert identifiability(mech, X_meas, chains, s) is None
    res = solve(IdentificationProblem(mech, X_meas, q_meas, scaling=s))
    assert res.success and res.params.shape == mech.params.shape
    err = (res.params - truth.params) * s
    if noisy:   # within 5 reported standard deviations, and better than the a-priori model
        assert np.all(np.abs(res.params - truth.params) <= 5 * res.std)
        assert np.linalg.norm(err) < 0.5 * np.linalg.norm((mech.params - truth.params) * s)
    else:
        assert np.max(np.abs(err)) < 1e-9
    out = solve_batch(BatchIdentificationProblem(mech, X_meas, q_meas[:, 1][None], s[1], 1))
    np.testing.assert_allclose(out.params[0] * s[1], res.params[1] * s[1], atol=1e-12)
    d = res.to_dict()
    assert list(d["parameters"]) == list(mech.chain_names)
    assert d["parameter_order"] == list(mech.param_names)


def test_parameter_count_comes_from_the_mechanism(mech):
    p = mech.n_params
    X = mech.base_to_camera(cube_grid(4, *mech.workspace_box))
    assert f"at least {min_samples_online(p)}" in identifiability(mech, X[:p], (0,))
    with pytest.raises(DegeneratePoseSetError, match=f"at least {p} poses"):
        solve(IdentificationProblem(mech, X[:p - 1], mech.inverse(X[:p - 1]), chains=(0,)))
    data = criteria.pose_data(mech, cube_grid(4, *mech.workspace_box), CameraNoiseModel(1e-4, 0),
                              EncoderNoiseModel(), (0,))
    assert data.n_params == p
    with pytest.raises(DegeneratePoseSetError, match=f"at least {p}"):
        criteria.report(data, np.arange(p - 1))


# --------------------------------------------------------------------------- one rank rule
def _shrunk(cfg, chains, target, n=12):
    """A spread n-pose set shrunk towards its first pose until lam_min / lam_max (of the union
    of the chains' scaled Gram blocks) is `target`: (X_base, scaling)."""
    from orthocal_ros.design.spread import spread_poses
    s = extremal_scaling(cfg.model, cfg.candidates_cam, chains)
    base = cfg.candidates_base[spread_poses(cfg.candidates_base, n)]

    def ratio(t):
        X = base[0] + t * (base - base[0])
        _, dq, _ = cfg.model.jacobians(cfg.model.base_to_camera(X), chains)
        lam = rank.gram_spectrum(np.swapaxes(rank.scaled_rows(dq, s), 0, 1))
        return lam[:, 0].min() / lam[:, -1].max()

    lo, hi = np.log(1e-4), 0.0                  # ratio grows with t
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if ratio(np.exp(mid)) < target else (lo, mid)
    t = np.exp(hi)
    return base[0] + t * (base - base[0]), s


@pytest.mark.parametrize("config,chains", [(1, (0,)), (1, (0, 1, 2)), (2, (2,))])
@pytest.mark.parametrize("factor", [0.3, 3.0])
def test_planner_identifier_and_gate_agree_around_the_threshold(config, chains, factor):
    cfg = configuration_1() if config == 1 else configuration_2(spacing=0.05)
    X_base, s = _shrunk(cfg, chains, factor * rank.RANK_TOL)
    data = criteria.pose_data(cfg.model, X_base, cfg.camera_noise, cfg.encoder_noise, chains, s)
    planner = np.isfinite(criteria.evaluate(data, np.arange(len(X_base)), "C1"))
    X = cfg.model.base_to_camera(X_base)
    gate = identifiability(cfg.model, X, chains, s) is None
    try:
        solve(IdentificationProblem(cfg.model, X, cfg.model.inverse(X), chains=chains, scaling=s),
              raise_on_failure=False)
        identifier = True
    except DegeneratePoseSetError:
        identifier = False
    assert planner == gate == identifier == (factor > 1)
