"""Identification of a mechanism's chains (paper eq. 1-2, 5-7): problem -> solve -> result.

For chain j and the N measured pairs (X_i, q_i), eq. 1 gives the residual
    eps_i = q_ij - q_c,j(X_i, xi_j)                    (joint-space error, m)
and eq. 2 the cost chi^2 = eps^T eps, unweighted (sec. 3.1: no a-priori W). Each chain's p
parameters only enter its own q_c,j (model/mechanism.py; the Orthoglide's eq. 15-17, p = 6), so
J_P is block diagonal and every chain is identified on its own: N residuals, p parameters,
by the Levenberg-Marquardt kernel of lm.py in the scaled parameters eta = s xi.

As industrial_calibration and scipy's least_squares do, the data and options of one
identification are an `IdentificationProblem`; `solve` returns an `IdentificationResult` with
an integer `status`, its `message` (lm.STATUS_MESSAGES) and `success` (status > 0). A Monte
Carlo of many identifications of one chain is a `BatchIdentificationProblem`, `solve_batch`
returns a `BatchIdentificationResult` (the same per problem); both give the same parameters.

Covariance (first order, i.i.d. residual noise): cov(xi) = sigma^2 (J_xi^T J_xi)^-1 with
sigma^2 = eps^T eps / (m - p), m = N residuals, J_xi = dq_c/dxi at the solution (SI).
A set is refused before LM starts when its scaled Jacobian is rank deficient by rank.py's rule,
the one the planner and the online gate use.
With m == p the fit is exact, sigma^2 cannot be estimated, and it is reported as NaN.

Weighted option (eq. 3-4, generalized least squares): given each sample's camera-frame
covariance Sigma_X,i and the encoder sigma_q, the LM runs on the whitened residuals
eps_w = D eps, D = diag(var^-1/2) (eq. 4; var from weights.residual_variance), i.e. on eq. 3
with W = diag(1/var). W is evaluated once at the start parameters and held fixed, so the
cost is one fixed quadratic form (dq_c/dX moves with xi only by the geometry error, a second
order change of W). Covariance: with known variances cov(xi) = (J_xi^T W J_xi)^-1, reported
as `covariance`; `covariance_scaled` multiplies it by the reduced chi-square
eps_w^T eps_w / (m - p) (expected 1 when the variances are right).
"""
from dataclasses import dataclass

import numpy as np

from ..errors import IdentificationError, InvalidInputError, require_finite
from ..model.mechanism import check_chains
from ..model.scaling import extremal_scaling
from ..model.workspace import measurement_dim
from ..noise.configurations import configuration_1
from .lm import (GTOL, STATUS_MESSAGES, TOL, Chain, WeightedChain, check_count,
                 check_joint_rank, check_start, evaluate, lm_core, whiten)
from .result import BatchIdentificationResult, IdentificationResult
from .weights import residual_variance


# --------------------------------------------------------------------------- default scaling
_SCALING_CACHE = {}
_SCALING_CACHE_SIZE = 8


def default_scaling(model):
    """Extremal scaling (n_chains, p) over configuration 1's cube grid, for this a-priori model.

    The scaling must not depend on the poses being identified (criteria and identification
    must share one s per configuration), so the default is the 11^3 grid of the mechanism's
    workspace box (configuration 1), evaluated with `model` as the a-priori model, computed
    once per model geometry and cached. Callers working in another configuration should pass
    that configuration's s.
    """
    key = (type(model), tuple(np.asarray(model.workspace_box, float).tolist()),
           *(np.ascontiguousarray(a, float).tobytes()
             for a in (model.params, model.camera_centre, model.R_bc)))
    s = _SCALING_CACHE.get(key)
    if s is None:
        s = extremal_scaling(model, configuration_1(model=model).candidates_cam,
                             tuple(range(len(model.chain_names))))
        if len(_SCALING_CACHE) >= _SCALING_CACHE_SIZE:
            _SCALING_CACHE.pop(next(iter(_SCALING_CACHE)))
        _SCALING_CACHE[key] = s
    return s.copy()


