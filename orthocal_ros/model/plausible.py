"""Whether a model with parameters from outside (a result file, a bag's identification) is a
robot the suite can command: what `with_params` accepts can still be unphysical. A negative
leg length gives the same roots of eq. 17 as a positive one (it passes every finite check),
a length in mm instead of m puts home out of reach, and a reordered parameter row is a
different robot altogether; each would only fail later, inside a node's callback.

The checks: every link length positive, the model's inverse reaches home (the controller
homes with it), its direct model at the nominal home joints converges (eq. 1's q_c inverted,
mechanism.newton_direct) within MAX_HOME_OFFSET of the nominal home, and its base frame
(what /tf_static carries) is finite.
"""
import numpy as np

from ..errors import InvalidInputError, OrthocalError

# the parameters that are link lengths (> 0) in the families: the Orthoglide's and the linear
# Delta's leg L (orthoglide.py), the rotary Delta's arm La and forearm Lb (delta.py), the
# hexapod's leg l0 (hexapod.py); the others are coordinates (any sign) or angles
LINK_LENGTHS = ("L", "La", "Lb", "l0")
# m: the farthest the model's direct model may put home from the nominal home. A seeded truth
# at the simulator's perturbation 1 (2 mm, 1 deg per parameter, 1 sigma) lands at most 10 mm
# (Orthoglide), 18 mm (Delta), 14 mm (linear Delta) away over 100 seeds, at perturbation 3 at
# most 30 / 53 / 45 mm (scripts/home_offsets.py); 100 mm is a different robot or a unit
# error, not a calibration
MAX_HOME_OFFSET = 0.1


def home_offset(model, nominal):
    """Distance [m] from the nominal home to where `model`'s direct model puts the nominal home
    joints (raises OrthocalError or ValueError when it does not converge)."""
    home = np.asarray(nominal.home_base, float)
    q_home = nominal.inverse(nominal.base_to_camera(home))
    X = np.asarray(model.camera_to_base(model.direct(q_home)), float)
    return float(np.linalg.norm(X[..., :3] - home[..., :3]))


def check_plausible(model, nominal, max_home_offset=MAX_HOME_OFFSET):
    """`model` if it is a robot to command (module doc), else InvalidInputError: one line
    naming the parameter or the check that failed."""
    params = np.asarray(model.params, float)
    for j, chain in enumerate(model.chain_names):
        for i, name in enumerate(model.param_names):
            if name in LINK_LENGTHS and not params[j, i] > 0:
                raise InvalidInputError(f"{chain}.{name} is {params[j, i]:g} m: a link length "
                                        "must be positive")
    home = np.asarray(nominal.home_base, float)
    try:
        model.inverse(model.base_to_camera(home))
    except (OrthocalError, ValueError, FloatingPointError) as err:
        raise InvalidInputError(f"the model cannot reach home ({_line(err)})") from None
    try:
        offset = home_offset(model, nominal)
        centre, R = model.base_frame(nominal)
    except (OrthocalError, ValueError, FloatingPointError) as err:
        raise InvalidInputError(f"the model's direct model fails at the home joints "
                                f"({_line(err)})") from None
    if not offset <= max_home_offset:
        raise InvalidInputError(f"the model puts home {offset * 1e3:.4g} mm from the nominal "
                                f"home (at most {max_home_offset * 1e3:g} mm: another robot or "
                                "a unit error?)")
    if not (np.all(np.isfinite(centre)) and np.all(np.isfinite(R))):
        raise InvalidInputError("the model's base frame is not finite")
    return model


def _line(err):
    return " ".join(str(err).split())
