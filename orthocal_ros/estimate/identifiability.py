"""The online gate: can these samples identify every chain? (before any identification runs)

A run identifies only once its samples pass `identifiability`: enough samples for a residual
variance (`min_samples_online`: p parameters + 1 per chain) and a scaled Jacobian of full rank
by rank.py's rule, the one the planner and the identifier (lm.check_start) apply, so the
three cannot disagree.
"""
import numpy as np

from ..model.rank import deficient_chains, scaled_rows
from ..model.geometry import FEWEST_PARAMS


def min_samples_online(n_params):
    """Online estimates need one redundant equation per chain (residual dof >= 1, so a residual
    variance and thus a covariance exist) besides the n_params of a chain."""
    return int(n_params) + 1


# The fewest any family needs (6 + 1 = 7: the Orthoglide, the linear Delta; the rotary Delta
# needs 8 + 1 = 9): the pose-count parameters' static bound, a mechanism's own checked with it.
MIN_SAMPLES_ONLINE = min_samples_online(FEWEST_PARAMS)


def identifiability(model, X_cam, chains, scaling=None):
    """None if the poses X_cam can identify every chain's parameters, else the reason.

    Rule: N >= min_samples_online(p) (p parameters per chain + 1 residual dof) and, per chain,
    a scaled Jacobian -dq/dxi diag(1/s) of full rank p by rank.py's rule (the planner's and the
    identifier's). scaling None: unscaled (s = 1).
    """
    X_cam = np.asarray(X_cam, float).reshape(-1, 3)
    need = min_samples_online(model.n_params)
    if len(X_cam) < need:
        return f"{len(X_cam)} samples; identification needs at least {need}"
    _, J, _ = model.jacobians(X_cam, chains)                     # (N, c, p)
    s = 1.0 if scaling is None else np.asarray(scaling, float).reshape(len(chains), -1)
    rows = scaled_rows(J, s)
    if not np.all(np.isfinite(rows)):
        return "a sample is at a singular or unreachable pose of the a-priori model"
    bad = deficient_chains(rows)
    if bad:
        names = [model.chain_names[chains[k]] for k in bad]
        return (f"the samples are rank deficient for chain(s) {', '.join(names)}; "
                "add samples at other poses")
    return None
