"""The rotary Delta (Clavel's Delta) on the Mechanism protocol: geometry, inverse, direct model.

Mechanism. Three revolute actuators on the base, 120 deg apart, each drive an arm of length
La; a parallelogram forearm of length Lb joins the arm's end to the travelling platform, which
only translates. The model identified is, per chain, the parallelogram replaced by its
equivalent link (as the paper's Orthoglide model, sec. 4.1, eq. 15-16) and the chain written as
an inverse model q_j = q_c,j(X, xi_j) in the camera frame (delta_kinematics.py): the arm's
circle (actuated joint A_j, axis w_j, radius La_j), the arm's phase at encoder zero q0_j, the
forearm length Lb_j. The complete geometric error model of the Delta (54 parameters: each
parallelogram's four bars and joints, e.g. Actuators 13 (2024) 219) and its reductions go back
to Vischer and Clavel, Robotica 16 (1998) 207-218; the `search` tool reached neither paper's
identifiability tables, so the per-chain model here is justified by the rank analysis below
and its test, not by their numbers.

Identifiability (why 8 parameters a chain). End-effector positions X and joint values q_j
determine chain j only through the set of (X, q_j) satisfying the loop equation
|X + p_j - A_j - La a_j(q_j + q0_j)| = Lb_j. Because the platform only translates:
  * the base joint A_j and the platform joint offset p_j (from the measured point M) enter
    only through D_j = A_j - p_j: moving both by the same vector changes no joint value (3
    combinations; a model with A and p separately has rank 8 of 11, test_delta.py);
  * an elbow offset along the axis (the parallelogram's upper bar off the arm's plane) is a
    shift of D_j along w_j; an offset of the elbow within the arm's plane is a longer arm and
    another phase: both are absorbed in (D, La, q0);
  * what remains is a circle in space (centre 3, normal 2, radius 1), the phase of the arm
    on it at encoder zero (1) and the sphere radius Lb (1): 8 parameters, each of which moves
    the joint value differently. The rank rule (rank.py) says full rank (8) for every chain
    on a grid of reachable points of the prototype's workspace: on the shipped delta.yaml's
    5^3 box grid, lam_min / lam_max of the scaled Gram block is 2.7e-5 (arm_1) and 7.9e-6
    (arm_2, arm_3), 5 orders above RANK_TOL = 1e-10 (the Orthoglide's cube: ~2.9e-4), so it is
    identifiable from exact data but worse conditioned than the Orthoglide (test_delta.py).
The axis is parameterized by the Orthoglide's angles (psi, theta), which degenerate when the
axis is along the camera's optical axis (refused, as for the Orthoglide).

Frames (REP 103, SI): base has its origin at the centre of the prototype's workspace cube, z up
along the symmetry axis, chain j's actuator at azimuth alpha_j in the plane z = h; the joint
value q_j is the arm's angle below the horizontal (0: arm pointing radially out, positive
down), as the Delta's usual convention. Camera as the Orthoglide's: X_base = c + R_bc X_cam.
"""
from dataclasses import dataclass

import numpy as np

from ..errors import DegenerateParameterizationError, InvalidInputError, require_finite
from .delta_kinematics import (CHAIN_PARAMS, N_CHAIN_PARAMS, axis_frame, chain_inverse_unchecked,
                               chain_jacobians, chain_vectors)
from .kinematics import angles_from_direction
from .mechanism import checked_inverse, moved_base_frame, newton_direct
from .orthoglide import MIN_SIN_THETA, camera_rotation

CHAINS = ("arm_1", "arm_2", "arm_3")
GEOMETRY_KEYS = {"arm_length", "forearm_length", "base_radius", "platform_radius",
                 "actuator_height", "azimuths_deg", "encoder_zero_deg", "camera_centre",
                 "look_at", "home", "workspace_box", "joint_names", "actuator_range_deg",
                 "max_skew_deg", "elbow_range_deg"}


def check_parameterization(params, names=CHAINS):
    """Refuse non-positive lengths and axes (nearly) along the camera's optical axis."""
    params = np.asarray(params, float).reshape(-1, N_CHAIN_PARAMS)
    for j, xi in enumerate(params):
        if not (xi[0] > 0 and xi[1] > 0):
            raise DegenerateParameterizationError(
                f"chain {names[j]}: arm and forearm lengths must be positive (got La = "
                f"{xi[0]:.6g}, Lb = {xi[1]:.6g} m)")
        if abs(np.sin(xi[6])) < MIN_SIN_THETA:
            raise DegenerateParameterizationError(
                f"chain {names[j]}: actuated axis within 5 deg of the camera optical axis, so "
                "psi cannot be identified; rotate the camera")


