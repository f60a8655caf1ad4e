"""Speed per parameter across mechanisms (not a timed test): is the Delta (p = 8 parameters a
chain) as fast per parameter as the Orthoglide (p = 6)? Issue 18, item 5.

Per mechanism (`--mechanism`, several at once; the first is the reference of the ratios), the
median and range over `--repeat` repetitions (wall seconds, perf_counter) of:

  pose_data    criteria.pose_data on configuration 1's and 2's candidates, the three chains,
               the extremal scaling included (what plan_poses builds), and the mechanism's
               `jacobians` on those candidates alone (its share);
               normalized per Jacobian entry: time / (M c p)
  detmax       one DETMAX restart (detmax(restarts=1), x chain, p + 1 poses, C3) per seed,
               CPU s, and its criterion evaluations per CPU second (an addition step scores
               every candidate); normalized per evaluation / p^2 (scoring a candidate rotates
               its row into the Gram block's eigenbasis, z = V^T r: p^2 a chain)
  tempering    200 steps of parallel tempering (design.tempering.anneal, same case), CPU per
               proposal; normalized / p^3 (each proposal is an LDL^T test of a p x p block)
  plan         the planner's default search (planning.plan, its node defaults: 3 chains,
               18 poses, C3, 10 restarts + polish + two tempering walks until 2 s), wall s,
               evaluations per wall second (two processes), normalized / p^2 as detmax
  solve_batch  the Monte Carlo of bench_identify (1000 fits of chain 0 from p + 1 poses of
               configuration 1): fits per second; and one LM iteration over the full batch
               (solve_batch with tol = gtol = 0, max_iter 11 minus max_iter 1, over 10):
               per fit-iteration / p (the residuals and Jacobian are N x p, eq. 5's normal
               matrix p x p: the residual/Jacobian work grows like N p ~ p^2 with N = p + 1,
               so / p is the generous normalization, / (N p) the strict one; both printed)
  solve        one IdentificationProblem of all chains (p + 1 poses chosen for the lowest C2
               of 500 random sets), per call and per identified parameter / (n_chains p)

Raw figures depend on the conditioning as much as on the code: the Delta's 9-pose sets need
more LM iterations (and some hit max_iter), so the per-iteration figures are the speed of the
code, the per-fit ones what a user waits.

    .venv/bin/python scripts/bench_mechanism_speed.py [--mechanism orthoglide delta ...]
        [--repeat 7] [--seeds 5] [--only pose_data detmax tempering plan solve_batch solve]
        [--json FILE]
"""
import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_identify import simulate  # noqa: E402  (this folder: the Monte Carlo problem)
from orthocal_ros.design import criteria, detmax, tempering  # noqa: E402
from orthocal_ros.design.planning import plan  # noqa: E402
from orthocal_ros.design.portfolio import warm_up  # noqa: E402
from orthocal_ros.estimate.identify import (BatchIdentificationProblem,  # noqa: E402
                                            IdentificationProblem, solve, solve_batch)
from orthocal_ros.model.perturbation import perturbed_model  # noqa: E402
from orthocal_ros.noise.configurations import configuration, context  # noqa: E402
from orthocal_ros.nodes.planner import PARAMS  # noqa: E402
from orthocal_ros.parameters import defaults  # noqa: E402

PARTS = ("pose_data", "detmax", "tempering", "plan", "solve_batch", "solve")
CHAINS = (0, 1, 2)


def stats(xs):
    """median, min, max of a list of numbers."""
    xs = np.asarray(xs, float)
    return dict(median=float(np.median(xs)), min=float(xs.min()), max=float(xs.max()), n=len(xs))


def timed(fn, repeat, clock=time.perf_counter):
    """Seconds of `repeat` calls of fn (one warm-up call first)."""
    fn()
    out = []
    for _ in range(repeat):
        t = clock()
        fn()
        out.append(clock() - t)
    return out


def bench_pose_data(mech, repeat):
    out = {}
    for name in ("1", "2"):
        cfg = configuration(name, mechanism=mech)
        m, X = cfg.model, cfg.candidates_cam
        M, p = len(X), m.n_params
        full = timed(lambda: criteria.pose_data(m, cfg.candidates_base, cfg.camera_noise,
                                                cfg.encoder_noise, CHAINS), repeat)
        jac = timed(lambda: m.jacobians(X, CHAINS), repeat)
        entries = M * len(CHAINS) * p
        out[name] = dict(M=M, p=p, pose_data_s=stats(full), jacobians_s=stats(jac),
                         pose_data_ns_per_entry=stats(np.array(full) / entries * 1e9),
                         jacobians_ns_per_entry=stats(np.array(jac) / entries * 1e9))
    return out


