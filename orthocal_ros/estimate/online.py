"""Adaptive calibration: a small identifiable start, next-best pose, a stopping rule in metres.

The run mode of issue 11, ROS-free:

1. `initial_set`: the fewest poses that give every chain a covariance (p + 1 per chain,
   identifiability.min_samples_online), chosen by the criterion with DETMAX on the a-priori model.
2. After each sample, `next_best`: the candidate m minimizing the criterion of
   (collected + {m}) (eq. 9, 10, 13-14), with the rows (eq. 6) and the noise bounds (eq. 14)
   evaluated at the current estimate. All candidates are scored at once by design.py's rank-one
   secular-equation update (`Evaluator.addition_costs`); excluded or failed candidates cost +inf.
   Or the task criterion ACCURACY: the predicted workspace RMS error of (collected + {m}) itself
   (an I-optimal choice), scored exactly for all candidates by a rank-one update of the
   covariance (`accuracy_additions`). In the study (study/adaptive.py) greedy C3 stalls (it adds
   poses that lift the smallest eigenvalue of the worst block, not the positioning accuracy)
   while greedy ACCURACY needs the fewest poses: it is `AdaptiveRun`'s default.
3. `predicted_accuracy` / `StoppingRule`: stop when the predicted positioning error over the
   workspace reaches the user's target in metres, or at a pose limit.

Predicted accuracy (defined here). The robot is commanded with the identified model: for a
target X it drives q = q_c(X, xi_hat), and reaches X' with q_c(X', xi) = q (xi the truth). To
first order (separable chains, mechanism.py) A dX + B dxi = 0 with A = dq/dX (c x 3) and
B = dq/dxi (c x cp, block diagonal), so the positioning error is
    dX = -A^-1 B (xi - xi_hat)          (the direct model's parameter Jacobian)
For a workspace sample X_1..X_W the realized RMS positioning error is e^2 = d^T M d with
d = xi - xi_hat and M = mean_w G_w^T G_w, G_w = -A_w^-1 B_w. With d ~ N(0, C) (C the parameter
covariance), e^2 is a generalized chi-square with weights eig(C^1/2 M C^1/2):
  * `rms`   = sqrt(E e^2) = sqrt(tr(M C)), the expected workspace RMS error;
  * `bound` = its `level` quantile (default 95 %): with that probability the workspace RMS
    error is below `bound`. The stopping rule compares `bound` with the target.
C is the covariance of the unweighted least squares of eq. 2 (what identify.py solves) under the
noise model in use (`parameter_covariance`): the sandwich (J^T J)^-1 J^T R J (J^T J)^-1 with
R the covariance of the residuals eps of eq. 1, eps = q - q_c(X, xi): sigma_q^2 I + a_j^T
Sigma_X a_k between chains j, k of one pose (a = dq/dX; the camera noise is shared by the
chains, so C is full (cp x cp), not block diagonal). It does not use the residual variance of
the fit, which has one degree of freedom at the initial set.
"""
from dataclasses import dataclass, field
import time

import numpy as np

from ..design import criteria
from ..design.detmax import detmax
from ..design.evaluator import Evaluator
from ..errors import DegeneratePoseSetError, InvalidInputError, require_finite
from ..noise.measurement import CONFIDENCE
from ..model.rank import scaled_rows
from ..model.workspace import measurement_dim
from .identifiability import min_samples_online
from .identify import IdentificationProblem, solve

DEFAULT_LEVEL = 0.95
_QUANTILE_DRAWS = 20000        # standard-normal draws for the generalized chi-square quantile


# ------------------------------------------------------------------------------ initial set
def initial_set(data, criterion="C3", restarts=20, seed=0, cpu_limit=None):
    """The fewest poses giving every chain a covariance (p + 1), chosen by `criterion` with
    DETMAX on `data` (criteria.PoseData of the a-priori model): sorted candidate indices."""
    n = min_samples_online(data.n_params)
    if data.size < n:
        raise DegeneratePoseSetError(
            f"{data.size} candidates cannot give {n} poses; widen the candidate workspace")
    res = detmax(data, n, criterion, restarts=restarts, seed=seed, polish=True,
                 cpu_limit=cpu_limit)
    if not np.isfinite(res.cost):
        raise DegeneratePoseSetError(
            f"no {n}-pose set of the candidates identifies every chain; widen the workspace")
    return res.indices


