"""The covariance check of the vision tests: are position errors explained by the covariance
the chain reports?

With sigma_px estimated from the 2N - 6 residual dof, each Mahalanobis^2 / 3 of a position
error is F(3, 2N - 6) distributed; the mean over n independent frames must lie inside the
central 99 % interval of the mean of n such variables (computed by simulation, not tuned).
"""
import numpy as np
from scipy import stats


def mahalanobis2(error, covariance):
    e = np.asarray(error, float)
    return float(e @ np.linalg.solve(np.asarray(covariance, float), e))


def mean_m2_interval(nu, n, level=0.99, draws=200000, seed=1):
    """(lo, hi) of the mean of n variables 3 F(3, nu) at the central `level`."""
    null = 3.0 * stats.f.rvs(3, nu, size=(draws, n),
                             random_state=np.random.default_rng(seed)).mean(axis=1)
    a = 0.5 * (1 - level)
    lo, hi = np.quantile(null, [a, 1 - a])
    return float(lo), float(hi)
