"""`orthocal study --mechanism hexapod` (issue 19, item 5): on the Gough-Stewart hexapod, measured
in 6-D (board position and orientation, noise.pose_noise), two questions.

1. Does C3 (eq. 13-14, the camera term over all six components, orientation noise included)
   pick better pose sets than C2 (eq. 10)? As Table 1 (study/paper.py): one leg (settings.
   chain), p + 1 = 8 poses, n_seeds independent optimizations per criterion, each set's E
   (sec. 4.2: the mean norm of the scaled parameter error over n_sim identifications, eq. 2)
   on common random numbers; E over the seeds with 95 % t intervals and the paired C3-C2
   comparison (paired_stats.paired).
2. How much does the measured orientation help, against measuring the positions of three
   board points only (a 9-D measurement: BOARD_POINTS, each with the camera's position noise
   at that point, independent)? Those three points give the pose by least squares (Kabsch /
   Horn: scipy's Rotation.align_vectors, equal weights), which eq. 2's identification takes as
   it takes a PnP pose; so both measurements feed the same identification and differ only in
   the noise of X. On every optimized set, E from the pose measurement and E from the points
   measurement, paired on the same sets and seeds ("points" - "pose", relative).
"""
import json
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from ..design.criteria import pose_data
from ..design.search import optimize
from ..estimate.identify import BatchIdentificationProblem, solve_batch
from ..model.perturbation import perturbed_model
from ..model.scaling import extremal_scaling
from ..noise.configurations import configuration
from ..progress import Progress
from .paired_stats import paired, t_half
from .paper import TRUTH_SEED, minimal_poses

# Three board points in the board frame [m]: the origin and 0.1 m along the board's x and y
# (an L of markers on a 0.1 m board; chosen, stated in docs/results.md). The orientation's
# lever arm is this size: a larger board measures its orientation better from points.
BOARD_POINTS = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.1, 0.0]])
MEASUREMENTS = ("pose", "points")


def points_to_pose(P, board_points=BOARD_POINTS):
    """Least-squares board pose (..., 6) = (p, rotation vector) from measured points P (..., k, 3)
    of board_points (k, 3): R minimizes sum |(P_i - P_bar) - R (b_i - b_bar)|^2 (Kabsch 1976,
    batched SVD: what scipy's Rotation.align_vectors does one pose at a time, which the test
    checks), then p = P_bar - R b_bar."""
    P = np.asarray(P, float)
    bbar = board_points.mean(0)
    pbar = P.mean(-2)
    Hm = np.einsum("...ki,...kj->...ij", P - pbar[..., None, :], board_points - bbar)
    U, _, Vt = np.linalg.svd(Hm)
    d = np.sign(np.linalg.det(U @ Vt))
    U[..., :, 2] *= d[..., None]                 # a proper rotation, not a reflection
    R = U @ Vt
    p = pbar - np.einsum("...ij,j->...i", R, bbar)
    rv = Rotation.from_matrix(R.reshape(-1, 3, 3)).as_rotvec().reshape(R.shape[:-2] + (3,))
    return np.concatenate([p, rv], axis=-1)


def board_points(X_cam, board_points=BOARD_POINTS):
    """The board points (..., k, 3) in the camera frame at board poses X_cam (..., 6)."""
    X = np.asarray(X_cam, float)
    R = Rotation.from_rotvec(X.reshape(-1, 6)[:, 3:]).as_matrix().reshape(X.shape[:-1] + (3, 3))
    return X[..., None, :3] + np.einsum("...ij,kj->...ki", R, board_points)


def measured_poses(X_true, camera_noise, measurement, n_sim, rng):
    """n_sim measured board poses (n_sim, N, 6) of the true poses X_true (N, 6): the camera's
    6-D pose noise ("pose"), or three noisy board points turned into a pose ("points")."""
    Xb = np.broadcast_to(X_true, (n_sim,) + X_true.shape)
    if measurement == "pose":
        return camera_noise.sample(Xb, rng)
    P = board_points(Xb)
    P = P + rng.standard_normal(P.shape) * camera_noise.position.sigma(P)
    return points_to_pose(P)


