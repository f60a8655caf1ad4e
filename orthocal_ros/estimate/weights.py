"""Weights of generalized least squares (paper eq. 3-4, 12): residual variances per pose.

Given each sample's camera-frame covariance Sigma_X,i and the encoder sigma_q, eq. 12 to first
order gives the variance of eps_ij (eq. 1)
    var_ij = sigma_q^2 + g_ij^T Sigma_X,i g_ij,   g_ij = dq_c,j/dX (X_i, xi_j)
and weighted identification (identify.py) runs the LM on the whitened residuals
eps_w = D eps, D = diag(var^-1/2) (eq. 4), i.e. on eq. 3 with W = diag(1/var).
A sample's Sigma_X,i is the covariance of its averaged window (`window_covariance`).
"""
import numpy as np

from ..errors import InvalidInputError, require_finite


def residual_variance(model, chain, X_cam, X_cov, encoder_sigma, xi=None):
    """var_i = sigma_q^2 + g_i^T Sigma_X,i g_i of eps_i (eq. 1), first order in eq. 12.

    X_cam (..., N, d) and X_cov (..., N, d, d) camera frame (m, m^2; d = 6: the orientation
    part in rad, rad^2, as a small rotation in the camera frame), encoder_sigma (m);
    g_i = dq_c,j/dX at (X_i, xi), xi (..., p) defaulting to model.params[chain].
    Returns (..., N) in m^2.
    """
    X = require_finite("measured poses X_cam", X_cam)
    C = require_finite("X_cov", X_cov)
    d = X.shape[-1]
    if d not in (3, 6) or C.shape != X.shape + (d,):
        raise InvalidInputError(f"X_cov has shape {C.shape}; give one {d} x {d} camera-frame "
                                f"covariance per pose of X_cam {X.shape}, i.e. {X.shape + (d,)}")
    if not np.all(np.linalg.eigvalsh(0.5 * (C + np.swapaxes(C, -1, -2))) >= 0):
        raise InvalidInputError("X_cov must be symmetric positive semi-definite")
    sq = float(require_finite("encoder_sigma", encoder_sigma))
    if sq < 0:
        raise InvalidInputError("encoder_sigma must be >= 0")
    xi = np.asarray(model.params[chain] if xi is None else xi, float)
    _, _, g = model.chain_jacobians(chain, xi[..., None, :], X)
    var = sq * sq + np.einsum("...i,...ij,...j->...", g, C, g)
    if not np.all(np.isfinite(var) & (var > 0)):
        raise InvalidInputError(
            "a residual variance is zero or not finite (pose on a serial singularity, or zero "
            "covariance with encoder_sigma 0); give encoder_sigma > 0 or drop that pose")
    return var


def window_covariance(covariances):
    """Covariance (N, 3, 3) of each averaged sample from its window's per-frame covariances.

    covariances: one (n_i, 3, 3) array per sample (the board_pose position covariances of the
    n_i frames averaged into it). The mean of n_i independent frames has covariance
    mean(Sigma_k) / n_i; frames of a static pose share their bias, which no averaging removes
    (so this is the random part only).
    """
    out = []
    for i, c in enumerate(covariances):
        c = require_finite(f"window covariances of sample {i}", c)
        if c.ndim != 3 or c.shape[1:] != (3, 3) or c.shape[0] < 1:
            raise InvalidInputError(f"sample {i}: give (n, 3, 3) per-frame position "
                                    f"covariances, got shape {c.shape}")
        out.append(c.mean(axis=0) / c.shape[0])
    return np.array(out).reshape(-1, 3, 3)