# --------------------------------------------------------------------------- problems
@dataclass
class IdentificationProblem:
    """One identification: the data, the chains, scaling, weights, start point and options.

    model    a-priori mechanism (model/mechanism.py; its params are the default start point,
             eq. 2 from nominal); n chains of p parameters
    X_cam    measured board positions (N, 3), camera frame, m; for a mechanism whose
             measurement_dim is 6 (the hexapod), board poses (N, 6): position and rotation
             vector (model/hexapod_kinematics.py)
    q        measured joint values (N, n) of all joints, or (N, c) in the order of `chains`
             (c < n)
    chains   chain indices; None -> all
    scaling  extremal scaling s (c, p) in the order of `chains`, as extremal_scaling(model,
             X, chains) returns it (or (n, p) by chain when c < n); None -> the cached
             default over configuration 1's cube grid (`default_scaling`)
    x0       start parameters, (n, p) like model.params or (c, p) in chains order, SI;
             None -> model.params
    X_cov    None (eq. 2, unweighted), or per-sample camera-frame covariances (N, d, d), m^2,
             for generalized least squares (eq. 3-4, weights from `residual_variance` at x0)
    encoder_sigma  sigma_q (m) of the joint readings; required with X_cov
    max_iter, tol, gtol  the LM's options: at most max_iter iterations; stop when the step
             satisfies ||h|| <= tol (||eta|| + tol), eta = s xi, or the gradient test passes
             (gtol, lm.py)
    The solution is unconstrained: the LM has no bounds. The inputs are not modified.
    """

    model: object
    X_cam: np.ndarray
    q: np.ndarray
    chains: tuple = None
    scaling: np.ndarray = None
    x0: np.ndarray = None
    X_cov: np.ndarray = None
    encoder_sigma: float = None
    max_iter: int = 200
    tol: float = TOL
    gtol: float = GTOL


@dataclass
class BatchIdentificationProblem:
    """B independent identifications of one chain (Monte Carlo of paper sec. 4).

    model    the mechanism (its chain `chain`'s inverse model; model.params[chain] is the
             default start point)
    X_cam    measured poses (B, N, d) (or (N, d) shared), camera frame, m (d: 3, or 6 for a
             mechanism measured in position and orientation)
    q        measured joint values of this chain (B, N), m
    scaling  extremal scaling (p,) of this chain (or (B, p))
    chain    chain index
    x0       start parameters (p,) shared or (B, p), SI; None -> model.params[chain]
    X_cov, encoder_sigma, max_iter, tol, gtol  as in IdentificationProblem: X_cov
             (B, N, 3, 3) or (N, 3, 3) -> weighted
    """

    model: object
    X_cam: np.ndarray
    q: np.ndarray
    scaling: np.ndarray
    chain: int = 0
    x0: np.ndarray = None
    X_cov: np.ndarray = None
    encoder_sigma: float = None
    max_iter: int = 200
    tol: float = TOL
    gtol: float = GTOL

# --------------------------------------------------------------------------- input handling
def _per_chain(name, a, chains, by_chain, shape):
    """Rows of `a` for `chains`, as (c, p); shape = (n_chains, p) of the mechanism's params.

    (c, p) with c = len(chains) < n_chains is in the order of `chains`; (p,) for one chain;
    (n_chains, p) is indexed by chain number when `by_chain` (like model.params) or when fewer
    chains than all are identified, else in the order of `chains` (like extremal_scaling's
    output).
    """
    a = np.asarray(a, float)
    c = len(chains)
    n, p = shape
    if a.shape == (p,) and c == 1:
        return a[None, :].copy()
    if a.shape == (n, p) and (by_chain or c < n):
        return a[list(chains)].copy()
    if a.shape == (c, p):
        return a.copy()
    raise InvalidInputError(
        f"{name} has shape {a.shape}; give ({n}, {p}) indexed by chain, or ({c}, {p}) in the "
        f"order of chains={chains}")


def _joint_columns(q, chains, N, n_chains):
    q = np.asarray(q, float)
    if q.ndim == 1 and len(chains) == 1 and q.shape[0] == N:
        return q[:, None].copy()
    if q.ndim == 2 and q.shape == (N, n_chains):
        return q[:, list(chains)].copy()
    if q.ndim == 2 and q.shape == (N, len(chains)):
        return q.copy()
    raise InvalidInputError(
        f"q has shape {q.shape}; give ({N}, {n_chains}) joint values of all chains, or ({N}, "
        f"{len(chains)}) for chains={chains}, one row per pose of X_cam")


def _check_scaling(s):
    if not np.all(s > 0):
        raise InvalidInputError("scaling factors must be positive (extremal scaling, scaling.py)")

