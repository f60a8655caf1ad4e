"""A certified lower bound on the best C2 and C3 over N-pose subsets of a candidate set.

Without one no searched set can be said to be within g % of the optimum. The bound is proven,
and checked exactly in numpy; the SDP solver only chooses good certificates.

Notation (criteria.py): M_i = sum_c r_ic^T r_ic, the block-diagonal (one p x p block per
chain) Gram contribution of candidate i from its scaled rows (eq. 6); for a set S, G_S =
sum_{i in S} M_i, lam_min / lam_max its extreme eigenvalues (sigma^2 of the scaled J), and
    C2(S) = sqrt(lam_max(G_S)) / lam_min(G_S)                   (eq. 10)
    C3(S) = C2(S) * sqrt(sum_{i in S} nu_i),  nu_i = sum_c n_ic^2    (eq. 13-14)

Lemma (Rayleigh). For any symmetric PSD Z of trace 1 (block diagonal like M_i),
    lam_min(G) <= <Z, G> <= lam_max(G).
So with a_i = <Z, M_i> and b_i = <Y, M_i> for two such matrices Z, Y, every N-set S has
    lam_min(G_S) <= sum_{i in S} a_i <= A := the sum of the N largest a_i,
    lam_max(G_S) >= sum_{i in S} b_i >= B := the sum of the N smallest b_i,
and lam_max(G_S) >= lam_min(G_S); also sum_{i in S} nu_i >= V := the sum of the N smallest nu_i.
As l -> sqrt(max(B, l)) / l decreases on l > 0, with l = lam_min(G_S) <= A:
    C2(S) >= sqrt(max(B, A)) / A =: C2_low,       C3(S) >= C2_low * sqrt(V) =: C3_low
for every N-subset S, hence for the optimum. Rank-deficient sets cost +inf (criteria.py), which
only raises the optimum. This holds for ANY such Z and Y: the solver's accuracy cannot make the
bound wrong (Z, Y are projected onto the PSD cone and normalized before use, and A is inflated
by a relative 1e-9 against rounding).

Slices (the lemma conditioned). For the N-sets with sum_S nu_i <= tau and any mu >= 0,
    lam_min(G_S) <= <Z, G_S> - mu (nu_S - tau) <= top_N(a_i - mu nu_i) + mu tau =: A(tau);
for those with lam_max(G_S) <= beta and any PSD W, <W, beta I - G_S> >= 0 gives
    lam_min(G_S) <= top_N(<Z - W, M_i>) + beta tr W   (and lam_min <= beta).
Every set lies in one slice [tau_k, tau_k+1] of the noise range [V, top_N nu], where
C3(S) >= sqrt(max(B, A_k) tau_k) / A_k, A_k = A(tau_k+1); the bound is the least over slices
(C2 alike over slices of lam_max from B to the sum of the N largest lam_max(M_i), Weyl).

Choosing Z, Y. A is smallest for the Z solving the dual of the convex relaxation
    t* = max_w lam_min(sum_i w_i M_i),  0 <= w_i <= 1,  sum_i w_i = N      (an SDP)
(its dual is min_Z [sum of the N largest <Z, M_i>] over trace-1 PSD Z, so A = t* at the
optimum: the relaxation's optimum is itself a proven upper bound on lam_min of every N-set),
and B largest for the Y of min_w lam_max(sum w_i M_i) over the same weights. Both SDPs are
solved by cvxpy (Clarabel, SCS as the fallback); Z and Y are read from the LMI's dual values.
The bound decouples lam_min, lam_max and the noise term (each bounded over all sets on its
own), so its gap to the best set found is an upper bound on that set's distance from the
optimum, not the distance itself: docs/science.md and docs/benchmarks.md report it as it is.
"""
from dataclasses import dataclass
import time

import numpy as np

from ..errors import InvalidInputError
from .criteria import gram

