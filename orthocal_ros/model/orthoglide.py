"""The three-chain Orthoglide: nominal prototype geometry, camera frame, inverse and direct models.

Frames (REP 103, SI units):
  base    robot base frame, origin at the isotropic point (where each leg lies along its
          actuator axis and dq/dX is the identity), axes along the three actuators.
  camera  origin at the camera centre of projection O, z along the optical axis. The camera sits
          at c = (0.300, -0.300, 0.430) m in base and looks at the centre of the prototype's
          workspace cube w = (-26.79, -26.79, -26.79) mm. z_C = (w - c)/|w - c|; y_C is the
          component of -z_B orthogonal to z_C ("image down" is "world down"); x_C = y_C x z_C.
          X_base = c + R_bc X_camera, with R_bc = [x_C y_C z_C] (columns).

Encoder zero: q = 0 at the isotropic point. The joint offsets A_0j are then absorbed in MB'_j,
as the paper says (sec. 4.1); this makes the angle columns of dq/dxi vanish at the isotropic
point. Chain j's nominal carriage sits at A_j(q) = (L + q) e_j in base (on the + side, as on
the prototype: then the cube corners are where the velocity transmission reaches 1/2 and 2),
so with eq. 17's A = MB' - q u the nominal parameters are MB'_j = L e_j and u_j = -e_j (both
expressed in the camera frame).
"""
from dataclasses import dataclass, field

import numpy as np

from ..errors import (DegenerateParameterizationError, InfeasiblePoseError, InvalidInputError,
                      require_finite)
from .kinematics import (CHAIN_PARAMS, angles_from_direction, chain_inverse_unchecked,
                         chain_jacobians)

CHAINS = ("x_axis", "y_axis", "z_axis")
LEG_LENGTH = 0.31025                                   # m, the IRCCyN prototype
CAMERA_CENTRE_BASE = np.array([0.300, -0.300, 0.430])  # m (paper, Fig. 2-3)
CUBE_LOW, CUBE_HIGH = -0.12679, 0.07321                 # m, prototype workspace cube
WORKSPACE_CENTRE_BASE = np.full(3, 0.5 * (CUBE_LOW + CUBE_HIGH))

# |sin theta| below this makes psi unidentifiable (u nearly parallel to the camera z axis).
MIN_SIN_THETA = np.sin(np.radians(5.0))


def camera_rotation(camera_centre=CAMERA_CENTRE_BASE, look_at=WORKSPACE_CENTRE_BASE):
    """R_bc whose columns are the camera axes x_C, y_C, z_C expressed in base."""
    z = np.asarray(look_at, float) - np.asarray(camera_centre, float)
    z /= np.linalg.norm(z)
    down = np.array([0.0, 0.0, -1.0])
    y = down - down.dot(z) * z
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    return np.column_stack([x, y, z])


def parameter_names(chains=CHAINS):
    """Flat names 'x_axis.L', 'x_axis.mb_x', ... in the order of `Orthoglide.params`."""
    return [f"{c}.{p}" for c in chains for p in CHAIN_PARAMS]


def check_parameterization(params):
    """Refuse parameters whose actuator axis is (nearly) parallel to the camera z axis."""
    params = np.asarray(params, float)
    sin_t = np.abs(np.sin(params[..., 5]))
    if np.any(sin_t < MIN_SIN_THETA):
        j = int(np.argmin(sin_t.reshape(-1)) % 3) if params.ndim > 1 else 0
        raise DegenerateParameterizationError(
            f"chain {CHAINS[j] if params.ndim > 1 else '?'}: actuator axis is within 5 deg of the "
            "camera optical axis (theta ~ 0 or pi), so psi cannot be identified; rotate the "
            "camera or express the model in a frame whose z is not along an actuator")


