"""Which criterion picks the better pose sets through the vision pipeline, over independent
user campaigns (issue 10; `orthocal study` runs it, or
`python -m orthocal_ros.study.vision_compare`). ROS-free.

Why several campaigns: one seed's answer is one qualification, one set of near-tied optima and
one set of per-pose PnP biases; the answer flipped between seeds 0 and 1 before. So, per seed,
one independent user campaign, everything through render -> detect -> PnP:
  1. qualification: `qual_poses` static poses spread over configuration 1's cube, `qual_samples`
     frames each (the calibrator's qualify_noise defaults); per-axis sigma(d) fitted in the
     camera frame and, from the same frames, in the line-of-sight frame (noise.qualify);
  2. a calibration run: an 18-pose, 3-chain C3 plan with the qualified model, `frames` frames
     averaged per pose, the encoders with their noise; with the qualification's poses (their
     joints are recorded too) the systematic ratio is estimated from the identification
     residuals in excess of each pose's in-situ repeatability (systematic.estimate; no truth);
  3. 7-pose x-chain sets (as the paper's Table 1) by each variant of VARIANTS, each optimized
     by two DETMAX + exchange + 150-round iterated local searches; the best set under each
     variant's own criterion among all sets found (by every variant), and the best known C2
     set (BEST_KNOWN_C2), is kept;
  4. E = mean ||(xi_id - xi_true) s|| over `n_runs` simulated calibrations per set (paper sec.
     4.2): each pose's measurement is the mean of `frames` frames drawn with replacement from a
     pool of `pool` pipeline frames of that pose (its bias is the pipeline's own: render,
     corners, PnP), the joints get the encoder noise; identification from the nominal model
     (solve_batch, eq. 2), unweighted and, on the same runs, weighted (GLS with the
     covariance board_pose carries and the encoder sigma).
Seeds are independent (qualification, calibration run, pools, Monte Carlo draws). Per seed, two
sets' E are compared by a z test on their Monte Carlo standard errors (the sets are fixed, so
this asks whether *that campaign's* sets differ); over seeds, by the paired difference with a t
interval, a Wilcoxon signed-rank test and the count of seeds where the first is lower.
"""
import argparse
from functools import partial
import json
import time

import numpy as np

from ..noise.configurations import configuration_1
from ..design.criteria import evaluate, pose_data
from ..design.detmax import detmax
from ..estimate.identify import BatchIdentificationProblem, solve_batch
from ..model.perturbation import perturbed_model
from .pool import serial_map
from ..model.scaling import extremal_scaling
from ..design.spread import spread_poses
from ..estimate.systematic import estimate, in_situ_covariance
from ..noise.measurement import SystematicPart
from ..vision import FACING, Chessboard, PinholeCamera, RenderSettings
from ..vision.pipeline import measure_static
from ..noise.qualify import qualify
from .paired_stats import paired, weighting

TRUTH_SEED = 2024
# The best C2 7-set for the x chain on configuration 1 (C2 = 351.164, extremal scaling) known
# from the 20 campaigns' searches (found in 4 of them) and from optimize(restarts=200,
# rounds=2000) and 12 further searches (which ended at 352.8-360.5): the C2 optimum as far as
# it is known.
BEST_KNOWN_C2 = (49, 59, 726, 1209, 1220, 1270, 1320)
CHAIN = 0
N_POSES = 7
# name -> (model key, criterion, averaged frames in the bound?, label)
VARIANTS = {
    "C2": ("cam", "C2", False, "C2"),
    "C3_rep": ("cam", "C3", False,
               "C3, repeatability (per axis, camera frame; the planner's default)"),
    "C3_rep_avg": ("cam", "C3", True, "C3, repeatability averaged over the frames"),
    "C3_sys": ("cam_sys", "C3", True, "C3, repeatability averaged + systematic"),
    "C3_sys_true": ("cam_sys_true", "C3", True, "C3, repeatability averaged + systematic "
                                                "ratio from truth (an oracle)"),
    "C3_assumed": ("assumed", "C3", False, "C3, the paper's assumed camera model"),
    "C3_los": ("los", "C3", False, "C3, line-of-sight frame, box"),
    "C3_los_ell": ("los_ell", "C3", False, "C3, line-of-sight frame, ellipsoid"),
    "C3_los_ell_sys": ("los_ell_sys", "C3", True, "C3, line-of-sight ellipsoid averaged + "
                                                   "systematic"),
}


