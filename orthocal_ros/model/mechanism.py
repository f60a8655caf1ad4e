"""What the calibration core needs from a mechanism: the `Mechanism` protocol.

The paper's method (inverse-model calibration, eq. 1-2; criteria eq. 9-14) holds for any
parallel mechanism whose chains are *separable*: joint j is a function q_j = q_c,j(X, xi_j) of
the measured end-effector point X and of chain j's parameters xi_j only (for the Orthoglide,
eq. 15-17). Then J_P is block diagonal, each chain is identified on its own, and everything the
core computes is per chain. A mechanism is:

  chain_names   one name per chain, also the name of that chain's actuated joint
  param_names   the names of one chain's parameters, in the order of a row of `params`
  n_params      len(param_names): the only parameter count the core uses
  joint_unit    "m" (linear actuators) or "rad" (revolute ones): the unit of q, so of the
                residuals eps = q - q_c (eq. 1) and of everything said about them
  params        (n_chains, n_params), SI, expressed in the measurement (camera) frame
  with_params   the same mechanism (frame, geometry conventions) with other parameters
  camera_centre, R_bc, base_to_camera, camera_to_base
                the measurement frame: X_base = camera_centre + R_bc X_cam
  chain_jacobians(chain, xi, X_cam)
                q, dq/dxi (..., n_params), dq/dX (..., 3) for one chain, broadcasting over
                parameter sets xi (..., n_params) and points (..., 3): identification evaluates
                many parameter sets at once (Monte Carlo, LM trial steps)
  rounding_scale(chain, xi)
                a length bounding the terms whose difference makes q_c (so the identifier
                knows the rounding floor of chi^2, identify.py)
  inverse, jacobians
                the same for the current params and a tuple of chains: (..., c), (..., c, p),
                (..., c, 3); `inverse` raises InfeasiblePoseError where a pose has no solution
  leg_cosines   per chain, a margin to the serial singularities in [0, 1]: 0 at one,
                1 where dq_j/dX is smallest (NaN where unreachable)
  direct        the direct model X(q) (numerical, `newton_direct` below does it for any
                mechanism that has `jacobians`)
  base_frame(nominal)
                (camera_centre, R_bc) of the robot's base frame as this mechanism's parameters
                place it, given the `nominal` (a-priori) one: what /tf_static carries after a
                calibration (a mechanism with nothing to say returns its fixed transform)
  home_base     where the robot is homed (base frame), reachable by every plausible geometry
  workspace_box, reach
                the mechanism's nominal workspace: the box its prototype is used in (low,
                high, base frame, m) and the half-width of a cube that holds everything its
                legs can reach (for singularity-bounded grids)

Workspaces: the mechanism says what is reachable and how far from a singularity (leg_cosines,
the smallest singular value of dq/dX); a measurement configuration (configurations.py) chooses
which region is sampled as candidates, with which margins and which noise model. The prototype's
box is a fact of the prototype, so it lives with the mechanism; the grid spacing and the margins
are choices of a configuration.
"""
from typing import Protocol, runtime_checkable

import numpy as np

from ..errors import InfeasiblePoseError, InvalidInputError, require_finite


# the parameter names that are angles [rad], in every family (the others are lengths [m]):
# the actuator axis' psi and theta, a rotary Delta's encoder zero q0
ANGLES = ("psi", "theta", "q0")


@runtime_checkable
class Mechanism(Protocol):
    chain_names: tuple
    param_names: tuple
    n_params: int
    joint_unit: str
    params: np.ndarray
    camera_centre: np.ndarray
    R_bc: np.ndarray
    home_base: np.ndarray
    workspace_box: tuple
    reach: float

    def with_params(self, params) -> "Mechanism": ...

    def base_to_camera(self, X_base) -> np.ndarray: ...

    def camera_to_base(self, X_cam) -> np.ndarray: ...

    def chain_jacobians(self, chain, xi, X_cam) -> tuple: ...

    def rounding_scale(self, chain, xi) -> np.ndarray: ...

    def inverse(self, X_cam, chains=None) -> np.ndarray: ...

    def jacobians(self, X_cam, chains=None) -> tuple: ...

    def leg_cosines(self, X_cam) -> np.ndarray: ...

    def direct(self, q, X0_cam=None) -> np.ndarray: ...

    def base_frame(self, nominal) -> tuple: ...