SOLVERS = ("CLARABEL", "SCS")
ROUNDING = 1e-9          # relative inflation of A (and deflation of B, V) against rounding
BINS = 6                 # slices of the noise and lam_max ranges (one SDP each)
ACTIVE_START, ACTIVE_ADD, ACTIVE_ROUNDS, ACTIVE_TOL = 1500, 300, 12, 1e-4   # _active's set


@dataclass
class Bound:
    """Certified lower bounds on the optimum C2 and C3 over N-subsets, with their parts."""

    C2: float
    C3: float
    lam_min_upper: float      # A: every N-set's lam_min is at most this
    lam_max_lower: float      # B: every N-set's lam_max is at least this
    noise_sq_lower: float     # V: every N-set's sum of nu_i is at least this
    n_poses: int
    solver: str
    time: float               # wall seconds of both SDPs and the certificate

    def value(self, criterion):
        """The bound of C2 or C3 (InvalidInputError for a criterion it does not bound)."""
        if criterion not in ("C2", "C3"):
            raise InvalidInputError(f"the certified bound covers C2 and C3, not {criterion}")
        return self.C2 if criterion == "C2" else self.C3

    def gap(self, criterion, cost):
        """How far `cost` (of a found set) can at most be above the optimum, in % of the bound."""
        return 100.0 * (float(cost) / self.value(criterion) - 1.0)


def warm_up():
    """Import the solver layer ahead of the first bound (the planner node, in a thread)."""
    import cvxpy  # inner import: heavy (~2 s), else a bound's first call pays it  # noqa: F401


def _blocks(data):
    """Per-candidate Gram blocks M_i, (M, c, p, p)."""
    return gram(data.rows[:, None])


def _psd_trace_one(mats):
    """The blocks (c, p, p) symmetrized, clipped to the PSD cone, scaled to total trace 1."""
    s = 0.5 * (mats + np.swapaxes(mats, -1, -2))
    lam, vec = np.linalg.eigh(s)
    s = np.einsum("cij,cj,ckj->cik", vec, np.clip(lam, 0.0, None), vec)
    tr = np.trace(s, axis1=-2, axis2=-1).sum()
    if not tr > 0:
        raise InvalidInputError("the relaxation returned no usable certificate (zero dual)")
    return s / tr


def _relaxation(blocks, nu, n_poses, solver, largest=False, tau=None, beta=None):
    """Dual values of max lam_min (largest=True: min lam_max) of sum w_i M_i over the weights,
    optionally with nu.w <= tau and sum w_i M_i <= beta I: (Z (c, p, p), W (c, p, p), mu)."""
    import cvxpy as cp       # inner import: only the bound needs the solver (seconds to load)
    m, c, p, _ = blocks.shape
    w = cp.Variable(m)
    t = cp.Variable()
    flat = blocks.reshape(m, c * p * p)
    sums = [cp.reshape(w @ flat[:, k * p * p:(k + 1) * p * p], (p, p), order="C")
            for k in range(c)]
    sums = [0.5 * (e + e.T) for e in sums]
    eye = np.eye(p)
    main = [(e - t * eye >> 0) if not largest else (t * eye - e >> 0) for e in sums]
    caps = [beta * eye - e >> 0 for e in sums] if beta is not None else []
    knap = [nu @ w <= tau] if tau is not None else []
    prob = cp.Problem(cp.Minimize(t) if largest else cp.Maximize(t),
                      main + caps + knap + [w >= 0, w <= 1, cp.sum(w) == n_poses])
    prob.solve(solver=solver)
    if prob.status not in ("optimal", "optimal_inaccurate"):
        raise InvalidInputError(f"the relaxation did not solve ({solver}: {prob.status})")

    def dual(cons):
        return np.array([np.asarray(con.dual_value, float) for con in cons])
    W = dual(caps) if caps else np.zeros((c, p, p))
    mu = float(np.asarray(knap[0].dual_value)) if knap else 0.0
    return dual(main), W, max(mu, 0.0)


