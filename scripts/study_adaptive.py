"""Adaptive calibration vs fixed DETMAX plans vs random poses (study/adaptive.py), on the simulator.

Prints the Markdown table of poses needed to reach a true workspace RMS positioning error,
the stopping-rule coverage, CPU and wall time, and the machine load.

    python scripts/study_adaptive.py [--seeds 20] [--target-mm 0.2] [--max-poses 60] [--json out]
"""
import argparse
import json
import os
import time

from orthocal_ros.study import adaptive


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--target-mm", type=float, default=0.2)
    ap.add_argument("--max-poses", type=int, default=60)
    ap.add_argument("--config", type=int, default=1)
    ap.add_argument("--criterion", default="C3")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    sizes = tuple(n for n in (7, 8, 9, 10, 12, 14, 16, 18, 20, 23, 26, 30, 35, 40, 45, 50, 55, 60)
                  if n <= a.max_poses)
    s = adaptive.AdaptiveSettings(config=a.config, criterion=a.criterion,
                                  target=a.target_mm * 1e-3, seeds=tuple(range(a.seeds)),
                                  max_poses=a.max_poses, detmax_sizes=sizes)
    print(f"load average {os.getloadavg()}")
    t0, c0 = time.perf_counter(), time.process_time()
    r = adaptive.run(s)
    print("\n".join(adaptive.markdown(r)))
    print(f"\nwall {time.perf_counter() - t0:.1f} s, CPU {time.process_time() - c0:.1f} s, "
          f"load average {os.getloadavg()}")
    if a.json:
        out = {"summary": r["summary"], "stops": r["stops"],
               "traces": {str(sd): {m: vars(t) for m, t in tr.items()}
                          for sd, tr in r["traces"].items()}}
        with open(a.json, "w") as f:
            json.dump(out, f, default=float)


if __name__ == "__main__":
    main()
