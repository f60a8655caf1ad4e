"""`orthocal demo`: the whole simulated calibration over ROS 2, start to end, then a report.

Brings the suite up in its own processes on loopback DDS (bringup --processes), calls
plan_poses (C3, 18 poses, 3 chains), calls calibrate, shows progress from calibration_status,
and prints the identified parameters against the simulator's truth (read here from
encoder_sim's seeded perturbation, for the report only: the calibrator never sees it), the
residual RMS, the flatness (sec. 5.3) before and after calibration, and the bag path. Then
`validate` with the a-priori model and with the identified one (model_file on the calibrator
and encoder_sim): the positioning error on held-out poses side by side, with the simulator's
true error for comparison. Stops every process it started, whatever happens.
"""
import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml
from diagnostic_msgs.msg import DiagnosticStatus
from rcl_interfaces.srv import SetParameters
from std_srvs.srv import Trigger

from msg_bridge.diagnostics import diagnostic_status_from_msg

from . import files, ros_env
from .design.criteria import PLANNER_CRITERIA
from .errors import OrthocalError
from .model import load_mechanism
from .noise.configurations import DEFAULT_MECHANISM
from .paths import default_params_file
from .records.results import load_result, parameters_array
from .records.run_topics import namespace_arg
from .study.truth_report import (flatness_report, model_in_use, print_report, print_validation,
                                 true_positioning_rms, truth_params)

ROOT = Path(__file__).resolve().parents[1]
DEFAULTS = default_params_file()
NODE_KEYS = {n: f"/orthocal/{n}" for n in ("encoder_sim", "camera_sim", "planner", "calibrator",
                                            "visualizer")}


def load_params(path=DEFAULTS):
    if Path(path).is_file():
        with open(path) as f:
            return yaml.safe_load(f)
    return {k: {"ros__parameters": {}} for k in NODE_KEYS.values()}


def suite_params(base=None, configuration=1, criterion="C3", poses=18, chains=(0, 1, 2),
                 seed=0, perturbation=1.0, speed=None, restarts=None, bag_dir="bags",
                 output_dir="results", run_name="", fast=False, data_root=None, planner=None,
                 mechanism=DEFAULT_MECHANISM):
    """The parameter YAML (dict) for one suite of `mechanism`: `base` with the run's choices
    on top.

    data_root (calibrator and planner: every file they read or write is inside it): None
    gives the folder holding both bag_dir and output_dir when they are absolute paths (a
    suite in a scratch folder), else the nodes' default (their working directory).

    planner: the planner's parameters to set on top (e.g. {"tempering_walks": 0}: the search
    without tempering, for a quick plan that need not be near the optimum).

    fast=True runs the simulation faster than real time (1 m/s moves, 60 Hz camera, short
    settle) for tests and benchmarks; the calibration logic is unchanged.
    """
    p = load_params() if base is None else base
    p = {k: {"ros__parameters": dict(v.get("ros__parameters", {}))} for k, v in p.items()}

    def node(n):
        return p.setdefault(NODE_KEYS[n], {"ros__parameters": {}})["ros__parameters"]

    enc, cam, pla, cal, vis = (node(n) for n in NODE_KEYS)
    for n in (enc, cam, pla, cal, vis):
        n["mechanism"] = str(mechanism)
    enc.update(seed=int(seed), perturbation=float(perturbation))
    cam.update(configuration=int(configuration), seed=int(seed))
    vis.update(configuration=int(configuration))
    pla.update(configuration=int(configuration), criterion=criterion, num_poses=int(poses),
               chains=[int(c) for c in chains])
    cal.update(configuration=int(configuration), chains=[int(c) for c in chains],
               bag_dir=str(bag_dir), output_dir=str(output_dir), run_name=run_name)
    if data_root is None and os.path.isabs(str(bag_dir)) and os.path.isabs(str(output_dir)):
        data_root = os.path.commonpath([str(bag_dir), str(output_dir)])
    if data_root is not None:
        cal["data_root"] = pla["data_root"] = str(data_root)
    if restarts is not None:
        pla["restarts"] = int(restarts)
    pla.update(planner or {})
    if fast:
        enc.update(max_speed=1.0, rate_hz=100.0)
        cam.update(rate_hz=60.0)
        cal.update(settle_time=0.05, samples_per_pose=6, move_timeout=3.0, topic_timeout=3.0,
                   move_duration=0.05)
    if speed is not None:
        enc["max_speed"] = float(speed)
    return p


