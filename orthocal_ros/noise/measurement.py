"""Camera and encoder measurement models, and the a-priori bounds b_q_sup, b_X_sup of eq. 14.

The camera measures the board origin M in the camera frame. Its accuracy (one standard
deviation, per axis, in the camera frame) is linear in the camera-to-board distance d
(paper sec. 4.2): sigma_x = sigma_y = a + k d, and the optical axis z_C is half as accurate,
sigma_z = 2 sigma_xy. The encoders have a constant sigma_q.

Eq. 14 wants bounds, not deviations: b_sup = CONFIDENCE * sigma for each component, the same
factor for the encoders and the camera. With CONFIDENCE = 3 each component's error lies inside
its bound with 99.73 % probability (Gaussian noise). The factor scales C3 as a whole and so never
changes which pose set is optimal; it is kept for the reported values to be bounds, as eq. 14 says.

Beyond the paper (`projected_bound`, what criteria.pose_data uses): a camera model may be written
in the line-of-sight frame (`FRAMES`: PnP's large error lies along the ray to the board, not
along z_C off axis), bound its random part by the covariance ellipsoid instead of the per-axis
box (`RANDOM_BOUNDS`), and carry a systematic part (a per-pose bias that averaging never
removes; `SystematicPart`).
"""
from dataclasses import dataclass

import numpy as np

from ..errors import InvalidInputError, require_finite

FRAMES = ("camera", "line_of_sight")      # axes a camera noise model's sigmas are given in
RANDOM_BOUNDS = ("box", "ellipsoid")      # eq. 14's per-axis box, or the covariance ellipsoid
CONFIDENCE = 3.0            # b_sup = 3 sigma (99.73 % per component)
ENCODER_SIGMA = 1.0e-5      # m, 0.01 mm (issue default; ~0.2 % of the camera's best accuracy)
DEPTH_RATIO = 2.0           # sigma_z / sigma_xy (paper sec. 4.2: z_C half as accurate)


def line_of_sight_axes(X_cam):
    """(..., 3, 3) rotations whose columns are the line-of-sight frame's axes in the camera
    frame: e3 along the ray from the camera centre to X_cam, e1 perpendicular to it in the plane
    of x_C and the ray (e1 = x_C on the optical axis), e2 = e3 x e1. Continuous over any
    workspace in front of the camera; on the optical axis it is the camera frame."""
    X = np.asarray(X_cam, float)
    e3 = X / np.linalg.norm(X, axis=-1, keepdims=True)
    x = np.zeros_like(e3)
    x[..., 0] = 1.0
    e1 = x - e3[..., :1] * e3
    e1 /= np.linalg.norm(e1, axis=-1, keepdims=True)
    return np.stack([e1, np.cross(e3, e1), e3], axis=-1)


@dataclass(frozen=True)
class SystematicPart:
    """The systematic per-pose error of a camera model: a bias b(X) that every measurement of
    the static pose X shares, modelled as `ratio` times the single-frame repeatability sigma on
    each of the model's axes (a corner-localisation bias propagates through PnP by the same
    Jacobian as the corner noise, so both scale alike with distance and direction; measured on
    the simulated camera: |bias| / sigma ~ 0.3 on every axis at 16 poses).

    ratio, ratio_std: per model axis (dimensionless); `estimate` what it was estimated from
    (systematic.py: identification residuals in excess of the repeatability)."""

    ratio: tuple = (0.0, 0.0, 0.0)
    ratio_std: tuple = None
    estimate: dict = None

    def __post_init__(self):
        r = require_finite("systematic ratio", self.ratio).reshape(-1)
        if r.shape != (3,) or np.any(r < 0):
            raise InvalidInputError("a systematic part needs 3 ratios >= 0 (one per axis)")
        object.__setattr__(self, "ratio", tuple(float(v) for v in r))
        if self.ratio_std is not None:
            object.__setattr__(self, "ratio_std", tuple(
                float(v) for v in require_finite("systematic ratio_std", self.ratio_std)))

    def magnitude(self, sigma):
        """Per-axis systematic error magnitude (..., 3) [m] from the single-frame sigma."""
        return np.asarray(sigma, float) * np.asarray(self.ratio)

    def as_dict(self):
        out = {"kind": "ratio_to_sigma",
               "ratio": {ax: v for ax, v in zip("xyz", self.ratio)}}
        if self.ratio_std is not None:
            out["ratio_std"] = {ax: v for ax, v in zip("xyz", self.ratio_std)}
        if self.estimate:
            out["estimate"] = dict(self.estimate)
        return out


