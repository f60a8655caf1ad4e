"""Noise qualification: fit the camera's per-axis accuracy model from repeated measurements.

Input: static board poses, each with k repeated measurements of the board origin in the camera
frame. Per pose and axis (camera axes, or with frame="line_of_sight" the axes of
measurement.line_of_sight_axes: two across the ray to the board, one along it) the sample
standard deviation s is computed about the sample mean (repeatability; the offset of the mean from a
given true position is reported as bias, not mixed into sigma). The model of paper sec. 4.2, linear
in the camera-board distance d, is fitted per axis,

    sigma_axis(d) = a_axis + b_axis d,        axis in (x_C, y_C, z_C) or (e1, e2, e_los),

by weighted least squares on the unbiased estimates s/c4(k), each weighted by its variance
sigma^2 (1 - c4^2)/c4^2 (~ sigma^2 / (2 (k - 1)), normal samples), with sigma taken from the
fit itself (iterated: weights from the noisy s would favour the low ones and bias the fit low).
Reported per axis: coefficients with standard errors (formal, inflated by sqrt(chi^2/dof) when
that exceeds 1), weighted R^2, chi^2/dof (~1 when the line explains the spread of the sds, >> 1
when sigma is not linear in d); and the anisotropy sigma_z / sigma_xy per pose.

The result is a QualifiedNoiseModel: the methods of orthocal_ros.noise.measurement.CameraNoiseModel
(sigma, covariance, sample, bound, as_dict) with one line per axis, so the planner's C3 (eq. 14)
takes either. YAML file (SI units; `load_noise_model` reads it)::

    orthocal_noise_model:
      format_version: 2              # 1: no random_bound / systematic, frame camera only
      kind: per_axis_linear          # or xy_depth_ratio (CameraNoiseModel's shape)
      frame: camera                  # x_C, y_C, z_C (z_C = optical axis), or line_of_sight
      random_bound: box              # eq. 14's per-axis box, or ellipsoid (measurement.py)
      distance: norm of X_cam (camera centre to board origin M), m
      axes:                          # sigma_axis(d) = intercept + slope * d, m and m/m
        x: {intercept: ..., slope: ...}
        y: {intercept: ..., slope: ...}
        z: {intercept: ..., slope: ...}
      valid_distance_m: [d_min, d_max]   # where it was qualified (optional)
      extrapolate: false             # false: sigma held at its end values outside that range
      systematic:                    # optional: per-pose bias tau_axis(d) = ratio * sigma_axis(d)
        kind: ratio_to_sigma
        ratio: {x: ..., y: ..., z: ...}
        ratio_std: {x: ..., y: ..., z: ...}
        estimate: {...}              # how (systematic.py), informational
      rotation:                      # optional: the board orientation's noise (6-D mechanisms)
        kind: per_axis_linear        # (qualify_rotation.py) or xy_inplane_ratio (pose_noise.py)
        axes: {x: {intercept_rad: ..., slope_rad_per_m: ...}, y: ..., z: ...}
        valid_distance_m: [d_min, d_max]
      qualification: {...}           # fit quality, informational

Version 1 files (no frame but camera, no random_bound, no systematic) load unchanged as the
same model; the writer writes version 2.
"""
from dataclasses import dataclass, field, replace

import numpy as np
import yaml
from scipy.special import gammaln

from ..errors import InvalidInputError, require_finite
from ..files import NOISE_MODEL_MARKER, write_atomic
from .measurement import (FRAMES, RANDOM_BOUNDS, CameraNoiseModel, PerAxisNoise, SystematicPart,
                          line_of_sight_axes)
from .noise_file import AXES, checked_body, rotation_section
from .pose_noise import PoseNoiseModel

FORMAT_VERSION = 2
TOP_KEY = NOISE_MODEL_MARKER      # the marker files.write_atomic lets a noise model replace


def c4(k):
    """E[s] / sigma for k normal samples (s with ddof=1)."""
    k = np.asarray(k, float)
    return np.sqrt(2.0 / (k - 1.0)) * np.exp(gammaln(k / 2.0) - gammaln((k - 1.0) / 2.0))


