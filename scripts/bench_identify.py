#!/usr/bin/env python3
"""Benchmark: batched LM (solve_batch) vs a plain loop of scipy least_squares(method='lm').

The paper's Monte Carlo (sec. 4.2): 1000 identifications of the x-axis chain from 7 poses of
configuration 1's cube, each with fresh camera and encoder noise (configuration 1's models),
true parameters = nominal + one seeded perturbation (~1 mm on the lengths, ~0.5 deg on the
angles), start = nominal, scaled parameters eta = s xi with the extremal scaling over the cube
grid. Both solvers minimize the same eq. 2 in eta with the same analytic Jacobian (the
mechanism's chain_jacobians); the report gives both wall times, ms per identification, the
speed-up and both E = mean ||eta_id - eta_true|| (mm). `--mechanism delta` (or linear_delta)
runs the same on another mechanism, from p + 1 poses (p its parameters per chain: 7 for the
Orthoglide's 6, as the paper, 9 for the rotary Delta's 8); the Orthoglide's run is unchanged.

The scipy loop is timed with scipy's default tolerances (the plain loop, the speed-up's
baseline) and once with its tightest ones (1e-15). Even then MINPACK stops where the change of
chi^2 reaches its rounding, which on the slow, large-residual samples of a 7-pose set is a few
1e-9 m short of the minimum: its E is ~1e-8 (relative) off. So a reference is reported too:
solve_batch run to machine precision, and for every solver the worst first-order optimality
max_k |J_k . eps| / (||J_k|| ||eps||) over the samples (0 at an exact least-squares minimum).

Not a test: timings depend on the machine. Run standalone
    .venv/bin/python scripts/bench_identify.py [--sims 1000] [--seed 7] [--repeat 3]
        [--mechanism orthoglide|delta|linear_delta|FILE]
or from scripts/benchmark.py:  `from bench_identify import run; numbers = run(print)`.
"""
import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from orthocal_ros.noise.configurations import configuration_1  # noqa: E402
from orthocal_ros.estimate.identify import BatchIdentificationProblem, solve_batch  # noqa: E402
from orthocal_ros.estimate.identify import default_scaling  # noqa: E402
from orthocal_ros.model.perturbation import ANGLES  # noqa: E402

CHAIN = 0          # x-axis chain, as in the paper
N_POSES = 7        # paper sec. 4.1: seven poses for six parameters (p + 1 for p parameters)


def choose_poses(X_cam, scaling, n_poses=N_POSES, chain=CHAIN, model=None, draws=4000, seed=0):
    """Indices of a well-conditioned pose set: the lowest C2 (eq. 10) of `draws` random sets.

    A stand-in for DETMAX (design.py) so the benchmark does not depend on it; pass your own
    indices to `run` to benchmark another set.
    """
    rng = np.random.default_rng(seed)
    _, dq_dxi, _ = model.jacobians(X_cam, (chain,))
    rows = -dq_dxi[:, 0, :] / scaling                                  # eq. 6, scaled
    idx = np.stack([rng.choice(len(X_cam), n_poses, replace=False) for _ in range(draws)])
    sv = np.linalg.svd(rows[idx], compute_uv=False)
    c2 = sv[:, 0] / sv[:, -1] ** 2                                     # eq. 10
    return np.sort(idx[np.argmin(c2)])


