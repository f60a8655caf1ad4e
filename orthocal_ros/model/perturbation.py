"""The simulated robot's "true" geometry: the nominal model plus a seeded, documented error.

Every parameter gets an independent Gaussian error: LENGTH_SIGMA on L and the three MB'
components, ANGLE_SIGMA on psi and theta. These are assembly-scale errors (a few mm, about a
degree); with them the a-priori model's flatness error (study/flatness.py) is of the order of
the 0.23 mm the paper measured on the prototype before calibration.
"""
import numpy as np

LENGTH_SIGMA = 2.0e-3            # m
ANGLE_SIGMA = np.radians(1.0)    # rad


def parameter_error(seed, scale=1.0, length_sigma=LENGTH_SIGMA, angle_sigma=ANGLE_SIGMA):
    """The (3, 6) error added to the nominal parameters, reproducible from `seed`."""
    rng = np.random.default_rng(seed)
    sig = np.array([length_sigma] * 4 + [angle_sigma] * 2)
    return scale * rng.standard_normal((3, 6)) * sig


def perturbed_model(model, seed, scale=1.0):
    """`model` with `parameter_error(seed, scale)` added: the simulator's ground truth."""
    return model.with_params(model.params + parameter_error(seed, scale))
