"""Identification (eq. 1-2 by Levenberg-Marquardt): recovery, covariance, batch = single, errors."""
import numpy as np
import pytest
import yaml
from scipy import stats
from scipy.optimize import least_squares

from orthocal_ros.noise.configurations import configuration_1
from orthocal_ros.errors import (DegeneratePoseSetError, IdentificationError, InfeasiblePoseError,
                                 InvalidInputError)
from orthocal_ros.estimate.identify import (BatchIdentificationProblem, IdentificationProblem,
                                            default_scaling, solve, solve_batch)
from orthocal_ros.estimate.lm import STATUS_MAXITER, STATUS_MESSAGES, TOL
from orthocal_ros.estimate.result import IdentificationResult
from orthocal_ros.model.orthoglide import CUBE_HIGH, CUBE_LOW
from orthocal_ros.model import CHAIN_PARAMS, CHAINS, Orthoglide, chain_jacobians, cube_grid
from orthocal_ros.model.scaling import extremal_scaling


def perturbation(rng, length=1e-3, angle=np.radians(0.5)):
    d = rng.standard_normal((3, 6))
    d[:, :4] *= length
    d[:, 4:] *= angle
    return d


@pytest.fixture(scope="module")
def nominal():
    return Orthoglide.nominal()


@pytest.fixture(scope="module")
def truth(nominal):
    return nominal.with_params(nominal.params + perturbation(np.random.default_rng(42)))


@pytest.fixture(scope="module")
def s(nominal):
    return default_scaling(nominal)                            # (3, 6)


@pytest.fixture(scope="module")
def grid_cam(nominal):
    return nominal.base_to_camera(cube_grid(11, CUBE_LOW, CUBE_HIGH))


def pose_subset(grid_cam, n, seed):
    return grid_cam[np.random.default_rng(seed).choice(len(grid_cam), n, replace=False)]


# --------------------------------------------------------------------------- noise-free recovery
@pytest.mark.parametrize("chains", [(0,), (1,), (2,), (0, 1, 2)])
@pytest.mark.parametrize("n_poses", [7, 27])
def test_noise_free_data_recover_the_true_parameters(nominal, truth, s, grid_cam, chains, n_poses):
    X = pose_subset(grid_cam, n_poses, seed=n_poses)
    q = truth.inverse(X)
    res = solve(IdentificationProblem(nominal, X, q, chains=chains))
    assert res.success and res.chains == chains
    assert res.status > 0 and np.all(res.chain_status > 0)
    assert all(m.startswith(STATUS_MESSAGES[st]) for m, st in zip(res.messages, res.chain_status))
    err_eta = (res.params - truth.params)[list(chains)] * s[list(chains)]
    assert np.max(np.abs(err_eta)) < 1e-9                      # scaled units (m of joint effect)
    assert np.all(res.rms < 1e-12)
    others = [j for j in range(3) if j not in chains]          # untouched chains keep the model's
    np.testing.assert_array_equal(res.params[others], nominal.params[others])


def test_six_poses_fit_exactly_and_covariance_is_undefined(nominal, truth, s, grid_cam):
    X = pose_subset(grid_cam, 6, seed=3)
    res = solve(IdentificationProblem(nominal, X, truth.inverse(X), chains=(0,)))
    assert np.max(np.abs((res.params[0] - truth.params[0]) * s[0])) < 1e-9
    assert (np.isnan(res.sigma2[0]) and np.all(np.isnan(res.covariance))
            and np.all(np.isnan(res.std)))
    assert "undefined" in res.messages[0]


# --------------------------------------------------------------------------- covariance
def encoder_noise_runs(nominal, truth, X, sigma, n_runs, seed):
    """Identify all chains n_runs times from i.i.d. Gaussian joint noise; yield (result, q)."""
    rng = np.random.default_rng(seed)
    q_true = truth.inverse(X)
    for _ in range(n_runs):
        q = q_true + sigma * rng.standard_normal(q_true.shape)
        yield solve(IdentificationProblem(nominal, X, q)), q


