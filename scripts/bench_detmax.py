"""DETMAX benchmark (not a timed test): time to reach within 1 % of the best known C3 optimum.

For 7 poses on the x-axis chain, in configuration 1 (cube grid) and 2 (singularity-bounded grid):

* two reference optima: the brief's "best known" (best of 200 DETMAX restarts plus a Fedorov
  exchange polish, `search.optimize(restarts=200)`, fixed seed) and a stronger one (the same plus
  iterated rounds, `optimize(rounds=...)`, best of two seeds), because the brief's turns out to be
  far from the best sets on configuration 2's rugged landscape;
* time-to-target: for several seeds, restarts run until the best-so-far is within 1 % of the
  reference (or a time budget runs out); reported are the median restarts and median CPU
  (process) and wall seconds. Three ways of restarting: plain DETMAX from random starts (the
  paper's method), DETMAX + exchange polish of every random restart, and iterated restarts (each
  from the best set so far with 1-3 points replaced at random, DETMAX + exchange);
* growth with the candidate count: each configuration regridded at 4 sizes; time per addition
  step, per restart, and to the brief's target, with power-law exponents (time ~ M^alpha);
* for information, the best known C2- and C3-optimal values in both configurations and whether
  configuration 1's C2- and C3-optimal 7-sets are identical (paper sec. 4.2, Table 1);
* side by side (`--compare` runs only this): time to within 1 % of the best C3 ever found
  (BEST_EVER) for today's iterated restarts and for iterated restarts with local kicks
  (`detmax(local_kick=K)`), parallel tempering (`tempering.anneal`), the two-process portfolio
  of tempering and local-kick restarts (`portfolio.portfolio`) and two independent
  tempering walks in two processes (`portfolio(members=("tempering", "tempering"))`, the first
  to the target stops the other), per seed, with CPU and wall
  seconds and the load average; runs are cut by CPU time (per process), not wall time, so that
  a loaded machine does not shorten them. Wall seconds are the call's, until it returned a set
  within the target (process start and the final polish included); CPU seconds are the
  search's up to the improvement that reached the target, for the portfolios that of the member
  that got there first (the other ran alongside).

`--mechanism delta` (or linear_delta, or a file) runs the same on another mechanism's
configurations with p + 1 poses (p its parameters per chain: 7 for the Orthoglide's 6, 9 for
the rotary Delta's 8); BEST_EVER is the Orthoglide's, so `--compare` on another mechanism
aims at its brief reference (best of 200 restarts + polish) instead, and says so.

    .venv/bin/python scripts/bench_detmax.py [--quick] [--compare [--seeds N] [--methods M ...]]
        [--mechanism NAME] [--json FILE]
"""
import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from orthocal_ros.design import criteria, detmax, evaluator, portfolio, search, tempering  # noqa: E402,E501
from orthocal_ros.noise.configurations import configuration_1, configuration_2  # noqa: E402

N_POSES = 7          # the paper's 7 poses for the Orthoglide's 6 parameters: p + 1 in general
CHAINS = (0,)
REF_SEED = 20240601
TOL = 0.01
METHODS = {
    "detmax": dict(),                                   # random restarts, the paper's DETMAX
    "detmax+exchange": dict(polish=True),              # + Fedorov polish of every restart
    "iterated": dict(polish=True, perturb=3),          # restarts from the perturbed best
}
GRIDS = {"1": [7, 9, 11, 13], "2": [0.04, 0.033, 0.025, 0.02]}   # points/axis, spacing [m]
# Best C3 [m] ever found for 7 poses, x chain (long iterated runs and tempering; the sets:
# configuration 1 [413, 483, 1089, 1099, 1139, 1260, 1330], configuration 2 [145, 157, 3006,
# 3042, 6231, 6340, 6437]; `--compare` prints any better set a run finds)
BEST_EVER = {"1": 1.1207231879241164, "2": 0.46888496988315853}
COMPARE = {
    "iterated": (detmax.detmax, dict(restarts=10 ** 6, polish=True, perturb=3)),
    "iterated, local kicks": (detmax.detmax, dict(restarts=10 ** 6, polish=True, perturb=3,
                                                  local_kick=60)),
    "tempering": (tempering.anneal, dict(steps=None)),
    "portfolio, 2 processes": (portfolio.portfolio, dict(steps=None, rounds=None,
                                                             workers=2)),
    "2 tempering walks, 2 processes": (portfolio.portfolio, dict(
        steps=None, rounds=None, workers=2, members=("tempering", "tempering"))),
}


