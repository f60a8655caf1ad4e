r"""Orthoglide inverse kinematic model of one chain (paper eq. 15-17) and its Jacobians.

One kinematic chain j has six parameters, in SI units, in this order (``CHAIN_PARAMS``):

    L      leg (parallelogram) length                                   [m]
    mb_x   \
    mb_y    >  the point MB'_j of eq. 16-17, in the camera frame          [m]
    mb_z   /
    psi    \   actuator direction u_j = (sin th sin psi, -sin th cos psi, cos th)
    theta  /   in the camera frame (eq. 17)                             [rad]

Eq. 17 reads q^2 - 2 R q + S = 0 with R = u.(MB' - X) and S = |MB' - X|^2 - L^2, i.e. the
leg joins the end-effector point X to the carriage point A(q) = MB' - q u, |A - X| = L.
So with eq. 17 written as in the paper, u_j points *against* the carriage's travel for
growing q. The prototype's working mode is the root q = R + sqrt(R^2 - S) (the carriage
lies beyond the end-effector along its travel, l = A - X has l.u = -sqrt(R^2 - S) < 0);
serial singularities are R^2 - S = 0, where the leg is perpendicular to its actuator and
dq/dX grows without bound.

Every function broadcasts: `xi` has shape (..., 6) and `X` shape (..., 3).
"""
import numpy as np

from ..errors import InfeasiblePoseError

CHAIN_PARAMS = ("L", "mb_x", "mb_y", "mb_z", "psi", "theta")
N_CHAIN_PARAMS = 6


def actuator_direction(psi, theta):
    """u(psi, theta) of eq. 17 and its two partial derivatives, each (..., 3)."""
    sp, cp, st, ct = np.sin(psi), np.cos(psi), np.sin(theta), np.cos(theta)
    stsp, stcp = st * sp, st * cp
    # one buffer filled in place: np.stack's per-call cost dominated the Monte Carlo's late LM
    # iterations, which carry few problems (the same products, so the same bits)
    u, du_dpsi, du_dtheta = out = np.empty((3,) + np.shape(stsp) + (3,))
    u[..., 0], u[..., 1], u[..., 2] = stsp, -stcp, ct
    du_dpsi[..., 0], du_dpsi[..., 1], du_dpsi[..., 2] = stcp, stsp, 0.0
    du_dtheta[..., 0], du_dtheta[..., 1], du_dtheta[..., 2] = ct * sp, -(ct * cp), -st
    del out
    return u, du_dpsi, du_dtheta


def angles_from_direction(u):
    """Inverse of `actuator_direction`: (psi, theta) of a unit vector u (..., 3)."""
    u = np.asarray(u, dtype=float)
    u = u / np.linalg.norm(u, axis=-1, keepdims=True)
    theta = np.arccos(np.clip(u[..., 2], -1.0, 1.0))
    psi = np.arctan2(u[..., 0], -u[..., 1])
    return psi, theta


def _solve(xi, X):
    """R, S and the discriminant R^2 - S of eq. 17, plus the pieces the Jacobians reuse."""
    xi = np.asarray(xi, dtype=float)
    X = np.asarray(X, dtype=float)
    L = xi[..., 0]
    P = xi[..., 1:4]
    u, du_dpsi, du_dtheta = actuator_direction(xi[..., 4], xi[..., 5])
    d = P - X                                        # MB' - X
    R = np.einsum("...k,...k->...", u, d)            # eq. 17, R
    S = np.einsum("...k,...k->...", d, d) - L ** 2   # eq. 17, S
    disc = R ** 2 - S
    return L, u, du_dpsi, du_dtheta, d, R, disc


def chain_inverse_unchecked(xi, X):
    """q of eq. 17 (working-mode root) and the discriminant; q is NaN where disc < 0."""
    _, _, _, _, _, R, disc = _solve(xi, X)
    with np.errstate(invalid="ignore"):
        q = R + np.sqrt(disc)
    return q, disc


def chain_inverse(xi, X):
    """q_c(X, xi) of eq. 17 for one chain; raises InfeasiblePoseError if no real root."""
    q, disc = chain_inverse_unchecked(xi, X)
    if np.any(~(disc >= 0.0)):
        bad = np.argwhere(~(disc >= 0.0).reshape(np.shape(disc) or (1,)))[0]
        raise InfeasiblePoseError(
            f"pose index {tuple(bad)} has no real inverse-kinematic solution (R^2 - S < 0 in "
            "eq. 17): it is beyond the leg's reach; remove it or check the measured pose and frame")
    return q


def chain_jacobians(xi, X):
    """q, dq/dxi (..., 6) and dq/dX (..., 3) by implicit differentiation of eq. 17.

    With F(q, X, xi) = q^2 - 2 R q + S = 0 and dF/dq = 2 (q - R) = 2 sqrt(disc):
      dF/dL = -2 L,  dF/dMB' = 2 (d - q u),  dF/dX = -2 (d - q u),
      dF/dpsi = -2 q (du/dpsi . d),  dF/dtheta = -2 q (du/dtheta . d),
    and dq/dy = -(dF/dy) / (dF/dq). The angle columns vanish where q = 0 (the encoder zero,
    here the isotropic point), which is why the choice of encoder zero matters.
    """
    L, u, du_dpsi, du_dtheta, d, R, disc = _solve(xi, X)
    with np.errstate(divide="ignore", invalid="ignore"):
        root = np.sqrt(disc)
        q = R + root
        qmr = root                                    # q - R = sqrt(disc) = (dF/dq) / 2
        inv = 1.0 / qmr
        leg = d - q[..., None] * u                    # A - X, the leg vector
        dq_dX = leg * inv[..., None]
        # the columns written into one buffer (np.concatenate cost more than the arithmetic in
        # the Monte Carlo's late LM iterations); -(leg inv) is (-leg) inv to the bit
        dq_dxi = np.empty(np.shape(q) + (6,))
        dq_dxi[..., 0] = L * inv
        np.negative(dq_dX, out=dq_dxi[..., 1:4])
        dq_dxi[..., 4] = q * np.einsum("...k,...k->...", du_dpsi, d) * inv
        dq_dxi[..., 5] = q * np.einsum("...k,...k->...", du_dtheta, d) * inv
    return q, dq_dxi, dq_dX
