"""ROS-free core of the simulated camera in model mode: noisy board poses, no image.

The board origin, measured in the `camera` frame with the configuration's anisotropic,
distance-dependent Gaussian noise (measurement.CameraNoiseModel); the board orientation is
fixed (the Orthoglide and the Deltas only translate) and measured with ORIENTATION_SIGMA per
axis, or, given a rotation noise model (pose_noise.RotationNoiseModel / PerAxisRotationNoise),
with its anisotropic, distance-dependent sigmas: a small rotation dtheta in the camera frame on
the left, R = exp([dtheta]x) R_true, as pose_noise.py defines it. `pose_reading` does the same
for a full 6-D board pose (the hexapod's). Vision mode (a rendered image) is sim.vision_camera.
"""
import numpy as np

from msg_bridge.fields import rotation_to_quaternion

from ..model.geometry import load_mechanism
from ..model.hexapod_kinematics import rotation_matrix

# Board orientation noise, per rotation axis (small-angle, camera frame). A typical pose-from-
# target error for a board at 0.5 m; it is published in the covariance but not used in the
# calibration (the Orthoglide only translates, so only the position is identified from).
ORIENTATION_SIGMA = np.radians(0.05)


class CameraSim:
    """Noisy board measurements in the camera frame for one configuration's noise model."""

    def __init__(self, camera_noise, seed=0, orientation_sigma=ORIENTATION_SIGMA, nominal=None,
                 rotation_noise=None):
        self.noise = camera_noise
        self.rotation_noise = rotation_noise
        self.nominal = load_mechanism() if nominal is None else nominal
        self.orientation_sigma = float(orientation_sigma)
        self.rng = np.random.default_rng([int(seed), 2])
        # Board axes = base axes (the platform translates only): R_cb = R_bc^T.
        self.q_board = rotation_to_quaternion(self.nominal.R_bc.T)

    def measure(self, X_base_true):
        """(position (3,), quaternion xyzw (4,), covariance (6, 6)) of one measurement."""
        X_cam = self.nominal.base_to_camera(np.asarray(X_base_true, float))
        p = self.noise.sample(X_cam, self.rng)
        cov = np.zeros((6, 6))
        cov[:3, :3] = self.noise.covariance(X_cam)    # at the true position, the sensor's model
        if self.rotation_noise is None:
            rot = self.rng.standard_normal(3) * self.orientation_sigma
            q = quaternion_multiply(self.q_board, small_rotation(rot))
            cov[3:, 3:] = np.eye(3) * self.orientation_sigma ** 2
            return p, q, cov
        sigma = self.rotation_noise.sigma(X_cam)
        q = quaternion_multiply(small_rotation(self.rng.standard_normal(3) * sigma), self.q_board)
        cov[3:, 3:] = np.diag(sigma ** 2)
        return p, q, cov


def pose_reading(X_cam, pose_noise, rng):
    """One noisy reading of the 6-D board pose X_cam = (p, rotation vector), camera frame, by a
    pose_noise.PoseNoiseModel: (position (3,), quaternion xyzw (4,), covariance (6, 6) at the
    true pose, the position's block then dtheta's)."""
    X = np.asarray(X_cam, float).reshape(6)
    Xm = pose_noise.sample(X, rng)
    return Xm[:3], rotation_to_quaternion(rotation_matrix(Xm[3:])), pose_noise.covariance(X)


def small_rotation(v):
    """Quaternion (x, y, z, w) of the rotation vector v."""
    v = np.asarray(v, float)
    a = np.linalg.norm(v)
    if a < 1e-15:
        return np.array([0.0, 0.0, 0.0, 1.0])
    return np.concatenate([np.sin(a / 2) * v / a, [np.cos(a / 2)]])


def quaternion_multiply(a, b):
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array([aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw,
                     aw * bw - ax * bx - ay * by - az * bz])
