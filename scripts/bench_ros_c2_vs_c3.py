#!/usr/bin/env python3
"""The paper's configuration-2 claim through the whole ROS pipeline: C3-planned calibrations end
with a lower parameter error than C2-planned ones (sec. 4.3).

One suite (nodes in their own processes, loopback DDS, faster-than-real-time simulation);
for each criterion the planner selects the poses once (DETMAX, configuration 2, 18 poses,
3 chains), then for every seed the simulated robot gets a new true geometry and noise
(encoder_sim / camera_sim `seed`) and the calibrator runs the plan. The error of a run is the
paper's E for that run: || s (xi_identified - xi_true) || over the 18 scaled parameters
(extremal scaling of configuration 2), reported in mm.

    python scripts/bench_ros_c2_vs_c3.py [--seeds 10] [--poses 18] [--json out.json]
"""
import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def run_bench(seeds, poses=18, restarts=5, configuration=2, criteria=("C2", "C3"), speed=2.0,
              workdir=None, log=print, perturbation=1.0):
    from orthocal_ros import ros_env
    ros_env.apply()
    from orthocal_ros.demo import Client, Suite, suite_params, truth_params
    from orthocal_ros.results import load_result, parameters_array, scaled_error
    from orthocal_ros.session import RunSettings

    workdir = Path(workdir or tempfile.mkdtemp(prefix="orthocal_bench_"))
    params = suite_params(configuration=configuration, criterion=criteria[0], poses=poses,
                          seed=int(seeds[0]), restarts=restarts, bag_dir=workdir / "bags",
                          output_dir=workdir / "results", fast=True, speed=speed,
                          perturbation=perturbation)
    settings = RunSettings(configuration=configuration)
    out = {c: [] for c in criteria}
    suite = Suite(params)
    client = None
    try:
        client = Client("bench_c2_vs_c3")
        for crit in criteria:
            r = client.set_params("planner", {"criterion": crit})
            assert all(x.successful for x in r), r
            t0 = time.monotonic()
            res = client.call("plan_poses", timeout=600)
            if not res.success:
                raise RuntimeError(res.message)
            log(f"{crit}: {res.message}")
            for seed in seeds:
                for node in ("encoder_sim", "camera_sim"):
                    client.set_params(node, {"seed": int(seed)})
                client.set_params("calibrator", {"run_name": f"{crit}_seed{seed}"})
                t1 = time.monotonic()
                st = client.calibrate_until_done(timeout=300)
                if st.values.get("state") != "done":
                    log(f"  seed {seed}: run ended {st.values.get('state')}: {st.values.get('reason')}")
                    continue
                result = load_result(st.values["result"])
                E = scaled_error(parameters_array(result), truth_params(seed, perturbation), settings)
                out[crit].append({"seed": int(seed), "E_mm": E * 1e3,
                                  "rms_mm": result["residual_rms_m"] * 1e3,
                                  "skipped": result["pose_set"]["skipped"],
                                  "C3": result["criteria"].get("C3"), "seconds": time.monotonic() - t1})
                log(f"  {crit} seed {seed}: E = {E * 1e3:.3f} mm, residual RMS "
                    f"{result['residual_rms_m'] * 1e3:.4f} mm, skipped {result['pose_set']['skipped']}, "
                    f"{time.monotonic() - t1:.1f} s")
    finally:
        if client is not None:
            client.close()
        suite.stop()
        import rclpy
        rclpy.try_shutdown()
    summary = {}
    for c in criteria:
        E = np.array([r["E_mm"] for r in out[c]])
        summary[c] = {"n": int(E.size), "mean_E_mm": float(E.mean()) if E.size else float("nan"),
                      "std_E_mm": float(E.std(ddof=1)) if E.size > 1 else float("nan"),
                      "median_E_mm": float(np.median(E)) if E.size else float("nan")}
    paired = [(a["E_mm"], b["E_mm"]) for a in out[criteria[0]] for b in out[criteria[1]]
              if a["seed"] == b["seed"]]
    summary["paired_wins_" + criteria[1]] = int(sum(b < a for a, b in paired))
    summary["paired_n"] = len(paired)
    return {"runs": out, "summary": summary, "workdir": str(workdir)}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=10, help="number of seeded robots per criterion")
    ap.add_argument("--first-seed", type=int, default=1)
    ap.add_argument("--poses", type=int, default=18)
    ap.add_argument("--restarts", type=int, default=5)
    ap.add_argument("--speed", type=float, default=2.0)
    ap.add_argument("--perturbation", type=float, default=0.25,
                    help="truth error scale (0.25: 0.5 mm, 0.25 deg per parameter, 1 sigma); "
                         "at 1.0 many configuration-2 poses near the singularities are out of "
                         "the true robot's reach and get skipped")
    ap.add_argument("--json")
    a = ap.parse_args(argv)
    seeds = list(range(a.first_seed, a.first_seed + a.seeds))
    t0 = time.monotonic()
    rep = run_bench(seeds, a.poses, a.restarts, speed=a.speed, perturbation=a.perturbation)
    s = rep["summary"]
    print("\nconfiguration 2, {} poses, E = ||s (xi_hat - xi_true)|| per run [mm]".format(a.poses))
    for c in ("C2", "C3"):
        print(f"  {c}: mean {s[c]['mean_E_mm']:.3f} mm, std {s[c]['std_E_mm']:.3f}, median "
              f"{s[c]['median_E_mm']:.3f} (n = {s[c]['n']})")
    print(f"  C3 better than C2 on {s['paired_wins_C3']} of {s['paired_n']} paired seeds "
          f"({time.monotonic() - t0:.0f} s)")
    if a.json:
        Path(a.json).write_text(json.dumps(rep, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