# ------------------------------------------------------------------------------ next best
def _rows_noise(model, X_cam, chains, scaling, camera_noise, encoder_noise, confidence):
    """criteria.pose_data's rows (eq. 6, scaled) and noise bounds (eq. 14) at `model`, with
    NaN rows where a pose is unreachable for it (instead of raising)."""
    with np.errstate(invalid="ignore"):
        _, dq_dxi, dq_dX = model.jacobians(X_cam, chains)
    rows = scaled_rows(dq_dxi, scaling)
    noise = encoder_noise.bound(confidence) + camera_noise.projected_bound(
        X_cam, dq_dX, confidence)
    return rows, noise


@dataclass
class NextBest:
    """The chosen candidate (None if every candidate is excluded or useless), its cost (the
    criterion of collected + it, criteria.TABLE's sign), all candidates' costs and the time."""

    index: object
    cost: float
    costs: np.ndarray
    wall: float = 0.0
    cpu: float = 0.0


ACCURACY = "accuracy"      # next_best's task criterion: the predicted workspace RMS error


def next_best(model, candidates_base, collected_cam, camera_noise, encoder_noise, scaling,
              chains=None, criterion="C3", exclude=(), confidence=CONFIDENCE,
              workspace_cam=None):
    """The candidate that most improves the criterion of (collected + candidate).

    model          the current estimate (rows, noise bounds and covariances are evaluated at it)
    candidates_base (M, 3) candidate poses, base frame
    collected_cam  (n, 3) measured poses so far, camera frame
    scaling        (c, p) extremal scaling of the a-priori model (the same s for the planner
                   and the identifier, scaling.py)
    criterion      a criteria.TABLE name (C1/C2/C3 eq. 9, 10, 13-14, D, ...), scored by
                   design.py's rank-one update; or ACCURACY: the predicted workspace RMS
                   positioning error sqrt(tr(M C)) of the grown set (`accuracy_additions`,
                   all chains, needs workspace_cam and n > p collected poses)
    exclude        candidate indices never to choose (already measured, unreachable, failed)
    A candidate unreachable for the estimate costs +inf. Returns NextBest.
    """
    t0, c0 = time.perf_counter(), time.process_time()
    chains = tuple(range(len(model.chain_names)) if chains is None else (int(c) for c in chains))
    cand = np.atleast_2d(require_finite("candidate poses", candidates_base))
    Xc = np.asarray(collected_cam, float).reshape(-1, measurement_dim(model))
    if criterion == ACCURACY:
        if workspace_cam is None:
            raise InvalidInputError("the accuracy criterion needs workspace_cam, the workspace "
                                    "sample the accuracy is predicted over")
        costs = accuracy_additions(model, model.base_to_camera(cand), Xc, camera_noise,
                                   encoder_noise, workspace_cam)
    else:
        criteria.check_criterion(criterion)
        s = np.asarray(scaling, float).reshape(len(chains), -1)
        rows, noise = _rows_noise(model, model.base_to_camera(cand), chains, s, camera_noise,
                                  encoder_noise, confidence)
        r0, n0 = _rows_noise(model, Xc, chains, s, camera_noise, encoder_noise, confidence)
        if not np.all(np.isfinite(r0)):
            raise InvalidInputError("a collected pose is unreachable for the current estimate; "
                                    "identify again from the samples before asking for a pose")
        bad = ~np.all(np.isfinite(rows), axis=(1, 2)) | ~np.all(np.isfinite(noise), axis=1)
        rows[bad] = 0.0
        noise[bad] = 0.0
        data = criteria.PoseData(rows, noise, None, cand, chains, s)
        G = criteria.gram(r0)                                       # (c, p, p)
        costs = Evaluator(data, criterion).addition_costs(G, float(np.sum(n0 ** 2)), len(Xc))
        costs[bad] = np.inf
    ex = np.asarray(list(exclude), int)
    if ex.size:
        costs[ex] = np.inf
    j = int(np.argmin(costs))
    index = j if np.isfinite(costs[j]) else None
    return NextBest(index, float(costs[j]), costs, time.perf_counter() - t0,
                    time.process_time() - c0)


# ------------------------------------------------------------------------------ accuracy
def positioning_jacobian(model, X_cam):
    """dX/dxi = -(dq/dX)^-1 dq/dxi at the poses X_cam (W, 3): (W, 3, c p), columns in the order
    of model.params.ravel(); the first-order positioning error of a parameter error."""
    X = np.atleast_2d(np.asarray(X_cam, float))
    _, B, A = model.jacobians(X)                                    # (W, c, p), (W, c, 3)
    W, c, p = B.shape
    Bfull = np.zeros((W, c, c * p))
    for j in range(c):
        Bfull[:, j, j * p:(j + 1) * p] = B[:, j]
    return -np.linalg.solve(A, Bfull)