def _frames(camera, board, X, n, rng, settings, with_cov=False):
    """(n, 3) PnP positions of a static board at X (NaN rows where no pose came out), and with
    with_cov their (n, 3, 3) position covariances (what board_pose carries)."""
    out = np.full((n, 3), np.nan)
    cov = np.full((n, 3, 3), np.nan)
    for r, det in enumerate(measure_static(camera, board, FACING, X, n, rng, settings)):
        if det.ok:
            out[r] = det.t
            cov[r] = det.position_covariance
    return (out, cov) if with_cov else out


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
    # the calibration run: 18 poses, 3 chains, C3 with the qualified model (the planner's default)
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
    true_ratio = _true_ratio(Xq_true, qframes, q_cam.model)
    models = {"cam": q_cam.model, "cam_sys": q_cam.model.with_(systematic=est["cam"].part()),
              "cam_sys_true": q_cam.model.with_(systematic=SystematicPart(
                  tuple(true_ratio), estimate={"method": "truth (simulation only)"})),
              "assumed": cfg.camera_noise,
              "los": q_los.model, "los_ell": ell,
              "los_ell_sys": ell.with_(systematic=est["los"].part())}
    return models, est, q_cam, q_los, len(X), true_ratio


def _bias_ratio_sq(X_true, frames, model):
    """(poses, 3) unbiased estimates of (|bias| / sigma)^2 per camera axis from truth:
    (bias^2 - var / n) / sigma^2 of each pose's frames. Only a simulation can know it."""
    r = []
    for X, f in zip(X_true, frames):
        f = f[np.isfinite(f[:, 0])]
        b, var = f.mean(0) - X, f.var(0, ddof=1)
        r.append((b ** 2 - var / len(f)) / model.sigma(X) ** 2)
    return np.array(r)


def _true_ratio(X_true, frames, model):
    """Per camera axis |bias| / sigma of the pipeline at the qualification poses, clipped at 0:
    it tells whether a *right* magnitude would help C3 (the oracle variant)."""
    return np.sqrt(np.clip(_bias_ratio_sq(X_true, frames, model).mean(axis=0), 0.0, None))