@dataclass(frozen=True)
class QualifiedNoiseModel(PerAxisNoise):
    """sigma_axis(d) = intercepts[axis] + slopes[axis] * d, d = |X_cam|, camera axes (SI).

    valid_distance: (d_min, d_max) where the model was qualified. Unless `extrapolate`, d is
    held inside that range (sigma keeps its value at the nearest end): a line fitted to a
    sigma that grows faster than linearly (PnP depth: ~d^2.7) has a negative intercept, and
    extrapolating it towards the camera would soon give sigma <= 0.
    """

    intercepts: tuple = (0.0, 0.0, 0.0)
    slopes: tuple = (0.0, 0.0, 0.0)
    valid_distance: tuple = None
    source: str = ""
    extrapolate: bool = False
    frame: str = "camera"              # measurement.FRAMES
    random_bound: str = "box"          # measurement.RANDOM_BOUNDS
    systematic: SystematicPart = None
    rotation: object = None            # pose_noise's rotation model of the board orientation

    def __post_init__(self):
        if self.frame not in FRAMES:
            raise InvalidInputError(f"noise-model frame {self.frame!r}: choose {FRAMES}")
        if self.random_bound not in RANDOM_BOUNDS:
            raise InvalidInputError(f"noise-model random_bound {self.random_bound!r}: choose "
                                    f"{RANDOM_BOUNDS}")
        a = require_finite("noise-model intercepts", self.intercepts).reshape(-1)
        b = require_finite("noise-model slopes", self.slopes).reshape(-1)
        if a.shape != (3,) or b.shape != (3,):
            raise InvalidInputError("a per-axis noise model needs 3 intercepts and 3 slopes")
        object.__setattr__(self, "intercepts", tuple(float(v) for v in a))
        object.__setattr__(self, "slopes", tuple(float(v) for v in b))
        if self.valid_distance is not None:
            object.__setattr__(self, "valid_distance", tuple(float(v) for v in self.valid_distance))

    @classmethod
    def from_camera_noise_model(cls, m, source="CameraNoiseModel"):
        r = m.depth_ratio
        return cls((m.intercept, m.intercept, r * m.intercept), (m.slope, m.slope, r * m.slope),
                   source=source)

    def with_(self, **changes):
        """A copy with fields changed (e.g. systematic=SystematicPart(...), random_bound=...)."""
        return replace(self, **changes)

    def pose_model(self):
        """The 6-D PoseNoiseModel (position: this model without its rotation part)."""
        if self.rotation is None:
            raise InvalidInputError(f"noise model {self.source or ''}: no rotation part, a 6-D "
                                    "(pose) measurement needs one (qualify_rotation)")
        return PoseNoiseModel(self.with_(rotation=None), self.rotation)

    def to_camera_noise_model(self, d_ref=None):
        """The nearest CameraNoiseModel: x/y lines averaged, z as a ratio (at d_ref)."""
        a = 0.5 * (self.intercepts[0] + self.intercepts[1])
        b = 0.5 * (self.slopes[0] + self.slopes[1])
        if d_ref is None:
            d_ref = float(np.mean(self.valid_distance)) if self.valid_distance else 0.6
        ratio = (self.intercepts[2] + self.slopes[2] * d_ref) / (a + b * d_ref)
        return CameraNoiseModel(a, b, float(ratio))

    def sigma(self, X_cam):
        """Per-axis standard deviation (..., 3) in the camera frame at board position X_cam."""
        d = np.linalg.norm(np.asarray(X_cam, float), axis=-1)[..., None]
        if self.valid_distance is not None and not self.extrapolate:
            d = np.clip(d, *self.valid_distance)
        s = np.asarray(self.intercepts) + np.asarray(self.slopes) * d
        if np.any(s <= 0):
            raise InvalidInputError(
                "the qualified noise model gives a non-positive sigma here (distance outside "
                f"the qualified range {self.valid_distance})")
        return s

    def depth_ratio(self, d):
        """sigma_z / sigma_xy at distance d (not constant unless the lines are proportional)."""
        d = np.asarray(d, float)
        sxy = 0.5 * (self.intercepts[0] + self.intercepts[1]
                     + (self.slopes[0] + self.slopes[1]) * d)
        return (self.intercepts[2] + self.slopes[2] * d) / sxy

    def as_dict(self):
        out = {
            "format_version": FORMAT_VERSION,
            "kind": "per_axis_linear",
            "frame": self.frame,
            "random_bound": self.random_bound,
            "distance": "norm of X_cam (camera centre to board origin M), m",
            "axes": {ax: {"intercept": self.intercepts[i], "slope": self.slopes[i]}
                     for i, ax in enumerate(AXES)},
        }
        if self.valid_distance is not None:
            out["valid_distance_m"] = list(self.valid_distance)
            out["extrapolate"] = bool(self.extrapolate)
        if self.source:
            out["source"] = self.source
        if self.systematic is not None:
            out["systematic"] = self.systematic.as_dict()
        if self.rotation is not None:
            out["rotation"] = rotation_section(self.rotation)
        return out