def simulate(n_sims=1000, seed=7, indices=None, perturbation=(1e-3, np.radians(0.5)),
             mechanism="orthoglide"):
    """The Monte Carlo problem set: dict with true params, measured X (B, N, 3), q (B, N), ...

    The perturbation draws one normal per parameter in the order of the mechanism's
    param_names (lengths perturbation[0], angles perturbation[1]): for the Orthoglide (lengths
    first) the same draws as before the option existed."""
    cfg = configuration_1(mechanism=mechanism)
    model = cfg.model
    s = default_scaling(model)[CHAIN]
    X_all = cfg.candidates_cam
    if indices is None:
        indices = choose_poses(X_all, s, n_poses=model.n_params + 1, model=model)
    indices = np.asarray(indices)
    rng = np.random.default_rng(seed)
    xi_nom = model.params[CHAIN].copy()
    sig = np.array([perturbation[1] if n in ANGLES else perturbation[0]
                    for n in model.param_names])
    xi_true = xi_nom + rng.normal(0, sig)
    X_true = X_all[indices]
    q_true = model.chain_jacobians(CHAIN, xi_true, X_true)[0]
    X_meas = cfg.camera_noise.sample(np.broadcast_to(X_true, (n_sims,) + X_true.shape), rng)
    q_meas = cfg.encoder_noise.sample(np.broadcast_to(q_true, (n_sims, len(indices))), rng)
    return dict(model=model, xi_nom=xi_nom, xi_true=xi_true, s=s, X=X_meas, q=q_meas,
                indices=indices,
                X_base=cfg.candidates_base[indices])


def scipy_loop(prob, **tols):
    """The plain loop: one least_squares(method='lm') per simulation, in scaled parameters."""
    s, X_all, q_all, model = prob["s"], prob["X"], prob["q"], prob["model"]
    eta0 = prob["xi_nom"] * s
    out = np.empty((len(q_all), model.n_params))
    nfev = 0
    for b in range(len(q_all)):
        X, q = X_all[b], q_all[b]

        def fun(eta):                                   # eq. 1 residuals
            return q - model.chain_jacobians(CHAIN, eta / s, X)[0]

        def jac(eta):                                   # eq. 6, scaled
            return -model.chain_jacobians(CHAIN, eta / s, X)[1] / s

        res = least_squares(fun, eta0, jac=jac, method="lm", **tols)
        out[b] = res.x / s
        nfev += res.nfev
    return out, nfev / len(q_all)


def E_mm(params, prob):
    """E = mean ||eta_identified - eta_true|| (paper sec. 4.2), in mm."""
    return 1e3 * float(np.mean(np.linalg.norm((params - prob["xi_true"]) * prob["s"], axis=1)))


def optimality(params, prob):
    """Worst MINPACK gradient measure max_k |J_k . eps| / (||J_k|| ||eps||) over the samples."""
    q, dq, _ = prob["model"].chain_jacobians(CHAIN, params[:, None, :], prob["X"])
    r = prob["q"] - q
    g = np.einsum("bnk,bn->bk", dq, r)
    den = np.linalg.norm(dq, axis=1) * np.linalg.norm(r, axis=1)[:, None]
    return float(np.max(np.abs(g) / den))   # scale-free: the same in xi and in eta = s xi


def _timed(fn):
    t = time.perf_counter()
    out = fn()
    return time.perf_counter() - t, out


