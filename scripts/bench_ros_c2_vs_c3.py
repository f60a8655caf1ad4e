#!/usr/bin/env python3
"""The paper's configuration-2 claim (sec. 4.3, Table 1) through the whole ROS pipeline:
7-pose x-axis sets optimized with C3 give a lower parameter error E than C2-optimized ones.

Setting = the ROS-free study's (study/paper.py table1): configuration 2, 7 poses, chain x_axis
only, strong optimization (planner restarts 20, polish, rounds 400, best of the plan seeds
1, 2, 3 by the criterion's own value), the simulator's truth perturbed_model(nominal, 2024)
(encoder_sim seed 2024, perturbation 1.0). A plan the true robot cannot fly (a pose refused and
skipped, so fewer than 7 samples) is dropped for the next best seed's and reported: the
planner only knows the nominal model, and the study's best C3 set (seed 3) has such a pose. One
suite (nodes in their own processes, loopback DDS, faster-than-real-time simulation) serves both
criteria: plan C2, calibrate K times, plan C3, calibrate K times. Every run re-calls `calibrate` on
the same plan with one truth; camera_sim is re-seeded per run (seed 1000 + k) and encoder_sim's
noise stream simply continues (re-seeding it would re-draw the truth), so the noise differs from run
to run.

A run's error is the paper's E for that run, E = || s (xi_identified - xi_true) || over the x
chain's 6 parameters, s the extremal scaling of configuration 2 over the planner's candidates
(results.scaled_error, as the planner and the study use), reported in mm. The prediction is the
core Monte Carlo (study.montecarlo) of each planned set with the calibrator's effective noise:
the calibrator averages `samples_per_pose` board positions per pose (samples.store.try_extract), so
camera sigma / sqrt(n); the joints are interpolated at the board stamps and averaged likewise,
so encoder sigma / sqrt(n) (approximate, and immaterial: the encoder noise is ~0.2 % of the
camera's), at the true positions the simulator reaches (true direct model of the nominal
joint command). The single-sample (study) prediction is given too.

    python scripts/bench_ros_c2_vs_c3.py [--runs 20] [--rounds 400] [--json out.json]

The measured figures are in docs/results.md (C3 vs C2 through the ROS pipeline).
"""
import argparse
import json
import os
import random
import re
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from geometry_msgs.msg import PoseArray
from scipy import stats

from msg_bridge.poses import pose_array_from_msg
from orthocal_ros import ros_env
from orthocal_ros.demo import Client, Suite, suite_params
from orthocal_ros.study.truth_report import truth_params
from orthocal_ros.model.perturbation import perturbed_model
from orthocal_ros.noise.configurations import context
from orthocal_ros.noise.measurement import CameraNoiseModel, EncoderNoiseModel
from orthocal_ros.records.results import load_result, parameters_array, scaled_error
from orthocal_ros.samples.settings import RunSettings
from orthocal_ros.study.montecarlo import noisy_measurements, scaled_errors

CONFIGURATION = 2
CHAIN = 0
TRUTH_SEED = 2024          # study/paper.py TRUTH_SEED: the study's simulated robot
MC_SEED = 101              # study: settings.seed + 100 (common random numbers for every set)


def effective_noise(cfg, n_avg):
    """(camera, encoder) noise of one calibrator sample: the mean of n_avg measurements."""
    k = np.sqrt(float(n_avg))
    cam = cfg.camera_noise
    return (CameraNoiseModel(cam.intercept / k, cam.slope / k, cam.depth_ratio),
            EncoderNoiseModel(cfg.encoder_noise.sigma / k))


def predicted_errors(X_base, n_avg=1, n_sim=1000, seed=MC_SEED, perturbation=1.0):
    """Per-simulation E [m] (n_converged,) of the x chain for poses X_base: the core Monte Carlo
    (study.montecarlo.scaled_error's computation, kept per simulation for quantiles), with the
    robot where the simulator puts it: at the true direct model of the nominal-model joint
    command of each pose (sim.robot.RobotSim), a few mm from X_base."""
    cfg, s = context(CONFIGURATION, (CHAIN,))
    nominal = cfg.model
    truth = perturbed_model(nominal, TRUTH_SEED, perturbation)
    cam, enc = effective_noise(cfg, n_avg)
    X_nom = nominal.base_to_camera(np.asarray(X_base, float))
    q_cmd = nominal.inverse(X_nom)                     # (N, 3): what the controller drives to
    X_true = truth.direct(q_cmd, X0_cam=X_nom)         # where the true robot then is
    q_true = q_cmd[:, CHAIN]
    X_meas, q_meas = noisy_measurements(X_true, q_true, cam, enc, n_sim,
                                        np.random.default_rng(seed))
    err, ok = scaled_errors(nominal, truth, X_meas, q_meas, CHAIN, s[0])
    return err[ok]


