r"""Gough-Stewart hexapod: the inverse model of one leg and its Jacobians (model/hexapod.py).

One leg i (a prismatic strut between a base joint and a platform joint) has seven parameters,
SI, in this order (``CHAIN_PARAMS``):

    a_x, a_y, a_z   A_i, the base joint's centre, in the camera frame                 [m]
    b_x, b_y, b_z   B_i, the platform joint's centre, in the board frame              [m]
    l0              the strut length at encoder zero: q_i = |l_i| - l0_i              [m]

The measurement X is the board's pose in the camera frame, six numbers (..., 6): its origin
p (3) and the rotation vector r (3) of R, board -> camera (R = exp([r]x)). As the paper puts
the Orthoglide's parameters in the camera frame (sec. 4.1), the base joints are expressed in
the camera frame and the platform joints in the board's: the base -> camera and platform ->
board transforms are absorbed, nothing else is needed. The loop equation of leg i is

    l_i = p + R B_i - A_i,    q_i = |l_i| - l0_i                                (eq. 1's q_c)

and its Jacobians, with u = l_i / |l_i| the strut's direction,

    dq/dA = -u,   dq/dB = R^T u,   dq/dl0 = -1,   dq/dp = u,   dq/dtheta = (R B_i) x u,

where theta is a small rotation of the board in the camera frame (R -> exp([theta]x) R): the
orientation part of dq/dX is taken with respect to that minimal orientation error, not to the
rotation vector's coordinates, so an orientation noise covariance in the camera frame enters
C3 (eq. 13-14) and the weights (eq. 3-4) as it is given. Every function broadcasts: `xi` has
shape (..., 7) and `X` shape (..., 6).
"""
import numpy as np
from scipy.spatial.transform import Rotation

CHAIN_PARAMS = ("a_x", "a_y", "a_z", "b_x", "b_y", "b_z", "l0")
N_CHAIN_PARAMS = 7


def skew(v):
    """[v]x (..., 3, 3): [v]x w = v x w."""
    v = np.asarray(v, float)
    z = np.zeros_like(v[..., 0])
    return np.stack([np.stack([z, -v[..., 2], v[..., 1]], -1),
                     np.stack([v[..., 2], z, -v[..., 0]], -1),
                     np.stack([-v[..., 1], v[..., 0], z], -1)], -2)


def rotation_matrix(r):
    """exp([r]x) (..., 3, 3) of rotation vectors r (..., 3) (Rodrigues; exact near 0)."""
    r = np.asarray(r, float)
    t2 = np.einsum("...k,...k->...", r, r)
    t = np.sqrt(t2)
    small = t2 < 1e-12
    ts = np.where(small, 1.0, t)
    a = np.where(small, 1.0 - t2 / 6.0, np.sin(ts) / ts)
    b = np.where(small, 0.5 - t2 / 24.0, (1.0 - np.cos(ts)) / (ts * ts))
    K = skew(r)
    return np.eye(3) + a[..., None, None] * K + b[..., None, None] * (K @ K)


def rotation_vector(R):
    """log of rotations R (..., 3, 3) as rotation vectors (..., 3) (scipy's, batched)."""
    R = np.asarray(R, float)
    return Rotation.from_matrix(R.reshape(-1, 3, 3)).as_rotvec().reshape(R.shape[:-1])


def leg_vectors(xi, X):
    """(l (..., 3), R B (..., 3), R (..., 3, 3)) of legs xi at board poses X."""
    xi, X = np.asarray(xi, float), np.asarray(X, float)
    R = rotation_matrix(X[..., 3:6])
    RB = np.einsum("...ij,...j->...i", R, xi[..., 3:6])
    return X[..., :3] + RB - xi[..., 0:3], RB, R


def chain_inverse_unchecked(xi, X):
    """(q, |l|): the leg's joint value and its strut length (a strut always has one)."""
    l_vec, _, _ = leg_vectors(xi, X)
    L = np.linalg.norm(l_vec, axis=-1)
    return L - np.asarray(xi, float)[..., 6], L


def chain_jacobians(xi, X):
    """q (...), dq/dxi (..., 7) and dq/dX (..., 6) (orientation part: w.r.t. a small rotation
    of the board in the camera frame, module doc)."""
    l_vec, RB, R = leg_vectors(xi, X)
    L = np.linalg.norm(l_vec, axis=-1)
    u = l_vec / L[..., None]
    q = L - np.asarray(xi, float)[..., 6]
    dq_dB = np.einsum("...ji,...j->...i", R, u)                 # R^T u
    dq_dxi = np.concatenate([-u, dq_dB, -np.ones_like(L)[..., None]], axis=-1)
    dq_dX = np.concatenate([u, np.cross(RB, u)], axis=-1)
    return q, dq_dxi, dq_dX