class Suite:
    """The nodes as child processes (`bringup --processes`); stop() kills the whole group."""

    def __init__(self, params, nodes=None, processes=True, log=None, namespace=None):
        self.dir = tempfile.mkdtemp(prefix="orthocal_suite_")
        self.params_path = Path(self.dir) / "params.yaml"
        with open(self.params_path, "w") as f:
            yaml.safe_dump(params, f)
        cmd = [sys.executable, "-m", "orthocal_ros.nodes.bringup", "--params",
               str(self.params_path)]
        if processes:
            cmd.append("--processes")
        if nodes:
            cmd += ["--nodes", ",".join(nodes)]
        if namespace:                    # a cell of several: its names and frames (bringup)
            cmd += ["--namespace", namespace]
        self.log = open(Path(self.dir) / "suite.log", "w") if log is None else log
        self.proc = subprocess.Popen(cmd, stdout=self.log, stderr=subprocess.STDOUT,
                                     start_new_session=True, env=dict(os.environ))

    def stop(self):
        if self.proc.poll() is None:
            try:
                os.killpg(self.proc.pid, signal.SIGINT)
                self.proc.wait(45)     # bringup stops its nodes one at a time, 10 s each at most
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait()
            except ProcessLookupError:
                pass
        if hasattr(self.log, "close") and self.log not in (sys.stdout, sys.stderr):
            self.log.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()


class Client:
    """A small rclpy client of the suite: services, status, parameters (demo, tests, bench)."""

    def __init__(self, name="orthocal_client", namespace=None):
        import rclpy  # rclpy: only for a client; the rest runs without ROS
        from rclpy.node import Node  # rclpy: only for a client; the rest runs without ROS

        from .nodes.common import NAMESPACE, QOS_SERVICE, TOPICS  # rclpy (nodes): a client

        if not rclpy.ok():
            rclpy.init()
        self.rclpy, self.service_qos = rclpy, QOS_SERVICE
        self.ns = NAMESPACE if namespace is None else namespace.strip("/")
        self.node = Node(name, namespace=self.ns)
        self.status = None
        self.calibration = None
        self.node.create_subscription(DiagnosticStatus, "calibration_status", self._on_status,
                                      TOPICS["calibration_status"][1])
        self.node.create_subscription(DiagnosticStatus, "calibration", self._on_cal,
                                      TOPICS["calibration"][1])

    def _on_status(self, msg):
        self.status = diagnostic_status_from_msg(msg)

    def _on_cal(self, msg):
        self.calibration = diagnostic_status_from_msg(msg)

    def spin_for(self, seconds):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.rclpy.spin_once(self.node, timeout_sec=min(0.05, max(0.0, end - time.monotonic())))

    def wait_for(self, pred, timeout, what):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if pred():
                return
            self.rclpy.spin_once(self.node, timeout_sec=0.05)
        raise TimeoutError(f"timed out after {timeout:g} s waiting for {what}")

    def call(self, service, timeout=60.0):
        cli = self.node.create_client(Trigger, service, qos_profile=self.service_qos)
        try:
            end = time.monotonic() + timeout
            while not cli.wait_for_service(timeout_sec=0.2):
                self.rclpy.spin_once(self.node, timeout_sec=0.0)
                if time.monotonic() > end:
                    raise TimeoutError(f"service {service} not available after {timeout:g} s")
            fut = cli.call_async(Trigger.Request())
            self.rclpy.spin_until_future_complete(self.node, fut,
                                                  timeout_sec=max(1.0, end - time.monotonic()))
            if not fut.done():
                raise TimeoutError(f"service {service} did not answer within {timeout:g} s")
            return fut.result()
        finally:
            self.node.destroy_client(cli)

    def set_params(self, node_name, values, timeout=20.0):
        """Set parameters on /orthocal/NODE; returns the SetParametersResult list."""
        from rclpy.parameter import Parameter  # rclpy: only for a client; the rest runs without ROS
        cli = self.node.create_client(SetParameters, f"/{self.ns}/{node_name}/set_parameters")
        try:
            if not cli.wait_for_service(timeout_sec=timeout):
                raise TimeoutError(f"/{self.ns}/{node_name}/set_parameters not available")
            req = SetParameters.Request()
            req.parameters = [Parameter(k, value=v).to_parameter_msg() for k, v in values.items()]
            fut = cli.call_async(req)
            self.rclpy.spin_until_future_complete(self.node, fut, timeout_sec=timeout)
            return fut.result().results
        finally:
            self.node.destroy_client(cli)

    def calibrate_until_done(self, timeout=600.0, progress=None, retry_plan=15.0):
        """Call calibrate (retrying while the plan has not reached the calibrator) and wait for
        the run's end; returns the final status."""
        return self.run_until_end("calibrate", timeout, progress, retry_plan)

    def run_until_end(self, service, timeout=600.0, progress=None, retry_plan=15.0):
        """Call `service` (calibrate or validate) and wait for its run's end (done, validated,
        cancelled or error); returns the final status."""
        end = time.monotonic() + retry_plan
        while True:
            res = self.call(service)
            if res.success or "no planned poses" not in res.message or time.monotonic() > end:
                break
            self.spin_for(0.2)
        if not res.success:
            raise RuntimeError(f"{service} refused: {res.message}")
        run = res.message.split()[2].rstrip(":")
        last = None

        def done():
            nonlocal last
            s = self.status
            if s is None or s.values.get("run") != run:
                return False
            if progress is not None and s.message != last:
                last = s.message
                progress(s)
            return s.values.get("state") in ("done", "validated", "cancelled", "error")

        self.wait_for(done, timeout, f"run {run} to end")
        return self.status

    def close(self):
        self.node.destroy_node()