@dataclass
class Orthoglide:
    """An Orthoglide: 3x6 chain parameters (camera frame, SI) plus the base->camera transform."""

    params: np.ndarray
    camera_centre: np.ndarray = field(default_factory=lambda: CAMERA_CENTRE_BASE.copy())
    R_bc: np.ndarray = field(default_factory=camera_rotation)

    def __post_init__(self):
        self.params = require_finite("kinematic parameters", self.params).reshape(3, 6).copy()
        check_parameterization(self.params)

    @classmethod
    def nominal(cls, leg_length=LEG_LENGTH, camera_centre=CAMERA_CENTRE_BASE,
                look_at=WORKSPACE_CENTRE_BASE):
        """The a-priori model of the prototype, in the camera frame."""
        R_bc = camera_rotation(camera_centre, look_at)
        params = np.zeros((3, 6))
        for j in range(3):
            e = np.eye(3)[j]
            P_cam = R_bc.T @ (leg_length * e - camera_centre)
            u_cam = R_bc.T @ (-e)
            psi, theta = angles_from_direction(u_cam)
            params[j] = [leg_length, *P_cam, psi, theta]
        return cls(params, np.asarray(camera_centre, float).copy(), R_bc)

    def with_params(self, params):
        return Orthoglide(np.asarray(params, float), self.camera_centre.copy(), self.R_bc.copy())

    # frames -------------------------------------------------------------------------------
    def base_to_camera(self, X_base):
        return (np.asarray(X_base, float) - self.camera_centre) @ self.R_bc

    def camera_to_base(self, X_cam):
        return np.asarray(X_cam, float) @ self.R_bc.T + self.camera_centre

    # inverse model -----------------------------------------------------------------------
    def inverse(self, X_cam, chains=(0, 1, 2)):
        """q_c(X, xi) for the chosen chains, (..., len(chains)); raises on unreachable poses."""
        X_cam = require_finite("pose", X_cam)
        q, disc = chain_inverse_unchecked(self.params[list(chains)], X_cam[..., None, :])
        if np.any(~(disc >= 0.0)):
            idx = np.argwhere(~(disc >= 0.0))[0]
            raise InfeasiblePoseError(
                f"pose {tuple(idx[:-1])} is unreachable by chain {CHAINS[chains[idx[-1]]]} "
                "(no real root of eq. 17); it lies outside the workspace")
        return q

    def jacobians(self, X_cam, chains=(0, 1, 2)):
        """q (..., c), dq/dxi (..., c, 6) and dq/dX (..., c, 3) for chains c."""
        return chain_jacobians(self.params[list(chains)], np.asarray(X_cam, float)[..., None, :])

    def leg_cosines(self, X_cam):
        """cos(leg, actuator) per chain (..., 3): 0 at a serial singularity, 1 at the isotropic point."""
        q, disc = chain_inverse_unchecked(self.params, np.asarray(X_cam, float)[..., None, :])
        return np.sqrt(np.maximum(disc, 0.0)) / self.params[:, 0] * np.where(disc >= 0, 1, np.nan)

    # direct model ------------------------------------------------------------------------
    def direct(self, q, X0_cam=None, tol=1e-12, max_iter=50):
        """Numerical direct model X(q), camera frame, by Newton on q_c(X) = q (batched).

        Starts from the nominal-geometry guess X_base = q (exact at the isotropic point) unless
        X0_cam is given. Raises InfeasiblePoseError if it does not converge (q outside the
        reachable joint space or at a parallel singularity).
        """
        q = require_finite("joint values", q)
        X = self.base_to_camera(q) if X0_cam is None else np.array(X0_cam, float)
        X = np.broadcast_to(X, q.shape).copy()
        for _ in range(max_iter):
            qc, _, J = chain_jacobians(self.params, X[..., None, :])
            r = qc - q
            with np.errstate(invalid="ignore"):
                ok = np.isfinite(r).all(-1) & (np.abs(np.linalg.det(J)) > 1e-12)
            if not np.all(ok):
                break
            X -= np.linalg.solve(J, r[..., None])[..., 0]
            if np.all(np.abs(r) < tol):
                break
        qc, _ = chain_inverse_unchecked(self.params, X[..., None, :])
        err = np.where(np.isfinite(qc), np.abs(qc - q), np.inf)
        if not np.all(err < 1e-9):
            raise InfeasiblePoseError(
                f"direct model did not converge (max joint mismatch {err.max():.3g} m): the "
                "joint values are outside the reachable joint space or near a parallel singularity")
        return X


def cube_grid(n_per_axis, low=CUBE_LOW, high=CUBE_HIGH):
    """Equally spaced n^3 grid of the prototype cube, base frame, (n^3, 3)."""
    if n_per_axis < 2:
        raise InvalidInputError("a workspace grid needs at least 2 points per axis")
    g = np.linspace(low, high, n_per_axis)
    return np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)


def singularity_bounded_grid(model, n_per_axis, min_leg_cosine, min_direct_transmission=0.0,
                             extent=LEG_LENGTH):
    """Grid of the workspace bounded only by singularities (configuration 2), base frame.

    Keeps the points of an n^3 grid of [-extent, extent]^3 at which every chain's leg/actuator
    cosine is at least `min_leg_cosine` (the margin to the serial singularities) and the
    smallest singular value of dq/dX is at least `min_direct_transmission` (the margin to the
    parallel singularities), evaluated on `model` (the a-priori model: the planner knows
    nothing better). Of those, only the grid-connected region that holds the isotropic point
    is kept: pockets beyond a parallel singularity cannot be reached from home.
    """
    from scipy import ndimage

    g = np.linspace(-extent, extent, n_per_axis)
    pts = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    X = model.base_to_camera(pts)
    cos = model.leg_cosines(X)
    keep = np.all(cos >= min_leg_cosine, axis=-1)
    if min_direct_transmission > 0:
        _, _, J = model.jacobians(X[keep])
        sub = keep.copy()
        sub[keep] = np.linalg.svd(J, compute_uv=False)[:, -1] >= min_direct_transmission
        keep = sub
    labels, _ = ndimage.label(keep.reshape((n_per_axis,) * 3))
    home = np.unravel_index(np.argmin(np.linalg.norm(pts, axis=1)), labels.shape)
    if labels[home] == 0:
        raise InvalidInputError("the isotropic point itself violates the singularity margins")
    return pts[(labels == labels[home]).reshape(-1)]
