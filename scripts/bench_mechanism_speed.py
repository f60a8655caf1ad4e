"""Speed per parameter across mechanisms (not a timed test): is the Delta (p = 8 parameters a
chain) as fast per parameter as the Orthoglide (p = 6)? Issue 18, item 5.

Per mechanism (`--mechanism`, several at once; the first is the reference of the ratios), the
median and range over `--repeat` rounds (CPU seconds of this process, process_time; each round
runs every mechanism once in turn, so that the load of other jobs falls on all alike) of:

  pose_data    criteria.pose_data on configuration 1's and 2's candidates, the three chains,
               the extremal scaling included (what plan_poses builds), and the mechanism's
               `jacobians` on those candidates alone (its share);
               normalized per Jacobian entry: time / (M c p)
  detmax       one DETMAX restart (detmax(restarts=1), x chain, p + 1 poses, C3) per seed,
               CPU s, and its criterion evaluations per CPU second (an addition step scores
               every candidate); normalized per evaluation / p^2 (scoring a candidate rotates
               its row into the Gram block's eigenbasis, z = V^T r: p^2 a chain). A step
               also has a fixed cost, which per evaluation shrinks like 1/M, so "2m" is
               configuration 2 regridded to the first mechanism's number of candidates M
  tempering    200 steps of parallel tempering (design.tempering.anneal, same case), CPU per
               proposal; normalized / p^3 (each proposal is an LDL^T test of a p x p block)
  plan         the planner's default search (planning.plan, its node defaults: 3 chains,
               18 poses, C3, 10 restarts + polish + two tempering walks until 2 s), wall s,
               evaluations per wall second (two processes: the load of other jobs shows),
               normalized / p^2 as detmax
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
from orthocal_ros.noise.configurations import (CONFIG2_SPACING, configuration,  # noqa: E402
                                               configuration_2, context)
from orthocal_ros.nodes.planner import PARAMS  # noqa: E402
from orthocal_ros.parameters import defaults  # noqa: E402

PARTS = ("pose_data", "detmax", "tempering", "plan", "solve_batch", "solve")
CHAINS = (0, 1, 2)


def stats(xs):
    """median, min, max of a list of numbers."""
    xs = np.asarray(xs, float)
    return dict(median=float(np.median(xs)), min=float(xs.min()), max=float(xs.max()), n=len(xs))


def rounds(tasks, repeat):
    """{key: [(CPU s, wall s, return value), ...]} of `repeat` rounds over `tasks` ((key, fn)
    pairs), each round calling every task once in turn: the mechanisms alternate, so a change
    of the machine's load between them disturbs all alike. One warm-up call of each first."""
    for _, fn in tasks:
        fn()
    out = {k: [] for k, _ in tasks}
    for _ in range(repeat):
        for k, fn in tasks:
            c, t = time.process_time(), time.perf_counter()
            ret = fn()
            out[k].append((time.process_time() - c, time.perf_counter() - t, ret))
    return out


def cpu(runs):
    return np.array([r[0] for r in runs])


def bench_pose_data(mechs, repeat):
    tasks, meta = [], {}
    for mech in mechs:
        for name in ("1", "2"):
            cfg = configuration(name, mechanism=mech)
            m, X = cfg.model, cfg.candidates_cam
            meta[mech, name] = len(X), m.n_params
            tasks += [((mech, name, "full"), lambda m=m, cfg=cfg: criteria.pose_data(
                m, cfg.candidates_base, cfg.camera_noise, cfg.encoder_noise, CHAINS)),
                      ((mech, name, "jac"), lambda m=m, X=X: m.jacobians(X, CHAINS))]
    t = rounds(tasks, repeat)
    out = {mech: {} for mech in mechs}
    for (mech, name), (M, p) in meta.items():
        full, jac = cpu(t[mech, name, "full"]), cpu(t[mech, name, "jac"])
        entries = M * len(CHAINS) * p
        out[mech][name] = dict(M=M, p=p, pose_data_s=stats(full), jacobians_s=stats(jac),
                               pose_data_ns_per_entry=stats(full / entries * 1e9),
                               jacobians_ns_per_entry=stats(jac / entries * 1e9))
    return out


def x_chain_data(mech, name, spacing=None):
    """Pose data of chain 0; configuration 2 regridded at `spacing` [m] if given."""
    if spacing is None:
        cfg, s = context(name, (0,), mech)
    else:
        cfg, s = configuration_2(spacing=spacing, mechanism=mech), None
    return criteria.pose_data(cfg.model, cfg.candidates_base, cfg.camera_noise,
                              cfg.encoder_noise, (0,), scaling=s)


def matched_spacing(mech, ref):
    """Configuration 2's spacing for `mech` that gives about as many candidates as `ref`'s
    (the number of candidates scales like spacing^-3): per-evaluation figures carry a fixed
    cost per addition step over M, so they compare at equal M."""
    m, m_ref = (len(configuration("2", mechanism=k).candidates_base) for k in (mech, ref))
    return CONFIG2_SPACING * (m / m_ref) ** (1 / 3)