def pose_data(name, grid=None, mechanism="orthoglide"):
    if name == "1":
        kw = {} if grid is None else dict(points_per_axis=grid)
        cfg = configuration_1(mechanism=mechanism, **kw)
    else:
        kw = {} if grid is None else dict(spacing=grid)
        cfg = configuration_2(mechanism=mechanism, **kw)
    return criteria.pose_data(cfg.model, cfg.candidates_base, cfg.camera_noise,
                              cfg.encoder_noise, chains=CHAINS)


def n_poses(data):
    """p + 1 poses: N_POSES (7) for the Orthoglide, 9 for the rotary Delta."""
    return data.n_params + 1


def reference(data, criterion, restarts=200, seed=REF_SEED, **kw):
    """The brief's best known optimum: best of `restarts` DETMAX restarts + exchange polish."""
    c0 = time.process_time()
    res = search.optimize(data, n_poses(data), criterion, restarts=restarts, seed=seed, **kw)
    return dict(cost=res.cost, indices=[int(i) for i in res.indices],
                cpu_s=time.process_time() - c0)


def strong_reference(data, criterion, brief, restarts, rounds, seeds=(REF_SEED, REF_SEED + 1)):
    """Best of the brief's reference and `optimize(rounds=...)` from a few seeds."""
    best = dict(brief)
    c0 = time.process_time()
    for s in seeds:
        r = reference(data, criterion, restarts=restarts, seed=s, rounds=rounds)
        if r["cost"] < best["cost"]:
            best = r
    best = dict(best, cpu_s=time.process_time() - c0, rounds=rounds)
    return best


def time_to_target(data, criterion, target, method, seeds, budget):
    """Per seed: restarts and seconds until the best-so-far <= target (inf if not in budget)."""
    runs = []
    for s in seeds:
        res = detmax.detmax(data, n_poses(data), criterion, restarts=10 ** 6, seed=1000 + s,
                            target=target, time_limit=budget, **METHODS[method])
        hit = bool(res.cost <= target)
        n = int(res.restart_costs.size)
        runs.append(dict(seed=s, reached=hit, restarts=n if hit else float("inf"),
                         cpu_s=float(res.restart_cpu[-1]) if hit else float("inf"),
                         wall_s=float(res.restart_times[-1]) if hit else float("inf"),
                         cpu_per_restart_ms=1e3 * float(res.restart_cpu[-1]) / n,
                         best=float(res.cost)))
    med = lambda key: float(np.median([r[key] for r in runs]))  # noqa: E731 (inf-aware)
    return dict(method=method, runs=runs, reached=sum(r["reached"] for r in runs),
                median_cpu_s=med("cpu_s"), median_wall_s=med("wall_s"),
                median_restarts=med("restarts"), cpu_per_restart_ms=med("cpu_per_restart_ms"))


