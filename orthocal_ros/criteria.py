"""Pose-selection criteria: C1, C2, C3 (paper eq. 9, 10, 13-14), D/A/E-optimality, O1..O5.

Everything is computed from two per-pose quantities, precomputed once per candidate set:

* the scaled identification Jacobian rows  J_P,i = d eps_i / d eta = -(dq_c/dxi) diag(1/s)
  (eq. 6, with the extremal parameter scaling of `scaling.py`), one p-row per chain (p the
  mechanism's parameters per chain, 6 for the Orthoglide);
* the per-pose noise bound of eq. 14,      n_i = b_q_sup + |d eps_i / dX| b_X_sup(X_i),
  with |.| element-wise, d eps/dX = -dq_c/dX in the camera frame, and b_X_sup the camera's
  pose-dependent, anisotropic per-axis bound (measurement.py).

For a pose set, the chains are independent, so J_P^T J_P is block diagonal with one p x p Gram
block per chain; its singular values are the union of the blocks' ones. A set whose blocks fail
rank.py's rule costs +inf under every criterion. Then
    C1 = s_max / s_min                               (eq. 9)
    C2 = s_max / s_min^2                             (eq. 10)
    C3 = C2 * ||d eps||_sup,  ||d eps||_sup = sqrt(sum_i sum_j n_ij^2)     (eq. 13-14)
All are minimized. D, A, E are the classical optimal-design costs (-log det^(1/p), trace of the
inverse, 1/lambda_min of J^T J), also minimized. The observability indices O1..O5 (Borm & Menq
O1; inverse condition number O2; minimum singular value O3; noise amplification index
O4 = s_min^2 / s_max (Nahvi & Hollerbach); O5 = 1 / sum(1/s_i) (Sun & Hollerbach)) are
maximized; as costs they are negated.
"""
from dataclasses import dataclass

import numpy as np

from .errors import DegeneratePoseSetError, InvalidInputError
from .measurement import CONFIDENCE
from .rank import RANK_TOL, full_rank, scaled_rows  # noqa: F401  (RANK_TOL: the one rank rule)

MINIMIZED = ("C1", "C2", "C3", "D", "A", "E")
MAXIMIZED = ("O1", "O2", "O3", "O4", "O5")
CRITERIA = MINIMIZED + MAXIMIZED


@dataclass
class PoseData:
    """Precomputed per-candidate rows and noise bounds for the chosen chains."""

    rows: np.ndarray        # (M, c, p) scaled d eps / d eta
    noise: np.ndarray       # (M, c)    eq. 14 term b_q_sup + |d eps/dX| b_X_sup   [m]
    X_cam: np.ndarray       # (M, 3)
    X_base: np.ndarray      # (M, 3)
    chains: tuple
    scaling: np.ndarray     # (c, p)

    @property
    def size(self):
        return self.rows.shape[0]

    @property
    def n_params(self):
        """Parameters per chain (the mechanism's), so the least number of poses of a set."""
        return self.rows.shape[-1]

    def subset(self, indices):
        i = np.asarray(indices)
        return PoseData(self.rows[i], self.noise[i], self.X_cam[i], self.X_base[i],
                        self.chains, self.scaling)


def pose_data(model, X_base, camera_noise, encoder_noise, chains=(0,), scaling=None,
              confidence=CONFIDENCE):
    """Build PoseData for candidate poses X_base (M, 3) in the base frame."""
    from .scaling import extremal_scaling

    X_base = np.atleast_2d(np.asarray(X_base, float))
    X_cam = model.base_to_camera(X_base)
    chains = tuple(int(c) for c in chains)
    if scaling is None:
        scaling = extremal_scaling(model, X_cam, chains)
    scaling = np.asarray(scaling, float).reshape(len(chains), model.n_params)
    _, dq_dxi, dq_dX = model.jacobians(X_cam, chains)
    if not np.all(np.isfinite(dq_dxi)):
        raise InvalidInputError("a candidate pose is unreachable or singular for the model")
    rows = scaled_rows(dq_dxi, scaling)                        # eq. 6, scaled
    bX = camera_noise.bound(X_cam, confidence)                 # (M, 3) per camera axis
    noise = encoder_noise.bound(confidence) + np.einsum(       # eq. 14 inner term
        "mck,mk->mc", np.abs(dq_dX), bX)
    return PoseData(rows, noise, X_cam, X_base, chains, scaling)