class PerAxisNoise:
    """What every camera noise model derives from its per-axis sigma(X_cam) (..., 3).

    The sigmas are on the axes of `frame` (camera, or line of sight: `axes`); the covariance is
    diagonal there. `random_bound` and `systematic` choose what `projected_bound` bounds.
    """

    frame = "camera"
    random_bound = "box"
    systematic = None

    def axes(self, X_cam):
        """(..., 3, 3) the model's axes in the camera frame (columns), or None for the camera
        frame itself."""
        return None if self.frame == "camera" else line_of_sight_axes(X_cam)

    def covariance(self, X_cam):
        """Covariance (..., 3, 3) in the camera frame (diagonal in the model's frame)."""
        s = self.sigma(X_cam)
        D = s[..., :, None] ** 2 * np.eye(3)
        A = self.axes(X_cam)
        return D if A is None else A @ D @ np.swapaxes(A, -1, -2)

    def sample(self, X_cam, rng):
        """X_cam plus one draw of the anisotropic Gaussian noise."""
        X_cam = np.asarray(X_cam, float)
        z = rng.standard_normal(X_cam.shape) * self.sigma(X_cam)
        A = self.axes(X_cam)
        return X_cam + (z if A is None else np.einsum("...ij,...j->...i", A, z))

    def bound(self, X_cam, confidence=CONFIDENCE):
        """b_X_sup of eq. 14, per axis of the model's frame (..., 3)."""
        return confidence * self.sigma(X_cam)

    def projected_bound(self, X_cam, G, confidence=CONFIDENCE, frames=1):
        """sup |g . dX| (M, c) for the rows g = G[m, c] (d eps / dX, camera frame): eq. 14's
        camera term, one per pose and chain.

        random part, averaged over `frames` board poses (sigma / sqrt(frames)):
          box (eq. 14):  sum_a |g_a| b_a, the sup of g . dX over the box |dX_a| <= b_a,
                         b = confidence sigma (a the model's axes; g expressed on them);
          ellipsoid:     confidence sqrt(g^T Sigma g), the sup of g . dX over the covariance
                         ellipsoid dX^T Sigma^-1 dX <= confidence^2. It is exactly the
                         confidence-sigma bound of the scalar g . dX, the same per-component
                         confidence as eq. 14's b_q; the box's is up to sqrt(3) larger,
                         because it lets every axis reach its bound at once.
        systematic part (if any): + sum_a |g_a| confidence tau_a, tau = ratio sigma (not
          averaged). The bias is the same on every frame of a pose, so it adds to the random
          error instead of averaging with it: |g . (dX + b)| <= |g . dX| + sum_a |g_a| |b_a|
          (triangle inequality), and the sup over the Minkowski sum of the random set and the
          bias box is the sum of the two sups. This extends eq. 14's inner term from
          b_q + |d eps/dX| b_X to b_q + |d eps/dX| b_X,random + |d eps/dX| b_X,systematic,
          linear as eq. 14 already adds b_q and the camera term; the confidence factor scales
          both parts alike, so which set is optimal depends only on ratio and frames.
        """
        G = np.asarray(G, float)
        s = self.sigma(X_cam)                                   # (M, 3)
        A = self.axes(X_cam)
        g = G if A is None else np.einsum("mck,mka->mca", G, A)   # g on the model's axes
        if self.random_bound == "ellipsoid":
            out = confidence * np.sqrt(np.einsum("mca,ma->mc", g ** 2, s ** 2))
        else:
            out = np.einsum("mck,mk->mc", np.abs(g), confidence * s)
        if frames != 1:
            out = out / np.sqrt(frames)
        if self.systematic is not None:
            out = out + np.einsum("mck,mk->mc", np.abs(g),
                                  confidence * self.systematic.magnitude(s))
        return out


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
    cam = (camera_noise.averaged(int(n)) if hasattr(camera_noise, "averaged")  # a pose model
           else AveragedNoise(camera_noise, int(n)))
    return cam, EncoderNoiseModel(encoder_noise.sigma / np.sqrt(int(n)))
