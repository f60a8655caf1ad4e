"""Camera and encoder measurement models, and the a-priori bounds b_q_sup, b_X_sup of eq. 14.

The camera measures the board origin M in the camera frame. Its accuracy (one standard
deviation, per axis, in the camera frame) is linear in the camera-to-board distance d
(paper sec. 4.2): sigma_x = sigma_y = a + k d, and the optical axis z_C is half as accurate,
sigma_z = 2 sigma_xy. The encoders have a constant sigma_q.

Eq. 14 wants bounds, not deviations: b_sup = CONFIDENCE * sigma for each component, the same
factor for the encoders and the camera. With CONFIDENCE = 3 each component's error lies inside
its bound with 99.73 % probability (Gaussian noise). The factor scales C3 as a whole and so never
changes which pose set is optimal; it is kept for the reported values to be bounds, as eq. 14 says.
"""
from dataclasses import dataclass

import numpy as np

from .errors import InvalidInputError

CONFIDENCE = 3.0            # b_sup = 3 sigma (99.73 % per component)
ENCODER_SIGMA = 1.0e-5      # m, 0.01 mm (issue default; ~0.2 % of the camera's best accuracy)
DEPTH_RATIO = 2.0           # sigma_z / sigma_xy (paper sec. 4.2: z_C half as accurate)


class PerAxisNoise:
    """What every camera noise model derives from its per-axis sigma(X_cam) (..., 3)."""

    def covariance(self, X_cam):
        """Diagonal covariance (..., 3, 3) in the camera frame."""
        s = self.sigma(X_cam)
        return s[..., :, None] ** 2 * np.eye(3)

    def sample(self, X_cam, rng):
        """X_cam plus one draw of the anisotropic Gaussian noise."""
        X_cam = np.asarray(X_cam, float)
        return X_cam + rng.standard_normal(X_cam.shape) * self.sigma(X_cam)

    def bound(self, X_cam, confidence=CONFIDENCE):
        """b_X_sup of eq. 14, per camera axis (..., 3)."""
        return confidence * self.sigma(X_cam)


@dataclass(frozen=True)
class CameraNoiseModel(PerAxisNoise):
    """sigma_xy(d) = intercept + slope * d; sigma_z = depth_ratio * sigma_xy (all SI)."""

    intercept: float
    slope: float
    depth_ratio: float = DEPTH_RATIO

    @classmethod
    def through(cls, d_near, sigma_near, d_far=None, sigma_far=None, slope=None,
                depth_ratio=DEPTH_RATIO):
        """The linear model through (d_near, sigma_near) with either a far point or a slope."""
        if slope is None:
            if d_far is None or sigma_far is None or d_far <= d_near:
                raise InvalidInputError("give a slope or a far point farther than the near one")
            slope = (sigma_far - sigma_near) / (d_far - d_near)
        return cls(sigma_near - slope * d_near, slope, depth_ratio)

    def sigma(self, X_cam):
        """Per-axis standard deviation (..., 3) in the camera frame at board position X_cam."""
        d = np.linalg.norm(np.asarray(X_cam, float), axis=-1)
        sxy = self.intercept + self.slope * d
        if np.any(sxy <= 0):
            raise InvalidInputError("the camera noise model gives a non-positive sigma here")
        return np.stack([sxy, sxy, self.depth_ratio * sxy], axis=-1)

    def as_dict(self):
        return {"intercept_m": self.intercept, "slope": self.slope, "depth_ratio": self.depth_ratio}


@dataclass(frozen=True)
class EncoderNoiseModel:
    sigma: float = ENCODER_SIGMA

    def sample(self, q, rng):
        q = np.asarray(q, float)
        return q + self.sigma * rng.standard_normal(q.shape)

    def bound(self, confidence=CONFIDENCE):
        """b_q_sup of eq. 14."""
        return confidence * self.sigma


@dataclass(frozen=True)
class AveragedNoise(PerAxisNoise):
    """The noise of the mean of `n` independent measurements of one pose (a calibration
    sample averages samples_per_pose board poses): sigma / sqrt(n) of the `base` model."""

    base: object
    n: int

    def sigma(self, X_cam):
        return self.base.sigma(X_cam) / np.sqrt(self.n)


def averaged(camera_noise, encoder_noise, n):
    """(camera, encoder) noise models of an n-measurement average (sample noise)."""
    if int(n) < 1:
        raise InvalidInputError(f"an average needs at least 1 measurement, not {n!r}")
    return (AveragedNoise(camera_noise, int(n)),
            EncoderNoiseModel(encoder_noise.sigma / np.sqrt(int(n))))
