"""The mean of a sample's board orientations (issue 19, item 2): what a 6-D calibration sample
averages over its window of board poses instead of a component-wise quaternion mean (which is
not a rotation, and flips with the sign of q: q and -q are the same rotation).

The mean is the chordal L2 mean of Markley et al. (2007), the eigenvector of the largest
eigenvalue of sum_i w_i q_i q_i^T (sign-free), as scipy's Rotation.mean computes it. Its spread
is expressed as eq. 14's noise is (pose_noise.py): small rotations dtheta_i of each reading on
the left, R_i = exp([dtheta_i]x) R_mean, in the frame of the readings (the camera's). The
sample covariance of the dtheta_i (3, 3) estimates the per-reading covariance and its 1/n the
covariance of the mean, the 6-D analogue of measurement.averaged's sigma / sqrt(n).
"""
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from ..errors import InvalidInputError

UNIT_TOLERANCE = 1e-3      # |q| must be 1 within this: a farther one is not a rotation reading


@dataclass(frozen=True)
class OrientationMean:
    """Mean orientation of n readings: quaternion (x, y, z, w, w >= 0), rotation vector,
    the readings' covariance and that of the mean (3, 3) in rad^2 (left small rotations)."""

    quaternion: np.ndarray
    rotvec: np.ndarray
    covariance: np.ndarray
    mean_covariance: np.ndarray
    n: int


def checked_quaternions(quaternions, what="quaternions"):
    """(n, 4) x, y, z, w of unit norm (to UNIT_TOLERANCE), finite, n >= 1; InvalidInputError."""
    q = np.asarray(quaternions, float)
    if q.ndim != 2 or q.shape[1] != 4 or len(q) == 0:
        raise InvalidInputError(f"{what}: expected (n, 4) quaternions x, y, z, w, "
                                f"got shape {q.shape}")
    if not np.all(np.isfinite(q)):
        raise InvalidInputError(f"{what}: a quaternion is not finite")
    norm = np.linalg.norm(q, axis=1)
    worst = int(np.argmax(np.abs(norm - 1.0)))
    if abs(norm[worst] - 1.0) > UNIT_TOLERANCE:
        raise InvalidInputError(f"{what}: quaternion {worst} has norm {norm[worst]:.6g}, not 1")
    return q / norm[:, None]


def left_residuals(rotations, mean):
    """dtheta_i (n, 3) with R_i = exp([dtheta_i]x) R_mean (scipy Rotations)."""
    return (rotations * mean.inv()).as_rotvec()


def mean_orientation(quaternions):
    """OrientationMean of (n, 4) quaternions (x, y, z, w; either sign), equally weighted as a
    sample's readings are. One reading: itself, covariances NaN (no spread to estimate)."""
    q = checked_quaternions(quaternions)
    R = Rotation.from_quat(q)
    mean = R.mean()
    n = len(q)
    if n > 1:
        r = left_residuals(R, mean)
        cov = r.T @ r / (n - 1)            # about the mean, whose own dtheta sum is ~0
    else:
        cov = np.full((3, 3), np.nan)
    qm = mean.as_quat()
    qm = -qm if qm[3] < 0 else qm
    return OrientationMean(qm, mean.as_rotvec(), cov, cov / n, n)
