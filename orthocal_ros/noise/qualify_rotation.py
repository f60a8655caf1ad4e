"""Noise qualification of the board orientation (issue 19, item 2): the rotation sigmas of a
6-D measurement, fitted from the same repeated still poses as the position's (qualify.py).

Per pose, the k readings' orientations R_i are expressed as small rotations on the left of
their mean, R_i = exp([dtheta_i]x) R_mean (the chordal mean of Markley 2007, scipy's
Rotation.mean; the error model of pose_noise.py, camera axes), and per axis the unbiased sample
sd s / c4(k) of dtheta is taken. The line sigma_theta_axis(d) = a + b d is fitted per axis
exactly as the position's (qualify.fit_line: IRLS, weights from the fitted sigma, formal
errors inflated by sqrt(chi^2/dof)), so a PnP rotation noise that grows with the distance is
described like its position noise. The result is a pose_noise.PerAxisRotationNoise; put it in
the position model (`model.with_(rotation=...)`) and save_noise_model writes both.
"""
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from ..errors import InvalidInputError, require_finite
from .noise_file import AXES
from .orientation import checked_quaternions, left_residuals
from .pose_noise import PerAxisRotationNoise
from .qualify import c4, fit_line



@dataclass
class RotationQualification:
    """Per-pose rotation sds (n, 3) [rad], per-axis fits (qualify.AxisFit), the in-plane ratio
    sigma_theta_z / sigma_theta_xy per pose, and the model."""

    distances: np.ndarray
    samples: np.ndarray
    sigmas: np.ndarray
    fits: dict
    inplane_ratio: np.ndarray
    model: PerAxisRotationNoise

    def as_dict(self):
        return {"poses": int(len(self.distances)),
                "fits": {ax: f.as_dict() for ax, f in self.fits.items()},
                "inplane_ratio_mean": float(self.inplane_ratio.mean()),
                "per_pose": {"distance_m": self.distances.tolist(),
                             "sigma_rad": self.sigmas.tolist()}}

    def summary(self):
        lines = [f"rotation: {len(self.distances)} poses"]
        for ax, f in self.fits.items():
            lines.append(f"  sigma_theta_{ax}(d) = ({np.degrees(f.intercept) * 1e3:.3f} +- "
                         f"{np.degrees(f.intercept_std) * 1e3:.3f}) mdeg + "
                         f"({np.degrees(f.slope) * 1e3:.3f} +- "
                         f"{np.degrees(f.slope_std) * 1e3:.3f}) mdeg/m * d; "
                         f"chi2/dof {f.chi2_dof:.2f}")
        lines.append(f"  sigma_theta_z / sigma_theta_xy = {self.inplane_ratio.mean():.2f}")
        return "\n".join(lines)


def orientation_spread(quaternions, what="pose"):
    """Unbiased per-axis sd (3,) [rad] of the left small rotations about the readings' mean."""
    R = Rotation.from_quat(checked_quaternions(require_finite(f"{what} orientations",
                                                              quaternions), what))
    return left_residuals(R, R.mean()).std(axis=0, ddof=1) / c4(len(R))


def qualify_rotation(poses, min_samples=5):
    """Fit the per-axis rotation noise from [(position (3,), quaternions (k, 4)), ...] (camera
    frame; the position sets the distance d). At least 3 poses at 2+ distances."""
    poses = list(poses)
    if len(poses) < 3:
        raise InvalidInputError("rotation qualification needs at least 3 static poses")
    d, s, k = [], [], []
    for i, (pos, quats) in enumerate(poses):
        pos = require_finite(f"pose {i} position", pos).reshape(3)
        if len(quats) < min_samples:
            raise InvalidInputError(f"pose {i}: {len(quats)} orientations, need at least "
                                    f"{min_samples}")
        d.append(np.linalg.norm(pos))
        s.append(orientation_spread(quats, f"pose {i}"))
        k.append(len(quats))
    d, s, k = np.array(d), np.array(s), np.array(k)
    if np.ptp(d) <= 1e-9:
        raise InvalidInputError("all poses are at the same distance: the slope is undetermined")
    if np.any(s <= 0):
        raise InvalidInputError("a pose has zero orientation spread on some axis: repeated "
                                "readings identical?")
    fits = {ax: fit_line(d, s[:, j], k)[0] for j, ax in enumerate(AXES)}
    model = PerAxisRotationNoise(tuple(fits[a].intercept for a in AXES),
                                 tuple(fits[a].slope for a in AXES),
                                 (float(d.min()), float(d.max())))
    ratio = s[:, 2] / np.sqrt(0.5 * (s[:, 0] ** 2 + s[:, 1] ** 2))
    return RotationQualification(d, k, s, fits, ratio, model)