def set_errors(nominal, truth, X_base, chain, scaling, camera_noise, encoder_noise, measurement,
               n_sim, seed):
    """Per-simulation ||s (xi_identified - xi_true)|| of the chain from the set X_base (nan where
    LM failed), batched LM from the nominal parameters (eq. 2)."""
    rng = np.random.default_rng(seed)
    X_true = truth.base_to_camera(np.asarray(X_base, float))
    q_true = truth.inverse(X_true, (chain,))[..., 0]
    q = q_true + encoder_noise.sigma * rng.standard_normal((n_sim,) + q_true.shape)
    X = measured_poses(X_true, camera_noise, measurement, n_sim, rng)
    r = solve_batch(BatchIdentificationProblem(nominal, X, q, scaling, chain),
                    raise_on_failure=False)
    err = np.linalg.norm((r.params - truth.params[chain]) * scaling, axis=-1)
    return np.where(r.success & np.isfinite(err), err, np.nan)


def _record(run, errs):
    """A set: cost, indices and, per measurement, E (x 1e3, the joint's mm) with its s.e."""
    idx = [int(i) for i in run.indices]
    rec = {"cost": float(run.cost), "indices": idx}
    for m, e in errs.items():
        ok = np.isfinite(e)
        rec[m] = {"E": float(np.mean(e[ok])) * 1e3, "indices": idx,
                  "E_se": float(np.std(e[ok], ddof=1) / np.sqrt(ok.sum())) * 1e3,
                  "n_converged": int(ok.sum()), "_err": e * 1e3}
    return rec


def _over(values):
    v = np.asarray(values, float)
    h = t_half(v)
    return {"mean": float(v.mean()), "low": float(v.mean() - h), "high": float(v.mean() + h),
            "min": float(v.min()), "max": float(v.max()), "n": int(v.size)}


def configuration_study(name, settings, progress=True):
    """Both questions on configuration `name` of the settings' (6-D) mechanism."""
    cfg = configuration(name, mechanism=settings.mechanism)
    nominal, chain = cfg.model, settings.chain
    n_poses = minimal_poses(nominal)
    truth = perturbed_model(nominal, TRUTH_SEED)
    scaling = extremal_scaling(nominal, cfg.candidates_cam, (chain,))
    data = pose_data(nominal, cfg.candidates_base, cfg.camera_noise, cfg.encoder_noise,
                     (chain,), scaling)
    sets = {}
    with Progress(2 * settings.n_seeds, f"hexapod configuration {name}",
                  enabled=None if progress else False) as bar:
        for crit in ("C2", "C3"):
            sets[crit] = []
            for k in range(settings.n_seeds):
                run = optimize(data, n_poses, crit, restarts=settings.restarts,
                               seed=settings.seed + k, rounds=settings.rounds)
                errs = {m: set_errors(nominal, truth, data.X_base[run.indices], chain,
                                      scaling[0], cfg.camera_noise, cfg.encoder_noise, m,
                                      settings.n_sim, settings.seed + 100)
                        for m in MEASUREMENTS}
                sets[crit].append(_record(run, errs))
                bar.update(1)
    out = {"description": cfg.description, "n_candidates": int(data.size),
           "chain": nominal.chain_names[chain], "n_poses": n_poses, "unit": "mm",
           "noise_model": cfg.camera_noise.as_dict(), "sets": sets}
    for m in MEASUREMENTS:                       # question 1, per measurement
        out[f"E_{m}"] = {c: _over([s[m]["E"] for s in sets[c]]) for c in ("C2", "C3")}
        out[f"C3-C2_{m}"] = paired([{"sets": {"C2": a[m], "C3": b[m]}}
                                    for a, b in zip(sets["C2"], sets["C3"])], "C3", "C2")
    for c in ("C2", "C3"):                       # question 2, on the same sets
        out[f"points-pose_{c}"] = paired(
            [{"sets": {"pose": s["pose"], "points": s["points"]}} for s in sets[c]],
            "points", "pose")
    return out