def test_parameter_errors_follow_the_predicted_covariance(nominal, truth, grid_cam):
    """Linear-Gaussian theory: T^2 = d^T C_hat^-1 d with d = xi_hat - xi_true and
    C_hat = sigma_hat^2 (J^T J)^-1 gives T^2 / p ~ F(p, m - p), and z = d_k / std_k ~ t(m - p).
    Checked over 600 seeded identifications (200 runs x 3 chains), not one lucky run."""
    m, p, sigma = 20, 6, 2e-5
    X = pose_subset(grid_cam, m, seed=5)
    t2, z, s2 = [], [], []
    for res, _ in encoder_noise_runs(nominal, truth, X, sigma, 200, seed=9):
        for k in range(3):
            d = res.params[k] - truth.params[k]
            t2.append(d @ np.linalg.solve(res.covariance[k], d))
            z.append(d / res.std[k])
            s2.append(res.sigma2[k])
    t2, z, s2 = np.array(t2), np.concatenate(z), np.array(s2)
    assert stats.kstest(t2 / p, stats.f(p, m - p).cdf).pvalue > 1e-3
    # sigma_hat^2 is unbiased: (m - p) sigma_hat^2 / sigma^2 ~ chi^2(m - p)
    assert stats.kstest((m - p) * s2 / sigma ** 2, stats.chi2(m - p).cdf).pvalue > 1e-3
    # 95 % two-sided t intervals cover 95 % of the parameters (binomial, 4 sigma)
    cover = np.mean(np.abs(z) <= stats.t(m - p).ppf(0.975))
    assert abs(cover - 0.95) < 4 * np.sqrt(0.95 * 0.05 / z.size)


def test_covariance_against_an_independent_computation(nominal, truth, grid_cam):
    """sigma^2 = eps^T eps / (m - p) and C = sigma^2 (J^T J)^-1 with J by central differences."""
    X = pose_subset(grid_cam, 15, seed=21)
    res, q = next(encoder_noise_runs(nominal, truth, X, 3e-5, 1, seed=4))
    fitted = nominal.with_params(res.params)
    eps = q - fitted.inverse(X)                                # eq. 1, independently
    np.testing.assert_allclose(res.residuals, eps, rtol=0, atol=1e-15)
    for k in range(3):
        sigma2 = np.sum(eps[:, k] ** 2) / (15 - 6)
        assert res.sigma2[k] == pytest.approx(sigma2, rel=1e-12)
        assert res.rms[k] == pytest.approx(np.sqrt(np.mean(eps[:, k] ** 2)), rel=1e-12)
        J = np.empty((15, 6))
        for i in range(6):
            h = np.zeros((3, 6))
            h[k, i] = 1e-6
            J[:, i] = (nominal.with_params(res.params + h).inverse(X)[:, k]
                       - nominal.with_params(res.params - h).inverse(X)[:, k]) / 2e-6
        cov = sigma2 * np.linalg.inv(J.T @ J)
        np.testing.assert_allclose(res.covariance[k], cov, rtol=1e-5, atol=0)
        np.testing.assert_allclose(res.std[k], np.sqrt(np.diag(cov)), rtol=1e-5)
        Js = J / res.scaling[k]                                # scaled J of eq. 6 (sign aside)
        assert res.cond[k] == pytest.approx(np.linalg.cond(Js), rel=1e-6)


# --------------------------------------------------------------------------- independent solvers
def test_agrees_with_scipy_least_squares(nominal, truth, s, grid_cam):
    cfg = configuration_1()
    rng = np.random.default_rng(8)
    X_true = pose_subset(grid_cam, 12, seed=8)
    q = cfg.encoder_noise.sample(truth.inverse(X_true), rng)
    X = cfg.camera_noise.sample(X_true, rng)
    res = solve(IdentificationProblem(nominal, X, q))
    for j in range(3):
        def fun(eta):
            return q[:, j] - chain_jacobians(eta / s[j], X)[0]

        def jac(eta):
            return -chain_jacobians(eta / s[j], X)[1] / s[j]
        ref = least_squares(fun, nominal.params[j] * s[j], jac=jac, method="lm",
                            xtol=1e-15, ftol=1e-15, gtol=1e-15)
        # MINPACK accepts or refuses a step by comparing chi^2 values, so it places the
        # minimum only within the region where chi^2 computed in double is flat: r_i = q_i - f_i
        # carries a rounding error ~eps |q_i|, so chi^2 one of ~2 eps sum |r_i| |q_i| (its
        # noise floor), and chi^2(eta* + d) - chi^2(eta*) = d^T J^T J d. Two points within
        # 2 floors differ by at most sqrt(2 floor (J^T J)^-1_kk) in component k (~1e-9 here);
        # where inside it MINPACK stops depends on scipy's version (1.2e-10 from identify's
        # result with 1.11, 4e-11 with 1.17). identify's own stop (relative step <= TOL, linear
        # rate ~0.1 here) adds less than TOL ||eta||.
        eta = res.params[j] * s[j]
        r, J = fun(eta), jac(eta)
        floor = 2 * np.finfo(float).eps * np.sum(np.abs(r) * np.abs(q[:, j]))
        bound = np.sqrt(2 * floor * np.diag(np.linalg.inv(J.T @ J))) + TOL * np.linalg.norm(eta)
        assert np.all(np.abs(eta - ref.x) <= bound), (np.abs(eta - ref.x), bound)