def _covariance_parts(model, X_cam, camera_noise, encoder_noise, scale=None):
    """H (c, p, p) = (B_j^T B_j)^-1 per chain and S (c p, c p) = B^T R B over the poses, so the
    sandwich covariance of eq. 2's unweighted least squares is C = H S H (H block diagonal).
    With `scale` (c, p), of the parameters xi / scale (columns B * scale)."""
    X = np.atleast_2d(np.asarray(X_cam, float))
    _, B, A = model.jacobians(X)                                    # (n, c, p), (n, c, 3)
    n, c, p = B.shape
    if n <= p:
        raise DegeneratePoseSetError(f"{n} poses: the covariance needs at least {p + 1}")
    if scale is not None:
        B = B * scale
    R = residual_covariance(X, A, camera_noise, encoder_noise)     # (n, c, c)
    H = np.linalg.inv(np.einsum("nji,njk->jik", B, B))
    S = np.einsum("nji,njk,nkl->jikl", B, R, B).reshape(c * p, c * p)
    return H, S


def _column_scale(model, X_cam):
    """1 / the column norms of dq/dxi over the poses (c, p): tr(M C) is the same in xi / scale,
    where the update rounds less (hexapod, Gram condition ~1e7: ~2e-8 against ~5e-8)."""
    _, B, _ = model.jacobians(np.atleast_2d(np.asarray(X_cam, float)))
    return 1.0 / np.maximum(np.sqrt(np.einsum("njp,njp->jp", B, B)), 1e-300)


def residual_covariance(X, A, camera_noise, encoder_noise):
    """Cov of eps (eq. 1) between the chains of each pose: sigma_q^2 I + a_j^T Sigma_X a_k.

    X (n, 3) camera frame [m], A (n, c, 3) = dq/dX at X; the camera noise is shared by the
    chains of a pose, so the result (n, c, c) is full. [m^2]
    """
    SX = camera_noise.covariance(X)
    return A @ SX @ np.swapaxes(A, 1, 2) + encoder_noise.sigma ** 2 * np.eye(A.shape[1])


def _block_diag(H):
    c, p, _ = H.shape
    out = np.zeros((c * p, c * p))
    for j in range(c):
        out[j * p:(j + 1) * p, j * p:(j + 1) * p] = H[j]
    return out


def parameter_covariance(model, X_cam, camera_noise, encoder_noise):
    """Covariance (c p, c p) of the least-squares parameters of eq. 2 (all chains, unweighted as
    identify.py solves it) from the poses X_cam (n, 3) under the noise model, at `model`."""
    H, S = _covariance_parts(model, X_cam, camera_noise, encoder_noise)
    Hb = _block_diag(H)
    return Hb @ S @ Hb


