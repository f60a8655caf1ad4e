r"""Rotary Delta inverse kinematic model of one chain and its Jacobians (model/delta.py).

One chain j (a revolute actuator driving an arm, a parallelogram forearm to the travelling
platform) has eight parameters, SI, in this order (``CHAIN_PARAMS``), in the camera frame:

    La     arm length: actuated axis to the elbow (the parallelogram's upper bar)   [m]
    Lb     forearm length: the parallelogram's equivalent link, elbow to platform   [m]
    d_x  \
    d_y   >  D = A - p: the actuated joint's point A minus the platform joint's offset
    d_z  /   p from the measured point M (the platform only translates, sec. "why")  [m]
    psi  \   the actuated axis w = (sin th sin psi, -sin th cos psi, cos th), as the
    theta/   Orthoglide's u (eq. 17)                                               [rad]
    q0       the arm's angle at encoder zero, from e1 about w                      [rad]

The arm turns in the plane through A normal to w; with the frame e1 = dw/dtheta,
e2 = (cos psi, sin psi, 0) (e1 x e2 = w) its direction at joint value q is
a(phi) = cos phi e1 + sin phi e2, phi = q + q0. The elbow is B = A + La a, the platform joint
C = X + p, and the loop equation (the Orthoglide's eq. 15 with a revolute actuator) is

    |X - D - La a(phi)|^2 = Lb^2,   i.e.   v1 cos phi + v2 sin phi = G,
    v = X - D,  v1 = e1.v,  v2 = e2.v,  G = (|v|^2 + La^2 - Lb^2) / (2 La).

With rho = |(v1, v2)| and beta = atan2(v2, v1), rho cos(phi - beta) = G has the two
solutions phi = beta -/+ gamma, gamma = acos(G / rho) in [0, pi]: the two assemblies (elbow
out / in). The working assembly is phi = beta - gamma (``ELBOW``; model/delta.py's test checks
that it puts the elbow outside). No real solution where rho^2 < G^2 (beyond the chain's reach);
the serial singularity rho^2 = G^2 is where the forearm lies in the plane of the arm and the
axis (l.a' = 0 below), and dq/dX grows without bound.

Every function broadcasts: `xi` has shape (..., 8) and `X` shape (..., 3).
"""
import numpy as np

from .kinematics import actuator_direction

CHAIN_PARAMS = ("La", "Lb", "d_x", "d_y", "d_z", "psi", "theta", "q0")
N_CHAIN_PARAMS = 8
ELBOW = -1.0            # phi = beta + ELBOW * gamma: the elbow-out assembly


def axis_frame(psi, theta):
    """w (the actuated axis), e1, e2 (the arm plane's frame), each (..., 3)."""
    w, _, e1 = actuator_direction(psi, theta)           # e1 = dw/dtheta, a unit vector
    e2 = np.stack([np.cos(psi), np.sin(psi), np.zeros_like(psi * theta)], axis=-1)
    return w, e1, e2


def wrap(angle):
    """An angle in [-pi, pi)."""
    return (angle + np.pi) % (2.0 * np.pi) - np.pi


def _dot(a, b):
    return np.einsum("...k,...k->...", a, b)