def x_chain_data(mech, name):
    cfg, s = context(name, (0,), mech)
    return criteria.pose_data(cfg.model, cfg.candidates_base, cfg.camera_noise,
                              cfg.encoder_noise, (0,), scaling=s)


def bench_search(mech, seeds, part):
    """One DETMAX restart or 200 tempering steps per seed, x chain, p + 1 poses, C3."""
    out = {}
    for name in ("1", "2"):
        data = x_chain_data(mech, name)
        p, n = data.n_params, data.n_params + 1
        cpu, rate = [], []
        for s in seeds:
            c0 = time.process_time()
            if part == "detmax":
                res = detmax.detmax(data, n, "C3", restarts=1, seed=1000 + s)
            else:
                res = tempering.anneal(data, n, "C3", seed=1000 + s, steps=200)
            dt = time.process_time() - c0
            cpu.append(dt)
            rate.append(res.evaluations / dt)
        per = 1e9 / np.array(rate)                          # ns per evaluation
        k = 2 if part == "detmax" else 3
        out[name] = dict(M=data.size, p=p, n_poses=n, cpu_s=stats(cpu),
                         evaluations_per_s=stats(rate), ns_per_evaluation=stats(per),
                         **{f"ns_per_evaluation_per_p{k}": stats(per / p ** k)})
    return out


def bench_plan(mech, seeds):
    base = defaults(PARAMS)
    out = {}
    for name in (1, 2):
        wall, rate, n = [], [], None
        for s in seeds:
            q = {**base, "mechanism": mech, "configuration": name, "seed": s}
            t = time.perf_counter()
            _, _, res = plan(q)
            wall.append(time.perf_counter() - t)
            rate.append(res.evaluations / res.time)
        p = configuration(str(name), mechanism=mech).model.n_params
        per = 1e9 / np.array(rate)
        n = base["num_poses"]
        out[str(name)] = dict(p=p, n_poses=n, wall_s=stats(wall), evaluations_per_s=stats(rate),
                              ns_per_evaluation=stats(per),
                              ns_per_evaluation_per_p2=stats(per / p ** 2))
    return out


def bench_solve_batch(mech, repeat):
    prob = simulate(1000, 7, mechanism=mech)
    p, N = prob["model"].n_params, len(prob["indices"])
    pr = BatchIdentificationProblem(prob["model"], prob["X"], prob["q"], prob["s"], 0,
                                    prob["xi_nom"])
    res = solve_batch(pr)
    full = timed(lambda: solve_batch(pr), repeat)
    fixed = {k: timed(lambda k=k: solve_batch(dataclasses.replace(pr, max_iter=k, tol=0.0,
                                                                   gtol=0.0)), repeat)
             for k in (1, 11)}
    it = (np.array(fixed[11]) - np.array(fixed[1])) / 10 / 1000        # s per fit-iteration
    B = 1000
    return dict(p=p, n_poses=N, fits=B, converged=int(res.success.sum()),
                iterations_mean=float(res.iterations.mean()),
                iterations_max=int(res.iterations.max()),
                batch_s=stats(full), fits_per_s=stats(B / np.array(full)),
                us_per_fit=stats(np.array(full) / B * 1e6),
                us_per_fit_per_p=stats(np.array(full) / B / p * 1e6),
                ns_per_fit_iteration=stats(it * 1e9),
                ns_per_fit_iteration_per_p=stats(it / p * 1e9),
                ns_per_fit_iteration_per_Np=stats(it / (N * p) * 1e9))


def single_problem(mech, seed=3, draws=500):
    """(problem, p): all chains, p + 1 poses of configuration 1 (lowest C2 of `draws` random
    sets), measured with the configuration's noise on a perturbed model."""
    cfg, s = context("1", CHAINS, mech)
    model = cfg.model
    data = criteria.pose_data(model, cfg.candidates_base, cfg.camera_noise, cfg.encoder_noise,
                              CHAINS, scaling=s)
    rng = np.random.default_rng(seed)
    n = model.n_params + 1
    sets = [rng.choice(data.size, n, replace=False) for _ in range(draws)]
    idx = min(sets, key=lambda i: criteria.evaluate(data, i, "C2"))
    truth = perturbed_model(model, seed)
    X_true = cfg.candidates_cam[idx]
    q = cfg.encoder_noise.sample(truth.inverse(X_true), rng)
    X = cfg.camera_noise.sample(X_true, rng)
    return IdentificationProblem(model, X, q, scaling=s), model.n_params


