"""The camera's noise on a full board pose (position and orientation): a mechanism measured
in 6-D (the hexapod) needs eq. 14's b_X over six components.

A PnP pose has two errors: the position's, as measurement.CameraNoiseModel says it (linear in
the distance d, the optical axis worse), and a small rotation dtheta of the board in the camera
frame (R_measured = exp([dtheta]x) R), Gaussian with per-axis sigmas that also grow linearly
with d: a tilt of the board (about x_C, y_C) moves its corners along the line of sight, which
the image sees poorly, a turn about the optical axis moves them in the image plane, which it
sees well, so sigma_theta_z = `inplane_ratio` * sigma_theta_xy (RotationNoiseModel).

`PoseNoiseModel` pairs the two and is what criteria.pose_data and identification take for a
6-D measurement: sigma (..., 6), the block-diagonal covariance (..., 6, 6), samples, and eq.
14's camera term over the six components, sum_k |d eps/dX_k| b_X,k (box, as the paper; the
orientation part of d eps/dX is with respect to dtheta, model/hexapod_kinematics.py), which
is how C3 (eq. 13) takes orientation noise into account.
"""
from dataclasses import dataclass

import numpy as np

from ..errors import InvalidInputError
from ..model.hexapod_kinematics import rotation_matrix, rotation_vector
from .measurement import CONFIDENCE, AveragedNoise

INPLANE_RATIO = 0.3        # sigma_theta_z / sigma_theta_xy (chosen; PnP's in-plane rotation)


@dataclass(frozen=True)
class RotationNoiseModel:
    """sigma_theta_xy(d) = intercept + slope * d [rad], sigma_theta_z = inplane_ratio * it."""

    intercept: float
    slope: float
    inplane_ratio: float = INPLANE_RATIO

    @classmethod
    def through(cls, d_near, sigma_near, d_far, sigma_far, inplane_ratio=INPLANE_RATIO):
        if not d_far > d_near:
            raise InvalidInputError("give a far point farther than the near one")
        slope = (sigma_far - sigma_near) / (d_far - d_near)
        return cls(sigma_near - slope * d_near, slope, inplane_ratio)

    def sigma(self, X_cam):
        """Per-axis sigma (..., 3) [rad] of dtheta at board position(s) X_cam[..., :3]."""
        d = np.linalg.norm(np.asarray(X_cam, float)[..., :3], axis=-1)
        s = self.intercept + self.slope * d
        if np.any(s <= 0):
            raise InvalidInputError("the rotation noise model gives a non-positive sigma here")
        return np.stack([s, s, self.inplane_ratio * s], axis=-1)

    def averaged(self, n):
        """The noise of the mean of n independent draws: every sigma / sqrt(n)."""
        k = np.sqrt(int(n))
        return RotationNoiseModel(self.intercept / k, self.slope / k, self.inplane_ratio)

    def as_dict(self):
        return {"intercept_rad": self.intercept, "slope_rad_per_m": self.slope,
                "inplane_ratio": self.inplane_ratio}


@dataclass(frozen=True)
class PerAxisRotationNoise:
    """sigma_theta_axis(d) = intercepts[axis] + slopes[axis] * d [rad], camera axes: what the
    noise qualification fits (qualify_rotation.py). Inside valid_distance (d_min, d_max) unless
    `extrapolate`, d held at the nearest end outside it, as QualifiedNoiseModel does."""

    intercepts: tuple
    slopes: tuple
    valid_distance: tuple = None
    extrapolate: bool = False

    def sigma(self, X_cam):
        """Per-axis sigma (..., 3) [rad] of dtheta at board position(s) X_cam[..., :3]."""
        d = np.linalg.norm(np.asarray(X_cam, float)[..., :3], axis=-1)[..., None]
        if self.valid_distance is not None and not self.extrapolate:
            d = np.clip(d, *self.valid_distance)
        s = np.asarray(self.intercepts, float) + np.asarray(self.slopes, float) * d
        if np.any(s <= 0):
            raise InvalidInputError("the rotation noise model gives a non-positive sigma here "
                                    f"(qualified range {self.valid_distance})")
        return s

    def averaged(self, n):
        k = np.sqrt(int(n))
        return PerAxisRotationNoise(tuple(a / k for a in self.intercepts),
                                    tuple(b / k for b in self.slopes), self.valid_distance,
                                    self.extrapolate)

    def as_dict(self):
        out = {"axes": {a: {"intercept_rad": self.intercepts[i],
                            "slope_rad_per_m": self.slopes[i]} for i, a in enumerate("xyz")}}
        if self.valid_distance is not None:
            out["valid_distance_m"] = list(self.valid_distance)
            out["extrapolate"] = bool(self.extrapolate)
        return out


@dataclass(frozen=True)
class PoseNoiseModel:
    """The camera's noise on a board pose (..., 6): position model + rotation model."""

    position: object                 # a measurement.PerAxisNoise (e.g. CameraNoiseModel)
    rotation: object                 # RotationNoiseModel or PerAxisRotationNoise
    measurement_dim = 6

    def sigma(self, X_cam):
        """(..., 6): the position model's per-axis sigma, then dtheta's [m, rad]."""
        X = np.asarray(X_cam, float)
        return np.concatenate([self.position.sigma(X[..., :3]), self.rotation.sigma(X)], -1)

    def covariance(self, X_cam):
        """(..., 6, 6) camera frame: the position block, the dtheta block (independent)."""
        X = np.asarray(X_cam, float)
        C = np.zeros(X.shape[:-1] + (6, 6))
        C[..., :3, :3] = self.position.covariance(X[..., :3])
        C[..., 3:, 3:] = self.rotation.sigma(X)[..., :, None] ** 2 * np.eye(3)
        return C

    def sample(self, X_cam, rng):
        """X_cam (..., 6) with one draw of both noises (the rotation composed on the left)."""
        X = np.asarray(X_cam, float)
        p = self.position.sample(X[..., :3], rng)
        d_theta = rng.standard_normal(X.shape[:-1] + (3,)) * self.rotation.sigma(X)
        R = rotation_matrix(d_theta) @ rotation_matrix(X[..., 3:6])
        return np.concatenate([p, rotation_vector(R)], axis=-1)

    def bound(self, X_cam, confidence=CONFIDENCE):
        """b_X_sup of eq. 14 per component (..., 6)."""
        return confidence * self.sigma(X_cam)

    def projected_bound(self, X_cam, G, confidence=CONFIDENCE, frames=1):
        """Eq. 14's camera term (M, c) for rows G (M, c, 6): the position model's own bound of
        the position part plus sum_k |g_theta,k| b_theta,k (the box of eq. 14; the rotation
        noise is random, so it averages over `frames` as the position's random part does)."""
        X, G = np.asarray(X_cam, float), np.asarray(G, float)
        pos = self.position.projected_bound(X[..., :3], G[..., :3], confidence, frames)
        rot = np.einsum("mck,mk->mc", np.abs(G[..., 3:]), confidence * self.rotation.sigma(X))
        return pos + rot / np.sqrt(frames)

    def averaged(self, n):
        """The noise of the mean of n independent poses: both parts' sigma / sqrt(n)."""
        return PoseNoiseModel(AveragedNoise(self.position, int(n)),
                              self.rotation.averaged(n))

    def as_dict(self):
        return {"position": self.position.as_dict(), "rotation": self.rotation.as_dict()}
