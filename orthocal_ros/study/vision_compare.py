"""C3 with the qualified camera model vs C3 with the paper's assumed model vs C2, through the
simulated camera (issue 4). ROS-free.

Question: the paper's C3 (eq. 13-14) weighs each pose by an assumed camera noise model
(configuration 1: sigma_xy 0.13-0.23 mm, linear in distance, depth = 2 x lateral). The
simulated camera (vision: render -> corner detection -> PnP) has its own, measured accuracy.
Does planning C3 with the *qualified* model (fitted from repeated measurements at static
poses, vision.qualify) give smaller parameter errors than C3 with the assumed model, or C2?

Set-up (what `run` does):
  * configuration 1 (the prototype cube, 11^3 candidates), chain x_axis only, 7-pose sets as
    in the paper's Table 1; extremal scaling s over the candidates (scaling.extremal_scaling);
  * qualified model: `qualified_model` -- n_poses static poses spread over the cube
    (farthest-point sampling), `samples` frames each through the whole pipeline, per-axis
    sigma(d) = a + b d fitted (vision.qualify.qualify);
  * three sets by design.optimize (DETMAX + Fedorov polish): C3 with the qualified model,
    C3 with configuration_1().camera_noise, C2 (noise-free criterion);
  * Monte Carlo: for each set and each run, each pose's board (true geometry: the seeded
    perturbed model, TRUTH_SEED as in the study) is rendered at its true camera-frame position
    (board mounted square to the optical axis, vision.FACING), detected and solved by PnP: the
    PnP position is the measured X (one frame per pose); the joints get the encoder noise.
    The chain is identified from the nominal model (identify_batch, eq. 2) and
    E = mean ||(xi_id - xi_true) * s|| over the converged runs (paper sec. 4.2).
Images are independent across runs (seeded Generator per set), so every run is an independent
simulated calibration; a frame that cannot be measured drops its run (counted, never guessed).
"""
import time

import numpy as np

from ..configurations import configuration_1
from ..criteria import evaluate, pose_data, report
from ..design import optimize
from ..identify import identify_batch
from ..model.perturbation import perturbed_model
from ..scaling import extremal_scaling
from ..session import spread_poses
from ..vision import FACING, Chessboard, PinholeCamera, RenderSettings, measure
from ..vision.qualify import qualify

TRUTH_SEED = 2024      # same simulated robot as the paper study (study/paper.py)
CHAIN = 0              # x_axis, as Table 1
N_POSES = 7
LABELS = {"C3_qualified": "C3, qualified model", "C3_assumed": "C3, paper's assumed model",
          "C2": "C2"}


def measure_positions(X_cam, n_frames, rng, camera=None, board=None, settings=None):
    """PnP positions (n_frames, N, 3) of boards at X_cam (N, 3) and a (n_frames, N) ok mask."""
    camera = PinholeCamera() if camera is None else camera
    board = Chessboard() if board is None else board
    settings = RenderSettings() if settings is None else settings
    X_cam = np.atleast_2d(np.asarray(X_cam, float))
    out = np.full((n_frames,) + X_cam.shape, np.nan)
    ok = np.zeros((n_frames, len(X_cam)), bool)
    for r in range(n_frames):
        for i, X in enumerate(X_cam):
            det = measure(camera, board, FACING, X, rng, settings)
            if det.ok:
                out[r, i] = det.t
                ok[r, i] = True
    return out, ok


def qualified_model(n_poses=12, samples=30, seed=0, config=None, camera=None, board=None,
                    settings=None):
    """Qualification by simulation: repeated pipeline measurements at static poses.

    Returns the vision.qualify Qualification (its .model is the QualifiedNoiseModel).
    """
    cfg = configuration_1() if config is None else config
    idx = spread_poses(cfg.candidates_base, n_poses)
    X = cfg.candidates_cam[idx]
    rng = np.random.default_rng([int(seed), 41])
    meas, ok = measure_positions(X, samples, rng, camera, board, settings)
    poses = [(X[i], meas[ok[:, i], i]) for i in range(len(X)) if ok[:, i].sum() >= 5]
    return qualify(poses, source=f"vision_compare.qualified_model(n_poses={n_poses}, "
                                 f"samples={samples}, seed={seed})")