def _psd(mats):
    """The blocks (c, p, p) symmetrized and clipped to the PSD cone."""
    s = 0.5 * (mats + np.swapaxes(mats, -1, -2))
    lam, vec = np.linalg.eigh(s)
    return np.einsum("cij,cj,ckj->cik", vec, np.clip(lam, 0.0, None), vec)


def lam_min_upper(blocks, nu, n_poses, Z, W=None, mu=0.0, tau=None, beta=None):
    """A certified upper bound on lam_min(G_S) over the N-sets S with nu_S <= tau and
    lam_max(G_S) <= beta (None: no such condition), for any Z, W and mu >= 0 (the module
    docstring's lemma): top_N(<Z, M_i> - <W, M_i> - mu nu_i) + beta tr W + mu tau, with Z
    projected to the PSD cone and scaled to trace 1, W to the PSD cone, W and mu scaled alike."""
    Zp = _psd(Z)
    tr = np.trace(Zp, axis1=-2, axis2=-1).sum()
    if not tr > 0:
        raise InvalidInputError("the relaxation returned no usable certificate (zero dual)")
    Z = Zp / tr
    W = np.zeros_like(Z) if W is None or beta is None else _psd(W) / tr
    mu = 0.0 if tau is None else max(float(mu), 0.0) / tr
    a = np.einsum("mcij,cij->m", blocks, Z - W) - mu * nu
    extra = (0.0 if beta is None else beta * np.trace(W, axis1=-2, axis2=-1).sum()) + \
        (0.0 if tau is None else mu * tau)
    top = np.sort(a)[-int(n_poses):].sum() + extra
    return float(top + ROUNDING * (abs(top) + abs(extra)))


def _active(blocks, nu, n_poses, solver, largest=False, tau=None, beta=None):
    """_relaxation's duals over an active set of candidates grown until no candidate outside
    it would raise the certificate by more than ACTIVE_TOL (column generation): the interior
    point solve is the cost, and it grows steeply with the candidates. Any duals give a valid
    certificate over all candidates (lam_min_upper); this only makes them good ones."""
    m = len(blocks)
    if m <= ACTIVE_START:
        return _relaxation(blocks, nu, n_poses, solver, largest, tau, beta)
    tr = np.trace(blocks, axis1=-2, axis2=-1).sum(-1)
    q = 150
    keep = np.unique(np.concatenate([np.argsort(tr)[-q:], np.argsort(tr)[:q],
                                     np.argsort(nu)[:q], np.linspace(0, m - 1, q).astype(int)]))
    for _ in range(ACTIVE_ROUNDS):
        Z, W, mu = _relaxation(blocks[keep], nu[keep], n_poses, solver, largest, tau, beta)
        score = np.einsum("mcij,cij->m", blocks, Z - W) - mu * nu
        score = -score if largest else score          # min lam_max: the smallest matter
        inside = np.sort(score[keep])[-n_poses:].sum()
        if np.sort(score)[-n_poses:].sum() <= inside + ACTIVE_TOL * abs(inside):
            break
        out = np.setdiff1d(np.argsort(score)[-ACTIVE_ADD:], keep)
        keep = np.union1d(keep, out)
    return Z, W, mu


def lam_max_lower(blocks, n_poses, Y):
    """A certified lower bound on lam_max(G_S) over all N-sets: bottom_N(<Y, M_i>)."""
    b = np.einsum("mcij,cij->m", blocks, _psd_trace_one(Y))
    return float(max(np.sort(b)[:int(n_poses)].sum() * (1 - ROUNDING), 0.0))


def _solve(fn):
    """fn(solver) with the first of SOLVERS that solves (InvalidInputError naming all)."""
    errors = []
    for solver in SOLVERS:
        try:
            return fn(solver), solver
        except Exception as err:          # a solver failing numerically: try the next one
            errors.append(f"{solver}: {err}")
    raise InvalidInputError("no conic solver gave a certificate: " + "; ".join(errors))


