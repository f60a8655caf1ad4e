"""Monte Carlo of noisy calibrations: the paper's E = Mean(||xi_identified - xi_model||) (sec. 4.2).

For a pose set, each simulation draws camera noise (anisotropic, distance dependent) on the
measured board positions and encoder noise on the joint values, identifies the chain from the
nominal parameters by Levenberg-Marquardt (eq. 2), and measures the error of the scaled
parameters eta = s * xi. All simulations are identified at once (batched LM).
"""
import numpy as np

from ..estimate.identify import BatchIdentificationProblem, solve_batch


def noisy_measurements(X_true, q_true, camera_noise, encoder_noise, n_sim, rng):
    """n_sim draws of the measured (X_cam (n_sim, N, 3), q (n_sim, *q_true.shape)) around the
    true board positions X_true (N, 3, camera frame) and true joint values q_true."""
    X_meas = X_true + rng.standard_normal((n_sim,) + X_true.shape) * camera_noise.sigma(X_true)
    q_meas = q_true + encoder_noise.sigma * rng.standard_normal((n_sim,) + q_true.shape)
    return X_meas, q_meas


def simulate(true_model, X_base, chains, camera_noise, encoder_noise, n_sim, rng):
    """Measured (X_cam (n_sim, N, 3), q (n_sim, N, c)) for the true robot at poses X_base."""
    X_true = true_model.base_to_camera(np.asarray(X_base, float))
    q_true = true_model.inverse(X_true, chains)
    return noisy_measurements(X_true, q_true, camera_noise, encoder_noise, n_sim, rng)


def scaled_errors(nominal, true_model, X_meas, q_meas, chain, scaling):
    """Per-simulation ||s * (xi_identified - xi_true)|| of one chain (batched LM, eq. 2), and
    the mask of the simulations that converged to a finite result."""
    r = solve_batch(BatchIdentificationProblem(nominal, X_meas, q_meas, scaling, chain))
    err = np.linalg.norm((r.params - true_model.params[chain]) * scaling, axis=-1)
    return err, r.success & np.isfinite(err)


def scaled_error_runs(nominal, true_model, X_base, chain, scaling, camera_noise, encoder_noise,
                      n_sim, seed):
    """scaled_error's summary and the per-simulation errors (nan where LM did not converge),
    which paired comparisons on common random numbers need (paired_stats.seed_test)."""
    rng = np.random.default_rng(seed)
    X_meas, q_meas = simulate(true_model, X_base, (chain,), camera_noise, encoder_noise,
                              n_sim, rng)
    err, ok = scaled_errors(nominal, true_model, X_meas, q_meas[..., 0], chain, scaling)
    summary = {
        "E": float(np.mean(err[ok])),
        "E_std": float(np.std(err[ok], ddof=1)) if ok.sum() > 1 else float("nan"),
        "E_median": float(np.median(err[ok])),
        "n_sim": int(n_sim),
        "n_converged": int(ok.sum()),
    }
    return summary, np.where(ok, err, np.nan)


def scaled_error(nominal, true_model, X_base, chain, scaling, camera_noise, encoder_noise,
                 n_sim, seed):
    """E and its spread for one chain: the norm of the scaled parameter error, per simulation."""
    return scaled_error_runs(nominal, true_model, X_base, chain, scaling, camera_noise,
                             encoder_noise, n_sim, seed)[0]