def bench_search(mechs, seeds, part):
    """One DETMAX restart or 200 tempering steps per seed, x chain, p + 1 poses, C3; the seeds
    are the rounds (each a different start)."""
    tasks, meta = [], {}
    for mech in mechs:
        for name in ("1", "2", "2m"):
            data = (x_chain_data(mech, "2", matched_spacing(mech, mechs[0])) if name == "2m"
                    else x_chain_data(mech, name))
            meta[mech, name] = data.size, data.n_params
            seed = iter([1000] + [1000 + s for s in seeds])           # the warm-up's first
            tasks.append(((mech, name), lambda d=data, it=seed: (
                detmax.detmax(d, d.n_params + 1, "C3", restarts=1, seed=next(it))
                if part == "detmax" else
                tempering.anneal(d, d.n_params + 1, "C3", seed=next(it), steps=200))))
    t = rounds(tasks, len(seeds))
    k = 2 if part == "detmax" else 3
    out = {mech: {} for mech in mechs}
    for (mech, name), (M, p) in meta.items():
        c = cpu(t[mech, name])
        rate = np.array([r[2].evaluations for r in t[mech, name]]) / c
        per = 1e9 / rate                                   # ns per evaluation
        out[mech][name] = dict(M=M, p=p, n_poses=p + 1, cpu_s=stats(c),
                               evaluations_per_s=stats(rate), ns_per_evaluation=stats(per),
                               **{f"ns_per_evaluation_per_p{k}": stats(per / p ** k)})
    return out


def bench_plan(mechs, seeds):
    """The planner's plan() with its defaults; wall time (two processes), per seed."""
    base = defaults(PARAMS)
    tasks = []
    for mech in mechs:
        for name in (1, 2):
            seed = iter([0] + list(seeds))
            tasks.append(((mech, str(name)), lambda mech=mech, name=name, it=seed: plan(
                {**base, "mechanism": mech, "configuration": name, "seed": next(it)})[2]))
    t = rounds(tasks, len(seeds))
    out = {mech: {} for mech in mechs}
    for (mech, name), runs in t.items():
        p = configuration(name, mechanism=mech).model.n_params
        rate = np.array([r[2].evaluations / r[2].time for r in runs])
        per = 1e9 / rate
        out[mech][name] = dict(p=p, n_poses=base["num_poses"],
                               wall_s=stats([r[1] for r in runs]),
                               evaluations_per_s=stats(rate), ns_per_evaluation=stats(per),
                               ns_per_evaluation_per_p2=stats(per / p ** 2))
    return out


def bench_solve_batch(mechs, repeat, B=1000):
    tasks, meta = [], {}
    for mech in mechs:
        prob = simulate(B, 7, mechanism=mech)
        pr = BatchIdentificationProblem(prob["model"], prob["X"], prob["q"], prob["s"], 0,
                                        prob["xi_nom"])
        meta[mech] = prob["model"].n_params, len(prob["indices"]), solve_batch(pr)
        tasks.append(((mech, "mc"), lambda pr=pr: solve_batch(pr)))
        for k in (1, 11):
            fixed = dataclasses.replace(pr, max_iter=k, tol=0.0, gtol=0.0)
            tasks.append(((mech, k), lambda pr=fixed: solve_batch(pr)))
    t = rounds(tasks, repeat)
    out = {}
    for mech, (p, N, res) in meta.items():
        full = cpu(t[mech, "mc"])
        it = (cpu(t[mech, 11]) - cpu(t[mech, 1])) / 10 / B        # s per fit-iteration
        out[mech] = dict(p=p, n_poses=N, fits=B, converged=int(res.success.sum()),
                         iterations_mean=float(res.iterations.mean()),
                         iterations_max=int(res.iterations.max()),
                         batch_s=stats(full), fits_per_s=stats(B / full),
                         us_per_fit=stats(full / B * 1e6),
                         us_per_fit_per_p=stats(full / B / p * 1e6),
                         ns_per_fit_iteration=stats(it * 1e9),
                         ns_per_fit_iteration_per_p=stats(it / p * 1e9),
                         ns_per_fit_iteration_per_Np=stats(it / (N * p) * 1e9))
    return out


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


def bench_solve(mechs, repeat):
    tasks, meta = [], {}
    for mech in mechs:
        prob, p = single_problem(mech)
        meta[mech] = prob, p, solve(prob, raise_on_failure=False)
        tasks.append((mech, lambda prob=prob: solve(prob, raise_on_failure=False)))
    t = rounds(tasks, 4 * repeat)
    out = {}
    for mech, (prob, p, res) in meta.items():
        c = cpu(t[mech])
        n = len(CHAINS) * p
        iters = int(np.sum(res.iterations))
        out[mech] = dict(p=p, n_poses=len(prob.X_cam), parameters=n, iterations=iters,
                         status=[int(v) for v in res.chain_status], ms=stats(c * 1e3),
                         us_per_parameter=stats(c / n * 1e6),
                         us_per_iteration_per_p=stats(c / iters / p * 1e6))
    return out


def run(mechanisms=("orthoglide", "delta"), repeat=7, seeds=5, parts=PARTS):
    seeds = list(range(1, seeds + 1))
    out = dict(load_start=os.getloadavg(), repeat=repeat, seeds=seeds, parts={})
    if "plan" in parts:
        warm_up()
    for part in parts:
        t0 = time.perf_counter()
        if part == "pose_data":
            r = bench_pose_data(mechanisms, repeat)
        elif part in ("detmax", "tempering"):
            r = bench_search(mechanisms, seeds, part)
        elif part == "plan":
            r = bench_plan(mechanisms, seeds[:3])
        elif part == "solve_batch":
            r = bench_solve_batch(mechanisms, repeat)
        else:
            r = bench_solve(mechanisms, repeat)
        out["parts"][part] = r
        print(f"{part} done in {time.perf_counter() - t0:.1f} s, load "
              f"{os.getloadavg()[0]:.1f}", flush=True)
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
    print(f"\nmedian [min, max] (CPU s; plan: wall s); load average "
          f"{out['load_start'][0]:.1f} at the start, {out['load_end'][0]:.1f} at the end; "
          f"ratios: median over {ref}'s median")
    for part in parts:
        print(f"\n== {part}")
        base = _rows(out["parts"][part][ref], part)
        for mech in mechanisms:
            for (label, raw, norm, unit, sc), (_, braw, bnorm, _, _) in zip(
                    _rows(out["parts"][part][mech], part), base):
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