def lower_bound(data, n_poses, bins=BINS):
    """The certified Bound for N = n_poses poses of PoseData `data` (criteria.pose_data);
    `bins` slices of the noise range (C3) and of the lam_max range (C2), one SDP each."""
    n = int(n_poses)
    if not data.n_params <= n <= data.size:
        raise InvalidInputError(f"the bound needs {data.n_params} <= num_poses <= "
                                f"{data.size} candidates, not {n}")
    t0 = time.perf_counter()
    blocks = _blocks(data)
    scale = float(np.max(np.trace(blocks, axis1=-2, axis2=-1)))   # SDP conditioning only
    blocks = blocks / scale
    nu_raw = np.sum(data.noise ** 2, axis=-1)
    nscale = float(nu_raw.max())
    nu = nu_raw / nscale
    (Z, _, _), solver = _solve(lambda s: _active(blocks, nu, n, s))
    (Y, _, _), _ = _solve(lambda s: _active(blocks, nu, n, s, largest=True))
    A = lam_min_upper(blocks, nu, n, Z)
    B = lam_max_lower(blocks, n, Y)
    V = float(np.sort(nu)[:n].sum() * (1 - ROUNDING))
    # C2: slices [beta_k, beta_k+1] of lam_max(G_S) from B up to the largest possible,
    # sum of the N largest lam_max(M_i) (Weyl); C2 >= sqrt(beta_k) / A(beta_k+1) on each
    top = float(np.sort(np.linalg.eigvalsh(blocks).max(-1).max(-1))[-n:].sum())
    # (and lam_min <= lam_max <= beta_k+1 there)
    def a_beta(hi):
        (Zk, Wk, _), _ = _solve(lambda s: _active(blocks, nu, n, s, beta=hi))
        return min(lam_min_upper(blocks, nu, n, Zk, Wk, beta=hi), hi)
    c2 = _sliced(_edges(B, top, bins), A, a_beta, lambda lo, a: np.sqrt(max(lo, a)) / a)
    # C3: slices [tau_k, tau_k+1] of nu_S from V up to the sum of the N largest nu_i;
    # C3 >= sqrt(max(B, A_k)) sqrt(tau_k) / A_k with A_k the bound over nu_S <= tau_k+1
    edges = _edges(V, float(np.sort(nu)[-n:].sum()), bins)

    def a_tau(hi):
        (Zk, _, mu), _ = _solve(lambda s: _active(blocks, nu, n, s, tau=hi))
        return lam_min_upper(blocks, nu, n, Zk, mu=mu, tau=hi)
    c3 = _sliced(edges, A, a_tau, lambda lo, a: np.sqrt(max(B, a) * lo) / a)
    root = np.sqrt(scale)             # back to the unscaled blocks: C2 ~ lam^(-1/2)
    return Bound(float(c2 / root), float(c3 / root * np.sqrt(nscale)),
                 A * scale, B * scale, V * nscale, n, solver, time.perf_counter() - t0)


def _edges(lo, hi, bins):
    """bins + 1 geometric edges from lo to hi (one slice when bins is 0 or the range empty)."""
    if bins < 1 or not hi > lo > 0:
        return np.array([lo, max(hi, lo)])
    return np.geomspace(lo, hi, int(bins) + 1)


def _sliced(edges, A, upper, bound):
    """min over slices [e_k, e_k+1] of bound(e_k, A_k), A_k = upper(e_k+1) (the last slice's
    upper end covers every set, so A, the unconditioned bound, serves there)."""
    out = np.inf
    for k in range(len(edges) - 1):
        a = A if k == len(edges) - 2 else min(A, upper(edges[k + 1]))
        if a <= 0:
            return 0.0                    # no certificate on this slice: the trivial bound
        out = min(out, bound(edges[k], a))
    return float(out)