def test_batch_equals_single_identifications(nominal, truth, s, grid_cam):
    cfg = configuration_1()
    rng = np.random.default_rng(17)
    X_true = pose_subset(grid_cam, 7, seed=17)
    B, j = 25, 2
    X = cfg.camera_noise.sample(np.broadcast_to(X_true, (B, 7, 3)), rng)
    q = cfg.encoder_noise.sample(np.broadcast_to(truth.inverse(X_true), (B, 7, 3)), rng)
    out = solve_batch(BatchIdentificationProblem(nominal, X, q[..., j], s[j], j))
    params, converged, iterations = out.params, out.success, out.iterations
    assert params.shape == (B, 6) and converged.all()
    for b in range(B):
        single = solve(IdentificationProblem(nominal, X[b], q[b], chains=(j,), scaling=s[j]))
        np.testing.assert_allclose(params[b] * s[j], single.params[j] * s[j], rtol=0, atol=1e-12)
        assert iterations[b] == single.iterations[0]


def test_batch_accepts_shared_poses_and_per_sample_starts(nominal, truth, s, grid_cam):
    X = pose_subset(grid_cam, 9, seed=2)
    q = np.repeat(truth.inverse(X)[None, :, 1], 4, axis=0)
    xi0 = nominal.params[1] + np.random.default_rng(0).normal(0, 1e-4, (4, 6))
    out = solve_batch(BatchIdentificationProblem(nominal, X, q, s[1], 1, x0=xi0))
    assert np.max(np.abs((out.params - truth.params[1]) * s[1])) < 1e-9


# --------------------------------------------------------------------------- conventions, output
def test_default_scaling_is_configuration_1_extremal_scaling_and_cached(nominal):
    cfg = configuration_1()
    expected = extremal_scaling(nominal, cfg.candidates_cam)
    np.testing.assert_array_equal(default_scaling(nominal), expected)
    a = default_scaling(nominal)
    a[:] = -1.0                                                # a copy: the cache is not touched
    np.testing.assert_array_equal(default_scaling(nominal), expected)


def test_scaling_and_joint_conventions(nominal, truth, s, grid_cam):
    X = pose_subset(grid_cam, 10, seed=6)
    q = truth.inverse(X)
    a = solve(IdentificationProblem(nominal, X, q, chains=(2, 0)))
    b = solve(IdentificationProblem(nominal, X, q[:, [2, 0]], chains=(2, 0), scaling=s[[2, 0]]))
    # (3, 6) by chain when c < 3
    c = solve(IdentificationProblem(nominal, X, q, chains=(2, 0), scaling=s))
    for r in (b, c):
        np.testing.assert_allclose(r.params, a.params, rtol=0, atol=1e-15)
        np.testing.assert_array_equal(r.scaling, s[[2, 0]])
    assert a.residuals.shape == (10, 2) and a.covariance.shape == (2, 6, 6)


def test_to_dict_is_plain_yaml_with_named_si_parameters(nominal, truth, grid_cam):
    X = pose_subset(grid_cam, 9, seed=1)
    q = truth.inverse(X) + np.random.default_rng(1).normal(0, 1e-5, (9, 3))
    res = solve(IdentificationProblem(nominal, X, q, chains=(0, 2)))
    assert isinstance(res, IdentificationResult)
    d = yaml.safe_load(yaml.safe_dump(res.to_dict()))
    assert d["units"] == {"length": "m", "angle": "rad", "joint": "m"}
    assert d["identified_chains"] == ["x_axis", "z_axis"] and d["n_poses"] == 9
    assert set(d["parameters"]) == set(CHAINS) and set(d["chains"]) == {"x_axis", "z_axis"}
    for j, name in enumerate(CHAINS):
        assert [d["parameters"][name][p] for p in CHAIN_PARAMS] == pytest.approx(res.params[j])
    z = d["chains"]["z_axis"]
    assert z["std"]["L"] == pytest.approx(res.std[1, 0])
    assert np.array(z["covariance"]) == pytest.approx(res.covariance[1])
    assert len(z["residuals_m"]) == 9 and z["converged"] is True
    assert d["parameter_names"][:2] == ["x_axis.L", "x_axis.mb_x"]


