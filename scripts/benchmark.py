#!/usr/bin/env python3
"""All benchmarks in one run (not timed tests): DETMAX time-to-1 %, batched Monte Carlo vs a
plain scipy loop, speed per parameter on the Orthoglide and the Delta, recorder load, vision
pipeline, a recording calibrator at 2 kHz. Prints each table; `--json FILE` saves all.

    .venv/bin/python scripts/benchmark.py [--quick]
        [--only detmax,identify,mechanisms,recorder,vision,calibrator]
"""
import argparse
import importlib
import json
import os
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from orthocal_ros import ros_env

SUITES = {"detmax": "bench_detmax", "identify": "bench_identify",
          "mechanisms": "bench_mechanism_speed",
          "recorder": "bench_recorder", "vision": "bench_vision",
          "calibrator": "bench_calibrator_load"}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--only", default=",".join(SUITES))
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    ros_env.apply()
    results = {}
    for name in args.only.split(","):
        mod = importlib.import_module(SUITES[name])
        print(f"\n=== {name} ===", flush=True)
        kwargs = {}
        if name in ("recorder", "calibrator"):
            kwargs = {"seconds": 5 if args.quick else 60}
        elif "quick" in mod.run.__code__.co_varnames:
            kwargs = {"quick": args.quick}
        results[name] = mod.run(**kwargs)
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2, default=str))
    return 0


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    sys.exit(main())