@dataclass
class Delta:
    """A rotary Delta: 3x8 chain parameters (camera frame, SI), the base->camera transform,
    the prototype's workspace and its joint limits (actuator range, parallelogram angles)."""

    params: np.ndarray
    camera_centre: np.ndarray
    R_bc: np.ndarray
    home_base: np.ndarray
    workspace_box: tuple
    reach: float
    chain_names: tuple = CHAINS
    actuator_range: tuple = (np.radians(-60.0), np.radians(90.0))
    max_skew: float = np.radians(40.0)
    elbow_range: tuple = (np.radians(20.0), np.radians(170.0))
    param_names = CHAIN_PARAMS
    n_params = N_CHAIN_PARAMS
    joint_unit = "rad"                # revolute actuators

    def __post_init__(self):
        self.params = require_finite("kinematic parameters", self.params).reshape(3, 8).copy()
        check_parameterization(self.params, self.chain_names)

    @classmethod
    def from_geometry(cls, g):
        """A nominal Delta from data (a dict, e.g. a mechanism file's `geometry`), base frame.

        Keys: arm_length La, forearm_length Lb, base_radius R_A (axis to the actuated joints),
        platform_radius r_P (measured point to the platform joints), actuator_height h (of the
        actuators' plane above the base origin) [m]; azimuths_deg (default 0, 120, 240);
        encoder_zero_deg (the arm's angle below horizontal where the encoder reads 0, default
        0); camera_centre, look_at, home, workspace_box [m]; joint_names;
        actuator_range_deg, max_skew_deg, elbow_range_deg (joint limits).
        """
        unknown = set(g) - GEOMETRY_KEYS
        if unknown:
            raise InvalidInputError(f"unknown Delta geometry keys {sorted(unknown)}")
        La, Lb = float(g["arm_length"]), float(g["forearm_length"])
        R, r, h = float(g["base_radius"]), float(g["platform_radius"]), float(g["actuator_height"])
        alpha = np.radians(np.asarray(g.get("azimuths_deg", (0.0, 120.0, 240.0)), float))
        qz = np.radians(float(g.get("encoder_zero_deg", 0.0)))
        centre = require_finite("camera_centre", g["camera_centre"])
        box = tuple(float(v) for v in g["workspace_box"])
        look = require_finite("look_at", g.get("look_at", np.full(3, 0.5 * (box[0] + box[1]))))
        home = require_finite("home", g.get("home", np.zeros(3)))
        R_bc = camera_rotation(centre, look)
        params = np.zeros((3, 8))
        for j, al in enumerate(alpha):
            rad = np.array([np.cos(al), np.sin(al), 0.0])
            tan = np.array([-np.sin(al), np.cos(al), 0.0])         # w = rad x (-z)
            D = (R - r) * rad + np.array([0.0, 0.0, h])
            psi, theta = angles_from_direction(R_bc.T @ tan)
            _, e1, e2 = axis_frame(psi, theta)
            a0 = R_bc.T @ (np.cos(qz) * rad - np.array([0.0, 0.0, np.sin(qz)]))
            params[j] = [La, Lb, *(R_bc.T @ (D - centre)), psi, theta,
                         np.arctan2(a0 @ e2, a0 @ e1)]
        lim = {k: tuple(np.radians(np.asarray(g[k + "_deg"], float)).tolist()) for k in
               ("actuator_range", "elbow_range") if k + "_deg" in g}
        if "max_skew_deg" in g:
            lim["max_skew"] = float(np.radians(g["max_skew_deg"]))
        reach = float(max(np.hypot(R - r + La + Lb, h), h + La + Lb)) / 2
        return cls(params, centre.copy(), R_bc, home.copy(), box, reach,
                   tuple(g.get("joint_names", CHAINS)), **lim)

    def with_params(self, params):
        return Delta(np.asarray(params, float), self.camera_centre.copy(), self.R_bc.copy(),
                     self.home_base.copy(), self.workspace_box, self.reach, self.chain_names,
                     self.actuator_range, self.max_skew, self.elbow_range)

    # frames -------------------------------------------------------------------------------
    def base_to_camera(self, X_base):
        return (np.asarray(X_base, float) - self.camera_centre) @ self.R_bc

    def camera_to_base(self, X_cam):
        return np.asarray(X_cam, float) @ self.R_bc.T + self.camera_centre

    # inverse model -----------------------------------------------------------------------
    def chain_jacobians(self, chain, xi, X_cam):
        """q, dq/dxi, dq/dX for parameter sets xi (..., 8); every chain has the same form."""
        return chain_jacobians(xi, X_cam)

    def rounding_scale(self, chain, xi):
        """(|D| + La + Lb) / La + pi: q (rad) is an arctangent minus an arccosine of ratios
        of lengths up to |D| + La + Lb over La, so its rounding is eps times about this."""
        xi = np.asarray(xi, float)
        return ((np.linalg.norm(xi[..., 2:5], axis=-1) + np.abs(xi[..., 0]) + np.abs(xi[..., 1]))
                / np.abs(xi[..., 0]) + np.pi)

    def inverse(self, X_cam, chains=(0, 1, 2)):
        """q_c(X, xi) for the chosen chains (..., c), elbow out; raises on unreachable poses."""
        return checked_inverse(self, chain_inverse_unchecked, X_cam, chains,
                               "the forearm cannot reach the arm's circle")

    def jacobians(self, X_cam, chains=(0, 1, 2)):
        """q (..., c), dq/dxi (..., c, 8) and dq/dX (..., c, 3) for chains c."""
        chains = (0, 1, 2) if chains is None else chains
        return chain_jacobians(self.params[list(chains)], np.asarray(X_cam, float)[..., None, :])

    def leg_cosines(self, X_cam):
        """Margin to the serial singularity per chain (..., 3): |l.a'| / Lb, the cosine of the
        forearm with the arm's direction of motion; 0 where the forearm lies in the plane of
        arm and axis (dq/dX infinite), 1 where dq/dX is smallest (|dq/dX| = 1 / (La margin));
        NaN where unreachable."""
        _, da, l_vec, _ = chain_vectors(self.params, np.asarray(X_cam, float)[..., None, :])
        return np.abs(np.einsum("...k,...k->...", l_vec, da)) / self.params[:, 1]

    def passive_angles(self, X_cam):
        """(skew, elbow) per chain (..., 3), rad: the parallelogram's out-of-plane angle
        asin(|w.l| / Lb) and the angle between arm and forearm at the elbow."""
        a, _, l_vec, w = chain_vectors(self.params, np.asarray(X_cam, float)[..., None, :])
        Lb = self.params[:, 1]
        with np.errstate(invalid="ignore"):
            skew = np.arcsin(np.clip(np.abs(np.einsum("...k,...k->...", l_vec, w)) / Lb, 0, 1))
            elbow = np.arccos(np.clip(np.einsum("...k,...k->...", l_vec, a) / Lb, -1, 1))
        return skew, elbow

    def reachable(self, X_cam):
        """(...,) bool: every chain reaches X within its actuator range and the parallelograms'
        passive-joint limits (skew, elbow angle)."""
        X_cam = np.asarray(X_cam, float)
        q, _ = chain_inverse_unchecked(self.params, X_cam[..., None, :])
        skew, elbow = self.passive_angles(X_cam)
        with np.errstate(invalid="ignore"):
            ok = ((q >= self.actuator_range[0]) & (q <= self.actuator_range[1])
                  & (skew <= self.max_skew) & (elbow >= self.elbow_range[0])
                  & (elbow <= self.elbow_range[1]))
        return np.all(ok, axis=-1)

    # direct model ------------------------------------------------------------------------
    def direct(self, q, X0_cam=None, tol=1e-12, max_iter=50):
        """Numerical direct model X(q), camera frame (mechanism.newton_direct), from the home
        point unless X0_cam is given. Raises InfeasiblePoseError if it does not converge."""
        q = require_finite("joint values", q)
        X0 = self.base_to_camera(self.home_base) if X0_cam is None else X0_cam
        return newton_direct(self, q, np.broadcast_to(X0, q.shape), tol, max_iter)

    def base_frame(self, nominal):
        """(camera_centre, R_bc) of the base frame where this model's actuators put it: the
        rotation (Kabsch) that carries `nominal`'s actuated axes onto this model's, about the
        centroid of the D_j, which it carries onto this model's (as Orthoglide.base_frame)."""
        w_nom = axis_frame(nominal.params[:, 5], nominal.params[:, 6])[0]
        w_id = axis_frame(self.params[:, 5], self.params[:, 6])[0]
        return moved_base_frame(nominal, w_nom.T @ w_id, nominal.params[:, 2:5].mean(0),
                                self.params[:, 2:5].mean(0))