def _values(message):
    """Criterion values from the planner's response message ("... C2=12.3 C3=0.00048 ...")."""
    return {k: float(v)
            for k, v in re.findall(r"\b(C1|C2|C3|D|noise_bound)=([-+0-9.eE]+)", message)}


class PlanWatch:
    """The latest planned_poses (base frame) seen by the client node."""

    def __init__(self, client):
        from orthocal_ros.nodes.common import TOPICS  # rclpy: after ros_env.apply() in main
        self.X, self.count = None, 0
        client.node.create_subscription(PoseArray, "planned_poses", self._on,
                                        TOPICS["planned_poses"][1])

    def _on(self, msg):
        self.X, self.count = pose_array_from_msg(msg), self.count + 1


def start(poses=7, restarts=20, rounds=400, speed=None, workdir=None, perturbation=1.0):
    """(suite, client, plan watch, workdir): the suite for configuration 2, x chain, truth 2024."""
    ros_env.apply()
    workdir = Path(workdir or tempfile.mkdtemp(prefix="orthocal_bench_"))
    params = suite_params(configuration=CONFIGURATION, criterion="C2", poses=poses, chains=(CHAIN,),
                          seed=TRUTH_SEED, restarts=restarts, bag_dir=workdir / "bags",
                          output_dir=workdir / "results", fast=True, speed=speed,
                          perturbation=perturbation)
    params["/orthocal/planner"]["ros__parameters"]["rounds"] = int(rounds)
    # fast mode's 3 s let long configuration-2 moves time out now and then on a loaded machine
    params["/orthocal/calibrator"]["ros__parameters"]["move_timeout"] = 6.0
    suite = Suite(params)
    try:
        client = Client("bench_c2_vs_c3")
        return suite, client, PlanWatch(client), workdir
    except BaseException:
        suite.stop()
        raise


def stop(suite, client):
    if client is not None:
        client.close()
    suite.stop()
    import rclpy  # rclpy: after ros_env.apply() in main
    rclpy.try_shutdown()


def plan(client, watch, criterion, seeds, restarts=None, rounds=None, log=print):
    """Plan with each seed; returns the tries (seed, criterion values, wall seconds, message),
    best first by the criterion's own value. The last one planned is the published plan."""
    tries = []
    for seed in seeds:
        upd = {"criterion": criterion, "seed": int(seed)}
        if restarts is not None:
            upd["restarts"] = int(restarts)
        if rounds is not None:
            upd["rounds"] = int(rounds)
        r = client.set_params("planner", upd)
        if not all(x.successful for x in r):
            raise RuntimeError(f"planner refused {upd}: {[x.reason for x in r]}")
        n_seen = watch.count
        t0 = time.monotonic()
        res = client.call("plan_poses", timeout=1200)
        dt = time.monotonic() - t0
        if not res.success:
            raise RuntimeError(res.message)
        client.wait_for(lambda: watch.count > n_seen, 10.0, "planned_poses")
        tries.append({"criterion": criterion, "seed": int(seed), "values": _values(res.message),
                      "seconds": dt, "message": res.message, "X_base": np.array(watch.X)})
        log(f"  plan {criterion} seed {seed}: {res.message} [{dt:.1f} s wall]")
    client.spin_for(0.5)            # let the calibrator's latched subscription get it too
    return sorted(tries, key=lambda t: t["values"][criterion]), tries[-1]


def publish(client, watch, planned, current):
    """Make `planned` (a try of plan()) the published plan (re-planned: deterministic)."""
    if current is planned:
        return planned
    client.set_params("planner", {"criterion": planned["criterion"], "seed": planned["seed"]})
    n_seen = watch.count
    res = client.call("plan_poses", timeout=1200)
    client.wait_for(lambda: watch.count > n_seen, 10.0, "planned_poses")
    if not res.success or not np.allclose(watch.X, planned["X_base"], atol=1e-12):
        raise RuntimeError(f"re-planning seed {planned['seed']} gave another set: {res.message}")
    client.spin_for(0.5)
    return planned


