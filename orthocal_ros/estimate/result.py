"""What an identification returns (identify.py): per-chain results, and a batch's.

As scipy.optimize.least_squares reports it, each result carries an integer status (the LM
kernel's, lm.STATUS_MESSAGES: > 0 converged), its message and success (status > 0).
"""
from dataclasses import dataclass

import numpy as np

from ..model.mechanism import parameter_names
from .lm import STATUS_MESSAGES

# how joint-space values (residuals) are shown: the joint unit's milli-unit
JOINT_DISPLAY = {"m": ("mm", 1e3), "rad": ("mrad", 1e3)}


def joint_text(value, unit):
    """A joint-space value [unit] as text: '0.1234 mm' (linear joints) or '0.1234 mrad'."""
    name, factor = JOINT_DISPLAY[unit]
    return f"{value * factor:.4f} {name}"


def residual_rms_of(values):
    """(RMS, joint unit) of a result or status dict's `residual_rms_<unit>` entry."""
    for unit in JOINT_DISPLAY:
        if f"residual_rms_{unit}" in values:
            return values[f"residual_rms_{unit}"], unit
    raise KeyError("residual_rms_m / residual_rms_rad")


@dataclass
class IdentificationResult:
    """Identified parameters and per-chain statistics; arrays are in the order of `chains`.

    params (n_chains, p) SI, rows per chain in the order of `param_names` (the Orthoglide's
    [L, mb_x, mb_y, mb_z, psi, theta]); chains that were not identified keep the model's
    values. covariance (c, p, p) and std (c, p) are SI (m, rad); sigma2 (c,) is the residual
    variance estimate [joint_unit^2] (NaN when N == p); residuals (N, c)
    are eps of eq. 1 at the solution [joint_unit: m for linear joints, rad for revolute
    ones]; rms (c,) their RMS; cond (c,) the condition
    number of the scaled Jacobian (eq. 6, 9) at the solution. Weighted (X_cov given):
    covariance is (J_xi^T W J_xi)^-1 from the given variances, covariance_scaled that times
    reduced_chi2, cond that of the whitened Jacobian D J; unweighted, covariance_scaled is
    covariance (the only one there is) and reduced_chi2 is None. chain_status (c,) is each
    chain's LM status (lm.STATUS_MESSAGES; > 0 converged) and messages its text.
    """

    params: np.ndarray
    chains: tuple
    initial_params: np.ndarray
    scaling: np.ndarray
    covariance: np.ndarray
    std: np.ndarray
    sigma2: np.ndarray
    residuals: np.ndarray
    rms: np.ndarray
    iterations: np.ndarray
    chain_status: np.ndarray
    messages: tuple
    cond: np.ndarray
    n_poses: int = 0
    chain_names: tuple = ()         # the mechanism's, all chains
    param_names: tuple = ()         # the mechanism's, one chain
    weighted: bool = False          # generalized least squares (X_cov given)
    covariance_scaled: np.ndarray = None   # (c, p, p): covariance x reduced_chi2 when weighted
    joint_unit: str = "m"           # the mechanism's: of residuals, rms and sigma2
    reduced_chi2: np.ndarray = None        # (c,) eps_w^T eps_w / (N - p) when weighted

    @property
    def chain_success(self):
        """(c,) bool: which identified chains converged (chain_status > 0)."""
        return self.chain_status > 0

    @property
    def status(self):
        """The lowest chain status: > 0 when every chain converged, else a failing chain's."""
        return int(np.min(self.chain_status))

    @property
    def success(self):
        """True when every identified chain converged (status > 0)."""
        return self.status > 0

    @property
    def message(self):
        """Every identified chain's message, "chain: message; ..."."""
        return "; ".join(f"{self.chain_names[j]}: {m}" for j, m in zip(self.chains, self.messages))

    def to_dict(self):
        """Plain-Python, YAML-safe summary (floats, ints, bools, str, lists, dicts only).

        Keys:
          units             {"length": "m", "angle": "rad", "joint": joint_unit}
          parameter_order   the per-chain parameter names (L, mb_x, mb_y, mb_z, psi, theta)
          parameters        {chain: {name: value}} for every chain (SI, camera frame)
          parameter_names   flat "chain.name" list in the order of `params` rows
          identified_chains list of identified chain names
          n_poses           number of poses (= residuals per chain)
          chains            {chain: {...}} for the identified chains:
              parameters, initial_parameters, std   {name: value}, SI
              covariance    p x p nested list, SI, rows/cols in parameter_order
              scaling       {name: s} extremal scaling (m/m or m/rad)
              sigma2_m2     residual variance estimate eps^T eps / (N - p), .nan if N == p
              residual_rms_m, residuals_m (list of N)
                            (revolute joints: sigma2_rad2, residual_rms_rad, residuals_rad)
              cond_scaled_jacobian, iterations, converged, message
        """
        names, u = self.chain_names, self.joint_unit

        def named(row):
            return {n: float(v) for n, v in zip(self.param_names, row)}

        out = {
            "units": {"length": "m", "angle": "rad", "joint": self.joint_unit},
            "parameter_order": list(self.param_names),
            "parameters": {names[j]: named(self.params[j]) for j in range(len(names))},
            "parameter_names": parameter_names(self),
            "identified_chains": [names[j] for j in self.chains],
            "n_poses": int(self.n_poses),
            "chains": {},
        }
        for k, j in enumerate(self.chains):
            out["chains"][names[j]] = {
                "parameters": named(self.params[j]),
                "initial_parameters": named(self.initial_params[j]),
                "std": named(self.std[k]),
                "covariance": [[float(v) for v in row] for row in self.covariance[k]],
                "scaling": named(self.scaling[k]),
                f"sigma2_{u}2": float(self.sigma2[k]),
                f"residual_rms_{u}": float(self.rms[k]),
                f"residuals_{u}": [float(v) for v in self.residuals[:, k]],
                "cond_scaled_jacobian": float(self.cond[k]),
                "iterations": int(self.iterations[k]),
                "converged": bool(self.chain_success[k]),
                "message": str(self.messages[k]),
            }
            if self.weighted:
                out["chains"][names[j]].update(
                    weighted=True, reduced_chi2=float(self.reduced_chi2[k]),
                    covariance_scaled=[[float(v) for v in row]
                                       for row in self.covariance_scaled[k]])
        return out

@dataclass
class BatchIdentificationResult:
    """solve_batch's output: params (B, p) SI, status (B,) int (lm.STATUS_MESSAGES),
    iterations (B,) int; success (B,) bool is status > 0."""

    params: np.ndarray
    status: np.ndarray
    iterations: np.ndarray

    @property
    def success(self):
        """(B,) bool: which identifications converged."""
        return self.status > 0

    @property
    def message(self):
        """(B,) the status of each identification, as text."""
        return tuple(STATUS_MESSAGES[int(s)] for s in self.status)
