"""Does C3 with the camera's systematic part (and/or a full-covariance bound) pick better sets
through the vision pipeline? ROS-free; `python -m orthocal_ros.study.systematic_compare`.

Per seed, one independent user campaign, everything through render -> detect -> PnP:
  1. qualification: `qual_poses` static poses spread over configuration 1's cube, `qual_samples`
     frames each (the calibrator's qualify_noise defaults); per-axis sigma(d) fitted in the
     camera frame and, from the same frames, in the line-of-sight frame (vision.qualify);
  2. a calibration run: an 18-pose, 3-chain C3 plan with the qualified model, `frames` frames
     averaged per pose, the encoders with their noise; with the qualification's poses (their
     joints are recorded too) the systematic ratio is estimated from the identification
     residuals in excess of each pose's in-situ repeatability (systematic.estimate; no truth);
  3. 7-pose x-chain sets (as Table 1 and study.vision_compare) by each variant of VARIANTS,
     each optimized by two DETMAX + exchange + iterated local searches; the best set under
     each variant's own criterion among all sets found is kept;
  4. E = mean ||(xi_id - xi_true) s|| over `n_runs` simulated calibrations per set: each pose's
     measurement is the mean of `frames` frames drawn with replacement from a pool of `pool`
     pipeline frames of that pose (its bias is the pipeline's own: render, corners, PnP), the
     joints get the encoder noise; identification from the nominal model (identify_batch).
Seeds are independent (qualification, calibration run, pools, Monte Carlo draws); the
comparison is the paired difference of E per seed, with a t interval over seeds.
"""
import time

import numpy as np

from ..configurations import configuration_1
from ..criteria import evaluate, pose_data
from ..design import detmax
from ..identify import identify_batch
from ..model.perturbation import perturbed_model
from ..scaling import extremal_scaling
from ..session import spread_poses
from ..systematic import estimate, in_situ_covariance
from ..vision import FACING, Chessboard, PinholeCamera, RenderSettings
from ..vision.pipeline import measure_static
from ..vision.qualify import qualify

TRUTH_SEED = 2024
CHAIN = 0
N_POSES = 7
# name -> (model key, criterion, averaged frames in the bound?, label)
VARIANTS = {
    "C2": ("cam", "C2", False, "C2"),
    "C3_rep": ("cam", "C3", False, "C3, repeatability (per axis, camera frame; today's)"),
    "C3_rep_avg": ("cam", "C3", True, "C3, repeatability averaged over the frames"),
    "C3_sys": ("cam_sys", "C3", True, "C3, repeatability averaged + systematic"),
    "C3_los": ("los", "C3", False, "C3, line-of-sight frame, box"),
    "C3_los_ell": ("los_ell", "C3", False, "C3, line-of-sight frame, ellipsoid"),
    "C3_los_ell_sys": ("los_ell_sys", "C3", True, "C3, line-of-sight ellipsoid averaged + "
                                                   "systematic"),
}


def _frames(camera, board, X, n, rng, settings):
    """(n, 3) PnP positions of a static board at X (NaN rows where no pose came out)."""
    out = np.full((n, 3), np.nan)
    for r, det in enumerate(measure_static(camera, board, FACING, X, n, rng, settings)):
        if det.ok:
            out[r] = det.t
    return out


def _best(data, crit, seed, starts=2):
    """Best of `starts` independent DETMAX + exchange + iterated local searches."""
    found = []
    for k in range(starts):
        st = detmax(data, N_POSES, crit, restarts=10, seed=[seed, 7, k], polish=True)
        res = detmax(data, N_POSES, crit, restarts=150, seed=[seed, 8, k], polish=True,
                     perturb=3, local_kick=60, start=st.indices)
        found.append(np.sort(np.asarray(res.indices, int)))
    return found