def accuracy_additions(model, candidates_cam, collected_cam, camera_noise, encoder_noise,
                       workspace_cam):
    """Predicted workspace RMS error sqrt(tr(M C')) (m) of collected + each candidate: (M,).

    C' = H' S' H' is the exact sandwich covariance of the grown set, by a rank-one update per
    chain: with u_j = H_j b_j (b_j = dq_j/dxi_j at the candidate), d_j = 1 / (1 + b_j^T u_j),
    U = [u_j] (block columns), D = diag(d), P = U^T S U, Q = U^T M U, R_m the candidate's
    residual covariance (c x c) and K = S H M:
        tr(M C') = tr(M C) - 2 sum_j d_j (U^T K U)_jj + tr(D P D Q) + tr(D Q D R_m).
    NaN-free candidates only; an unreachable one gets +inf."""
    sc = _column_scale(model, collected_cam)
    H, S = _covariance_parts(model, collected_cam, camera_noise, encoder_noise, sc)
    Mw, _ = workspace_metric(model, workspace_cam)
    Mw = Mw * sc.reshape(-1)[:, None] * sc.reshape(-1)[None, :]    # D M D, D = diag(scale)
    Xm = np.atleast_2d(np.asarray(candidates_cam, float))
    with np.errstate(invalid="ignore"):
        _, B, A = model.jacobians(Xm)                               # (m, c, p), (m, c, 3)
    m, c, p = B.shape
    B = B * sc
    bad = ~(np.all(np.isfinite(B), axis=(1, 2)) & np.all(np.isfinite(A), axis=(1, 2)))
    B = np.where(bad[:, None, None], 0.0, B)
    A = np.where(bad[:, None, None], 0.0, A)
    Rm = residual_covariance(Xm, A, camera_noise, encoder_noise)   # (m, c, c)
    Hb = _block_diag(H)
    tr0 = np.trace(Mw @ Hb @ S @ Hb)
    U = np.matmul(H, B[..., None])[..., 0]                          # (m, c, p): H_j b_j
    d = 1.0 / (1.0 + np.einsum("mjp,mjp->mj", B, U))
    # U^T Z U, U block columns: one (m, c p) x (c p, c p) product, a dot per block (K: its
    # diagonal blocks only); the 4-index einsums they replace were 90 % of a call
    P, Q = (_block_form(U, Z) for Z in (S, Mw))
    Kd = (S @ Hb @ Mw).reshape(c, p, c, p)[np.arange(c), :, np.arange(c), :]     # (c, p, p)
    Kjj = np.einsum("mjq,mjq->mj", np.matmul(U[:, :, None, :], Kd)[:, :, 0, :], U)
    DPD = d[:, :, None] * P * d[:, None, :]
    DQD = d[:, :, None] * Q * d[:, None, :]
    tr = (tr0 - 2.0 * np.sum(d * Kjj, 1) + np.einsum("mjk,mkj->m", DPD, Q)
          + np.einsum("mjk,mkj->m", DQD, Rm))
    out = np.sqrt(np.clip(tr, 0.0, None))
    out[bad] = np.inf
    return out


def _block_form(U, Z):
    """(U^T Z U)_jk = u_j^T Z_jk u_k per candidate (m, c, c): U (m, c, p) the block columns of
    the rank-one updates, Z (c p, c p). One batched product per chain, then a dot per block."""
    m, c, p = U.shape
    V = np.matmul(U.transpose(1, 0, 2), Z.reshape(c, p, c * p))     # (c, m, c p): u_j^T Z_j.
    return np.einsum("jmkq,mkq->mjk", V.reshape(c, m, c, p), U)


def _psd_sqrt(C):
    w, V = np.linalg.eigh(0.5 * (C + C.T))
    return V * np.sqrt(np.clip(w, 0.0, None))


@dataclass
class Accuracy:
    """Predicted positioning accuracy over a workspace sample (m): expected RMS, its `level`
    quantile `bound`, and the 95th percentile over the points of the per-point RMS error."""

    rms: float
    bound: float
    level: float
    point_p95: float
    weights: np.ndarray = field(repr=False, default=None)   # generalized chi-square weights


def workspace_metric(model, workspace_cam):
    """M = mean_w G_w^T G_w (c p, c p): e_RMS^2 = d^T M d for a parameter error d. The error
    is the position's (m): for a 6-D mechanism the orientation rows of dX/dxi are left out, so
    the accuracy stays a length (its orientation error is another number, not added to it)."""
    G = positioning_jacobian(model, workspace_cam)[:, :3]
    if not np.all(np.isfinite(G)):
        raise InvalidInputError("a workspace point is singular or unreachable for the model; "
                                "sample the workspace inside the reachable region")
    return np.einsum("wki,wkj->ij", G, G) / G.shape[0], G


def predicted_accuracy(model, covariance, workspace_cam, level=DEFAULT_LEVEL, seed=0):
    """Accuracy from the parameter covariance (c p, c p) through the direct model (module doc).

    The quantile of the generalized chi-square uses a fixed set of seeded normal draws, so the
    bound is a deterministic function of (model, covariance, workspace)."""
    if not 0.0 < level < 1.0:
        raise InvalidInputError(f"level {level!r}: give a probability in (0, 1), e.g. 0.95")
    C = require_finite("parameter covariance", covariance)
    M, G = workspace_metric(model, workspace_cam)
    L = _psd_sqrt(C)
    w = np.clip(np.linalg.eigvalsh(L.T @ M @ L), 0.0, None)
    z = np.random.default_rng(seed).standard_normal((_QUANTILE_DRAWS, w.size))
    e2 = (z ** 2) @ w
    point = np.sqrt(np.einsum("wki,ij,wkj->w", G, C, G))
    return Accuracy(float(np.sqrt(w.sum())), float(np.sqrt(np.quantile(e2, level))),
                    float(level), float(np.percentile(point, 95)), w)