def run_seed(seed, n_runs=1000, pool=40, frames=10, qual_poses=8, qual_samples=20,
             cal_poses=18, starts=2, variants=tuple(VARIANTS)):
    """One seed's campaign, sets and E per variant (dict of plain values)."""
    t0 = time.perf_counter()
    cfg = configuration_1()
    truth = perturbed_model(cfg.model, TRUTH_SEED)
    camera, board, settings = PinholeCamera(), Chessboard(), RenderSettings()
    models, est, q_cam, q_los, n_est, true_ratio = _campaign(
        seed, cfg, truth, camera, board, settings, qual_poses, qual_samples, frames, cal_poses)
    t_campaign = time.perf_counter() - t0
    s = extremal_scaling(cfg.model, cfg.candidates_cam, (CHAIN,))
    data = {}
    for v in variants:
        key, crit, avg, _ = VARIANTS[v]
        data[v] = (pose_data(cfg.model, cfg.candidates_base, models[key], cfg.encoder_noise,
                             (CHAIN,), s, frames=frames if avg else 1), crit)
    found = [idx for v in variants for idx in _best(*data[v], seed, starts)]
    # converged for every criterion: C2 does not depend on the campaign's camera model, and its
    # best set is rarely reached by one campaign's searches (most end at 357.7-360.5 against
    # 351.16), so the best C2 set known from all campaigns and longer searches is a candidate
    # in every campaign, for every variant (each still keeps the best under its own criterion)
    found.append(np.array(BEST_KNOWN_C2, int))
    sets = {v: min(found, key=lambda idx, v=v: evaluate(data[v][0], idx, data[v][1]))
            for v in variants}
    t_plan = time.perf_counter() - t0 - t_campaign
    # pools of pipeline frames at every pose of every set
    rng = np.random.default_rng([seed, 53])
    poses = sorted({int(i) for idx in sets.values() for i in idx})
    X_true = truth.base_to_camera(cfg.candidates_base[poses])
    pools, covs = {}, {}
    for i, X in zip(poses, X_true):
        pools[i], covs[i] = _frames(camera, board, X, pool, rng, settings, with_cov=True)
    t_pool = time.perf_counter() - t0 - t_campaign - t_plan
    out = {"seed": int(seed), "sets": {}, "ratio_estimate": {},
           "qualification": q_cam.as_dict(),
           "true_ratio_qualification": [float(v) for v in true_ratio]}
    for k, e in est.items():
        out["ratio_estimate"][k] = {"ratio": float(e.ratio[0]),
                                    "ratio_std": float(e.ratio_std[0]),
                                    "z_no_bias": float(e.z_no_bias), "poses": n_est}
    # the pipeline's own bias / sigma over the pooled poses (truth; to judge the estimate)
    rb = _bias_ratio_sq(X_true, [pools[i] for i in poses], q_cam.model)
    out["pipeline_ratio"] = float(np.sqrt(max(rb.mean(), 0.0)))
    q_true = truth.inverse(X_true, (CHAIN,))[..., 0]
    pos = {i: k for k, i in enumerate(poses)}
    for v, idx in sets.items():
        # common random numbers: every set of a seed gets the same stream, so one set found by
        # two criteria has one E, and differences between sets are paired run by run
        mc = np.random.default_rng([seed, 54])
        P = np.stack([pools[int(i)] for i in idx])                 # (7, pool, 3)
        ok = np.isfinite(P[..., 0])
        draws = np.stack([mc.choice(np.flatnonzero(ok[k]), size=(n_runs, frames))
                          for k in range(len(idx))], axis=1)       # (runs, 7, frames)
        X = P[np.arange(len(idx))[None, :, None], draws].mean(axis=2)
        q = q_true[[pos[int(i)] for i in idx]] + cfg.encoder_noise.sigma * mc.standard_normal(
            (n_runs, len(idx)))
        plain = solve_batch(BatchIdentificationProblem(cfg.model, X, q, s[0], CHAIN))
        params, conv = plain.params, plain.success
        err = np.linalg.norm((params - truth.params[CHAIN]) * s[0], axis=-1)
        # the same runs identified by GLS with the covariance board_pose carries (the mean of
        # the drawn frames' PnP covariances / frames, weights.window_covariance) + encoders
        CP = np.stack([covs[int(i)] for i in idx])                # (7, pool, 3, 3)
        X_cov = CP[np.arange(len(idx))[None, :, None], draws].mean(axis=2) / frames
        gls = solve_batch(BatchIdentificationProblem(cfg.model, X, q, s[0], CHAIN, X_cov=X_cov,
                                                     encoder_sigma=cfg.encoder_noise.sigma))
        pw, cw = gls.params, gls.success
        err_w = np.linalg.norm((pw - truth.params[CHAIN]) * s[0], axis=-1)
        both = conv & cw
        dw = err_w[both] - err[both]
        runs_err = np.where(conv, err, np.nan)
        err = err[conv]
        mean_bias = X.mean(0) - X_true[[pos[int(i)] for i in idx]]
        out["sets"][v] = {"_err": runs_err,
                          "indices": [int(i) for i in idx], "E": float(err.mean()),
                          "E_se": float(err.std(ddof=1) / np.sqrt(len(err))),
                          "E_weighted": float(err_w[cw].mean()),
                          "E_weighted_se": float(err_w[cw].std(ddof=1) / np.sqrt(cw.sum())),
                          "weighted_minus_unweighted": float(dw.mean()),
                          "weighted_minus_unweighted_se": float(dw.std(ddof=1)
                                                                / np.sqrt(len(dw))),
                          "converged": int(conv.sum()), "converged_weighted": int(cw.sum()),
                          "runs": int(n_runs),
                          "distance_mm": float(np.linalg.norm(
                              cfg.candidates_cam[idx], axis=1).mean() * 1e3),
                          "max_abs_bias_um": (np.abs(mean_bias).max(0) * 1e6).tolist()}
    out["time_s"] = {"campaign": t_campaign, "planning": t_plan, "pools": t_pool,
                     "total": time.perf_counter() - t0, "pool_poses": len(poses)}
    return out


DEFAULT_VARIANTS = ("C2", "C3_assumed", "C3_rep", "C3_rep_avg", "C3_sys", "C3_sys_true",
                    "C3_los_ell")
# (a, b): the comparisons the report makes; a - b < 0 means a picks the better sets
COMPARISONS = (("C3_rep", "C2"), ("C3_assumed", "C2"), ("C3_rep", "C3_assumed"),
               ("C3_sys", "C3_rep"), ("C3_sys", "C2"), ("C3_sys_true", "C3_rep"),
               ("C3_sys_true", "C2"), ("C3_rep_avg", "C3_rep"), ("C3_los_ell", "C3_rep"),
               ("C3_los", "C3_rep"), ("C3_los_ell_sys", "C3_sys"))


def run(seeds=(0, 1, 2, 3, 4), n_runs=1000, variants=DEFAULT_VARIANTS, progress=None,
        pool=40, frames=10, qual_poses=8, qual_samples=20, cal_poses=18, starts=2,
        map_fn=serial_map):
    """The comparison over independent campaigns: {"seeds": [run_seed per seed], "paired":
    {"a-b": paired(...)}, "weighted": weighting(...), "settings": ...}; the rest as run_seed.
    map_fn: where the campaigns run (study/pool.runner; the results do not depend on it)."""
    t0 = time.perf_counter()
    kw = dict(pool=int(pool), frames=int(frames), qual_poses=int(qual_poses),
              qual_samples=int(qual_samples), cal_poses=int(cal_poses), starts=int(starts))
    res = []
    for r in map_fn(partial(run_seed, n_runs=n_runs, variants=tuple(variants), **kw),
                    [int(sd) for sd in seeds]):
        res.append(r)
        if progress is not None:
            progress(res[-1])
    pairs = {f"{a}-{b}": paired(res, a, b) for a, b in COMPARISONS
             if a in variants and b in variants}
    for r in res:                                  # the per-run errors served the tests
        for x in r["sets"].values():
            x.pop("_err", None)
    return {"seeds": res, "paired": pairs, "weighted": weighting(res),
            "settings": dict(kw, n_runs=int(n_runs), variants=list(variants),
                             seeds=[int(x) for x in seeds], chain="x_axis", n_poses=N_POSES,
                             configuration="1", truth_seed=TRUTH_SEED),
            "qualification": res[0]["qualification"] if res else None,
            "time_s": time.perf_counter() - t0}


