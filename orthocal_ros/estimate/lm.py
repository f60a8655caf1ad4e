"""The Levenberg-Marquardt kernel of identification (paper eq. 5-7), batched over problems.

The unknowns are the scaled parameters eta = s * xi (extremal scaling, sec. 2.2, scaling.py),
so the scaled Jacobian J = d eps / d eta = -(dq_c/dxi) diag(1/s) is the eq. 6 matrix whose
conditioning the pose-selection criteria optimize. Each iteration solves the damped eq. 5
    (J^T J + mu I) h = -J^T eps
and becomes the Gauss-Newton step of eq. 7 as mu -> 0 near the minimum. mu is updated per
problem with Nielsen's gain-ratio rule (Madsen, Nielsen & Tingleff, "Methods for non-linear
least squares problems", 2004, sec. 3.2).

Near the minimum of a noisy problem the change of chi^2 over a step falls below its rounding
(chi^2 is a sum of squares of differences q - q_c); the gain ratio is then noise, and a plain
LM rejects good steps and stalls a few 1e-9 away from the minimum (MINPACK does the same).
There the step is accepted when the gradient J^T eps shrinks, which stays well resolved.

One core serves one identification (identify.solve, B = 1 per chain) and a Monte Carlo of
many independent identifications of one chain (identify.solve_batch): residuals and Jacobians
for all problems come from one broadcast call of the mechanism's `chain_jacobians`, the p x p
systems are solved together (spd_solve.py), and each problem keeps its own mu.

Every problem ends with an integer status, as scipy.optimize.least_squares reports it:
success is status > 0 (a convergence test passed), and STATUS_MESSAGES is the one table of
what each status means. The start checks (`check_start`, `check_joint_rank`, `check_count`)
refuse a problem before the LM starts: an unreachable or singular pose, or a pose set that is
rank deficient by rank.py's rule (the one the planner and the online gate use).
"""
import numpy as np

from ..errors import DegeneratePoseSetError, InfeasiblePoseError
from ..model import rank
from .spd_solve import solve_spd

# Default stopping tolerance: relative size of the last step in scaled parameters,
# ||h|| <= tol (||eta|| + tol). Noise-free data converge quadratically (the tests recover eta
# to 1e-9 m and better). Noisy 7-pose sets are large-residual problems on which Gauss-Newton
# converges only linearly (rates up to ~0.75 in the paper's Monte Carlo), so the remaining
# error is then a few times the last step: E agrees with a fully converged solution to ~5e-10.
TOL = 1e-10
# Gradient test: max_k |J_k . eps| / (||J_k|| ||eps||) <= GTOL (MINPACK's gtol: the residual
# is orthogonal to every column of J at a least-squares minimum).
GTOL = 1e-12
# Initial damping mu_0 = TAU * max diag(J^T J) (Nielsen); the step is then nearly Gauss-Newton.
TAU = 1e-8
# Damping beyond MU_MAX * max diag(J^T J) means no step reduces chi^2: give up.
MU_MAX = 1e16

# chi^2 changes smaller than _ROUND * sqrt(chi^2) * (length scale) are rounding noise.
_ROUND = 64 * np.finfo(float).eps

# Per-problem status of the core; success is status > 0, as scipy's least_squares reports it.
_RUNNING = 0
STATUS_XTOL, STATUS_GTOL, STATUS_ZERO = 1, 2, 3          # converged
STATUS_MAXITER, STATUS_STALL = -1, -2                    # not converged
STATUS_MESSAGES = {
    STATUS_XTOL: "converged: relative step below tol",
    STATUS_GTOL: "converged: residual orthogonal to the Jacobian columns (gradient below gtol)",
    STATUS_ZERO: "converged: zero residual",
    STATUS_MAXITER: "not converged: max_iter reached; raise max_iter or start closer (x0)",
    STATUS_STALL: "not converged: no step reduces chi^2 any more (damping overflow); check the "
                  "data for outliers or a wrong frame",
}


# --------------------------------------------------------------------------- batched core
class Chain:
    """One chain of a mechanism, as the LM core evaluates it."""

    def __init__(self, mech, j):
        self.mech, self.j = mech, int(j)
        self.name = mech.chain_names[self.j]

    def jacobians(self, xi, X):
        return self.mech.chain_jacobians(self.j, xi, X)

    def rounding(self, xi0, X, q):
        """Per problem, the length the rounding of chi^2 scales with (see _lm_loop)."""
        return np.sqrt(q.shape[1]) * (self.mech.rounding_scale(self.j, xi0)
                                      + np.max(np.linalg.norm(X[..., :3], axis=-1), axis=-1)
                                      + np.max(np.abs(q), axis=-1))


