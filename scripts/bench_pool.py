"""The study's scale-out (study/pool.py): the same pieces of work serially, on a local process
pool and on a Dask LocalCluster (loopback), wall seconds and the speed-up, and a check that the
results are the serial run's.

    .venv/bin/python scripts/bench_pool.py [--campaigns 4] [--jobs 2] [--runs 200]

The pieces: `--campaigns` vision campaigns (study/vision_compare.run_seed, smaller than the
study's: `--runs` Monte Carlo calibrations per set, pool 20, 5 frames) and Table 1's optimizer
seeds of configuration 1 (StudySettings.quick(), n_seeds = 2 x jobs) with their Monte Carlo
batches. On a cluster, start `dask scheduler` and `dask worker tcp://HOST:8786` on each
machine and pass `orthocal study --scheduler tcp://HOST:8786`.
"""
import argparse
import json
import os
from pathlib import Path
import sys
import time

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from orthocal_ros.study import paper, pool, vision_compare  # noqa: E402


def plain(obj):
    if isinstance(obj, dict):
        return {k: plain(v) for k, v in obj.items()
                if not str(k).startswith("_") and "time" not in str(k)}
    if isinstance(obj, (list, tuple)):
        return [plain(v) for v in obj]
    return obj.tolist() if hasattr(obj, "tolist") else obj


def work(map_fn, campaigns, runs, n_seeds):
    t0 = time.perf_counter()
    settings = paper.StudySettings.quick()
    settings.n_seeds = n_seeds
    t1 = paper.table1(settings, progress=False, names=("1",), map_fn=map_fn)
    v = vision_compare.run(seeds=range(campaigns), n_runs=runs, variants=("C2", "C3_rep"),
                           pool=20, frames=5, map_fn=map_fn)
    return time.perf_counter() - t0, json.dumps(plain({"t1": t1, "v": v}), sort_keys=True,
                                                default=float)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--campaigns", type=int, default=4)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--runs", type=int, default=200)
    a = ap.parse_args(argv)
    n_seeds = 2 * a.jobs
    t_s, ref = work(pool.serial_map, a.campaigns, a.runs, n_seeds)
    print(f"serial: {t_s:.1f} s (load {os.getloadavg()[0]:.1f})", flush=True)
    with pool.runner(jobs=a.jobs) as m:
        t_p, res = work(m, a.campaigns, a.runs, n_seeds)
    print(f"local pool, {a.jobs} processes: {t_p:.1f} s, speed-up {t_s / t_p:.2f}, identical "
          f"{res == ref} (load {os.getloadavg()[0]:.1f})", flush=True)
    from distributed import LocalCluster  # noqa: E402  (only this comparison needs it)
    with LocalCluster(n_workers=a.jobs, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None) as cluster:
        t0 = time.perf_counter()
        with pool.runner(scheduler=cluster.scheduler_address) as m:
            t_d, res = work(m, a.campaigns, a.runs, n_seeds)
        print(f"Dask LocalCluster, {a.jobs} workers: {t_d:.1f} s ({time.perf_counter() - t0:.1f}"
              f" s with the client's connection), speed-up {t_s / t_d:.2f}, identical "
              f"{res == ref} (load {os.getloadavg()[0]:.1f})", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
