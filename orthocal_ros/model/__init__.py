"""Mechanism models: the Mechanism protocol (mechanism.py) and its first implementation, the
Orthoglide (paper eq. 15-17): Jacobians, direct model."""
from .kinematics import CHAIN_PARAMS, chain_inverse, chain_jacobians  # noqa: F401
from .orthoglide import CHAINS, Orthoglide, parameter_names  # noqa: F401
from .workspace import cube_grid, singularity_bounded_grid  # noqa: F401
from .mechanism import Mechanism, newton_direct  # noqa: F401
from .delta import Delta  # noqa: F401
from .geometry import load_mechanism  # noqa: F401