def test_inputs_are_not_modified(nominal, truth, grid_cam):
    X = pose_subset(grid_cam, 8, seed=4)
    q = truth.inverse(X)
    params_before = nominal.params.copy()
    X_before, q_before = X.copy(), q.copy()
    for a in (X, q):
        a.setflags(write=False)                                # any write would raise
    solve(IdentificationProblem(nominal, X, q))
    solve_batch(BatchIdentificationProblem(nominal, X[None], q[None, :, 0],
                                           default_scaling(nominal)[0], 0))
    np.testing.assert_array_equal(X, X_before)
    np.testing.assert_array_equal(q, q_before)
    np.testing.assert_array_equal(nominal.params, params_before)


# --------------------------------------------------------------------------- refusals
def test_too_few_poses(nominal, truth, s, grid_cam):
    X = pose_subset(grid_cam, 5, seed=0)
    with pytest.raises(DegeneratePoseSetError, match="at least 6"):
        solve(IdentificationProblem(nominal, X, truth.inverse(X)))
    with pytest.raises(DegeneratePoseSetError, match="at least 6"):
        solve_batch(BatchIdentificationProblem(nominal, X[None], truth.inverse(X)[None, :, 0],
                                               s[0], 0))


@pytest.mark.parametrize("kind", ["repeated", "line"])
def test_rank_deficient_pose_set(nominal, truth, kind):
    g = cube_grid(5, CUBE_LOW, CUBE_HIGH)
    if kind == "repeated":
        Xb = np.repeat(g[[7, 30]], 4, axis=0)                  # two distinct poses, 8 samples
    else:
        Xb = g[np.isclose(g[:, 1], g[0, 1]) & np.isclose(g[:, 2], g[0, 2])]   # a line along x
        Xb = np.concatenate([Xb, Xb + 1e-3])
    X = nominal.base_to_camera(Xb)
    with pytest.raises(DegeneratePoseSetError, match="rank deficient"):
        solve(IdentificationProblem(nominal, X, truth.inverse(X), chains=(0,)))


@pytest.mark.parametrize("what", ["X_cam", "q", "x0", "scaling"])
def test_non_finite_input(nominal, truth, s, grid_cam, what):
    X = pose_subset(grid_cam, 8, seed=0)
    args = dict(X_cam=X.copy(), q=truth.inverse(X), x0=nominal.params.copy(), scaling=s.copy())
    args[what][0, 0] = np.inf if what == "q" else np.nan
    with pytest.raises(InvalidInputError, match="non-finite"):
        solve(IdentificationProblem(nominal, **args))
    with pytest.raises(InvalidInputError, match="non-finite"):
        solve_batch(BatchIdentificationProblem(nominal, args["X_cam"][None], args["q"][None, :, 0],
                                               args["scaling"][0], 0, x0=args["x0"][0]))


def test_bad_shapes_and_scaling(nominal, truth, s, grid_cam):
    X = pose_subset(grid_cam, 8, seed=0)
    q = truth.inverse(X)
    with pytest.raises(InvalidInputError, match="q has shape"):
        solve(IdentificationProblem(nominal, X, q[:5]))
    with pytest.raises(InvalidInputError, match="X_cam has shape"):
        solve(IdentificationProblem(nominal, X[:, :2], q))
    with pytest.raises(InvalidInputError, match="positive"):
        solve(IdentificationProblem(nominal, X, q, scaling=-s))
    with pytest.raises(InvalidInputError, match="chains"):
        solve(IdentificationProblem(nominal, X, q, chains=(0, 3)))


def test_unreachable_pose_is_named(nominal, truth, s, grid_cam):
    X = pose_subset(grid_cam, 8, seed=0)
    q = truth.inverse(X)
    X[4] = nominal.base_to_camera(np.array([0.8, 0.8, 0.8]))
    with pytest.raises(InfeasiblePoseError, match="pose index 4"):
        solve(IdentificationProblem(nominal, X, q))
    Xb = np.repeat(X[None], 5, axis=0)
    Xb[:, 4] = X[0]
    Xb[3, 6] = X[4]
    with pytest.raises(InfeasiblePoseError, match="sample 3: pose index 6"):
        solve_batch(BatchIdentificationProblem(nominal, Xb, np.repeat(q[None, :, 0], 5, axis=0),
                                               s[0], 0))