@dataclass
class AxisFit:
    """Weighted straight-line fit sigma(d) = intercept + slope d of one camera axis."""

    intercept: float
    slope: float
    intercept_std: float        # standard errors, inflated by sqrt(chi2/dof) when it is > 1
    slope_std: float
    covariance: np.ndarray      # formal 2x2 (intercept, slope), not inflated
    r2: float                   # weighted coefficient of determination
    chi2: float
    dof: int

    @property
    def chi2_dof(self):
        return self.chi2 / self.dof if self.dof > 0 else float("nan")

    def as_dict(self):
        return {"intercept": self.intercept, "slope": self.slope,
                "intercept_std": self.intercept_std, "slope_std": self.slope_std,
                "r2": self.r2, "chi2_dof": self.chi2_dof, "dof": self.dof}


@dataclass
class Qualification:
    """Per-pose statistics, per-axis fits, anisotropy and the resulting model."""

    distances: np.ndarray         # (n,) m
    samples: np.ndarray           # (n,) samples per pose
    sigmas: np.ndarray            # (n, 3) unbiased per-axis sds s/c4 (m)
    sigma_se: np.ndarray          # (n, 3) their standard errors from the fitted sigma
    bias: np.ndarray              # (n, 3) sample mean - given position (m)
    fits: dict                    # axis -> AxisFit
    ratio: np.ndarray             # (n,) sigma_z / sigma_xy per pose
    model: QualifiedNoiseModel
    extra: dict = field(default_factory=dict)

    @property
    def anisotropy(self):
        r = self.ratio
        return {"z_over_xy_mean": float(r.mean()), "z_over_xy_std": float(r.std(ddof=1)),
                "z_over_xy_min": float(r.min()), "z_over_xy_max": float(r.max()),
                "x_over_y_mean": float(np.mean(self.sigmas[:, 0] / self.sigmas[:, 1]))}

    def as_dict(self):
        return {"poses": int(len(self.distances)),
                "samples_per_pose": [int(self.samples.min()), int(self.samples.max())],
                "distance_m": [float(self.distances.min()), float(self.distances.max())],
                "fits": {ax: f.as_dict() for ax, f in self.fits.items()},
                "anisotropy": self.anisotropy,
                "power_exponent": self.extra.get("power_exponent"),
                "max_abs_bias_m": [float(v) for v in np.nanmax(np.abs(self.bias), axis=0)],
                "per_pose": {"distance_m": self.distances.tolist(),
                             "sigma_m": self.sigmas.tolist(),
                             "sigma_se_m": self.sigma_se.tolist()}}

    def summary(self):
        lines = [f"{len(self.distances)} poses, {self.samples.min()}-{self.samples.max()} samples "
                 f"each, d = {self.distances.min():.3f}-{self.distances.max():.3f} m"]
        for ax, f in self.fits.items():
            lines.append(f"  sigma_{ax}(d) = ({f.intercept * 1e6:.3f} +- "
                         f"{f.intercept_std * 1e6:.3f}) um"
                         f" + ({f.slope * 1e6:.3f} +- {f.slope_std * 1e6:.3f}) um/m * d;"
                         f" R^2 {f.r2:.3f}, chi2/dof {f.chi2_dof:.2f}")
        a = self.anisotropy
        lines.append(f"  sigma_z / sigma_xy = {a['z_over_xy_mean']:.2f} +- {a['z_over_xy_std']:.2f}"
                     f" (range {a['z_over_xy_min']:.2f}-{a['z_over_xy_max']:.2f})")
        p = self.extra.get("power_exponent")
        if p:
            lines.append("  sigma ~ d^p: p = " + ", ".join(f"{ax} {v:.2f}" for ax, v in p.items()))
        return "\n".join(lines)


def fit_line(d, y, k, iterations=20):
    """IRLS fit of y = a + b d with var(y_i) = (a + b d_i)^2 v(k_i)."""
    v = (1.0 - c4(k) ** 2) / c4(k) ** 2          # relative variance of s / c4
    A = np.column_stack([np.ones_like(d), d])
    sig = y.copy()
    coef = None
    for _ in range(iterations):
        w = 1.0 / (np.maximum(sig, 1e-30) ** 2 * v)
        Aw = A * w[:, None]
        cov = np.linalg.inv(A.T @ Aw)
        new = cov @ (Aw.T @ y)
        pred = A @ new
        sig = np.where(pred > 0, pred, y)
        if coef is not None and np.allclose(new, coef, rtol=1e-12, atol=1e-18):
            coef = new
            break
        coef = new
    w = 1.0 / (np.maximum(sig, 1e-30) ** 2 * v)
    res = y - A @ coef
    chi2 = float(np.sum(w * res ** 2))
    dof = len(y) - 2
    ybar = np.sum(w * y) / np.sum(w)
    r2 = 1.0 - chi2 / float(np.sum(w * (y - ybar) ** 2))
    infl = np.sqrt(max(1.0, chi2 / dof)) if dof > 0 else 1.0
    se = np.sqrt(np.diag(cov)) * infl
    return AxisFit(float(coef[0]), float(coef[1]), float(se[0]), float(se[1]), cov, float(r2),
                   chi2, dof), np.sqrt(v) * sig