def n_chains(mech):
    return len(mech.chain_names)


def parameter_names(mech, chains=None):
    """Flat names 'chain.param' in the order of mech.params (or of `chains`)."""
    chains = range(n_chains(mech)) if chains is None else chains
    return [f"{mech.chain_names[j]}.{p}" for j in chains for p in mech.param_names]


def check_chains(mech, chains):
    """`chains` as a tuple of distinct chain indices of `mech`, or InvalidInputError."""
    n = n_chains(mech)
    try:
        chains = tuple(int(c) for c in np.atleast_1d(chains))
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"chains must be chain indices among 0..{n - 1} "
                                f"({', '.join(mech.chain_names)})") from exc
    if not chains or len(set(chains)) != len(chains) or not all(0 <= c < n for c in chains):
        raise InvalidInputError(f"chains {chains!r}: give distinct indices among 0..{n - 1} "
                                f"({', '.join(mech.chain_names)})")
    return chains


def newton_direct(mech, q, X0_cam=None, tol=1e-12, max_iter=50):
    """Numerical direct model X(q), camera frame, by Newton on q_c(X) = q (batched).

    Needs as many chains as the point has coordinates (3). Starts from X0_cam, or from the
    nominal-geometry guess X_base = home_base + q (exact at the Orthoglide's isotropic point).
    Raises InfeasiblePoseError if it does not converge (q outside the reachable joint space or
    at a parallel singularity).
    """
    q = require_finite("joint values", q)
    X = (mech.base_to_camera(mech.home_base + q) if X0_cam is None
         else np.array(X0_cam, float))
    X = np.broadcast_to(X, q.shape).copy()
    for _ in range(max_iter):
        qc, _, J = mech.jacobians(X)
        r = qc - q
        with np.errstate(invalid="ignore"):
            ok = np.isfinite(r).all(-1) & (np.abs(np.linalg.det(J)) > 1e-12)
        if not np.all(ok):
            break
        X -= np.linalg.solve(J, r[..., None])[..., 0]
        if np.all(np.abs(r) < tol):
            break
    with np.errstate(invalid="ignore"):
        qc = mech.jacobians(X)[0]
    err = np.where(np.isfinite(qc), np.abs(qc - q), np.inf)
    if not np.all(err < 1e-9):
        raise InfeasiblePoseError(
            f"direct model did not converge (max joint mismatch {err.max():.3g} m): the "
            "joint values are outside the reachable joint space or near a parallel singularity")
    return X


def checked_inverse(mech, chain_inverse_unchecked, X_cam, chains, why):
    """q_c(X, xi) (..., c) of `chains` from a family's batched unchecked chain inverse (which
    returns q and a discriminant, negative or NaN where a pose has no solution); raises
    InfeasiblePoseError naming the first such pose and chain, and `why` it has none."""
    chains = (0, 1, 2) if chains is None else chains
    X_cam = require_finite("pose", X_cam)
    q, disc = chain_inverse_unchecked(mech.params[list(chains)], X_cam[..., None, :])
    if np.any(~(disc >= 0.0)):
        idx = np.argwhere(~(disc >= 0.0))[0]
        raise InfeasiblePoseError(
            f"pose {tuple(idx[:-1])} is unreachable by chain "
            f"{mech.chain_names[chains[idx[-1]]]} ({why}); it lies outside the workspace")
    return q


def moved_base_frame(nominal, H, centre_nominal, centre_moved):
    """(camera_centre, R_bc) of the base frame carried by the rigid motion that best maps
    `nominal`'s actuated directions onto a model's (Kabsch on H = sum_j a_nom_j a_j^T: the
    proper rotation Q with Q a_nom_j ~ a_j), about a point of the chains that it carries from
    centre_nominal to centre_moved (camera frame): what a family's base_frame returns."""
    U, _, Vt = np.linalg.svd(H)
    Q = Vt.T @ np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))]) @ U.T
    origin = Q @ (nominal.base_to_camera(np.zeros(3)) - centre_nominal) + centre_moved
    R_bc = nominal.R_bc @ Q.T
    return -R_bc @ origin, R_bc