def test_non_convergence(nominal, truth, s, grid_cam):
    X = pose_subset(grid_cam, 8, seed=0)
    q = truth.inverse(X)
    with pytest.raises(IdentificationError, match="max_iter"):
        solve(IdentificationProblem(nominal, X, q, max_iter=1))
    res = solve(IdentificationProblem(nominal, X, q, max_iter=1), raise_on_failure=False)
    assert not res.success and not res.chain_success.any() and "max_iter" in res.message
    # scipy's least_squares trio: an integer status, its message from the one table, success
    assert res.status == STATUS_MAXITER and list(res.chain_status) == [STATUS_MAXITER] * 3
    assert res.messages[0].startswith(STATUS_MESSAGES[STATUS_MAXITER])
    out = solve_batch(BatchIdentificationProblem(nominal, X[None], q[None, :, 0], s[0], 0,
                                                 max_iter=1))
    assert not out.success.any() and out.iterations[0] == 1
    assert out.status[0] == STATUS_MAXITER and out.message == (STATUS_MESSAGES[STATUS_MAXITER],)
    with pytest.raises(IdentificationError, match="did not converge"):
        solve_batch(BatchIdentificationProblem(nominal, X[None], q[None, :, 0], s[0], 0,
                                               max_iter=1), raise_on_failure=True)


# --------------------------------------------------------------------------- weighted (eq. 3-4)
from orthocal_ros.estimate.weights import residual_variance, window_covariance  # noqa: E402


def heteroscedastic_covariances(X, rng, lo=2e-5, hi=4e-4, depth_ratio=5.0):
    """Per-pose camera-frame covariances whose scale varies 20x between poses, with the depth
    axis depth_ratio x worse (a PnP-like camera), rotated randomly about the optical axis."""
    n = len(X)
    sxy = np.exp(rng.uniform(np.log(lo), np.log(hi), n))
    a = rng.uniform(0, np.pi, n)
    R = np.zeros((n, 3, 3))
    R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1] = np.cos(a), -np.sin(a), np.sin(a), np.cos(a)
    R[:, 2, 2] = 1.0
    D = np.einsum("ni,ij->nij", np.stack([sxy, 0.5 * sxy, depth_ratio * sxy], -1) ** 2, np.eye(3))
    return R @ D @ R.transpose(0, 2, 1)


def test_weighted_with_equal_variances_is_the_unweighted_fit(nominal, truth, s, grid_cam):
    X = pose_subset(grid_cam, 12, seed=31)
    rng = np.random.default_rng(31)
    q = truth.inverse(X) + 3e-5 * rng.standard_normal((12, 3))
    a = solve(IdentificationProblem(nominal, X, q))
    b = solve(IdentificationProblem(nominal, X, q, X_cov=np.zeros((12, 3, 3)), encoder_sigma=3e-5))
    assert b.weighted and not a.weighted and a.reduced_chi2 is None
    np.testing.assert_allclose(b.params * s, a.params * s, rtol=0, atol=1e-12)
    np.testing.assert_allclose(b.residuals, a.residuals, rtol=0, atol=1e-12)
    np.testing.assert_allclose(b.reduced_chi2, a.sigma2 / 3e-5 ** 2, rtol=1e-9)
    np.testing.assert_allclose(b.covariance_scaled, a.covariance, rtol=1e-8)
    np.testing.assert_allclose(b.covariance, a.covariance / b.reduced_chi2[:, None, None],
                               rtol=1e-8)
    d = b.to_dict()["chains"][nominal.chain_names[0]]
    assert d["weighted"] and d["reduced_chi2"] == pytest.approx(b.reduced_chi2[0])