def calibrate_runs(client, planned, noise_seeds, perturbation=1.0, log=print, timeout=300,
                   attempts=3):
    """One calibration per camera seed on the current plan; E [m] and details per run. A run
    with a skipped pose (a move not settled within move_timeout, e.g. on a loaded machine, or
    a pose the true robot cannot reach) is repeated, up to `attempts` times; RuntimeError after."""
    settings = RunSettings(configuration=CONFIGURATION, chains=(CHAIN,))
    truth = truth_params(TRUTH_SEED, perturbation)
    runs = []
    for seed in noise_seeds:
        failed = []
        while True:
            client.set_params("camera_sim", {"seed": int(seed)})
            client.set_params("calibrator",
                              {"run_name": f"{planned['criterion']}_cam{seed}_{len(failed)}"})
            t1 = time.monotonic()
            st = client.calibrate_until_done(timeout=timeout)
            why = None
            if st.values.get("state") != "done":
                why = f"ended {st.values.get('state')}: {st.values.get('reason')}"
            else:
                result = load_result(st.values["result"])
                if result["pose_set"]["skipped"]:
                    why = f"poses {result['pose_set']['skipped']} skipped"
            if why is None:
                break
            failed.append(why)
            log(f"  {planned['criterion']} camera seed {seed}: run {why}")
            if len(failed) >= attempts:
                raise RuntimeError(f"run {planned['criterion']} camera seed {seed}: {failed}")
        if not np.allclose(result["pose_set"]["planned_base"], planned["X_base"], atol=1e-9):
            raise RuntimeError("the calibrator ran another plan than the one just planned")
        E = scaled_error(parameters_array(result), truth, settings)
        runs.append({"camera_seed": int(seed), "E": E, "rms": result["residual_rms_m"],
                     "skipped": result["pose_set"]["skipped"], "failed_attempts": failed,
                     "samples_per_pose": result["settings"]["samples_per_pose"],
                     "seconds": time.monotonic() - t1})
        log(f"  {planned['criterion']} camera seed {seed}: E = {E * 1e3:.3f} mm, residual RMS "
            f"{result['residual_rms_m'] * 1e3:.4f} mm, {time.monotonic() - t1:.1f} s")
    return runs


def _stats(E):
    E = np.asarray(E, float)
    return {"n": int(E.size), "mean_mm": float(E.mean() * 1e3),
            "sd_mm": float(E.std(ddof=1) * 1e3) if E.size > 1 else float("nan"),
            "median_mm": float(np.median(E) * 1e3)}