class WeightedChain(Chain):
    """The chain with whitened residuals D eps (eq. 4).

    The square-root weights travel as a last column of X (B, N, d + 1) and q is passed as D q, so
    the LM's working-set compression keeps weights, poses and joints aligned without a change
    of the core: D q - D q_c = D eps, d(D eps)/d eta = D J.
    """

    def jacobians(self, xi, X):
        w = X[..., -1]
        qc, dq_dxi, dq_dX = self.mech.chain_jacobians(self.j, xi, X[..., :-1])
        return w * qc, w[..., None] * dq_dxi, dq_dX

    def rounding(self, xi0, X, q):
        w = X[..., -1]
        return np.max(w, axis=-1) * super().rounding(xi0, X[..., :-1], q / w)


def evaluate(chain, eta, s, X, q):
    """Residuals eps (eq. 1), scaled Jacobian J = d eps/d eta (eq. 6) and chi^2 (eq. 2).

    eta (B, p), s (B, p), X (B, N, 3), q (B, N). chi^2 is +inf where a pose has no real
    inverse-model root for these parameters (a trial step the LM must reject).
    """
    qc, dq_dxi, _ = chain.jacobians((eta / s)[:, None, :], X)
    r = q - qc
    J = dq_dxi * (-1.0 / s)[:, None, :]              # d eps/d eta = -(dq_c/dxi) diag(1/s)
    chi2 = np.einsum("bn,bn->b", r, r)
    chi2[~np.isfinite(chi2)] = np.inf
    return r, J, chi2


def _normal(J, r):
    """J^T J and J^T eps of eq. 5 (J^T eps is half the gradient of chi^2).

    J^T is copied to C order first: matmul of a transposed view takes numpy's slow loop (5x
    on the Monte Carlo's (1000, 7, 6) batch), the contiguous copy its fast one, same bits.
    """
    Jt = np.ascontiguousarray(J.transpose(0, 2, 1))
    return np.matmul(Jt, J), np.matmul(r[:, None, :], J)[:, 0, :]


def _gradient_small(A, g, chi2, gtol):
    """MINPACK's gradient test max_k |J_k . eps| / (||J_k|| ||eps||) <= gtol, per problem.

    ||J_k||^2 is the diagonal of A = J^T J and ||eps||^2 = chi^2, so J itself is not needed.
    """
    d = np.diagonal(A, axis1=1, axis2=2)
    return np.all(g * g <= (gtol * gtol) * d * chi2[:, None], axis=1)


def lm_core(chain, eta0, s, X, q, max_iter, tol, gtol, start=None):
    """Batched LM on B independent problems of one chain, in scaled parameters eta.

    Returns eta (B, p), status (B,) int (> 0 converged; STATUS_MESSAGES) and iterations
    (B,). Only the problems still running are carried from one iteration to the next (a
    compressed working set), so late iterations of a few slow problems cost little. `start`
    may pass the (eps, J, chi2) already computed at eta0. The start point must be feasible.

    Per problem, one iteration: solve (A + mu I) h = -g (eq. 5 damped), stop if
    ||h|| <= tol (||eta|| + tol) (the tiny step is taken), else evaluate eps, J at eta + h and
    accept the step if chi^2 decreased (gain ratio rho > 0), updating mu by Nielsen's rule.
    """
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        return _lm_loop(chain, eta0, s, X, q, max_iter, tol, gtol, start)