def test_residual_variance_is_first_order_propagation(nominal, grid_cam):
    """var = sigma_q^2 + g^T Sigma g against a direct sample variance of q_c(X + dX)."""
    X = pose_subset(grid_cam, 4, seed=3)
    C = heteroscedastic_covariances(X, np.random.default_rng(3))
    var = residual_variance(nominal, 1, X, C, 1e-5)
    rng = np.random.default_rng(4)
    dX = np.einsum("nij,knj->kni", np.linalg.cholesky(C), rng.standard_normal((20000, 4, 3)))
    q = nominal.inverse(X[None] + dX, (1,))[..., 0] + 1e-5 * rng.standard_normal((20000, 4))
    np.testing.assert_allclose(q.var(axis=0), var, rtol=0.05)   # 20000 draws: ~1 % s.e.
    with pytest.raises(InvalidInputError):
        residual_variance(nominal, 1, X, C[:3], 1e-5)
    with pytest.raises(InvalidInputError):
        residual_variance(nominal, 1, X, -C, 1e-5)
    X7 = pose_subset(grid_cam, 7, seed=3)
    with pytest.raises(InvalidInputError):                          # encoder_sigma missing
        solve(IdentificationProblem(nominal, X7, nominal.inverse(X7), X_cov=np.zeros((7, 3, 3))))


def test_window_covariance_is_the_mean_over_n():
    rng = np.random.default_rng(0)
    a = heteroscedastic_covariances(np.zeros((6, 3)), rng)
    out = window_covariance([a, a[:2]])
    np.testing.assert_allclose(out[0], a.mean(0) / 6)
    np.testing.assert_allclose(out[1], a[:2].mean(0) / 2)
    with pytest.raises(InvalidInputError):
        window_covariance([a[0]])


def weighted_monte_carlo(nominal, truth, s, grid_cam, chain, n_poses, B, seed):
    """B heteroscedastic noisy data sets; scaled errors unweighted and weighted, and the
    weighted batch's data."""
    rng = np.random.default_rng(seed)
    X_true = pose_subset(grid_cam, n_poses, seed=seed)
    C = heteroscedastic_covariances(X_true, rng)
    dX = np.einsum("nij,bnj->bni", np.linalg.cholesky(C), rng.standard_normal((B, n_poses, 3)))
    X = X_true + dX
    q = truth.inverse(X_true, (chain,))[..., 0] + 1e-5 * rng.standard_normal((B, n_poses))
    u = solve_batch(BatchIdentificationProblem(nominal, X, q, s[chain], chain))
    w = solve_batch(BatchIdentificationProblem(nominal, X, q, s[chain], chain, X_cov=C,
                                               encoder_sigma=1e-5))
    assert u.success.mean() > 0.99 and w.success.mean() > 0.99
    ok = u.success & w.success
    X, q = X[ok], q[ok]
    u, w = u.params[ok], w.params[ok]
    e_u = np.linalg.norm((u - truth.params[chain]) * s[chain], axis=-1)
    e_w = np.linalg.norm((w - truth.params[chain]) * s[chain], axis=-1)
    return e_u, e_w, X, q, C


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_weighting_lowers_the_parameter_error_on_heteroscedastic_data(nominal, truth, s,
                                                                       grid_cam, seed):
    """Gauss-Markov: with the right weights the estimate is the more efficient one. Paired over
    300 data sets per seed; the paired t statistic must exceed 4 (a false failure needs the
    weighted fit to be no better on a 4-sigma fluke)."""
    e_u, e_w, *_ = weighted_monte_carlo(nominal, truth, s, grid_cam, seed % 3, 18, 300, seed)
    d = e_u - e_w
    assert d.mean() / (d.std(ddof=1) / np.sqrt(d.size)) > 4, (e_u.mean(), e_w.mean())


def test_weighted_covariance_covers_the_errors(nominal, truth, s, grid_cam):
    """T^2 = d^T (J^T W J)^-1 d ~ chi^2(p) with the known variances (first order), and the
    reduced chi-square ~ chi^2(m - p) / (m - p). 150 runs; KS at 1e-3."""
    m, p = 18, 6
    _, _, X, q, C = weighted_monte_carlo(nominal, truth, s, grid_cam, 0, m, 150, 7)
    t2, red = [], []
    for b in range(len(q)):
        r = solve(IdentificationProblem(nominal, X[b], q[b][:, None], chains=(0,), X_cov=C,
                                        encoder_sigma=1e-5))
        d = r.params[0] - truth.params[0]
        t2.append(d @ np.linalg.solve(r.covariance[0], d))
        red.append(r.reduced_chi2[0])
    assert stats.kstest(t2, stats.chi2(p).cdf).pvalue > 1e-3
    assert stats.kstest(np.array(red) * (m - p), stats.chi2(m - p).cdf).pvalue > 1e-3