def _solve(xi, X):
    """The loop equation's solution, without trigonometry: cos phi, sin phi, and the pieces
    the Jacobians reuse; NaN where the chain cannot reach X (disc < 0).

    With v in the arm plane's frame (v1, v2) = rho (cos beta, sin beta) and G = rho cos gamma,
    sqrt(disc) = rho sin gamma (gamma in [0, pi]), phi = beta + ELBOW gamma has
        cos phi = (v1 G - ELBOW v2 sqrt(disc)) / rho^2,  sin phi = (v2 G + ELBOW v1 sqrt(disc))
    / rho^2, the same angle as atan2(v2, v1) + ELBOW acos(G / rho) without the three
    transcendental calls (and better conditioned near the reach, where acos is not)."""
    xi, X = np.asarray(xi, float), np.asarray(X, float)
    La, Lb, D = xi[..., 0], xi[..., 1], xi[..., 2:5]
    w, e1, e2 = axis_frame(xi[..., 5], xi[..., 6])
    v = X - D
    v1, v2 = _dot(e1, v), _dot(e2, v)
    rho2 = v1 ** 2 + v2 ** 2
    G = (_dot(v, v) + La ** 2 - Lb ** 2) / (2.0 * La)
    disc = rho2 - G ** 2
    with np.errstate(invalid="ignore", divide="ignore"):
        root = np.sqrt(disc)                                     # NaN where disc < 0
        c = (v1 * G - ELBOW * v2 * root) / rho2
        s = (v2 * G + ELBOW * v1 * root) / rho2
    return La, Lb, w, e1, e2, v, G, root, c, s, disc


def _joint(xi, c, s):
    """q = phi - q0 in [-pi, pi) from cos phi, sin phi."""
    return wrap(np.arctan2(s, c) - xi[..., 7])


def chain_inverse_unchecked(xi, X):
    """q (working assembly, in [-pi, pi)) and the discriminant rho^2 - G^2; q NaN where < 0."""
    xi = np.asarray(xi, float)
    *_, c, s, disc = _solve(xi, X)
    return _joint(xi, c, s), disc


def _arm(La, e1, e2, v, c, s):
    """Arm direction a, its tangent a' = w x a and the forearm l = v - La a at phi."""
    c, s = c[..., None], s[..., None]
    a, da = c * e1 + s * e2, -s * e1 + c * e2
    return a, da, v - La[..., None] * a


def chain_vectors(xi, X):
    """Arm direction a, its tangent a' = w x a, the forearm l = C - B, and w, each (..., 3)."""
    La, _, w, e1, e2, v, _, _, c, s, _ = _solve(xi, X)
    return (*_arm(La, e1, e2, v, c, s), w)


def chain_jacobians(xi, X):
    """q, dq/dxi (..., 8) and dq/dX (..., 3) by implicit differentiation of the loop equation.

    With Phi = |l|^2 - Lb^2, l = v - La a(phi), phi = q + q0 and dPhi/dq = -2 La (l.a'):
      dPhi/dX = 2 l,  dPhi/dD = -2 l,  dPhi/dLa = -2 (l.a),  dPhi/dLb = -2 Lb,
      dPhi/dpsi = -2 La l.da/dpsi,  da/dpsi = cos th a' - sin th sin phi w,
      dPhi/dtheta = -2 La l.da/dtheta,  da/dtheta = -cos phi w,  dq/dq0 = -1,
    and dq/dy = -(dPhi/dy) / (dPhi/dq). The three projections of l are closed forms of the
    solution (_solve): l.a = G - La, l.a' = -ELBOW sqrt(disc), l.w = v.w (a, a' are normal to
    w), so no 3-vector but l itself (dq/dX, dq/dD) is formed.
    """
    xi = np.asarray(xi, float)
    La, Lb, w, e1, e2, v, G, root, c, s, _ = _solve(xi, X)
    lda = -ELBOW * root
    lw = _dot(v, w)
    theta = xi[..., 6]
    l_vec = v - (La * c)[..., None] * e1 - (La * s)[..., None] * e2
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / lda
        k = inv / La                                     # -2 / (dPhi/dq)
        dq_dX = l_vec * k[..., None]
        dq_dxi = np.empty(lda.shape + (N_CHAIN_PARAMS,))
        dq_dxi[..., 0] = (La - G) * k
        dq_dxi[..., 1] = -Lb * k
        dq_dxi[..., 2:5] = -dq_dX
        dq_dxi[..., 5] = np.sin(theta) * s * lw * inv - np.cos(theta)
        dq_dxi[..., 6] = c * lw * inv
        dq_dxi[..., 7] = -1.0
    return _joint(xi, c, s), dq_dxi, dq_dX