def _lm_loop(chain, eta0, s, X, q, max_iter, tol, gtol, start):
    B = q.shape[0]
    out_eta = np.array(eta0, float, copy=True)
    out_reason = np.zeros(B, dtype=int)
    out_iter = np.zeros(B, dtype=int)

    r, J, chi2 = evaluate(chain, eta0, s, X, q) if start is None else start
    A, g = _normal(J, r)
    del r, J
    dmax = np.max(np.diagonal(A, axis1=1, axis2=2), axis=1)
    # working set: every array below holds only the still-running problems, w their indices
    w = np.arange(B)
    eta, ws, wX, wq = out_eta.copy(), s, X, q
    mu, cap, nu = TAU * dmax, MU_MAX * dmax, np.full(B, 2.0)
    it = np.zeros(B, dtype=int)
    reason = np.zeros(B, dtype=int)
    reason[_gradient_small(A, g, chi2, gtol)] = STATUS_GTOL
    reason[chi2 == 0.0] = STATUS_ZERO
    tol2 = tol * tol
    # |rounding of chi^2| <~ 2 sum_i |eps_i| |delta q_c,i| <= 2 sqrt(N chi^2) max|delta q_c|, and
    # q_c is rounded to a few ulps of the mechanism's rounding scale + |X| + |q| (for eq. 17:
    # |MB' - X| + L + |q|)
    # (whitened problems: the same times the largest weight D_i)
    wscale = chain.rounding(eta0 / s, X, q)

    # the working set's per-problem arrays, compacted together when problems finish
    state = [w, eta, ws, wX, wq, wscale, chi2, A, g, mu, cap, nu, it, reason]
    for k in range(max_iter + 1):
        done = reason != _RUNNING
        if done.any():                                 # retire finished problems
            state = _retire(state, done, out_eta, out_reason, out_iter)
            if state is None:
                break
            w, eta, ws, wX, wq, wscale, chi2, A, g, mu, cap, nu, it, reason = state
        if k == max_iter:
            out_eta[w], out_reason[w], out_iter[w] = eta, STATUS_MAXITER, it
            break

        # damped eq. 5; it is the Gauss-Newton step of eq. 7 as mu -> 0
        h = solve_spd(A, -g, mu)
        it += 1
        hh = np.einsum("bk,bk->b", h, h)
        small = hh <= tol2 * (np.sqrt(np.einsum("bk,bk->b", eta, eta)) + tol) ** 2
        if small.any():                                # converged: take the last, tiny step
            eta[small] += h[small]
            reason[small] = STATUS_XTOL
            # retired at once, so the trial step below runs on the whole (smaller) set
            state = _retire(state + [h], small, out_eta, out_reason, out_iter)
            if state is None:
                break
            w, eta, ws, wX, wq, wscale, chi2, A, g, mu, cap, nu, it, reason, h = state
            state = state[:-1]
        r_new, J_new, chi2_new = evaluate(chain, eta + h, ws, wX, wq)
        A_new, g_new = _normal(J_new, r_new)
        pred = np.einsum("bk,bk->b", h, mu[:, None] * h - g)     # chi2 - ||eps + J h||^2
        dchi2 = chi2 - chi2_new
        rho = dchi2 / pred                                        # gain ratio
        # Below the rounding floor of chi^2 its change says nothing (rho is noise): there the
        # step is judged by the gradient J^T eps, which is still resolved, so Gauss-Newton
        # keeps converging instead of being rejected into ever larger damping.
        sure = np.abs(dchi2) > _ROUND * np.sqrt(chi2) * wscale
        better = np.where(sure, rho > 0,
                          np.einsum("bk,bk->b", g_new, g_new) < np.einsum("bk,bk->b", g, g))
        ok = (pred > 0) & better & np.isfinite(np.einsum("bkk->b", A_new))
        # accepted steps: move, shrink mu (Nielsen; by 3 when rho is noise); rejected: grow mu
        fac = np.where(ok, np.where(sure, np.maximum(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3),
                                    1.0 / 3.0), nu)
        mu *= fac
        nu[...] = np.where(ok, 2.0, 2.0 * nu)
        reason[...] = np.where(ok, _RUNNING, np.where(mu > cap, STATUS_STALL, _RUNNING))
        if ok.all():                                   # the common case: rebind, no copies
            eta += h
            chi2, g, A = chi2_new, g_new, A_new
            state[6:9] = chi2, A, g
            reason[_gradient_small(A_new, g_new, chi2_new, gtol)] = STATUS_GTOL
            reason[chi2_new == 0.0] = STATUS_ZERO
        elif ok.any():
            eta[ok] += h[ok]
            chi2[ok], g[ok], A[ok] = chi2_new[ok], g_new[ok], A_new[ok]
            gs = _gradient_small(A_new[ok], g_new[ok], chi2_new[ok], gtol)
            reason[np.flatnonzero(ok)[gs]] = STATUS_GTOL
            reason[ok & (chi2_new == 0.0)] = STATUS_ZERO
    return out_eta, out_reason, out_iter


def _retire(state, done, out_eta, out_reason, out_iter):
    """Write the finished problems (mask `done`) out and drop them from every working-set
    array; None when none is left. state[0] are their indices, then eta, ..., it, reason."""
    wd = state[0][done]
    out_eta[wd], out_reason[wd], out_iter[wd] = state[1][done], state[13][done], state[12][done]
    keep = ~done
    if not keep.any():
        return None
    return [a[keep] for a in state]


