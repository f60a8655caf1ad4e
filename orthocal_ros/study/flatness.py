"""Flatness validation (paper sec. 5.3): an end-effector constrained to a plane.

The simulated robot (true parameters) follows a plane; its encoders are read (with encoder
noise); the direct model of a candidate parameter set (a-priori or identified) turns the joint
values back into positions. A perfect model gives points on a plane; the flatness is the RMS
distance of those points to their least-squares plane. Rigid errors (a shifted or rotated model)
do not change it: it measures the model's distortion, as in the paper.
"""
import numpy as np

from ..model.orthoglide import CUBE_HIGH, CUBE_LOW, WORKSPACE_CENTRE_BASE

# A plane through the workspace centre, tilted so that no actuator axis is special.
PLANE_NORMAL_BASE = np.array([0.3, -0.2, 1.0]) / np.linalg.norm([0.3, -0.2, 1.0])


def plane_points(n_side=12, normal=PLANE_NORMAL_BASE, centre=WORKSPACE_CENTRE_BASE,
                 low=CUBE_LOW, high=CUBE_HIGH):
    """Points (base frame) of an n_side x n_side grid on the plane, clipped to the cube."""
    normal = np.asarray(normal, float) / np.linalg.norm(normal)
    a = np.cross(normal, [1.0, 0.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(normal, a)
    half = 0.5 * (high - low) * np.sqrt(2)
    g = np.linspace(-half, half, 2 * n_side)
    uu, vv = np.meshgrid(g, g, indexing="ij")
    pts = centre + uu.reshape(-1, 1) * a + vv.reshape(-1, 1) * b
    inside = np.all((pts >= low) & (pts <= high), axis=1)
    pts = pts[inside]
    if len(pts) > n_side * n_side:
        pts = pts[np.linspace(0, len(pts) - 1, n_side * n_side).round().astype(int)]
    return pts


def workspace_plane(model, n_side=12, normal=PLANE_NORMAL_BASE):
    """plane_points through the centre of `model`'s own workspace box, clipped to that box.

    The box's centre, not home: for the Orthoglide (box [-126.79, 73.21]^3 mm, home at the
    isotropic point) it is WORKSPACE_CENTRE_BASE, computed the same way, so its plane is the
    one of plane_points() bit for bit; a rotary Delta's box is centred on its home."""
    low, high = (float(v) for v in model.workspace_box)
    return plane_points(n_side, normal, np.full(3, 0.5 * (low + high)), low, high)


def plane_rms(points):
    """RMS distance of points (..., n, 3) to their least-squares plane (total least squares)."""
    p = np.asarray(points, float)
    c = p - p.mean(axis=-2, keepdims=True)
    s = np.linalg.svd(c, compute_uv=False)
    return s[..., -1] / np.sqrt(p.shape[-2])


def joint_readings(true_model, points_base, encoder_noise=None, rng=None):
    """What the encoders read while the true robot follows the points."""
    q = true_model.inverse(true_model.base_to_camera(points_base))
    if encoder_noise is not None:
        q = encoder_noise.sample(q, rng)
    return q


def flatness(model, q):
    """Flatness [m] of the positions that `model`'s direct model gives for the readings q."""
    return float(plane_rms(model.direct(q)))
