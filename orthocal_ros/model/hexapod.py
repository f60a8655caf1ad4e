"""The Gough-Stewart hexapod on the Mechanism protocol: six struts, a 6-DOF platform, poses.

Mechanism. Six prismatic struts join base joints A_i to platform joints B_i; the platform
(and the calibration board on it) moves in position and orientation, so the measurement is
the board's full pose X = (p, r) in the camera frame (6 numbers, hexapod_kinematics.py), and
`measurement_dim` is 6 where the translational families have 3. Per leg the inverse model is
q_i = |p + R B_i - A_i| - l0_i with 7 parameters (A_i in the camera frame, B_i in the board
frame, the strut length at encoder zero l0_i): 42 in all, the model of Wampler, Hollerbach and
Arai (IEEE Trans. Robot. Autom. 11 (1995) 710-724, the implicit loop method) and Zhuang
(1997) for a hexapod calibrated from full-pose measurements.

Identifiability (why 7 a leg). A leg constrains the pose only through its sphere
|p + R B - A| = q + l0: three centre coordinates (A), three points on the platform (B) and
one radius offset (l0). Expressing A in the camera frame and B in the board frame absorbs the
two rigid transforms a calibration cannot see (base -> camera, platform -> board), so no
combination of the 7 is left free when the poses vary in orientation: the rank rule
(rank.py) says 7 for every leg on the shipped box grid (test_hexapod.py). With positions
only (no orientation change) B and p cannot be told apart (B enters as R B + p): the rank
drops to 4 (A + B as one point, l0), which is what the orientation measurement buys.

Frames (REP 103, SI): base origin at the platform's home pose (its centre at home), z up; a
pose in base is (p, r) of the platform, r the rotation vector from its home orientation. The
board is the platform frame (the mounting offset is absorbed in B). The camera as the other
families': X_base = c + R_bc X_cam for positions, R_base = R_bc R_cam for orientations.
Joint limits: the struts' stroke (actuator_range on q, m) and the passive joints' cone: the
angle between a strut and its home direction at both joints (max_joint_angle).
"""
from dataclasses import dataclass

import numpy as np

from ..errors import InfeasiblePoseError, InvalidInputError, require_finite
from .hexapod_kinematics import (CHAIN_PARAMS, N_CHAIN_PARAMS, chain_inverse_unchecked,
                                 chain_jacobians, leg_vectors, rotation_matrix, rotation_vector)
from .mechanism import checked_inverse, moved_base_frame
from .orthoglide import camera_rotation

CHAINS = tuple(f"leg_{i}" for i in range(1, 7))
GEOMETRY_KEYS = {"base_joints", "platform_joints", "home_height", "camera_centre", "look_at",
                 "home", "workspace_box", "orientation_range_deg", "joint_names",
                 "actuator_range", "max_joint_angle_deg"}