def main(argv=None):
    ap = argparse.ArgumentParser(prog="orthocal demo", description=__doc__.splitlines()[0])
    ap.add_argument("--mechanism", default=DEFAULT_MECHANISM,
                    help="orthoglide (default), delta, linear_delta, or a mechanism file (YAML)")
    ap.add_argument("--configuration", type=int, default=1, choices=(1, 2))
    ap.add_argument("--criterion", default="C3", choices=PLANNER_CRITERIA)
    ap.add_argument("--poses", type=int, default=18)
    ap.add_argument("--seed", type=int, default=0, help="the simulated robot (truth, noise)")
    ap.add_argument("--perturbation", type=float, default=1.0)
    ap.add_argument("--speed", type=float, default=0.25, help="peak move speed [m/s]")
    ap.add_argument("--fast", action="store_true", help="faster-than-real-time simulation")
    ap.add_argument("--bag-dir", default="bags")
    ap.add_argument("--output-dir", default="results")
    ap.add_argument("--timeout", type=float, default=600.0)
    ap.add_argument("--namespace", metavar="NS", help="run the suite as the cell in NS "
                                                      "(bringup --namespace; default /orthocal)")
    ap.add_argument("--command-interface", default="topic", choices=("topic", "action"),
                    help="how the calibrator commands the poses: the JointTrajectory topic "
                         "(default) or FollowJointTrajectory goals")
    a = ap.parse_args(argv)
    try:                        # before the suite starts: its nodes would fail minutes later
        for opt, folder in (("--bag-dir", a.bag_dir), ("--output-dir", a.output_dir)):
            files.output_folder(folder, opt)
        load_mechanism(a.mechanism)
        a.namespace = a.namespace and namespace_arg(a.namespace)
    except OrthocalError as err:
        print(f"orthocal demo: {err}", file=sys.stderr)
        return 1

    ros_env.apply()
    params = suite_params(configuration=a.configuration, criterion=a.criterion, poses=a.poses,
                          seed=a.seed, perturbation=a.perturbation, speed=a.speed,
                          bag_dir=os.path.abspath(a.bag_dir),
                          output_dir=os.path.abspath(a.output_dir),
                          fast=a.fast, mechanism=a.mechanism)
    params[NODE_KEYS["calibrator"]]["ros__parameters"]["command_interface"] = a.command_interface
    print(f"orthocal demo: ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID')} (loopback), "
          f"{a.mechanism}, configuration {a.configuration}, {a.criterion}, {a.poses} poses, "
          f"seed {a.seed}")
    suite = Suite(params, namespace=a.namespace)
    client = None
    t0 = time.monotonic()
    try:
        client = Client("orthocal_demo", namespace=a.namespace)
        print("planning (DETMAX) ...", flush=True)
        res = client.call("plan_poses", timeout=300.0)
        print(("  " if res.success else "  FAILED: ") + res.message)
        if not res.success:
            return 1

        def progress(s):
            print(f"  [{time.monotonic() - t0:6.1f} s] {s.message}", flush=True)

        print("calibrating ...", flush=True)
        status = client.calibrate_until_done(timeout=a.timeout, progress=progress)
        if status.values.get("state") != "done":
            print(f"run ended in {status.values.get('state')}: {status.values.get('reason')}")
            return 1
        result = load_result(status.values["result"])
        truth = truth_params(a.seed, a.perturbation, a.mechanism)
        flat = flatness_report(parameters_array(result), a.seed, a.perturbation, a.mechanism)
        print_report(result, truth, flat, mechanism=a.mechanism)
        cal = status.values["result"]
        columns = []
        for title, model_file in (("a-priori model", ""), ("calibrated model", cal)):
            print(f"validating with the {title} ...", flush=True)
            for node in ("calibrator", "encoder_sim"):
                bad = [r.reason for r in client.set_params(node, {"model_file": model_file})
                       if not r.successful]
                if bad:
                    raise RuntimeError(f"{node} refused model_file {model_file!r}: {bad[0]}")
            st = client.run_until_end("validate", timeout=a.timeout, progress=progress)
            if st.values.get("state") != "validated":
                print(f"validation ended in {st.values.get('state')}: {st.values.get('reason')}")
                return 1
            val = load_result(st.values["result"])
            model = model_in_use(model_file, a.mechanism)
            columns.append((title, val, true_positioning_rms(a.seed, a.perturbation,
                                                             val["samples"], model, a.mechanism)))
        print_validation(columns)
        print(f"result: {cal}\nbag:    {status.values['bag']}\n"
              f"replay: orthocal replay {status.values['bag']}\n"
              f"offline: orthocal identify --bag {status.values['bag']}\n"
              f"validation: orthocal validate --bag {st.values['bag']}\n"
              f"({time.monotonic() - t0:.1f} s)")
        return 0
    except (TimeoutError, RuntimeError) as err:
        print(f"orthocal demo: {err} (suite log: {suite.dir}/suite.log)", file=sys.stderr)
        return 1
    finally:
        if client is not None:
            client.close()
        suite.stop()
        import rclpy  # rclpy: after ros_env.apply(), as in Client
        rclpy.try_shutdown()


if __name__ == "__main__":
    raise SystemExit(main())