def _rank_deficient(chain, eta0, s, X, A):
    """Which problems fail rank.py's rule at the start point, and their s_min / s_max of J.

    A cheap certificate goes first, on A = J^T J (B, p, p) of the LM: with A = L L^T
    (Cholesky), 1 / trace(A^-1) <= lambda_min and lambda_max <= trace(A), so
    sqrt(1 / (trace(A^-1) trace(A))) is a lower bound of s_min / s_max, within a factor p of
    it. Problems whose bound does not clear rank.RANK_RCOND by a factor 2 are decided exactly,
    by rank.full_rank on the rows rank.scaled_rows builds (the planner's and the online gate's
    rows), so all three agree. Ratios are exact for those and lower bounds for the others.
    """
    B, n = A.shape[0], A.shape[-1]
    ratio = np.zeros(B)
    try:
        L = np.linalg.cholesky(A)
        Linv = np.zeros_like(A)                        # L^-1 by forward substitution
        for i in range(n):
            Linv[:, i, i] = 1.0
            if i:
                Linv[:, i, :i] = -np.einsum("bk,bkj->bj", L[:, i, :i], Linv[:, :i, :i])
            Linv[:, i, :] /= L[:, i, i][:, None]
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            tr_inv = np.einsum("bij,bij->b", Linv, Linv)          # trace(A^-1)
            bound = np.sqrt(1.0 / (tr_inv * np.einsum("bii->b", A)))
        ratio = np.where(np.isfinite(bound), bound, 0.0)
        unsure = np.flatnonzero(~(ratio >= 2.0 * rank.RANK_RCOND))
    except np.linalg.LinAlgError:                      # some A not positive definite
        unsure = np.arange(B)
    bad = np.zeros(B, bool)
    if unsure.size:
        _, dq_dxi, _ = chain.jacobians((eta0[unsure] / s[unsure])[:, None, :], X[unsure])
        lam = rank.gram_spectrum(rank.scaled_rows(dq_dxi, s[unsure][:, None, :]))
        bad[unsure] = ~rank.full_rank(lam[:, 0], lam[:, -1])
        with np.errstate(invalid="ignore", divide="ignore"):
            ratio[unsure] = np.sqrt(np.maximum(lam[:, 0], 0.0) / lam[:, -1])
    return bad, np.where(np.isfinite(ratio), ratio, 0.0)


def check_start(chain, eta0, s, X, q, what):
    """Feasibility (a real inverse-model solution) and rank (rank.py) at the start point.

    Returns (eps, J, chi2) at eta0 for the LM to reuse.
    """
    r, J, chi2 = evaluate(chain, eta0, s, X, q)
    if not np.all(np.isfinite(r)):
        b, i = np.argwhere(~np.isfinite(r))[0]
        raise InfeasiblePoseError(
            f"{what(b)}: pose index {i} has no real inverse-model solution at the start "
            "parameters (for the Orthoglide R^2 - S < 0 in eq. 17); it is out of the leg's reach "
            "or measured in the wrong frame; drop that pose or check the camera-frame transform")
    sing = ~np.all(np.isfinite(J), axis=-1)
    if np.any(sing):
        b, i = np.argwhere(sing)[0]
        raise InfeasiblePoseError(
            f"{what(b)}: pose index {i} lies exactly on a serial singularity (for the Orthoglide "
            "the leg is perpendicular to its actuator, R^2 = S in eq. 17), where dq/dxi is "
            "unbounded; drop that pose")
    bad, ratio = _rank_deficient(chain, eta0, s, X, np.matmul(J.transpose(0, 2, 1), J))
    if np.any(bad):
        b = int(np.argmax(bad))
        raise DegeneratePoseSetError(
            f"{what(b)}: the pose set is rank deficient (smallest/largest singular value of the "
            f"scaled identification Jacobian, eq. 6, is {ratio[b]:.2e} < {rank.RANK_RCOND:g}), "
            "so some parameter combination is not identifiable; use more distinct poses spread "
            "over the workspace (e.g. a set chosen by the planner)")
    return r, J, chi2


def check_joint_rank(model, chains, xi0, s, X):
    """rank.py's rule on J_P of all the identified chains together (block diagonal, eq. 6),
    as the planner applies it to the set; each chain alone passed `check_start`."""
    if len(chains) < 2:
        return
    rows = np.stack([rank.scaled_rows(model.chain_jacobians(j, xi0[k], X)[1], s[k])
                     for k, j in enumerate(chains)], axis=1)             # (N, c, p)
    bad = rank.deficient_chains(rows)
    if bad:
        names = ", ".join(model.chain_names[chains[k]] for k in bad)
        raise DegeneratePoseSetError(
            f"the pose set is rank deficient for chain(s) {names} relative to the other "
            f"identified chains (scaled Jacobian of eq. 6 with Cond(J_P) above "
            f"{1 / rank.RANK_RCOND:g}, rank.py); use more distinct poses spread over the "
            "workspace (e.g. a set chosen by the planner), or identify that chain alone")


def check_count(N, p):
    """Refuse fewer poses N than the p parameters of a chain (DegeneratePoseSetError)."""
    if N < p:
        raise DegeneratePoseSetError(
            f"{N} poses give {N} residuals per chain, fewer than the {p} parameters "
            f"of a chain; measure at least {p} poses (at least "
            f"{p + 1} to estimate the parameter covariance)")


def whiten(X, q, var):
    """(X with the square-root weights as a last column, D q) for WeightedChain."""
    w = 1.0 / np.sqrt(var)
    return np.concatenate([X, w[..., None]], axis=-1), q * w