def _campaign(seed, cfg, truth, camera, board, settings, qual_poses, qual_samples, frames,
              cal_poses):
    """Qualified models (camera / line-of-sight) and the systematic estimates, as a user
    would get them: frames through the pipeline, no truth used by the estimate."""
    rng = np.random.default_rng([seed, 51])
    qidx = spread_poses(cfg.candidates_base, qual_poses)
    Xq_true = truth.base_to_camera(cfg.candidates_base[qidx])
    qframes = [_frames(camera, board, X, qual_samples, rng, settings) for X in Xq_true]
    poses = [(f[np.isfinite(f[:, 0])].mean(0), f[np.isfinite(f[:, 0])]) for f in qframes]
    q_cam = qualify(poses, source=f"systematic_compare seed {seed}")
    q_los = qualify(poses, source=f"systematic_compare seed {seed}", frame="line_of_sight")
    # the calibration run: 18 poses, 3 chains, C3 with the qualified model (today's planner)
    s3 = extremal_scaling(cfg.model, cfg.candidates_cam, (0, 1, 2))
    d3 = pose_data(cfg.model, cfg.candidates_base, q_cam.model, cfg.encoder_noise, (0, 1, 2), s3)
    cal = detmax(d3, cal_poses, "C3", restarts=5, seed=[seed, 52], polish=True).indices
    Xc_true = truth.base_to_camera(cfg.candidates_base[np.asarray(cal)])
    cframes = [_frames(camera, board, X, frames, rng, settings) for X in Xc_true]
    X, C, dof, qs = [], [], [], []
    for Xt, f in list(zip(Xq_true, qframes)) + list(zip(Xc_true, cframes)):
        f = f[np.isfinite(f[:, 0])]
        if len(f) < 2:
            continue
        c, k = in_situ_covariance(f)
        X.append(f.mean(0))
        C.append(c)
        dof.append(k)
        qs.append(truth.inverse(Xt) + cfg.encoder_noise.sigma * rng.standard_normal(3))
    X, C, dof, qs = np.array(X), np.array(C), np.array(dof), np.array(qs)
    ev = cfg.encoder_noise.sigma ** 2
    est = {k: estimate(cfg.model, X, qs, C, ev, m, scaling=s3, cov_dof=dof)
           for k, m in (("cam", q_cam.model), ("los", q_los.model))}
    ell = q_los.model.with_(random_bound="ellipsoid")
    models = {"cam": q_cam.model, "cam_sys": q_cam.model.with_(systematic=est["cam"].part()),
              "los": q_los.model, "los_ell": ell,
              "los_ell_sys": ell.with_(systematic=est["los"].part())}
    return models, est, q_cam, q_los, len(X)


def run_seed(seed, n_runs=1000, pool=40, frames=10, qual_poses=8, qual_samples=20,
             cal_poses=18, starts=2, variants=tuple(VARIANTS)):
    """One seed's campaign, sets and E per variant (dict of plain values)."""
    t0 = time.perf_counter()
    cfg = configuration_1()
    truth = perturbed_model(cfg.model, TRUTH_SEED)
    camera, board, settings = PinholeCamera(), Chessboard(), RenderSettings()
    models, est, q_cam, q_los, n_est = _campaign(seed, cfg, truth, camera, board, settings,
                                                 qual_poses, qual_samples, frames, cal_poses)
    t_campaign = time.perf_counter() - t0
    s = extremal_scaling(cfg.model, cfg.candidates_cam, (CHAIN,))
    data = {}
    for v in variants:
        key, crit, avg, _ = VARIANTS[v]
        data[v] = (pose_data(cfg.model, cfg.candidates_base, models[key], cfg.encoder_noise,
                             (CHAIN,), s, frames=frames if avg else 1), crit)
    found = [idx for v in variants for idx in _best(*data[v], seed, starts)]
    sets = {v: min(found, key=lambda idx, v=v: evaluate(data[v][0], idx, data[v][1]))
            for v in variants}
    t_plan = time.perf_counter() - t0 - t_campaign
    # pools of pipeline frames at every pose of every set
    rng = np.random.default_rng([seed, 53])
    poses = sorted({int(i) for idx in sets.values() for i in idx})
    X_true = truth.base_to_camera(cfg.candidates_base[poses])
    pools = {i: _frames(camera, board, X, pool, rng, settings) for i, X in zip(poses, X_true)}
    t_pool = time.perf_counter() - t0 - t_campaign - t_plan
    out = {"seed": int(seed), "sets": {}, "ratio_estimate": {}}
    for k, e in est.items():
        out["ratio_estimate"][k] = {"ratio": float(e.ratio[0]),
                                    "ratio_std": float(e.ratio_std[0]),
                                    "z_no_bias": float(e.z_no_bias), "poses": n_est}
    # the pipeline's own bias / sigma over the pooled poses (truth; to judge the estimate)
    rb = []
    for i, X in zip(poses, X_true):
        f = pools[i][np.isfinite(pools[i][:, 0])]
        b, sd = f.mean(0) - X, f.std(0, ddof=1)
        rb.append(((b ** 2 - sd ** 2 / len(f)) / q_cam.model.sigma(X) ** 2))
    out["pipeline_ratio"] = float(np.sqrt(max(np.mean(rb), 0.0)))
    q_true = truth.inverse(X_true, (CHAIN,))[..., 0]
    pos = {i: k for k, i in enumerate(poses)}
    for j, (v, idx) in enumerate(sets.items()):
        mc = np.random.default_rng([seed, 54, j])
        P = np.stack([pools[int(i)] for i in idx])                 # (7, pool, 3)
        ok = np.isfinite(P[..., 0])
        draws = np.stack([mc.choice(np.flatnonzero(ok[k]), size=(n_runs, frames))
                          for k in range(len(idx))], axis=1)       # (runs, 7, frames)
        X = P[np.arange(len(idx))[None, :, None], draws].mean(axis=2)
        q = q_true[[pos[int(i)] for i in idx]] + cfg.encoder_noise.sigma * mc.standard_normal(
            (n_runs, len(idx)))
        params, conv = identify_batch(cfg.model, X, q, s[0], CHAIN)[:2]
        err = np.linalg.norm((params - truth.params[CHAIN]) * s[0], axis=-1)[conv]
        mean_bias = X.mean(0) - X_true[[pos[int(i)] for i in idx]]
        out["sets"][v] = {"indices": [int(i) for i in idx], "E": float(err.mean()),
                          "E_se": float(err.std(ddof=1) / np.sqrt(len(err))),
                          "converged": int(conv.sum()), "runs": int(n_runs),
                          "distance_mm": float(np.linalg.norm(
                              cfg.candidates_cam[idx], axis=1).mean() * 1e3),
                          "max_abs_bias_um": (np.abs(mean_bias).max(0) * 1e6).tolist()}
    out["time_s"] = {"campaign": t_campaign, "planning": t_plan, "pools": t_pool,
                     "total": time.perf_counter() - t0, "pool_poses": len(poses)}
    return out