def progress_line(r):
    """One line per finished campaign (run's progress), E x1e3 per variant."""
    return (f"seed {r['seed']}: " + ", ".join(f"{v} {x['E'] * 1e3:.4f}"
                                              for v, x in r["sets"].items())
            + f"; ratio {r['ratio_estimate']['cam']['ratio']:.3f} (pipeline "
            f"{r['pipeline_ratio']:.3f}); {r['time_s']['total']:.0f} s")


def markdown(result):
    """The report section (list of lines)."""
    res, st = result["seeds"], result["settings"]
    vs = list(res[0]["sets"])
    L = ["## Pose selection through the vision pipeline, over independent campaigns", "",
         f"Configuration {st['configuration']}, chain {st['chain']}, {st['n_poses']}-pose sets; "
         f"{len(res)} independent campaigns (seeds {', '.join(str(r['seed']) for r in res)}), "
         "each its own qualification, calibration run, optimization and pipeline frames; "
         f"{st['n_runs']} simulated calibrations per set, each pose the mean of "
         f"{st['frames']} frames rendered, detected and solved by PnP; truth = the "
         f"study's perturbed robot (seed {st['truth_seed']}); E = mean ||(xi_id - xi_true) s|| "
         "(x1e3, +- Monte Carlo s.e.).", "",
         "| variant | " + " | ".join(f"seed {r['seed']}" for r in res) + " |",
         "|---" * (len(res) + 1) + "|"]
    for v in vs:
        L.append(f"| {VARIANTS[v][3]} | " + " | ".join(
            f"{r['sets'][v]['E'] * 1e3:.4f} +- {r['sets'][v]['E_se'] * 1e3:.4f}" for r in res)
            + " |")
    L += ["", "Paired over the campaigns (a - b < 0: a picks the better sets): mean relative "
          "difference of E with its 95 % t interval, Wilcoxon signed-rank p, campaigns where a "
          "is lower, and per campaign the z tests at 5 % (significantly lower / higher; same "
          "set):", "",
          "| a - b | mean | 95 % interval | Wilcoxon p | a lower | per campaign: lower / higher "
          "/ same set |", "|---|---|---|---|---|---|"]
    for key, p in result["paired"].items():
        L.append(f"| {key} | {p['rel_mean'] * 100:+.1f} % | {p['rel_low'] * 100:+.1f} .. "
                 f"{p['rel_high'] * 100:+.1f} % | {p['wilcoxon_p']:.2g} | {p['wins']}/{p['n']} "
                 f"| {p['significant_lower']} / {p['significant_higher']} / {p['same_set']} |")
    L += ["", "Weighted identification (GLS with board_pose's covariance and the encoder sigma) "
          "against unweighted, on the same runs: mean relative change of E (95 % t interval), "
          "campaigns where it is lower:", ""]
    L.append("; ".join(f"{v} {w['rel_mean'] * 100:+.1f} % ({w['rel_low'] * 100:+.1f} .. "
                       f"{w['rel_high'] * 100:+.1f} %), {w['lower']}/{w['n']}"
                       for v, w in result["weighted"].items()) + ".")
    L += ["", "Systematic ratio |bias| / sigma: estimated without truth (camera frame) per "
          "campaign " + ", ".join(f"{r['ratio_estimate']['cam']['ratio']:.2f} +- "
                                  f"{r['ratio_estimate']['cam']['ratio_std']:.2f}" for r in res)
          + "; measured with truth over the sets' poses " + ", ".join(
              f"{r['pipeline_ratio']:.2f}" for r in res) + f". ({result['time_s']:.0f} s.)", ""]
    return L


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument("--runs", type=int, default=1000)
    ap.add_argument("--pool", type=int, default=40)
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--variants", nargs="+", default=list(DEFAULT_VARIANTS), choices=list(VARIANTS))
    ap.add_argument("--json")
    a = ap.parse_args()

    out = run(a.seeds, a.runs, a.variants, progress=lambda r: print(progress_line(r), flush=True),
              pool=a.pool, frames=a.frames)
    print("\n".join(markdown(out)))
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(out, fh, indent=1)