def _monte_carlo(nominal, truth, X_base, scaling, encoder_noise, n_runs, rng):
    X_true = truth.base_to_camera(X_base)
    q_true = truth.inverse(X_true, (CHAIN,))[..., 0]
    X_meas, ok = measure_positions(X_true, n_runs, rng)
    q_meas = q_true + encoder_noise.sigma * rng.standard_normal((n_runs,) + q_true.shape)
    good = ok.all(axis=1)
    err = np.full(n_runs, np.nan)
    conv = np.zeros(n_runs, bool)
    if good.any():
        params, c = identify_batch(nominal, X_meas[good], q_meas[good], scaling, CHAIN)[:2]
        err[good] = np.linalg.norm((params - truth.params[CHAIN]) * scaling, axis=-1)
        conv[good] = c
    use = conv & np.isfinite(err)
    pos_err = X_meas[good] - X_true[None]
    return {
        "E": float(np.mean(err[use])) if use.any() else float("nan"),
        "E_std": float(np.std(err[use], ddof=1)) if use.sum() > 1 else float("nan"),
        "E_median": float(np.median(err[use])) if use.any() else float("nan"),
        "E_se": float(np.std(err[use], ddof=1) / np.sqrt(use.sum())) if use.sum() > 1 else float("nan"),
        "n_runs": int(n_runs), "n_measured": int(good.sum()), "n_converged": int(use.sum()),
        "pnp_sigma_m": np.nanstd(pos_err, axis=0, ddof=1).tolist() if len(pos_err) > 1 else None,
        "pnp_bias_m": np.nanmean(pos_err, axis=0).tolist() if len(pos_err) else None,
    }


def run(n_runs=200, seed=0, quick=False, restarts=None, qual_poses=None, qual_samples=None):
    """The comparison; a plain dict (JSON-able except nothing: all lists and floats).

    quick=True: 8 runs, 6 x 8 qualification frames, 3 restarts (a smoke test, ~10 s).
    """
    t0 = time.perf_counter()
    if quick:
        n_runs = min(n_runs, 8)
    restarts = (3 if quick else 20) if restarts is None else restarts
    qual_poses = (6 if quick else 12) if qual_poses is None else qual_poses
    qual_samples = (8 if quick else 30) if qual_samples is None else qual_samples
    cfg = configuration_1()
    nominal = cfg.model
    truth = perturbed_model(nominal, TRUTH_SEED)
    scaling = extremal_scaling(nominal, cfg.candidates_cam, (CHAIN,))
    qual = qualified_model(qual_poses, qual_samples, seed, cfg)
    t_qual = time.perf_counter() - t0
    data_q = pose_data(nominal, cfg.candidates_base, qual.model, cfg.encoder_noise, (CHAIN,),
                       scaling)
    data_a = pose_data(nominal, cfg.candidates_base, cfg.camera_noise, cfg.encoder_noise,
                       (CHAIN,), scaling)
    plans = {"C3_qualified": (data_q, "C3"), "C3_assumed": (data_a, "C3"), "C2": (data_a, "C2")}
    found = {}
    for k, (data, crit) in plans.items():
        res = optimize(data, N_POSES, crit, restarts=restarts, seed=seed)
        found[k] = np.sort(np.asarray(res.indices, int))
    # best known set per criterion: a set optimized for another criterion may score better
    # (DETMAX is a local search); never report a worse set than one we already hold
    sets = {k: min(found.values(), key=lambda idx: evaluate(data, idx, crit))
            for k, (data, crit) in plans.items()}
    t_plan = time.perf_counter() - t0 - t_qual
    out = {"n_runs": int(n_runs), "seed": int(seed), "quick": bool(quick),
           "n_poses": N_POSES, "chain": "x_axis", "configuration": "1",
           "truth_seed": TRUTH_SEED, "restarts": int(restarts),
           "qualification": qual.as_dict(), "qualified_model": qual.model.as_dict(),
           "assumed_model": cfg.camera_noise.as_dict(), "sets": {}}
    for j, (k, idx) in enumerate(sets.items()):
        rng = np.random.default_rng([int(seed), 43, j])
        mc = _monte_carlo(nominal, truth, cfg.candidates_base[idx], scaling[0],
                          cfg.encoder_noise, n_runs, rng)
        rq, ra = report(data_q, idx), report(data_a, idx)
        mc.update({"label": LABELS[k], "indices": idx.tolist(),
                   "poses_base_m": cfg.candidates_base[idx].tolist(),
                   "camera_distance_m": np.linalg.norm(cfg.candidates_cam[idx], axis=1).tolist(),
                   "C2": float(ra["C2"]), "C3_qualified_m": float(rq["C3"]),
                   "C3_assumed_m": float(ra["C3"])})
        out["sets"][k] = mc
    out["E"] = {k: v["E"] for k, v in out["sets"].items()}
    out["same_sets"] = {"C3_qualified==C3_assumed": bool(np.array_equal(sets["C3_qualified"], sets["C3_assumed"])),
                        "C3_qualified==C2": bool(np.array_equal(sets["C3_qualified"], sets["C2"]))}
    out["time_s"] = {"qualification": t_qual, "planning": t_plan,
                     "monte_carlo": time.perf_counter() - t0 - t_qual - t_plan,
                     "total": time.perf_counter() - t0}
    return out


