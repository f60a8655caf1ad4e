"""Speed on the hexapod (42 parameters, 6-D measurements; not a timed test): issue 19, item 6.

Median and range over `--repeat` rounds, CPU seconds of this process (process_time), of:

  fits       the batched LM (solve_batch) on 1000 Monte Carlo fits of one leg from 8 poses
             (p + 1) of configuration 1, measured with its 6-D pose noise: fits per second
  solve      one IdentificationProblem of all six legs (42 parameters) from 20 poses: s a call
  to_1pct    the search for one leg, 8 poses, C3, configuration 1: CPU seconds of DETMAX
             restarts (one at a time, the running best kept) until the best set so far is
             within 1 % of the best known set (the best of every run here, each seed's 40
             restarts then the planner's 10 restarts + polish + 2000 tempering steps)
  next_best  one next-best-pose choice of the adaptive mode over configuration 1's 9317
             candidates after 12 samples: ACCURACY (the predicted workspace RMS, the default)
             and C3, wall and CPU ms (CPU of all BLAS threads: on a loaded machine the wall
             time is the one that says what a user waits)

    .venv/bin/python scripts/bench_hexapod.py [--repeat 5] [--seeds 5] [--json FILE]
"""
import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from orthocal_ros.design import criteria  # noqa: E402
from orthocal_ros.design.detmax import detmax  # noqa: E402
from orthocal_ros.design.search import optimize  # noqa: E402
from orthocal_ros.estimate import online  # noqa: E402
from orthocal_ros.estimate.identify import (BatchIdentificationProblem,  # noqa: E402
                                            IdentificationProblem, solve, solve_batch)
from orthocal_ros.model.perturbation import perturbed_model  # noqa: E402
from orthocal_ros.noise import configurations  # noqa: E402
from orthocal_ros.noise.measurement import averaged  # noqa: E402

LEG = 0


def stats(xs):
    xs = np.asarray(xs, float)
    return {"median": float(np.median(xs)), "min": float(xs.min()), "max": float(xs.max()),
            "n": int(xs.size)}


def setup():
    cfg, s = configurations.context(1, tuple(range(6)), "hexapod")
    return cfg, s, perturbed_model(cfg.model, 2024)


def bench_fits(cfg, s, truth, repeat, B=1000):
    rng = np.random.default_rng(1)
    idx = rng.choice(len(cfg.candidates_cam), 8, replace=False)
    X = cfg.candidates_cam[idx]
    q = truth.inverse(X)[:, LEG]
    Xm = cfg.camera_noise.sample(np.broadcast_to(X, (B,) + X.shape), rng)
    qm = cfg.encoder_noise.sample(np.broadcast_to(q, (B, len(q))), rng)
    out = []
    for _ in range(repeat):
        c0 = time.process_time()
        r = solve_batch(BatchIdentificationProblem(cfg.model, Xm, qm, s[LEG], LEG),
                        raise_on_failure=False)
        out.append(B / (time.process_time() - c0))
    return {"fits_per_s": stats(out), "converged": int(np.sum(r.status > 0)), "B": B}


def bench_solve(cfg, s, truth, repeat):
    rng = np.random.default_rng(2)
    X = cfg.candidates_cam[rng.choice(len(cfg.candidates_cam), 20, replace=False)]
    Xm, qm = cfg.camera_noise.sample(X, rng), cfg.encoder_noise.sample(truth.inverse(X), rng)
    out = []
    for _ in range(repeat):
        c0 = time.process_time()
        solve(IdentificationProblem(cfg.model, Xm, qm, scaling=s))
        out.append(time.process_time() - c0)
    return {"s_per_call": stats(out), "parameters": 42}


def bench_to_1pct(cfg, s, seeds, restarts=40):
    """Per seed, DETMAX restarts one at a time (CPU accumulated, the running best kept), then
    the planner's polish and tempering from them; the best known set is the best of all."""
    data = criteria.pose_data(cfg.model, cfg.candidates_base, cfg.camera_noise,
                              cfg.encoder_noise, (LEG,), s[[LEG]])
    traces, finals = [], []
    for seed in range(seeds):
        t, best, trace = 0.0, np.inf, []
        for r in range(restarts):
            c0 = time.process_time()
            res = detmax(data, 8, "C3", restarts=1, seed=seed * restarts + r)
            t += time.process_time() - c0
            best = min(best, float(res.cost))
            trace.append((t, best))
        c0 = time.process_time()
        res = optimize(data, 8, "C3", restarts=10, seed=seed, polish=True,
                       tempering_steps=2000)
        trace.append((t + time.process_time() - c0, min(best, float(res.cost))))
        traces.append(trace)
        finals.append(float(res.cost))
    best = min(v for tr in traces for _, v in tr)
    first = [next((t for t, v in tr if v <= 1.01 * best), np.inf) for tr in traces]
    return {"best_known_C3": best, "cpu_s_to_1pct": stats(first),
            "reached_1pct": int(np.sum(np.isfinite(first))), "seeds": seeds,
            "polish_and_tempering_C3_over_best": stats(np.array(finals) / best)}


def bench_next_best(cfg, s, truth, repeat):
    cam, enc = averaged(cfg.camera_noise, cfg.encoder_noise, 10)
    rng = np.random.default_rng(3)
    idx = rng.choice(len(cfg.candidates_cam), 12, replace=False)
    X = cam.sample(truth.base_to_camera(cfg.candidates_base[idx]), rng)
    W = cfg.candidates_cam[rng.choice(len(cfg.candidates_cam), 300, replace=False)]
    out = {}
    cpu = {}
    for crit in (online.ACCURACY, "C3"):
        ts, cs = [], []
        for _ in range(repeat):
            t0, c0 = time.perf_counter(), time.process_time()
            online.next_best(truth, cfg.candidates_base, X, cam, enc, s, criterion=crit,
                             exclude=idx, workspace_cam=W)
            ts.append((time.perf_counter() - t0) * 1e3)
            cs.append((time.process_time() - c0) * 1e3)
        out[crit], cpu[crit] = stats(ts), stats(cs)
    return {"wall_ms": out, "cpu_ms": cpu, "candidates": len(cfg.candidates_base)}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--json")
    a = ap.parse_args(argv)
    cfg, s, truth = setup()
    res = {"fits": bench_fits(cfg, s, truth, a.repeat),
           "solve": bench_solve(cfg, s, truth, a.repeat),
           "to_1pct": bench_to_1pct(cfg, s, a.seeds),
           "next_best": bench_next_best(cfg, s, truth, a.repeat)}
    print(json.dumps(res, indent=1))
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