# --------------------------------------------------------------------------- solve
def solve(problem, raise_on_failure=True):
    """Identify the parameters of problem.chains (an IdentificationProblem): the result.

    raise_on_failure  raise IdentificationError if a chain does not converge (else report it
             in chain_status / messages)
    Raises InvalidInputError (NaN/inf, shapes), DegeneratePoseSetError (N < p or
    rank-deficient scaled Jacobian at the start point, rank.py), InfeasiblePoseError (a pose
    with no inverse-model solution), IdentificationError.
    """
    model, chains, scaling, x0 = problem.model, problem.chains, problem.scaling, problem.x0
    X_cov, encoder_sigma = problem.X_cov, problem.encoder_sigma
    n_ch, p = np.shape(model.params)
    chains = check_chains(model, range(n_ch) if chains is None else chains)
    X = require_finite("measured poses X_cam", problem.X_cam)
    d = measurement_dim(model)
    if X.ndim != 2 or X.shape[1] != d:
        raise InvalidInputError(f"X_cam has shape {X.shape}; give (N, {d}) "
                                + ("positions in metres" if d == 3 else
                                   "poses: position [m] and rotation vector [rad]"))
    N = X.shape[0]
    qc = _joint_columns(require_finite("measured joint values q", problem.q), chains, N, n_ch)
    check_count(N, p)
    if scaling is None:
        s = default_scaling(model)[list(chains)]
    else:
        s = _per_chain("scaling", require_finite("scaling", scaling), chains, False, (n_ch, p))
    _check_scaling(s)
    xi0 = _per_chain("x0", model.params if x0 is None else require_finite("x0", x0), chains,
                     True, (n_ch, p))

    weighted = X_cov is not None
    if weighted:
        if encoder_sigma is None:
            raise InvalidInputError("weighted identification needs encoder_sigma (m) with X_cov")
        var = np.stack([residual_variance(model, j, X, X_cov, encoder_sigma, xi0[k])
                        for k, j in enumerate(chains)], axis=-1)          # (N, c)
    c = len(chains)
    params = np.array(model.params, float, copy=True)
    initial = params.copy()
    initial[list(chains)] = xi0
    cov = np.full((c, p, p), np.nan)
    std = np.full((c, p), np.nan)
    sigma2 = np.full(c, np.nan)
    res = np.zeros((N, c))
    rms = np.zeros(c)
    iters = np.zeros(c, dtype=int)
    status = np.zeros(c, dtype=int)
    cond = np.zeros(c)
    cov_scaled = np.full((c, p, p), np.nan)
    red_chi2 = np.full(c, np.nan)
    msgs = []
    problems = []
    for k, j in enumerate(chains):
        ch = (WeightedChain if weighted else Chain)(model, j)
        eta0 = (xi0[k] * s[k])[None, :]
        sk, Xk, qk = s[k][None, :], X[None], qc[None, :, k]
        if weighted:
            Xk, qk = whiten(Xk, qk, var[None, :, k])
        start = check_start(ch, eta0, sk, Xk, qk, lambda b, ch=ch: f"chain {ch.name}")
        problems.append((ch, eta0, sk, Xk, qk, start))
    check_joint_rank(model, chains, xi0, s, X)
    for k, (j, (ch, eta0, sk, Xk, qk, start)) in enumerate(zip(chains, problems)):
        eta, reason, it = lm_core(ch, eta0, sk, Xk, qk, problem.max_iter, problem.tol,
                                  problem.gtol, start)
        r, J, chi2 = evaluate(ch, eta, sk, Xk, qk)           # eq. 1-2 at the solution
        if weighted:                                # whitened eps_w, chi2_w; back to eps (m)
            chi2_w, r = chi2, r * np.sqrt(var[None, :, k])
            chi2 = np.einsum("bn,bn->b", r, r)
        xi = eta[0] / s[k]
        params[j] = xi
        res[:, k] = r[0]
        rms[k] = np.sqrt(chi2[0] / N)
        iters[k] = it[0]
        status[k] = reason[0]
        U, sv, Vt = np.linalg.svd(J[0], full_matrices=False)
        cond[k] = sv[0] / sv[-1]
        dof = N - p
        msg = STATUS_MESSAGES[int(reason[0])]
        if weighted:                                # (J^T W J)^-1: known variances
            cov[k] = ((Vt.T / sv ** 2) @ Vt) / np.outer(s[k], s[k])
            std[k] = np.sqrt(np.diag(cov[k]))
        if dof > 0:
            sigma2[k] = chi2[0] / dof                           # sigma^2 = eps^T eps / (m - p)
            if weighted:
                red_chi2[k] = chi2_w[0] / dof
                cov_scaled[k] = red_chi2[k] * cov[k]
            else:
                cov_eta = sigma2[k] * (Vt.T / sv ** 2) @ Vt      # sigma^2 (J^T J)^-1, scaled
                cov[k] = cov_eta / np.outer(s[k], s[k])          # back to SI: J_xi = J diag(s)
                std[k] = np.sqrt(np.diag(cov[k]))
                cov_scaled[k] = cov[k]
        elif weighted:
            msg += f"; N == {p} poses fit exactly: the reduced chi-square is undefined (NaN)"
        else:
            msg += (f"; N == {p} poses fit exactly, so sigma^2 and the covariance are undefined "
                    f"(NaN): measure at least {p + 1} poses")
        msgs.append(msg)
        if raise_on_failure and not status[k] > 0:
            raise IdentificationError(f"chain {ch.name}: {msg} (after {it[0]} iterations)")
    return IdentificationResult(params, chains, initial, s, cov, std, sigma2, res, rms, iters,
                                status, tuple(msgs), cond, n_poses=N,
                                chain_names=tuple(model.chain_names),
                                param_names=tuple(model.param_names), weighted=weighted,
                                covariance_scaled=cov_scaled,
                                reduced_chi2=red_chi2 if weighted else None,
                                joint_unit=model.joint_unit)