def markdown(result):
    """The report section (list of lines, mm in the text)."""
    r = result
    q = r["qualification"]
    f = q["fits"]
    a = q["anisotropy"]
    L = ["## Pose selection with the qualified camera model (vision pipeline)", ""]
    L.append(f"Configuration {r['configuration']}, chain {r['chain']}, {r['n_poses']}-pose sets; "
             f"{r['n_runs']} simulated calibrations per set, each pose measured by rendering the "
             "board, detecting its corners and solving PnP (one frame per pose); truth = the "
             f"study's perturbed robot (seed {r['truth_seed']}); E = mean ||(xi_id - xi_true) s||.")
    L.append("")
    L.append(f"Qualified model ({q['poses']} static poses, {q['samples_per_pose'][1]} frames each, "
             f"d = {q['distance_m'][0] * 1e3:.0f}-{q['distance_m'][1] * 1e3:.0f} mm):")
    L.append("")
    L.append("| axis | intercept (um) | slope (um/m) | R^2 | chi2/dof |")
    L.append("|---|---|---|---|---|")
    for ax in ("x", "y", "z"):
        L.append(f"| {ax}_C | {f[ax]['intercept'] * 1e6:.2f} | {f[ax]['slope'] * 1e6:.2f} | "
                 f"{f[ax]['r2']:.3f} | {f[ax]['chi2_dof']:.2f} |")
    L.append("")
    L.append(f"Anisotropy sigma_z / sigma_xy = {a['z_over_xy_mean']:.2f} +- {a['z_over_xy_std']:.2f} "
             f"(range {a['z_over_xy_min']:.2f}-{a['z_over_xy_max']:.2f}); the paper assumes 2 "
             "and sigma_xy 0.13-0.23 mm.")
    L.append("")
    L.append("| pose set | E (scaled, x1e3) | +- s.e. | C2 | C3 qualified (mm) | C3 assumed (mm) "
             "| mean distance (mm) | runs used |")
    L.append("|---|---|---|---|---|---|---|---|")
    for k, s in r["sets"].items():
        L.append(f"| {s['label']} | {s['E'] * 1e3:.4f} | {s['E_se'] * 1e3:.4f} | {s['C2']:.3f} | "
                 f"{s['C3_qualified_m'] * 1e3:.4f} | {s['C3_assumed_m'] * 1e3:.4f} | "
                 f"{np.mean(s['camera_distance_m']) * 1e3:.0f} | {s['n_converged']}/{s['n_runs']} |")
    L.append("")
    same = r["same_sets"]
    L.append(f"Same set: C3 qualified = C3 assumed: {same['C3_qualified==C3_assumed']}; "
             f"C3 qualified = C2: {same['C3_qualified==C2']}. "
             f"({r['time_s']['total']:.0f} s; restarts {r['restarts']}, seed {r['seed']}.)")
    L.append("")
    return L


if __name__ == "__main__":
    import argparse
    import json
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--json")
    a = ap.parse_args()
    res = run(a.runs, a.seed, a.quick)
    print("\n".join(markdown(res)))
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(res, fh, indent=1)