def compare(seeds, cpu_budget, methods=None, mechanism="orthoglide"):
    """Time to within TOL of BEST_EVER, per configuration, method and seed (CPU-limited runs);
    methods: names of COMPARE to run (default all). BEST_EVER is the Orthoglide's: another
    mechanism aims at its brief reference (`reference`, best of 200 restarts + polish)."""
    out = {}
    print(f"time to within {TOL:.0%} of the best C3 ever found; {len(seeds)} seeds; runs cut at "
          f"{cpu_budget:g} s CPU; load = 1-min load average at the end of each run (2 cores)")
    print(f"{'config':>6} {'method':>22} {'reached':>8} {'CPU s median [range]':>26} "
          f"{'wall s median [range]':>26} {'load':>10} {'restarts':>8}")
    for name in ("1", "2"):
        data = pose_data(name, mechanism=mechanism)
        if mechanism == "orthoglide":
            best_ever = BEST_EVER[name]
        else:
            best_ever = reference(data, "C3")["cost"]
            print(f"{mechanism} configuration {name}: no best-ever set known; the target is "
                  f"within {TOL:.0%} of the brief reference C3 = {best_ever:.6g}", flush=True)
        target = best_ever * (1 + TOL)
        out[name] = dict(M=data.size, best_ever=best_ever, target=target, methods={})
        for method, (fn, kw) in COMPARE.items():
            if methods is not None and method not in methods:
                continue
            runs = []
            for s in seeds:
                res = fn(data, n_poses(data), "C3", seed=1000 + s, target=target,
                         cpu_limit=cpu_budget, **kw)
                hit = bool(res.cost <= target)
                inf = float("inf")
                runs.append(dict(seed=s, reached=hit, best=float(res.cost),
                                 indices=[int(i) for i in res.indices],
                                 restarts=int(res.restart_costs.size),
                                 cpu_s=(float(res.restart_cpu[-1]) if np.isnan(res.target_cpu)
                                        else float(res.target_cpu)) if hit else inf,
                                 wall_s=float(res.time) if hit else inf,
                                 load=os.getloadavg()[0]))

            def col(k):
                return np.array([r[k] for r in runs], float)

            row = dict(runs=runs, reached=int(sum(r["reached"] for r in runs)),
                       median_cpu_s=float(np.median(col("cpu_s"))),
                       median_wall_s=float(np.median(col("wall_s"))))
            out[name]["methods"][method] = row

            def rng(k):
                return (f"{_fmt_s(np.median(col(k))).strip()} [{_fmt_s(col(k).min()).strip()}, "
                        f"{_fmt_s(col(k).max()).strip()}]")

            print(f"{name:>6} {method:>22} {row['reached']:>4}/{len(seeds):<3} {rng('cpu_s'):>26} "
                  f"{rng('wall_s'):>26} {col('load').min():4.1f}-{col('load').max():<4.1f} "
                  f"{np.median(col('restarts')):>8.0f}", flush=True)
            best = min(runs, key=lambda r: r["best"])
            if best["best"] < best_ever * (1 - 1e-9):
                print(f"       new best C3 {best['best']:.10g}: {best['indices']}")
    return out


def addition_step_ms(data, criterion="C3", reps=100, seed=0):
    """CPU ms of one bound-pruned best addition to a random 8-pose set (the DETMAX hot spot)."""
    ev = evaluator.Evaluator(data, criterion)
    rng = np.random.default_rng(seed)
    sets = [evaluator.random_start(ev, rng, n_poses(data) + 1)[0] for _ in range(10)]
    ev.best_addition(sets[0])
    c0 = time.process_time()
    for i in range(reps):
        ev.best_addition(sets[i % len(sets)])
    return 1e3 * (time.process_time() - c0) / reps


def _fit(M, t):
    M, t = np.asarray(M, float), np.asarray(t, float)
    ok = np.isfinite(t) & (t > 0)
    if ok.sum() < 2:
        return float("nan")
    return float(np.polyfit(np.log(M[ok]), np.log(t[ok]), 1)[0])


def _fmt_s(x):
    return "   >budget" if not np.isfinite(x) else f"{x:10.2f}"


def _fmt_n(x):
    return "      -" if not np.isfinite(x) else f"{x:7.0f}"


