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

from ..errors import DegenerateParameterizationError, InvalidInputError, require_finite
from .kinematics import (CHAIN_PARAMS, N_CHAIN_PARAMS, actuator_direction, angles_from_direction,
                         chain_inverse_unchecked, chain_jacobians)
from .mechanism import checked_inverse, moved_base_frame, newton_direct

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
    """An Orthoglide: 3x6 chain parameters (camera frame, SI) plus the base->camera transform.

    The first implementation of model.mechanism.Mechanism. `nominal()` is the IRCCyN prototype;
    `from_geometry()` builds another nominal geometry of the same family from data.
    """

    params: np.ndarray
    camera_centre: np.ndarray = field(default_factory=lambda: CAMERA_CENTRE_BASE.copy())
    R_bc: np.ndarray = field(default_factory=camera_rotation)
    home_base: np.ndarray = field(default_factory=lambda: np.zeros(3))
    workspace_box: tuple = (CUBE_LOW, CUBE_HIGH)
    reach: float = LEG_LENGTH
    chain_names: tuple = CHAINS
    actuator_range: tuple = None      # (q_min, q_max) [m], None: no limit
    max_leg_angle: float = None       # leg to actuator axis [rad] (the parallelogram's joints)

    param_names = CHAIN_PARAMS
    n_params = N_CHAIN_PARAMS
    joint_unit = "m"                  # linear actuators

    def __post_init__(self):
        self.params = require_finite("kinematic parameters", self.params).reshape(3, 6).copy()
        check_parameterization(self.params)

    @classmethod
    def nominal(cls, leg_length=LEG_LENGTH, camera_centre=CAMERA_CENTRE_BASE,
                look_at=WORKSPACE_CENTRE_BASE):
        """The a-priori model of the prototype, in the camera frame."""
        return cls.from_geometry({"leg_length": leg_length, "camera_centre": camera_centre,
                                  "look_at": look_at})

    @classmethod
    def from_geometry(cls, geometry):
        """A nominal Orthoglide from data (a dict, e.g. loaded from YAML), base frame, SI.

        Keys (all optional; the prototype's values by default):
          leg_length            L, one for all chains or one per chain            [m]
          actuator_directions   (3, 3) rows: the direction chain j's carriage travels for
                                growing q (the prototype: the base axes)
          carriage_points       (3, 3) rows: chain j's carriage at q = 0 (the prototype:
                                L e_j, so that q = 0 at the isotropic point)            [m]
          camera_centre, look_at  the camera's centre and the point its axis goes through [m]
          home                  where the robot is homed (the prototype: the origin)     [m]
          workspace_box         (low, high): the box the robot is used in              [m]
          joint_names           the three actuated joints (the prototype: CHAINS)
          actuator_range        (q_min, q_max) of every carriage (the prototype: none)   [m]
          max_leg_angle_deg     the largest leg/actuator angle the parallelogram's joints
                                allow (the prototype: none)                          [deg]
        With eq. 17's A = MB' - q u, MB'_j is the carriage point and u_j = -direction_j, both
        in the camera frame (q = 0 carriage offsets are absorbed in MB', sec. 4.1).
        """
        g = dict(geometry)
        unknown = set(g) - {"leg_length", "actuator_directions", "carriage_points",
                            "camera_centre", "look_at", "home", "workspace_box",
                            "joint_names", "actuator_range", "max_leg_angle_deg"}
        if unknown:
            raise InvalidInputError(f"unknown Orthoglide geometry keys {sorted(unknown)}")
        L = np.broadcast_to(np.asarray(g.get("leg_length", LEG_LENGTH), float), (3,))
        e = require_finite("actuator_directions", g.get("actuator_directions", np.eye(3)))
        if e.shape != (3, 3) or np.any(np.linalg.norm(e, axis=1) == 0):
            raise InvalidInputError("actuator_directions must be three non-zero 3D vectors")
        e = e / np.linalg.norm(e, axis=1, keepdims=True)
        A0 = require_finite("carriage_points", g.get("carriage_points", L[:, None] * e))
        centre = require_finite("camera_centre", g.get("camera_centre", CAMERA_CENTRE_BASE))
        box = tuple(float(v) for v in g.get("workspace_box", (CUBE_LOW, CUBE_HIGH)))
        look = g.get("look_at", np.full(3, 0.5 * (box[0] + box[1])))
        home = require_finite("home", g.get("home", np.zeros(3)))
        if A0.shape != (3, 3) or centre.shape != (3,) or home.shape != (3,) or len(box) != 2:
            raise InvalidInputError("carriage_points must be (3, 3), camera_centre and home 3D "
                                    "points, workspace_box (low, high)")
        R_bc = camera_rotation(centre, look)
        params = np.zeros((3, 6))
        for j in range(3):
            P_cam = R_bc.T @ (A0[j] - centre)
            psi, theta = angles_from_direction(R_bc.T @ (-e[j]))
            params[j] = [L[j], *P_cam, psi, theta]
        reach = float(np.max(L + np.linalg.norm(A0 - home, axis=1)) / 2)
        limits = {}
        if g.get("actuator_range") is not None:
            limits["actuator_range"] = tuple(float(v) for v in g["actuator_range"])
        if g.get("max_leg_angle_deg") is not None:
            limits["max_leg_angle"] = float(np.radians(g["max_leg_angle_deg"]))
        return cls(params, centre.copy(), R_bc, home.copy(), box, reach,
                   tuple(g.get("joint_names", CHAINS)), **limits)

    def with_params(self, params):
        return Orthoglide(np.asarray(params, float), self.camera_centre.copy(), self.R_bc.copy(),
                          self.home_base.copy(), self.workspace_box, self.reach,
                          self.chain_names, self.actuator_range, self.max_leg_angle)

    # frames -------------------------------------------------------------------------------
    def base_to_camera(self, X_base):
        return (np.asarray(X_base, float) - self.camera_centre) @ self.R_bc

    def camera_to_base(self, X_cam):
        return np.asarray(X_cam, float) @ self.R_bc.T + self.camera_centre

    # inverse model -----------------------------------------------------------------------
    def chain_jacobians(self, chain, xi, X_cam):
        """q, dq/dxi, dq/dX of eq. 17 for parameter sets xi (..., 6): every chain has the same
        form, so `chain` only says which one is meant."""
        return chain_jacobians(xi, X_cam)

    def rounding_scale(self, chain, xi):
        """|L| + |MB'|: with |X| and |q|, what q_c = R + sqrt(R^2 - S) is rounded relative to."""
        xi = np.asarray(xi, float)
        return np.abs(xi[..., 0]) + np.linalg.norm(xi[..., 1:4], axis=-1)

    def inverse(self, X_cam, chains=(0, 1, 2)):
        """q_c(X, xi) for the chosen chains, (..., len(chains)); raises on unreachable poses."""
        return checked_inverse(self, chain_inverse_unchecked, X_cam, chains,
                               "no real root of eq. 17")

    def jacobians(self, X_cam, chains=(0, 1, 2)):
        """q (..., c), dq/dxi (..., c, 6) and dq/dX (..., c, 3) for chains c."""
        chains = (0, 1, 2) if chains is None else chains
        return chain_jacobians(self.params[list(chains)], np.asarray(X_cam, float)[..., None, :])

    def leg_cosines(self, X_cam):
        """cos(leg, actuator) per chain (..., 3): 0 at a serial singularity, 1 at the isotropic
        point."""
        return self._cosines(self._unchecked(X_cam)[1])

    def _unchecked(self, X_cam):
        return chain_inverse_unchecked(self.params, np.asarray(X_cam, float)[..., None, :])

    def _cosines(self, disc):
        return np.sqrt(np.maximum(disc, 0.0)) / self.params[:, 0] * np.where(disc >= 0, 1, np.nan)

    def reachable(self, X_cam):
        """(...,) bool: every chain reaches X with its carriage in `actuator_range` and its
        leg within `max_leg_angle` of the actuator axis (no limit where None)."""
        q, disc = self._unchecked(X_cam)
        cos = self._cosines(disc)
        with np.errstate(invalid="ignore"):
            ok = np.isfinite(cos)
            if self.max_leg_angle is not None:
                ok &= cos >= np.cos(self.max_leg_angle)
            if self.actuator_range is not None:
                ok &= (q >= self.actuator_range[0]) & (q <= self.actuator_range[1])
        return np.all(ok, axis=-1)

    # direct model ------------------------------------------------------------------------
    def direct(self, q, X0_cam=None, tol=1e-12, max_iter=50):
        """Numerical direct model X(q), camera frame (mechanism.newton_direct).

        Starts from the nominal-geometry guess X_base = q (exact at the isotropic point) unless
        X0_cam is given. Raises InfeasiblePoseError if it does not converge.
        """
        return newton_direct(self, q, X0_cam, tol, max_iter)

    # the robot's base frame as the identified geometry places it ------------------------
    def base_frame(self, nominal):
        """(camera_centre (3,), R_bc (3, 3)) of the base frame where this model's actuators
        put it: the rigid motion (camera frame) that best carries `nominal`'s carriage travel
        directions onto this model's (Kabsch), about the encoder-zero point, which it carries
        onto this model's. X_base = camera_centre + R_bc X_cam, as `camera_to_base`. For the
        nominal model itself it is the nominal transform; for a robot moved rigidly relative to
        the camera it is that motion. What goes on /tf_static after a calibration."""
        d_nom = -actuator_direction(nominal.params[:, 4], nominal.params[:, 5])[0]   # (3, 3)
        d_id = -actuator_direction(self.params[:, 4], self.params[:, 5])[0]
        H = d_nom.T @ d_id                                   # H = sum_j d_nom_j d_id_j^T
        if np.linalg.svd(H, compute_uv=False)[1] < 1e-6 * np.linalg.norm(H):
            # parallel actuators (a linear Delta): the directions leave the rotation about
            # their axis free; the carriage points (MB', about their centroid) fix it
            P_nom = nominal.params[:, 1:4] - nominal.params[:, 1:4].mean(0)
            P_id = self.params[:, 1:4] - self.params[:, 1:4].mean(0)
            H = H + P_nom.T @ P_id / np.sum(P_nom ** 2)
        return moved_base_frame(nominal, H, nominal.direct(np.zeros(3)), self.direct(np.zeros(3)))
