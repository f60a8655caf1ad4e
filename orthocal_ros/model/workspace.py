"""Workspace grids of any mechanism: the prototype's box, and the region bounded only by its
singularities (the paper's configuration 2, sec. 4.3), with the margins a configuration picks.

The margins are mechanism-neutral: the serial one is on `leg_cosines` (in [0, 1] for every
family), the parallel one on the smallest singular value of dq/dX *relative to its value at
home* (dq/dX is dimensionless for linear actuators, rad/m for revolute ones; the Orthoglide's
isotropic home has 1, so for it the relative and the absolute margin are the same number).
"""
import numpy as np
from scipy import ndimage

from ..errors import InvalidInputError


def cube_grid(n_per_axis, low, high):
    """Equally spaced n^3 grid of the cube [low, high]^3, base frame, (n^3, 3)."""
    if n_per_axis < 2:
        raise InvalidInputError("a workspace grid needs at least 2 points per axis")
    g = np.linspace(low, high, n_per_axis)
    return np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)


def transmission(model, X_cam):
    """(...,) the smallest singular value of dq/dX: 0 at a parallel singularity."""
    _, _, J = model.jacobians(np.asarray(X_cam, float))
    with np.errstate(invalid="ignore"):
        return np.linalg.svd(J, compute_uv=False)[..., -1]


def home_transmission(model):
    """transmission at the mechanism's home: the unit the parallel margins are counted in."""
    return float(transmission(model, model.base_to_camera(model.home_base)))


def singularity_bounded_grid(model, n_per_axis, min_leg_cosine, min_direct_transmission=0.0,
                             extent=None):
    """Grid of the workspace bounded only by singularities (configuration 2), base frame.

    Keeps the points of an n^3 grid of home + [-extent, extent]^3 (extent: model.reach) that
    the model reaches within its joint limits (`reachable`), at which every chain's leg cosine
    is at least `min_leg_cosine` (the margin to the serial singularities) and the smallest
    singular value of dq/dX is at least `min_direct_transmission` times its value at home (the
    margin to the parallel singularities), evaluated on `model` (the a-priori model: the
    planner knows nothing better). Of those, only the grid-connected region that holds home is
    kept: pockets beyond a parallel singularity cannot be reached from there.
    """
    extent = model.reach if extent is None else extent
    g = np.linspace(-extent, extent, n_per_axis)
    pts = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3) + model.home_base
    X = model.base_to_camera(pts)
    with np.errstate(invalid="ignore"):
        keep = np.all(model.leg_cosines(X) >= min_leg_cosine, axis=-1) & model.reachable(X)
    if min_direct_transmission > 0:
        sub = keep.copy()
        sub[keep] = (transmission(model, X[keep])
                     >= min_direct_transmission * home_transmission(model))
        keep = sub
    labels, _ = ndimage.label(keep.reshape((n_per_axis,) * 3))
    home = np.unravel_index(np.argmin(np.linalg.norm(pts - model.home_base, axis=1)),
                            labels.shape)
    if labels[home] == 0:
        raise InvalidInputError("the home point itself violates the singularity margins; "
                                "lower the margins")
    return pts[(labels == labels[home]).reshape(-1)]