def solve_batch(problem, raise_on_failure=False):
    """B independent identifications of one chain at once (a BatchIdentificationProblem).

    Returns BatchIdentificationResult(params (B, p), status (B,), iterations (B,)). Same
    algorithm and stopping rule as `solve`, so both give the same parameters. raise_on_failure:
    raise IdentificationError if any identification does not converge.
    """
    model, q, xi0, scaling = problem.model, problem.q, problem.x0, problem.scaling
    X_cam, X_cov, encoder_sigma = problem.X_cam, problem.X_cov, problem.encoder_sigma
    chain = check_chains(model, problem.chain)[0]
    p = model.n_params
    q = require_finite("measured joint values q", q)
    if q.ndim != 2:
        raise InvalidInputError(f"q has shape {q.shape}; give (B, N) joint values of one chain")
    B, N = q.shape
    X = require_finite("measured poses X_cam", X_cam)
    d = measurement_dim(model)
    if X.shape[-1:] != (d,) or X.ndim not in (2, 3):
        raise InvalidInputError(f"X_cam has shape {X.shape}; give (B, N, {d}) or (N, {d})")
    xi = require_finite("x0", model.params[chain] if xi0 is None else xi0)
    s = require_finite("scaling", scaling)
    try:
        X = np.broadcast_to(X, (B, N, d))
        xi = np.broadcast_to(xi, (B, p))
        s = np.broadcast_to(s, (B, p))
    except ValueError as exc:
        raise InvalidInputError(
            f"shapes do not match: q {q.shape} (B, N), X_cam {np.shape(X_cam)} (B, N, {d}), "
            f"x0 {np.shape(xi0)} ({p},) or (B, {p}), scaling {np.shape(scaling)} ({p},)") from exc
    check_count(N, p)
    _check_scaling(s)
    ch = Chain(model, chain)
    eta0 = xi * s
    if X_cov is not None:
        if encoder_sigma is None:
            raise InvalidInputError("weighted identification needs encoder_sigma (m) with X_cov")
        C = require_finite("X_cov", X_cov)
        try:
            C = np.broadcast_to(C, (B, N, d, d))
        except ValueError as exc:
            raise InvalidInputError(f"X_cov has shape {C.shape}; give (B, N, {d}, {d}) or "
                                    f"(N, {d}, {d}) for q {q.shape}") from exc
        ch = WeightedChain(model, chain)
        X, q = whiten(X, q, residual_variance(model, chain, X, C, encoder_sigma, xi))
    start = check_start(ch, eta0, s, X, q, lambda b: f"chain {ch.name}, sample {b}")
    eta, status, iters = lm_core(ch, eta0, s, X, q, problem.max_iter, problem.tol,
                                  problem.gtol, start)
    conv = status > 0
    if raise_on_failure and not np.all(conv):
        b = int(np.argmin(conv))
        raise IdentificationError(
            f"chain {ch.name}: {np.count_nonzero(~conv)} of {B} identifications did not "
            f"converge; first is sample {b}: {STATUS_MESSAGES[int(status[b])]}")
    return BatchIdentificationResult(eta / s, status, iters)
