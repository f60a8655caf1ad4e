"""Budgeted search as a user gets it: every search takes a wall-time budget and no target.

For 7-pose x-chain C3 (the issue's case) in configurations 1 and 2, budgets 0.5, 1, 2 and 5 s
on this machine, seeds 0..N-1: the planner's default search (design/planning.search with
SEARCH_DEFAULTS: 10 DETMAX restarts, the polish, two tempering walks, one process each, until
the budget) and plain DETMAX random restarts until the same budget (restarts without end,
`detmax(time_limit=...)`), run alternately in the same process so the load falls on both.
Prints each run and, per configuration, budget and search, the median and worst gap to the best
known set (bench_detmax.BEST_EVER) and to the certified lower bound (design/bound.py, `--slices`
slices, computed once per configuration), then the load average.

    .venv/bin/python scripts/bench_budget.py [--seeds 12] [--budgets 0.5 1 2 5]
        [--configurations 1 2] [--slices 12] [--json FILE]
"""
import argparse
import json
import os
from pathlib import Path
import sys
import time

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench_detmax import BEST_EVER, pose_data  # noqa: E402  (this folder: the best known sets)
from orthocal_ros.design.bound import lower_bound  # noqa: E402
from orthocal_ros.design.detmax import detmax  # noqa: E402
from orthocal_ros.design.planning import SEARCH_DEFAULTS, search  # noqa: E402
from orthocal_ros.design.portfolio import warm_up  # noqa: E402

N_POSES = 7


def searches(data, budget, seed):
    """(name, cost, wall s) of each search under the budget."""
    out = []
    kw = {**SEARCH_DEFAULTS, "seed": seed, "time_budget": budget}
    t0 = time.perf_counter()
    res = search(data, N_POSES, "C3", **kw)
    out.append(("default search", res.cost, time.perf_counter() - t0))
    t0 = time.perf_counter()
    res = detmax(data, N_POSES, "C3", restarts=10 ** 6, seed=seed, time_limit=budget)
    out.append(("DETMAX restarts", res.cost, time.perf_counter() - t0))
    return out


def run(seeds, budgets, configurations, slices):
    warm_up()
    out = {}
    for cfg in configurations:
        data = pose_data(str(cfg))
        b = lower_bound(data, N_POSES, bins=slices)
        best = BEST_EVER[str(cfg)]
        print(f"configuration {cfg}: {data.size} candidates; best known C3 {best * 1e3:.2f}, "
              f"certified bound {b.C3 * 1e3:.2f} ({slices} slices, {b.time:.1f} s): the best "
              f"known set is at most {100 * (best / b.C3 - 1):.1f} % above the optimum",
              flush=True)
        rec = {"best": best, "bound": b.C3, "bound_s": b.time, "runs": {}}
        for budget in budgets:
            rows = {}
            for seed in seeds:
                for name, cost, wall in searches(data, budget, seed):
                    rows.setdefault(name, []).append((cost, wall))
                    print(f"  {budget:g} s seed {seed} {name}: C3 {cost * 1e3:8.2f} "
                          f"(+{100 * (cost / best - 1):5.1f} % best known, "
                          f"+{100 * (cost / b.C3 - 1):5.1f} % bound), {wall:.2f} s", flush=True)
            for name, r in rows.items():
                c = np.array([x[0] for x in r])
                w = np.array([x[1] for x in r])
                g, gb = 100 * (c / best - 1), 100 * (c / b.C3 - 1)
                print(f"configuration {cfg}, {budget:g} s, {name}: gap to best known median "
                      f"{np.median(g):.1f} % worst {g.max():.1f} %; to the bound median "
                      f"{np.median(gb):.1f} % worst {gb.max():.1f} %; wall "
                      f"{w.min():.2f}-{w.max():.2f} s; load {os.getloadavg()[0]:.1f}",
                      flush=True)
                rec["runs"][f"{budget:g} {name}"] = [list(x) for x in r]
        out[str(cfg)] = rec
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=12)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--budgets", type=float, nargs="+", default=[0.5, 1.0, 2.0, 5.0])
    ap.add_argument("--configurations", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--slices", type=int, default=12)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    out = run(range(a.first_seed, a.first_seed + a.seeds), a.budgets, a.configurations,
              a.slices)
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