def run(quick=False, seeds=None, budget=None, mechanism="orthoglide"):
    """Run the benchmark, print its tables; returns a dict of all numbers (JSON-serializable)."""
    seeds = list(range(2 if quick else 5)) if seeds is None else list(seeds)
    budget = (3.0 if quick else 10.0) if budget is None else float(budget)
    ref_restarts = 200
    rounds = 150 if quick else 1000
    t_start = time.perf_counter()
    n = n_poses(pose_data("1", GRIDS["1"][0], mechanism))
    out = dict(mechanism=str(mechanism), n_poses=n, chains=list(CHAINS), tolerance=TOL,
               seeds=seeds, budget_s=budget, reference_restarts=ref_restarts,
               strong_rounds=rounds, configs={}, growth={}, best_known={})
    print(f"DETMAX benchmark, {mechanism}: {n} poses, x-axis chain, criterion C3; target = within "
          f"{TOL:.0%} of a reference; {len(seeds)} seeds, budget {budget:g} s CPU-ish per seed "
          "(wall limit)", flush=True)

    # 1. time-to-target in both configurations ----------------------------------------------
    refs = {}
    for name in ("1", "2"):
        data = pose_data(name, mechanism=mechanism)
        brief = reference(data, "C3", restarts=ref_restarts)
        strong = strong_reference(data, "C3", brief, ref_restarts, rounds,
                                  seeds=(REF_SEED,) if quick else (REF_SEED, REF_SEED + 1))
        refs[name] = (data, brief, strong)
        print(f"config {name}: M = {data.size}; brief reference (best of {ref_restarts} + polish) "
              f"C3 = {brief['cost']:.6g} ({brief['cpu_s']:.1f} s); best known (+{rounds} iterated "
              f"rounds) C3 = {strong['cost']:.6g} ({1 - strong['cost'] / brief['cost']:.1%} lower)",
              flush=True)
    print(f"\n{'config':>6} {'M':>6} {'target':>10} {'method':>16} {'reached':>8} "
          f"{'restarts':>8} {'CPU s':>10} {'wall s':>10} {'ms/restart':>10}")
    for name, (data, brief, strong) in refs.items():
        entry = dict(M=data.size, reference=brief, best_known=strong, targets={})
        for tname, ref in (("brief", brief), ("best known", strong)):
            target = ref["cost"] * (1 + TOL)
            rows = {}
            for method in METHODS:
                r = time_to_target(data, "C3", target, method, seeds, budget)
                rows[method] = r
                print(f"{name:>6} {data.size:>6} {tname:>10} {method:>16} {r['reached']:>4}/"
                      f"{len(seeds):<3} {_fmt_n(r['median_restarts']):>8} "
                      f"{_fmt_s(r['median_cpu_s'])} {_fmt_s(r['median_wall_s'])} "
                      f"{r['cpu_per_restart_ms']:>10.1f}", flush=True)
            entry["targets"][tname] = dict(target=target, methods=rows)
        out["configs"][name] = entry

    # 2. growth with the candidate count ------------------------------------------------------
    grids = {k: (v[1:] if quick else v) for k, v in GRIDS.items()}
    gseeds = seeds[:3]
    print(f"\ngrowth with the candidate count M (target: brief reference per grid; "
          f"{len(gseeds)} seeds)")
    print(f"{'config':>6} {'grid':>7} {'M':>6} {'add ms':>7} {'method':>10} {'reached':>8} "
          f"{'CPU s':>10} {'ms/restart':>10}")
    for name, sizes in grids.items():
        rows = []
        for g in sizes:
            data = pose_data(name, g, mechanism)
            ref = reference(data, "C3", restarts=ref_restarts)
            target = ref["cost"] * (1 + TOL)
            row = dict(grid=g, M=data.size, reference=ref["cost"],
                       add_step_ms=addition_step_ms(data), methods={})
            for method in ("detmax", "iterated"):
                r = time_to_target(data, "C3", target, method, gseeds, budget)
                row["methods"][method] = dict(median_cpu_s=r["median_cpu_s"], reached=r["reached"],
                                              cpu_per_restart_ms=r["cpu_per_restart_ms"])
                print(f"{name:>6} {g:>7g} {data.size:>6} {row['add_step_ms']:>7.3f} {method:>10} "
                      f"{r['reached']:>4}/{len(gseeds):<3} {_fmt_s(r['median_cpu_s'])} "
                      f"{r['cpu_per_restart_ms']:>10.1f}", flush=True)
            rows.append(row)
        M = [r["M"] for r in rows]
        fits = dict(add_step=_fit(M, [r["add_step_ms"] for r in rows]))
        for m in ("detmax", "iterated"):
            per = [r["methods"][m]["cpu_per_restart_ms"] for r in rows]
            fits[f"{m}_per_restart"] = _fit(M, per)
            fits[f"{m}_to_target"] = _fit(M, [r["methods"][m]["median_cpu_s"] for r in rows])
        out["growth"][name] = dict(rows=rows, exponent=fits)
        print(f"{name:>6}  exponents alpha (time ~ M^alpha): " + ", ".join(
            f"{k} {v:.2f}" for k, v in fits.items()), flush=True)

    # 3. best known C2 / C3 optima, and C2 vs C3 sets in configuration 1 ----------------------
    print(f"\nbest known optima ({n} poses, x-axis chain): brief reference / + {rounds} iterated "
          "rounds")
    print(f"{'config':>6} {'crit':>4} {'brief':>12} {'best known':>12} {'lower':>7}  "
          "indices (best known)")
    for name, (data, brief, strong) in refs.items():
        for crit in ("C2", "C3"):
            if crit == "C3":
                b, st = brief, strong
            else:
                b = reference(data, crit, restarts=ref_restarts)
                st = strong_reference(data, crit, b, ref_restarts, rounds,
                                      seeds=(REF_SEED,) if quick else (REF_SEED, REF_SEED + 1))
            rep_b, rep_s = criteria.report(data, b["indices"]), criteria.report(data, st["indices"])
            out["best_known"][f"{name}-{crit}"] = dict(
                brief=b["cost"], brief_indices=b["indices"], best=st["cost"],
                best_indices=st["indices"], brief_set=dict(C2=rep_b["C2"], C3=rep_b["C3"]),
                best_set=dict(C2=rep_s["C2"], C3=rep_s["C3"]))
            print(f"{name:>6} {crit:>4} {b['cost']:>12.6g} {st['cost']:>12.6g} "
                  f"{1 - st['cost'] / b['cost']:>7.2%}  {st['indices']}", flush=True)
    bk = out["best_known"]
    for key in ("brief", "best"):
        same = sorted(bk["1-C2"][f"{key}_indices"]) == sorted(bk["1-C3"][f"{key}_indices"])
        out[f"config1_C2_C3_sets_identical_{key}"] = same
        print(f"configuration 1, {key} optima: C2- and C3-optimal {n}-sets identical: {same}")
    for name in ("1", "2"):
        s2, s3 = bk[f"{name}-C2"]["best_set"], bk[f"{name}-C3"]["best_set"]
        print(f"configuration {name} (best known sets): C2-optimal set C2 = {s2['C2']:.4g}, "
              f"C3 = {s2['C3']:.4g}; C3-optimal set C2 = {s3['C2']:.4g}, C3 = {s3['C3']:.4g} "
              f"(C3 {1 - s3['C3'] / s2['C3']:.0%} lower)")
    out["elapsed_s"] = time.perf_counter() - t_start
    print(f"\nbenchmark time {out['elapsed_s']:.0f} s")
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="fewer seeds, sizes and restarts")
    ap.add_argument("--compare", action="store_true",
                    help="only the side-by-side time to the best C3 ever found")
    ap.add_argument("--json", default=None, help="save the numbers to this file")
    ap.add_argument("--budget", type=float, default=None,
                    help="--compare: CPU seconds per run (default 30, --quick 8)")
    ap.add_argument("--seeds", type=int, default=None,
                    help="--compare: number of seeds (default 5, --quick 3)")
    ap.add_argument("--first-seed", type=int, default=0,
                    help="--compare: the first seed (runs use 1000 + seed; default 0)")
    ap.add_argument("--methods", nargs="+", default=None, choices=list(COMPARE),
                    help="--compare: only these methods (default all)")
    ap.add_argument("--mechanism", default="orthoglide",
                    help="shipped name (orthoglide, delta, linear_delta) or mechanism file")
    args = ap.parse_args(argv)
    if args.compare:
        budget = args.budget if args.budget else (8.0 if args.quick else 30.0)
        n = args.seeds if args.seeds else (3 if args.quick else 5)
        out = compare(list(range(args.first_seed, args.first_seed + n)), budget, args.methods,
                      args.mechanism)
    else:
        out = run(quick=args.quick, mechanism=args.mechanism)
        out["compare"] = compare(out["seeds"], 3.0 * out["budget_s"], mechanism=args.mechanism)
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