def run_bench(runs=20, poses=7, restarts=20, rounds=400, plan_seeds=(1, 2, 3), n_sim=1000,
              criteria=("C2", "C3"), speed=None, workdir=None, perturbation=1.0, log=print,
              first_camera_seed=1000):
    cfg, _ = context(CONFIGURATION, (CHAIN,))
    suite, client, watch, workdir = start(poses, restarts, rounds, speed, workdir, perturbation)
    out = {}
    try:
        seeds = [first_camera_seed + k for k in range(runs)]
        for crit in criteria:
            tries, current = plan(client, watch, crit, plan_seeds, log=log)
            refused = []
            for p in tries:          # best first; a plan the true robot cannot fly is dropped
                current = publish(client, watch, p, current)
                try:
                    r = calibrate_runs(client, p, seeds[:1], perturbation, log)
                except RuntimeError as err:
                    log(f"  {crit} plan seed {p['seed']} dropped: {err}")
                    refused.append({"seed": p["seed"], "values": p["values"], "why": str(err)})
                    continue
                r += calibrate_runs(client, p, seeds[1:], perturbation, log)
                break
            else:
                raise RuntimeError(f"no {crit} plan the simulated robot can fly: {refused}")
            p = dict(p, seconds=[t["seconds"] for t in sorted(tries, key=lambda t: t["seed"])],
                     tries=[{k: t[k] for k in ("seed", "values", "seconds")} for t in tries],
                     refused=refused)
            out[crit] = {"plan": p, "runs": r}
    finally:
        stop(suite, client)
    summary = {}
    for crit in criteria:
        p, r = out[crit]["plan"], out[crit]["runs"]
        n_avg = r[0]["samples_per_pose"]
        E_eff = predicted_errors(p["X_base"], n_avg, n_sim, perturbation=perturbation)
        E_one = predicted_errors(p["X_base"], 1, n_sim, perturbation=perturbation)
        summary[crit] = {
            "ros": _stats([x["E"] for x in r]),
            "predicted": {**_stats(E_eff), "q999_mm": float(np.quantile(E_eff, 0.999) * 1e3),
                          "samples_averaged": int(n_avg)},
            "predicted_single_sample": _stats(E_one),
            "plan": {"seed": p["seed"], "C2": p["values"].get("C2"), "refused": p["refused"],
                     "C3_mm": p["values"].get("C3", float("nan")) * 1e3,
                     "mean_camera_distance_mm": float(np.mean(cfg.camera_distances(p["X_base"]))
                                                      * 1e3),
                     "seconds_per_seed": p["seconds"],
                     "poses_base_mm": np.round(p["X_base"] * 1e3, 3).tolist()},
            "failed_attempts": sum(len(x["failed_attempts"]) for x in r),
        }
    a, b = criteria
    Ea, Eb = ([x["E"] for x in out[c]["runs"]] for c in criteria)
    t = stats.ttest_ind(Eb, Ea, equal_var=False, alternative="less")
    summary["welch"] = {"H1": f"mean E({b}) < mean E({a})", "t": float(t.statistic),
                        "p": float(t.pvalue),
                        "reduction": 1 - float(np.mean(Eb) / np.mean(Ea))}
    for crit in criteria:
        for x in out[crit]["runs"]:
            x["E_mm"] = x.pop("E") * 1e3
        out[crit]["plan"]["X_base"] = out[crit]["plan"]["X_base"].tolist()
    return {"runs": out, "summary": summary, "workdir": str(workdir)}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=20, help="K: calibrations per criterion")
    ap.add_argument("--poses", type=int, default=7)
    ap.add_argument("--restarts", type=int, default=20)
    ap.add_argument("--rounds", type=int, default=400)
    ap.add_argument("--plan-seeds", default="1,2,3", help="planner seeds; the best plan is kept")
    ap.add_argument("--first-camera-seed", type=int, default=1000,
                    help="camera_sim seed of the first run (run k: + k)")
    ap.add_argument("--n-sim", type=int, default=1000, help="Monte Carlo simulations per plan")
    ap.add_argument("--speed", type=float, default=None, help="peak move speed [m/s] (fast: 1)")
    ap.add_argument("--perturbation", type=float, default=1.0)
    ap.add_argument("--domain", type=int, default=None,
                    help="ROS_DOMAIN_ID (default: random in 120..230, outside the 1..101 that "
                         "ros-env.sh and the test sessions draw from: a suite sharing a domain "
                         "with another one cross-talks and ruins the runs)")
    ap.add_argument("--json")
    a = ap.parse_args(argv)
    os.environ["ROS_DOMAIN_ID"] = str(a.domain if a.domain is not None
                                      else random.SystemRandom().randint(120, 230))
    print(f"ROS_DOMAIN_ID={os.environ['ROS_DOMAIN_ID']}", flush=True)
    t0 = time.monotonic()
    rep = run_bench(a.runs, a.poses, a.restarts, a.rounds,
                    [int(s) for s in a.plan_seeds.split(",")], a.n_sim, speed=a.speed,
                    perturbation=a.perturbation, first_camera_seed=a.first_camera_seed)
    s = rep["summary"]
    print(f"\nconfiguration 2, {a.poses} poses, x chain, truth seed {TRUTH_SEED} "
          f"x{a.perturbation:g}; E = ||s (xi_hat - xi_true)|| per run [mm]")
    for c in ("C2", "C3"):
        r, pr, p1, pl = (s[c]["ros"], s[c]["predicted"], s[c]["predicted_single_sample"],
                         s[c]["plan"])
        print(f"  {c} plan (seed {pl['seed']}, "
              f"{', '.join(f'{x:.1f}' for x in pl['seconds_per_seed'])} s): "
              f"C2 {pl['C2']:.4g}, C3 {pl['C3_mm']:.4g} mm, mean camera distance "
              f"{pl['mean_camera_distance_mm']:.0f} mm")
        for x in pl["refused"]:
            print(f"    better plan dropped (seed {x['seed']}, {c} {x['values'][c]:.6g}): "
                  f"{x['why']}")
        print(f"    ROS:       mean {r['mean_mm']:.3f}, sd {r['sd_mm']:.3f}, "
              f"median {r['median_mm']:.3f} (n = {r['n']})")
        print(f"    predicted: mean {pr['mean_mm']:.3f}, sd {pr['sd_mm']:.3f}, "
              f"median {pr['median_mm']:.3f}, 99.9 % {pr['q999_mm']:.3f} (Monte Carlo "
              f"n = {pr['n']}, {pr['samples_averaged']} samples averaged per pose)")
        if s[c]["failed_attempts"]:
            print(f"    {s[c]['failed_attempts']} run attempt(s) with a skipped pose repeated")
        print(f"    single-sample (study) prediction: mean {p1['mean_mm']:.3f}, "
              f"sd {p1['sd_mm']:.3f}")
    w = s["welch"]
    print(f"  Welch t-test, {w['H1']}: t = {w['t']:.3f}, one-sided p = {w['p']:.3g}; "
          f"reduction {w['reduction'] * 100:.1f} % ({time.monotonic() - t0:.0f} s)")
    if a.json:
        Path(a.json).write_text(json.dumps(rep, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