def qualify(poses, min_samples=5, source="qualification", frame="camera"):
    """Fit the per-axis noise model from [(position (3,), samples (k, 3)), ...] (camera frame).

    position: the true board position (or the mean, if unknown) -- it sets the distance d
    and the reported bias. At least 3 poses at 2+ distinct distances, min_samples each.
    frame: the axes the sigmas are fitted on (measurement.FRAMES); line_of_sight: each pose's
    samples and bias are expressed on its line-of-sight axes first.
    """
    if frame not in FRAMES:
        raise InvalidInputError(f"qualification frame {frame!r}: choose {FRAMES}")
    poses = list(poses)
    if len(poses) < 3:
        raise InvalidInputError("qualification needs at least 3 static poses")
    d, s, k, bias = [], [], [], []
    for i, (pos, smp) in enumerate(poses):
        pos = require_finite(f"pose {i} position", pos).reshape(3)
        smp = require_finite(f"pose {i} samples", smp)
        if smp.ndim != 2 or smp.shape[1] != 3:
            raise InvalidInputError(f"pose {i}: samples must be (k, 3), got {smp.shape}")
        if len(smp) < min_samples:
            raise InvalidInputError(f"pose {i}: {len(smp)} samples, need at least {min_samples}")
        d.append(np.linalg.norm(pos))
        if frame == "line_of_sight":           # on the axes of the ray through the mean
            A = line_of_sight_axes(smp.mean(axis=0))
            smp, pos = smp @ A, pos @ A
        s.append(smp.std(axis=0, ddof=1) / c4(len(smp)))
        k.append(len(smp))
        bias.append(smp.mean(axis=0) - pos)
    d, s, k, bias = np.array(d), np.array(s), np.array(k), np.array(bias)
    if np.ptp(d) <= 1e-9:
        raise InvalidInputError("all poses are at the same distance: the slope is undetermined")
    if np.any(s <= 0):
        raise InvalidInputError("a pose has zero spread on some axis: repeated samples identical?")
    fits, se = {}, np.zeros_like(s)
    for j, ax in enumerate(AXES):
        fits[ax], se[:, j] = fit_line(d, s[:, j], k)
    model = QualifiedNoiseModel(tuple(fits[a].intercept for a in AXES),
                                tuple(fits[a].slope for a in AXES),
                                (float(d.min()), float(d.max())), source, frame=frame)
    ratio = s[:, 2] / np.sqrt(0.5 * (s[:, 0] ** 2 + s[:, 1] ** 2))
    # diagnostic: exponent p of sigma ~ d^p (log-log least squares); 1 for the paper's model
    # with zero intercept, ~1.7 (lateral) and ~2.7 (depth) for single-board PnP
    L = np.column_stack([np.ones_like(d), np.log(d)])
    p = {ax: float(np.linalg.lstsq(L, np.log(s[:, j]), rcond=None)[0][1])
         for j, ax in enumerate(AXES)}
    return Qualification(d, k, s, se, bias, fits, ratio, model, {"power_exponent": p})


def save_noise_model(path, model, qualification=None):
    """Write the YAML noise-model file (module docstring) atomically; returns the path. An
    existing file is replaced only if it is a noise model (files.write_atomic)."""
    body = model.as_dict()
    if qualification is not None:
        body["qualification"] = qualification.as_dict()
    text = ("# orthocal camera noise model: per-axis sigma(d) = intercept + slope * d, SI units,\n"
            f"# {model.frame} frame, d = |X_cam|. Read with "
            "orthocal_ros.noise.qualify.load_noise_model.\n"
            + yaml.safe_dump({TOP_KEY: body}, sort_keys=False))
    return write_atomic(path, text, TOP_KEY)


def load_noise_model(path):
    """QualifiedNoiseModel from a YAML noise-model file (per_axis_linear or xy_depth_ratio),
    checked whole (noise_file.checked_body): InvalidInputError, one line naming the field."""
    try:
        with open(path) as f:
            doc = yaml.safe_load(f)
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as e:
        raise InvalidInputError(f"cannot read noise model {path}: {' '.join(str(e).split())}"
                                ) from None
    b = checked_body(path, doc)
    return QualifiedNoiseModel(b["intercepts"], b["slopes"], b["valid"], b["source"],
                               b["extrapolate"], frame=b["frame"], random_bound=b["random_bound"],
                               systematic=None if b["systematic"] is None
                               else SystematicPart(*b["systematic"]), rotation=b["rotation"])
