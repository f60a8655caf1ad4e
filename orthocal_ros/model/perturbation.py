"""The simulated robot's "true" geometry: the nominal model plus a seeded, documented error.

Every parameter gets an independent Gaussian error: ANGLE_SIGMA on the angles (ANGLES: psi and
theta, the actuator axis; q0, a rotary Delta's encoder zero), LENGTH_SIGMA on every other
parameter, a length (the Orthoglide's L and MB', a Delta's arm, forearm and D). These are
assembly-scale errors (a few mm, about a degree); with them the a-priori model's flatness
error (study/flatness.py) is of the order of the 0.23 mm the paper measured on the prototype
before calibration.
"""
import numpy as np

from .mechanism import ANGLES

LENGTH_SIGMA = 2.0e-3            # m
ANGLE_SIGMA = np.radians(1.0)    # rad


def parameter_error(seed, scale=1.0, length_sigma=LENGTH_SIGMA, angle_sigma=ANGLE_SIGMA,
                    param_names=("L", "mb_x", "mb_y", "mb_z", "psi", "theta"), n_chains=3):
    """The (n_chains, p) error added to the nominal parameters named `param_names` (default:
    the Orthoglide's), reproducible from `seed`."""
    rng = np.random.default_rng(seed)
    sig = np.array([angle_sigma if n in ANGLES else length_sigma for n in param_names])
    return scale * rng.standard_normal((int(n_chains), len(sig))) * sig


def perturbed_model(model, seed, scale=1.0):
    """`model` with `parameter_error(seed, scale)` added: the simulator's ground truth."""
    return model.with_params(model.params + parameter_error(
        seed, scale, param_names=model.param_names, n_chains=len(model.chain_names)))