def gram(rows):
    """Per-chain Gram blocks sum_i r_i^T r_i: rows (..., n, c, p) -> (..., c, p, p)."""
    return np.einsum("...nci,...ncj->...cij", rows, rows)


def costs_from_spectrum(lam, noise_sq, n_rows, criterion):
    """Criterion cost (to minimize) from the Gram eigenvalues lam (..., c, p).

    noise_sq is sum of n_ij^2 over the set (eq. 14 under the root), n_rows the number of
    residuals (for O1). Rank-deficient sets get +inf.
    """
    lam = np.asarray(lam, float)
    flat = lam.reshape(lam.shape[:-2] + (-1,))
    lmax = flat.max(-1)
    lmin = flat.min(-1)
    bad = ~full_rank(lmin, lmax)
    with np.errstate(divide="ignore", invalid="ignore"):
        smax, smin = np.sqrt(lmax), np.sqrt(np.where(bad, np.nan, lmin))
        if criterion == "C1":
            c = smax / smin                                        # eq. 9
        elif criterion == "C2":
            c = smax / smin ** 2                                   # eq. 10
        elif criterion == "C3":
            c = smax / smin ** 2 * np.sqrt(noise_sq)               # eq. 13-14
        elif criterion == "D":
            c = -np.mean(np.log(np.where(bad[..., None], np.nan, flat)), axis=-1)
        elif criterion == "A":
            c = np.sum(1.0 / flat, axis=-1)
        elif criterion == "E":
            c = 1.0 / lmin
        elif criterion in MAXIMIZED:
            s = np.sqrt(np.where(bad[..., None], np.nan, flat))
            if criterion == "O1":
                o = np.exp(np.mean(np.log(s), -1)) / np.sqrt(n_rows)
            elif criterion == "O2":
                o = smin / smax
            elif criterion == "O3":
                o = smin
            elif criterion == "O4":
                o = smin ** 2 / smax
            else:
                o = 1.0 / np.sum(1.0 / s, -1)
            c = -o
        else:
            raise InvalidInputError(f"unknown criterion {criterion!r}; choose from {CRITERIA}")
    return np.where(bad | ~np.isfinite(c), np.inf, c)


def check_criterion(criterion):
    if criterion not in CRITERIA:
        raise InvalidInputError(f"unknown criterion {criterion!r}; choose from {', '.join(CRITERIA)}")
    return criterion


def evaluate(data, indices, criterion):
    """Cost (minimized; O-indices negated) of the pose set `indices` of `data`."""
    check_criterion(criterion)
    idx = np.asarray(indices, int)
    lam = np.linalg.eigvalsh(gram(data.rows[idx]))
    noise_sq = np.sum(data.noise[idx] ** 2)
    return float(costs_from_spectrum(lam, noise_sq, idx.size * len(data.chains), criterion))


def report(data, indices):
    """All criteria of a pose set, as natural values (O-indices positive, D as det^(1/p))."""
    idx = np.asarray(indices, int)
    p = data.n_params
    if idx.size < p:          # each pose gives one row per chain; p parameters per chain
        raise DegeneratePoseSetError(
            f"{idx.size} poses cannot identify {p} parameters per chain; select at least {p}")
    lam = np.linalg.eigvalsh(gram(data.rows[idx]))
    noise_sq = np.sum(data.noise[idx] ** 2)
    out = {}
    for name in CRITERIA:
        v = float(costs_from_spectrum(lam, noise_sq, idx.size * len(data.chains), name))
        if name in MAXIMIZED:
            v = -v
        elif name == "D":
            v = float(np.exp(-v))
        out[name] = v
    out["noise_bound"] = float(np.sqrt(noise_sq))          # ||d eps||_sup, eq. 14 [m]
    out["sigma_max"] = float(np.sqrt(lam.max()))
    out["sigma_min"] = float(np.sqrt(max(lam.min(), 0.0)))
    return out


def per_chain_report(data, indices, criterion="C3"):
    """Criterion value of the set for each chain on its own (the paper's Table 2)."""
    out = {}
    for k, chain in enumerate(data.chains):
        sub = PoseData(data.rows[:, k:k + 1], data.noise[:, k:k + 1], data.X_cam, data.X_base,
                       (chain,), data.scaling[k:k + 1])
        out[chain] = evaluate(sub, indices, criterion)
    return out