def run(report=print, n_sims=1000, seed=7, indices=None, repeat=3, mechanism="orthoglide"):
    """Run the benchmark; `report` gets human-readable lines; returns the numbers as a dict.

    Timings are interleaved (each round: one scipy loop, then the batch five times) and the
    best of `repeat` rounds is kept for each, so a busy machine disturbs both alike.
    """
    prob = simulate(n_sims, seed, indices, mechanism=mechanism)
    B = n_sims
    problem = BatchIdentificationProblem(prob["model"], prob["X"], prob["q"], prob["s"], CHAIN,
                                         prob["xi_nom"])
    solve_batch(problem)                                # warm-up (imports, caches)
    t_batch = t_sp = np.inf
    ratios = []
    for _ in range(repeat):
        t1, (p_sp, nfev_sp) = _timed(lambda: scipy_loop(prob))
        t2 = min(_timed(lambda: solve_batch(problem))[0] for _ in range(5))
        ratios.append(t1 / t2)
        t_sp, t_batch = min(t_sp, t1), min(t_batch, t2)
    res = solve_batch(problem)
    ref = solve_batch(dataclasses.replace(problem, max_iter=5000, tol=1e-17, gtol=0.0))
    tight = dict(xtol=1e-15, ftol=1e-15, gtol=1e-15)
    t_spt, (p_spt, nfev_spt) = _timed(lambda: scipy_loop(prob, **tight))

    E_b, E_ref, E_sp, E_spt = (E_mm(p, prob) for p in (res.params, ref.params, p_sp, p_spt))
    opt = {k: optimality(p, prob) for k, p in
           (("batch", res.params), ("reference", ref.params), ("scipy", p_sp),
            ("scipy_tight", p_spt))}
    out = {
        "mechanism": str(mechanism), "n_params": int(prob["model"].n_params),
        "n_sims": B, "n_poses": int(len(prob["indices"])), "chain": CHAIN, "seed": seed,
        "pose_indices": [int(i) for i in prob["indices"]],
        "batch_s": t_batch, "batch_ms_per_id": 1e3 * t_batch / B,
        "batch_converged": int(np.count_nonzero(res.success)),
        "batch_iterations_mean": float(res.iterations.mean()),
        "batch_iterations_max": int(res.iterations.max()),
        "scipy_s": t_sp, "scipy_ms_per_id": 1e3 * t_sp / B, "scipy_nfev_mean": nfev_sp,
        "scipy_tight_s": t_spt, "scipy_tight_ms_per_id": 1e3 * t_spt / B,
        "speedup": t_sp / t_batch, "speedup_vs_tight": t_spt / t_batch,
        "speedup_per_round": [float(r) for r in ratios],
        "E_batch_mm": E_b, "E_scipy_mm": E_sp, "E_scipy_tight_mm": E_spt, "E_reference_mm": E_ref,
        "E_rel_diff_batch_vs_scipy_tight": abs(E_b - E_spt) / E_spt,
        "E_rel_diff_batch_vs_scipy": abs(E_b - E_sp) / E_sp,
        "E_rel_diff_batch_vs_reference": abs(E_b - E_ref) / E_ref,
        "E_rel_diff_scipy_tight_vs_reference": abs(E_spt - E_ref) / E_ref,
        "optimality": opt,
    }
    report(f"solve_batch vs scipy least_squares(method='lm'): {mechanism}, {B} identifications"
           f", chain {CHAIN}, {out['n_poses']} poses of configuration 1 "
           f"(indices {out['pose_indices']})")
    report(f"  solve_batch         {t_batch * 1e3:8.1f} ms  {out['batch_ms_per_id']:.4f} ms/id  "
           f"({out['batch_converged']}/{B} converged, iterations mean "
           f"{out['batch_iterations_mean']:.1f}, max {out['batch_iterations_max']})")
    report(f"  scipy loop default  {t_sp * 1e3:8.1f} ms  {out['scipy_ms_per_id']:.4f} ms/id  "
           f"(nfev mean {nfev_sp:.1f})  speed-up {out['speedup']:.1f}x (per round "
           f"{', '.join(f'{r:.0f}x' for r in ratios)})")
    report(f"  scipy loop tol 1e-15{t_spt * 1e3:8.1f} ms  {out['scipy_tight_ms_per_id']:.4f} ms/id"
           f"  (nfev mean {nfev_spt:.1f})  speed-up {out['speedup_vs_tight']:.1f}x")
    report(f"  E batch {E_b:.9f} mm | scipy tight {E_spt:.9f} mm (rel diff "
           f"{out['E_rel_diff_batch_vs_scipy_tight']:.1e}) | scipy default {E_sp:.9f} mm (rel "
           f"diff {out['E_rel_diff_batch_vs_scipy']:.1e})")
    report(f"  E reference (converged to machine precision) {E_ref:.9f} mm: batch off by "
           f"{out['E_rel_diff_batch_vs_reference']:.1e}, scipy tight by "
           f"{out['E_rel_diff_scipy_tight_vs_reference']:.1e} (relative)")
    report("  worst optimality |J_k . eps| / (||J_k|| ||eps||): " + ", ".join(
        f"{k} {v:.1e}" for k, v in opt.items()))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sims", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--repeat", type=int, default=3, help="timing rounds (best is kept)")
    ap.add_argument("--mechanism", default="orthoglide",
                    help="shipped name (orthoglide, delta, linear_delta) or mechanism file")
    a = ap.parse_args(argv)
    run(print, a.sims, a.seed, repeat=a.repeat, mechanism=a.mechanism)


if __name__ == "__main__":
    main()