@dataclass
class Hexapod:
    """A hexapod: 6x7 leg parameters (module doc), the base -> camera transform, the
    prototype's workspace (a position box and an orientation range about home) and the
    joint limits."""

    params: np.ndarray
    camera_centre: np.ndarray
    R_bc: np.ndarray
    home_base: np.ndarray              # (6,) p, r of the platform at home, base frame
    workspace_box: tuple               # (low, high) of each position coordinate [m]
    reach: float
    orientation_range: float = np.radians(10.0)   # |tilt| about each base axis at most [rad]
    chain_names: tuple = CHAINS
    actuator_range: tuple = (-0.15, 0.15)        # strut stroke around encoder zero [m]
    max_joint_angle: float = np.radians(25.0)    # strut from its home direction [rad]
    home_directions: np.ndarray = None           # (6, 3) struts' home directions, camera
    param_names = CHAIN_PARAMS
    n_params = N_CHAIN_PARAMS
    joint_unit = "m"                    # prismatic struts
    measurement_dim = 6                 # board position and orientation

    def __post_init__(self):
        self.params = require_finite("kinematic parameters", self.params).reshape(6, 7).copy()
        if self.home_directions is None:
            home = self.base_to_camera(self.home_base)
            l_vec, _, _ = leg_vectors(self.params, home)
            self.home_directions = l_vec / np.linalg.norm(l_vec, axis=-1, keepdims=True)

    @classmethod
    def from_geometry(cls, g):
        """A nominal hexapod from data (a mechanism file's `geometry`), base frame, SI.

        Keys: base_joints (6, 3) in a frame with z up through the base's centre, platform_joints
        (6, 3) in the platform frame, home_height (the platform frame's height above the base
        joints' frame at home) [m]; camera_centre, look_at, home (6: p, r), workspace_box [m],
        orientation_range_deg, joint_names, actuator_range [m], max_joint_angle_deg. The
        encoder zero is the home strut length (q = 0 at home, as the Orthoglide's)."""
        unknown = set(g) - GEOMETRY_KEYS
        if unknown:
            raise InvalidInputError(f"unknown hexapod geometry keys {sorted(unknown)}")
        A = require_finite("base_joints", g["base_joints"])
        B = require_finite("platform_joints", g["platform_joints"])
        if A.shape != (6, 3) or B.shape != (6, 3):
            raise InvalidInputError("base_joints and platform_joints must be six 3D points each")
        A_base = A - np.array([0.0, 0.0, float(g["home_height"])])   # base origin: home pose
        centre = require_finite("camera_centre", g["camera_centre"])
        box = tuple(float(v) for v in g["workspace_box"])
        look = require_finite("look_at", g.get("look_at", np.full(3, 0.5 * (box[0] + box[1]))))
        home = require_finite("home", g.get("home", np.zeros(6)))
        if home.shape != (6,):
            raise InvalidInputError("home must be a pose: x, y, z [m], rotation vector [rad]")
        R_bc = camera_rotation(centre, look)
        P_home = home[:3] + B @ rotation_matrix(home[3:]).T          # platform joints, base
        l0 = np.linalg.norm(P_home - A_base, axis=1)
        params = np.column_stack([(A_base - centre) @ R_bc, B, l0])
        lim = {}
        if g.get("actuator_range") is not None:
            lim["actuator_range"] = tuple(float(v) for v in g["actuator_range"])
        if g.get("max_joint_angle_deg") is not None:
            lim["max_joint_angle"] = float(np.radians(g["max_joint_angle_deg"]))
        if g.get("orientation_range_deg") is not None:
            lim["orientation_range"] = float(np.radians(g["orientation_range_deg"]))
        reach = float(np.max(l0) + np.max(np.abs(lim.get("actuator_range", (0.15,)))))
        return cls(params, centre.copy(), R_bc, home.copy(), box, reach,
                   chain_names=tuple(g.get("joint_names", CHAINS)), **lim)

    def with_params(self, params):
        return Hexapod(np.asarray(params, float), self.camera_centre.copy(), self.R_bc.copy(),
                       self.home_base.copy(), self.workspace_box, self.reach,
                       self.orientation_range, self.chain_names, self.actuator_range,
                       self.max_joint_angle, self.home_directions)

    # frames -------------------------------------------------------------------------------
    def base_to_camera(self, X_base):
        """Poses (..., 6) base -> camera; points (..., 3) too (their position part)."""
        X = np.asarray(X_base, float)
        p = (X[..., :3] - self.camera_centre) @ self.R_bc
        if X.shape[-1] == 3:
            return p
        R = np.einsum("ji,...jk->...ik", self.R_bc, rotation_matrix(X[..., 3:6]))
        return np.concatenate([p, rotation_vector(R)], axis=-1)

    def camera_to_base(self, X_cam):
        X = np.asarray(X_cam, float)
        p = X[..., :3] @ self.R_bc.T + self.camera_centre
        if X.shape[-1] == 3:
            return p
        R = np.einsum("ij,...jk->...ik", self.R_bc, rotation_matrix(X[..., 3:6]))
        return np.concatenate([p, rotation_vector(R)], axis=-1)

    # inverse model -----------------------------------------------------------------------
    def chain_jacobians(self, chain, xi, X_cam):
        """q, dq/dxi (..., 7), dq/dX (..., 6) for parameter sets xi; every leg has one form."""
        return chain_jacobians(xi, X_cam)

    def rounding_scale(self, chain, xi):
        """|A| + |B| + |l0|: q is a difference of lengths up to about this."""
        xi = np.asarray(xi, float)
        return (np.linalg.norm(xi[..., 0:3], axis=-1) + np.linalg.norm(xi[..., 3:6], axis=-1)
                + np.abs(xi[..., 6]))

    def inverse(self, X_cam, chains=None):
        """q (..., c) of the chosen legs (a strut always has a length)."""
        chains = tuple(range(6)) if chains is None else chains
        return checked_inverse(self, chain_inverse_unchecked, X_cam, chains, "no strut length")

    def jacobians(self, X_cam, chains=None):
        """q (..., c), dq/dxi (..., c, 7) and dq/dX (..., c, 6) for legs c."""
        chains = tuple(range(6)) if chains is None else chains
        return chain_jacobians(self.params[list(chains)], np.asarray(X_cam, float)[..., None, :])

    def joint_angles(self, X_cam):
        """(..., 6) the angle [rad] of each strut from its home direction (both passive joints
        turn by it: the base joint about A, the platform's about B, with R's tilt added)."""
        l_vec, _, R = leg_vectors(self.params, np.asarray(X_cam, float)[..., None, :])
        u = l_vec / np.linalg.norm(l_vec, axis=-1, keepdims=True)
        base = np.einsum("...k,...k->...", u, self.home_directions)
        # the platform joint sees the strut in the platform's frame
        u_p = np.einsum("...ji,...j->...i", R, u)
        X_home = self.base_to_camera(self.home_base)
        R_home = rotation_matrix(X_home[3:6])
        plat = np.einsum("...k,...k->...", u_p, self.home_directions @ R_home)
        return np.arccos(np.clip(np.minimum(base, plat), -1.0, 1.0))

    def leg_cosines(self, X_cam):
        """Margin per leg in [0, 1] (..., 6): a strut's dq/dX has unit norm everywhere, so
        the margin that matters is its passive joints': cos of the strut's angle from its
        home direction (1 at home, cos max_joint_angle at the limit)."""
        return np.cos(self.joint_angles(X_cam))

    def reachable(self, X_cam):
        """(...,) bool: every strut within its stroke and its joints within their cone."""
        X_cam = np.asarray(X_cam, float)
        q, _ = chain_inverse_unchecked(self.params, X_cam[..., None, :])
        with np.errstate(invalid="ignore"):
            ok = ((q >= self.actuator_range[0]) & (q <= self.actuator_range[1])
                  & (self.joint_angles(X_cam) <= self.max_joint_angle))
        return np.all(ok, axis=-1)

    # direct model ------------------------------------------------------------------------
    def direct(self, q, X0_cam=None, tol=1e-12, max_iter=50):
        """Numerical direct model X(q) (..., 6), camera frame: Newton on the six legs with the
        orientation updated multiplicatively (R <- exp([dtheta]x) R, the Jacobian's own
        orientation error), from home unless X0_cam is given."""
        q = require_finite("joint values", q)
        X0 = self.base_to_camera(self.home_base) if X0_cam is None else X0_cam
        X = np.array(np.broadcast_to(X0, q.shape[:-1] + (6,)), float)
        R = rotation_matrix(X[..., 3:6])
        for _ in range(max_iter):
            Xk = np.concatenate([X[..., :3], rotation_vector(R)], axis=-1)
            qc, _, J = self.jacobians(Xk)
            r = qc - q
            if np.all(np.abs(r) < tol):
                break
            with np.errstate(invalid="ignore"):
                if not np.all(np.abs(np.linalg.det(J)) > 1e-12):
                    break
                d = np.linalg.solve(J, -r[..., None])[..., 0]
            X[..., :3] += d[..., :3]
            R = rotation_matrix(d[..., 3:6]) @ R
        X = np.concatenate([X[..., :3], rotation_vector(R)], axis=-1)
        with np.errstate(invalid="ignore"):
            err = np.abs(self.jacobians(X)[0] - q)
        if not np.all(err < 1e-9):
            raise InfeasiblePoseError(
                f"direct model did not converge (max strut mismatch {np.nanmax(err):.3g} m): the "
                "strut lengths are outside the reachable joint space or near a singularity")
        return X

    def base_frame(self, nominal):
        """(camera_centre, R_bc) of the base frame where this model's base joints put it: the
        rigid motion (Kabsch) carrying `nominal`'s A_i onto this model's, about their centroid
        (as the other families' base_frame)."""
        A_nom, A_id = nominal.params[:, :3], self.params[:, :3]
        c_nom, c_id = A_nom.mean(0), A_id.mean(0)
        H = (A_nom - c_nom).T @ (A_id - c_id)
        return moved_base_frame(nominal, H, c_nom, c_id)