def study(settings, progress=True, names=("1", "2")):
    """The hexapod study over the configurations named: {name: configuration_study}."""
    return {name: configuration_study(name, settings, progress) for name in names}


def markdown(result, settings):
    """The report's section: per configuration, question 1 and question 2."""
    lines = [f"# Hexapod study (mechanism {settings.mechanism})", "",
             f"Leg {settings.chain + 1}, {settings.n_seeds} optimizer seeds per criterion, "
             f"{settings.n_sim} simulated identifications per set (common random numbers); "
             "E in mm (scaled parameters: joint effects), 95 % t intervals over the seeds.", ""]
    for name, r in result.items():
        lines += [f"## Configuration {name}: {r['description']}", "",
                  "| measurement | E(C2 sets) | E(C3 sets) | E(C3)/E(C2) - 1 | C3 lower |",
                  "|---|---|---|---|---|"]
        for m in MEASUREMENTS:
            e, p = r[f"E_{m}"], r[f"C3-C2_{m}"]
            lines.append(f"| {m} | {e['C2']['mean']:.4f} ({e['C2']['low']:.4f} .. "
                         f"{e['C2']['high']:.4f}) | {e['C3']['mean']:.4f} ({e['C3']['low']:.4f}"
                         f" .. {e['C3']['high']:.4f}) | {100 * p['rel_mean']:+.1f} % "
                         f"({100 * p['rel_low']:+.1f} .. {100 * p['rel_high']:+.1f} %) | "
                         f"{p['wins']} of {p['n']} |")
        lines += ["", "| sets | E(points)/E(pose) - 1 | pose lower |", "|---|---|---|"]
        for c in ("C2", "C3"):
            p = r[f"points-pose_{c}"]
            lines.append(f"| {c} | {100 * p['rel_mean']:+.1f} % ({100 * p['rel_low']:+.1f} .. "
                         f"{100 * p['rel_high']:+.1f} %) | {p['n'] - p['wins']} of {p['n']} |")
        lines.append("")
    return lines


def _plain(obj):
    """JSON-able copy without the per-simulation errors (private keys)."""
    if isinstance(obj, dict):
        return {k: _plain(v) for k, v in obj.items() if not str(k).startswith("_")}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    return obj.item() if isinstance(obj, np.generic) else obj


def run(out_dir, settings, progress=True):
    """The hexapod study into out_dir (study.json, report.md); prints the verdicts; returns 0."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    result = study(settings, progress)
    doc = {"settings": asdict(settings), "board_points_m": BOARD_POINTS.tolist(),
           "configurations": _plain(result), "elapsed_s": time.perf_counter() - t0}
    (out / "study.json").write_text(json.dumps(doc, indent=2))
    (out / "report.md").write_text("\n".join(markdown(result, settings)) + "\n")
    for name, r in result.items():
        for m in MEASUREMENTS:
            p = r[f"C3-C2_{m}"]
            print(f"configuration {name}, {m} measurement: E(C3)/E(C2) - 1 = "
                  f"{100 * p['rel_mean']:+.1f} % (95 % t {100 * p['rel_low']:+.1f} .. "
                  f"{100 * p['rel_high']:+.1f} %), C3 lower in {p['wins']} of {p['n']}")
        for c in ("C2", "C3"):
            p = r[f"points-pose_{c}"]
            print(f"configuration {name}, {c} sets: E(points)/E(pose) - 1 = "
                  f"{100 * p['rel_mean']:+.1f} % (95 % t {100 * p['rel_low']:+.1f} .. "
                  f"{100 * p['rel_high']:+.1f} %)")
    print(f"report: {out / 'report.md'}")
    return 0