def paired(results, a, b):
    """Mean of E_a - E_b over seeds, its 95 % t interval, and the mean relative difference."""
    from scipy import stats
    d = np.array([r["sets"][a]["E"] - r["sets"][b]["E"] for r in results])
    rel = np.array([r["sets"][a]["E"] / r["sets"][b]["E"] - 1.0 for r in results])
    n = len(d)
    half = stats.t.ppf(0.975, n - 1) * d.std(ddof=1) / np.sqrt(n) if n > 1 else float("nan")
    return {"mean": float(d.mean()), "low": float(d.mean() - half),
            "high": float(d.mean() + half), "rel_mean": float(rel.mean()),
            "wins": int(np.sum(d < 0)), "n": n}


def markdown(results):
    """Report lines: per-seed E per variant, paired differences."""
    vs = list(results[0]["sets"])
    L = ["| seed | " + " | ".join(vs) + " | ratio est. (cam) | pipeline ratio |",
         "|---" * (len(vs) + 3) + "|"]
    for r in results:
        e = r["ratio_estimate"]["cam"]
        L.append(f"| {r['seed']} | " + " | ".join(
            f"{r['sets'][v]['E'] * 1e3:.4f} +- {r['sets'][v]['E_se'] * 1e3:.4f}" for v in vs)
            + f" | {e['ratio']:.3f} +- {e['ratio_std']:.3f} | {r['pipeline_ratio']:.3f} |")
    L.append("")
    L.append("paired E differences over seeds (x1e3; 95 % t interval; wins = seeds where the "
             "first is lower):")
    for a, b in (("C3_sys", "C2"), ("C3_sys", "C3_rep"), ("C3_sys", "C3_rep_avg"),
                 ("C3_rep", "C2"), ("C3_los_ell", "C3_rep"), ("C3_los", "C3_rep"),
                 ("C3_los_ell_sys", "C3_sys"), ("C3_los_ell_sys", "C2")):
        if a in vs and b in vs:
            p = paired(results, a, b)
            L.append(f"- {a} - {b}: {p['mean'] * 1e3:+.4f} ({p['low'] * 1e3:+.4f} .. "
                     f"{p['high'] * 1e3:+.4f}), {p['rel_mean'] * 100:+.1f} %, wins "
                     f"{p['wins']}/{p['n']}")
    return L


if __name__ == "__main__":
    import argparse
    import json
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument("--runs", type=int, default=1000)
    ap.add_argument("--pool", type=int, default=40)
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--json")
    a = ap.parse_args()
    res = []
    for sd in a.seeds:
        res.append(run_seed(sd, a.runs, a.pool, a.frames))
        r = res[-1]
        print(f"seed {sd}: " + ", ".join(f"{v} {x['E'] * 1e3:.4f}" for v, x in r["sets"].items())
              + f"; ratio {r['ratio_estimate']['cam']['ratio']:.3f} (pipeline "
              f"{r['pipeline_ratio']:.3f}); {r['time_s']}", flush=True)
        if a.json:
            with open(a.json, "w") as fh:
                json.dump(res, fh, indent=1)
    print("\n".join(markdown(res)))
