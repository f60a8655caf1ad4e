#!/usr/bin/env python3
"""Monte Carlo speed (issue 21 item 4): ms per 1000 identifications of one chain, CPU and wall.

bench_identify.py's problem set (1000 fits of chain 0 from p + 1 poses of configuration 1,
start = nominal) solved by solve_batch, median CPU (time.process_time) and wall time over
`--repeat` runs, after a warm-up. With `--code DIR` (another checkout, e.g. `git worktree add
/tmp/old HEAD~3`) each round runs that checkout's code and this one's in turn, each in its own
process, so both see the same load, and the identified parameters are compared: the largest
change of eta, and of E = mean ||eta_id - eta_true|| (relative).

    .venv/bin/python scripts/bench_mc_speed.py [--mechanism orthoglide|delta|hexapod]
        [--repeat 41] [--rounds 3] [--code DIR]

Not a test: timings depend on the machine (its load is printed with each round).
"""
import argparse
import json
import os
from pathlib import Path
import subprocess
import sys
import tempfile
import time

import numpy as np

HERE = Path(__file__).resolve().parents[1]


def measure(code, mechanism, repeat, out):
    """In this process: time checkout `code`'s solve_batch, save the parameters to `out`."""
    sys.path[:0] = [str(Path(code) / "scripts"), str(code)]
    from bench_identify import CHAIN, simulate  # noqa: E402  (this checkout's, see main)
    from orthocal_ros.estimate.identify import BatchIdentificationProblem, solve_batch

    prob = simulate(1000, 7, mechanism=mechanism)
    P = BatchIdentificationProblem(prob["model"], prob["X"], prob["q"], prob["s"], CHAIN,
                                   prob["xi_nom"])
    r = solve_batch(P)                                  # warm-up, and the result compared
    cpu, wall = [], []
    for _ in range(repeat):
        c, w = time.process_time(), time.perf_counter()
        solve_batch(P)
        cpu.append(time.process_time() - c)
        wall.append(time.perf_counter() - w)
    np.savez(out, params=r.params, xi_true=prob["xi_true"], s=prob["s"])
    print(json.dumps({"cpu_ms": 1e3 * float(np.median(cpu)),
                      "wall_ms": 1e3 * float(np.median(wall)),
                      "iterations_mean": float(r.iterations.mean()),
                      "iterations_max": int(r.iterations.max()),
                      "converged": int(r.success.sum()), "n_params": int(prob["model"].n_params),
                      "n_poses": int(len(prob["indices"]))}))


def run_code(code, mechanism, repeat, out):
    """One measurement of checkout `code` in a fresh process (its orthocal_ros, its scripts)."""
    env = dict(os.environ, PYTHONPATH=str(code))
    res = subprocess.run([sys.executable, __file__, "--_measure", out, "--_code", str(code),
                          "--mechanism", mechanism, "--repeat", str(repeat)],
                         env=env, capture_output=True, text=True, check=True, cwd=str(code))
    return json.loads(res.stdout.strip().splitlines()[-1])


def E(npz):
    d = np.load(npz)
    return np.mean(np.linalg.norm((d["params"] - d["xi_true"]) * d["s"], axis=1)), d


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mechanism", default="orthoglide")
    ap.add_argument("--repeat", type=int, default=41, help="timed runs per process (median)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--code", default=None, help="another checkout to compare against")
    ap.add_argument("--_measure", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--_code", default=None, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a._measure:
        measure(a._code, a.mechanism, a.repeat, a._measure)
        return 0
    codes = [("this", HERE)] + ([("other", Path(a.code).resolve())] if a.code else [])
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(a.rounds):
            for name, code in (codes if k % 2 == 0 else codes[::-1]):
                out = str(Path(tmp) / f"{name}.npz")
                m = run_code(code, a.mechanism, a.repeat, out)
                print(f"round {k + 1} {name:5s} ({code}): CPU {m['cpu_ms']:.2f} ms, wall "
                      f"{m['wall_ms']:.2f} ms per 1000 fits ({m['n_params']} parameters, "
                      f"{m['n_poses']} poses; LM iterations mean {m['iterations_mean']:.2f}, "
                      f"max {m['iterations_max']}; {m['converged']}/1000 converged; 1-min load "
                      f"{os.getloadavg()[0]:.2f})", flush=True)
        if a.code:
            (Ea, da), (Eb, db) = E(str(Path(tmp) / "this.npz")), E(str(Path(tmp) / "other.npz"))
            deta = np.max(np.abs((da["params"] - db["params"]) * da["s"]))
            print(f"E this {1e3 * Ea:.12f} mm, other {1e3 * Eb:.12f} mm, relative difference "
                  f"{abs(Ea - Eb) / Eb:.1e}; largest |delta eta| {deta:.1e} m; parameters "
                  f"bit-identical: {np.array_equal(da['params'], db['params'])}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
