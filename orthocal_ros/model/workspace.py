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


def measurement_dim(model):
    """How many numbers a measured pose has: 3 (a position: the translational families) or
    6 (position and orientation: the hexapod)."""
    return int(getattr(model, "measurement_dim", 3))


def box_poses(model, n_per_axis):
    """Poses (base frame) sampling the prototype's workspace: the n^3 grid of its position box,
    and, for a 6-D mechanism, at each point the home orientation and the +-orientation_range
    tilts about each base axis ((7 n^3, 6): rotation vectors)."""
    pts = cube_grid(n_per_axis, *model.workspace_box)
    if measurement_dim(model) == 3:
        return pts
    a = float(model.orientation_range)
    tilts = np.vstack([np.zeros(3), a * np.eye(3), -a * np.eye(3)])
    home = np.asarray(model.home_base, float)
    P = np.repeat(pts + home[:3], len(tilts), axis=0)
    R = np.tile(tilts + home[3:6], (len(pts), 1))
    return np.concatenate([P, R], axis=1)


def transmission(model, X_cam):
    """(...,) the smallest singular value of dq/dX: 0 at a parallel singularity."""
    _, _, J = model.jacobians(np.asarray(X_cam, float))
    with np.errstate(invalid="ignore"):
        return np.linalg.svd(J, compute_uv=False)[..., -1]


def home_transmission(model):
    """transmission at the mechanism's home: the unit the parallel margins are counted in."""
    return float(transmission(model, model.base_to_camera(model.home_base)))


def pose_region_grid(model, spacing, scale=2.0, min_direct_transmission=0.0):
    """Poses (base) of a 6-D mechanism's workspace beyond the prototype's (configuration 2):
    positions on a grid of `spacing` over the box scaled by `scale` about home, each with the
    home orientation and tilts of +-scale * orientation_range about each base axis; kept where
    the model reaches them within its joint limits with the smallest singular value of dq/dX
    at least `min_direct_transmission` times home's, at positions whose home-orientation pose
    is grid-connected to home (the platform cannot cross a singularity to get elsewhere)."""
    lo, hi = model.workspace_box
    half = 0.5 * scale * (hi - lo)
    n = int(round(2 * half / spacing)) + 1
    home = np.asarray(model.home_base, float)
    g = np.linspace(-half, half, n)
    pts = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3) + home[:3]
    a = scale * float(model.orientation_range)
    tilts = np.vstack([np.zeros(3), a * np.eye(3), -a * np.eye(3)]) + home[3:6]
    poses = np.concatenate([np.repeat(pts, len(tilts), 0), np.tile(tilts, (len(pts), 1))], 1)
    X = model.base_to_camera(poses)
    with np.errstate(invalid="ignore"):
        keep = model.reachable(X)
        if min_direct_transmission > 0:
            sub = keep.copy()
            sub[keep] = (transmission(model, X[keep])
                         >= min_direct_transmission * home_transmission(model))
            keep = sub
    keep = keep.reshape(len(pts), len(tilts))
    labels, _ = ndimage.label(keep[:, 0].reshape((n,) * 3))
    centre = np.unravel_index(np.argmin(np.linalg.norm(pts - home[:3], axis=1)), labels.shape)
    if labels[centre] == 0:
        raise InvalidInputError("the home pose itself violates the workspace margins")
    connected = (labels == labels[centre]).reshape(-1)
    return poses[(keep & connected[:, None]).reshape(-1)]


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