def bench_solve(mech, repeat):
    prob, p = single_problem(mech)
    res = solve(prob, raise_on_failure=False)
    t = np.array(timed(lambda: solve(prob, raise_on_failure=False), 4 * repeat))
    n = len(CHAINS) * p
    iters = int(np.sum(res.iterations))
    return dict(p=p, n_poses=len(prob.X_cam), parameters=n, iterations=iters,
                status=[int(v) for v in res.chain_status], ms=stats(t * 1e3),
                us_per_parameter=stats(t / n * 1e6),
                us_per_iteration_per_p=stats(t / iters / p * 1e6))


def run(mechanisms, repeat=7, seeds=5, parts=PARTS):
    seeds = list(range(seeds))
    out = dict(load_start=os.getloadavg(), repeat=repeat, seeds=seeds, mechanisms={})
    if "plan" in parts:
        warm_up()
    for mech in mechanisms:
        r = {}
        for part in parts:
            t0 = time.perf_counter()
            if part == "pose_data":
                r[part] = bench_pose_data(mech, repeat)
            elif part in ("detmax", "tempering"):
                r[part] = bench_search(mech, seeds, part)
            elif part == "plan":
                r[part] = bench_plan(mech, seeds[:3])
            elif part == "solve_batch":
                r[part] = bench_solve_batch(mech, repeat)
            else:
                r[part] = bench_solve(mech, repeat)
            print(f"{mech}: {part} done in {time.perf_counter() - t0:.1f} s, load "
                  f"{os.getloadavg()[0]:.1f}", flush=True)
        out["mechanisms"][mech] = r
    out["load_end"] = os.getloadavg()
    report(out, mechanisms, parts)
    return out


def _rows(r, part):
    """(label, raw figure key, normalized figure key, unit) rows of a part."""
    if part == "pose_data":
        return [(f"config {c} pose_data ({r[c]['M']} cand.)", r[c]["pose_data_s"],
                 r[c]["pose_data_ns_per_entry"], "ms | ns/(M c p)", 1e3) for c in r] + \
               [(f"config {c} jacobians", r[c]["jacobians_s"], r[c]["jacobians_ns_per_entry"],
                 "ms | ns/(M c p)", 1e3) for c in r]
    if part in ("detmax", "tempering", "plan"):
        k = "p3" if part == "tempering" else "p2"
        return [(f"config {c} {part} ({r[c].get('M', '-')} cand., {r[c]['n_poses']} poses)",
                 r[c]["ns_per_evaluation"], r[c][f"ns_per_evaluation_per_{k}"],
                 f"ns/eval | ns/eval/{k}", 1) for c in r]
    if part == "solve_batch":
        return [(f"MC per fit ({r['n_poses']} poses, {r['iterations_mean']:.1f} it., "
                 f"{r['converged']}/{r['fits']} conv.)", r["us_per_fit"], r["us_per_fit_per_p"],
                 "us | us/p", 1),
                ("LM per fit-iteration", r["ns_per_fit_iteration"],
                 r["ns_per_fit_iteration_per_p"], "ns | ns/p", 1),
                ("LM per fit-iteration, strict", r["ns_per_fit_iteration"],
                 r["ns_per_fit_iteration_per_Np"], "ns | ns/(N p)", 1)]
    return [(f"solve, {r['parameters']} params, {r['iterations']} it.", r["ms"],
             r["us_per_parameter"], "ms | us/param", 1),
            ("solve per iteration", r["ms"], r["us_per_iteration_per_p"], "ms | us/it/p", 1)]


def _fmt(s, scale=1.0):
    return f"{scale * s['median']:9.3g} [{scale * s['min']:.3g}, {scale * s['max']:.3g}]"


def report(out, mechanisms, parts):
    ref = mechanisms[0]
    print(f"\nmedian [min, max]; load average {out['load_start'][0]:.1f} at the start, "
          f"{out['load_end'][0]:.1f} at the end; ratios: median over {ref}'s median")
    for part in parts:
        print(f"\n== {part}")
        base = _rows(out["mechanisms"][ref][part], part)
        for mech in mechanisms:
            for (label, raw, norm, unit, sc), (_, braw, bnorm, _, _) in zip(
                    _rows(out["mechanisms"][mech][part], part), base):
                print(f"{mech:>12} {label:<44} {_fmt(raw, sc):>28} {_fmt(norm):>28}  {unit}"
                      f"  x{raw['median'] / braw['median']:.2f} raw, "
                      f"x{norm['median'] / bnorm['median']:.2f} normalized")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mechanism", nargs="+", default=["orthoglide", "delta"],
                    help="shipped names or mechanism files; the first is the ratios' reference")
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--only", nargs="+", default=list(PARTS), choices=PARTS)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    out = run(a.mechanism, a.repeat, a.seeds, a.only)
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=2, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