@dataclass
class StoppingRule:
    """Stop when the predicted `bound` (level quantile of the workspace RMS error) is at or
    below `target` metres, or when `max_poses` are measured."""

    target: float
    max_poses: int = 60
    level: float = DEFAULT_LEVEL

    def __post_init__(self):
        if not self.target > 0:
            raise InvalidInputError(f"target {self.target!r}: give a positive accuracy in m")
        if int(self.max_poses) < 1:
            raise InvalidInputError("max_poses must be at least 1")

    def check(self, accuracy, n_poses):
        """(stop, reason) for the accuracy predicted after n_poses."""
        if accuracy is not None and accuracy.bound <= self.target:
            return True, (f"predicted {100 * self.level:g} % workspace RMS error "
                          f"{accuracy.bound * 1e3:.4g} mm <= target {self.target * 1e3:.4g} mm")
        if n_poses >= self.max_poses:
            return True, f"pose limit {self.max_poses} reached"
        return False, ""


class AdaptiveRun:
    """The run mode's state and steps, for the calibrator and the planner's query.

    initial() -> the first poses (candidate indices); record(index, X_cam, q) after each
    sample, fail(index) for a pose that could not be reached or measured; update() identifies
    (identify.py, all chains, from the last estimate) and returns (stop, reason, Accuracy);
    next() -> the next candidate index (None when none is left). `criterion` is a criteria.TABLE
    name or ACCURACY; the initial set is always chosen with `initial_criterion` (DETMAX needs a
    criteria.TABLE criterion).
    """

    def __init__(self, model, candidates_base, camera_noise, encoder_noise, scaling, rule,
                 workspace_cam, criterion=ACCURACY, initial_criterion="C3", seed=0,
                 initial_restarts=20):
        self.apriori, self.rule = model, rule
        self.candidates = np.atleast_2d(require_finite("candidate poses", candidates_base))
        self.camera_noise, self.encoder_noise = camera_noise, encoder_noise
        self.scaling = np.asarray(scaling, float)
        self.workspace = np.atleast_2d(np.asarray(workspace_cam, float))
        self.criterion, self.initial_criterion = criterion, initial_criterion
        self.seed, self.initial_restarts = int(seed), int(initial_restarts)
        self.estimate, self.accuracy, self.result = model, None, None
        self.used, self.failed, self.X, self.q = [], [], [], []
        self.last_choice = None

    def initial(self):
        data = criteria.pose_data(self.apriori, self.candidates, self.camera_noise,
                                  self.encoder_noise, tuple(range(len(self.apriori.chain_names))),
                                  self.scaling)
        return initial_set(data, self.initial_criterion, self.initial_restarts, self.seed)

    def record(self, index, X_cam, q):
        self.used.append(int(index))
        self.X.append(require_finite("measured pose", X_cam).reshape(
            measurement_dim(self.apriori)))
        self.q.append(require_finite("measured joints", q).reshape(-1))

    def fail(self, index):
        self.failed.append(int(index))

    def update(self):
        """Identify from every sample so far and predict the accuracy; (stop, reason, Accuracy).
        Raises what identify raises (e.g. DegeneratePoseSetError before the set is complete)."""
        X, q = np.array(self.X), np.array(self.q)
        self.result = solve(IdentificationProblem(self.apriori, X, q, scaling=self.scaling,
                                                  x0=self.estimate.params))
        return self.adopt(self.result.params)

    def adopt(self, params):
        """Take an identification of every sample so far made elsewhere (the calibrator's, so
        its result and this run's choices share one estimate) as the current estimate and
        predict the accuracy; (stop, reason, Accuracy)."""
        X = np.array(self.X)
        self.estimate = self.apriori.with_params(np.asarray(params, float))
        C = parameter_covariance(self.estimate, X, self.camera_noise, self.encoder_noise)
        self.accuracy = predicted_accuracy(self.estimate, C, self.workspace, self.rule.level)
        stop, why = self.rule.check(self.accuracy, len(X))
        return stop, why, self.accuracy

    def next(self):
        """The next best candidate index at the current estimate, or None (the NextBest, with
        its time, is kept as `last_choice`)."""
        self.last_choice = next_best(
            self.estimate, self.candidates, np.array(self.X), self.camera_noise,
            self.encoder_noise, self.scaling, criterion=self.criterion,
            exclude=self.used + self.failed, workspace_cam=self.workspace)
        return self.last_choice.index
