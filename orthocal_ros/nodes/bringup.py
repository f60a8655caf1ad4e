"""bringup: every orthocal node at once, like a component container (or one process each).

    orthocal bringup [--params FILE] [--processes] [--nodes a,b,...] [--ros-args ...]

One process (default): all nodes on a MultiThreadedExecutor (each node's callbacks stay
mutually exclusive; the planner's DETMAX does not stall the simulators' timers). --processes:
one child process per node (`python -m orthocal_ros.nodes.NODE --ros-args --params-file FILE`),
stopped together on SIGINT/SIGTERM. Parameters from FILE in the standard `ros__parameters`
layout (default: config/orthocal.yaml of the source tree, when present). board_detector is
started (by default) when FILE puts camera_sim in vision mode; with it, the calibrator records
its decimated `image_recorded` in place of the full-rate image_raw (a remapping).
"""
import argparse
import signal
import subprocess
import sys
import time
from pathlib import Path
from orthocal_ros.paths import default_params_file

NODES = ("encoder_sim", "camera_sim", "board_detector", "planner", "calibrator")
DEFAULT_PARAMS = default_params_file()
RECORD_DECIMATED = ["-r", "calibrator:image_raw:=image_recorded"]


def camera_mode(params):
    """camera_sim's `mode` in a parameters file (default model)."""
    if params is None:
        return "model"
    import yaml
    with open(params) as f:
        doc = yaml.safe_load(f) or {}
    for key, val in doc.items():
        if str(key).strip("/").split("/")[-1] == "camera_sim" and isinstance(val, dict):
            return (val.get("ros__parameters") or {}).get("mode", "model")
    return "model"


def _factories():
    from .calibrator import Calibrator
    from .camera_sim import CameraSimNode
    from .board_detector import BoardDetectorNode
    from .encoder_sim import EncoderSim
    from .planner import Planner
    return {"encoder_sim": EncoderSim, "camera_sim": CameraSimNode, "planner": Planner,
            "calibrator": Calibrator, "board_detector": BoardDetectorNode}


def parse(argv):
    argv = list(sys.argv[1:] if argv is None else argv)
    ros = []
    if "--ros-args" in argv:
        i = argv.index("--ros-args")
        argv, ros = argv[:i], argv[i:]
    ap = argparse.ArgumentParser(prog="orthocal bringup", description=__doc__.splitlines()[0])
    ap.add_argument("--params", help="parameters YAML (ros__parameters layout)")
    ap.add_argument("--processes", action="store_true", help="one process per node")
    ap.add_argument("--nodes", help="comma-separated subset of " + ", ".join(NODES)
                    + " (default: all; board_detector when camera_sim is in vision mode)")
    a = ap.parse_args(argv)
    if a.params is None and DEFAULT_PARAMS.exists():
        a.params = str(DEFAULT_PARAMS)
    if a.params is not None and not Path(a.params).is_file():
        ap.error(f"parameters file {a.params} does not exist")
    if a.nodes is None:
        vision = camera_mode(a.params) == "vision"
        a.nodes = [n for n in NODES if n != "board_detector" or vision]
    else:
        a.nodes = [n for n in a.nodes.split(",") if n]
    bad = [n for n in a.nodes if n not in NODES]
    if bad:
        ap.error(f"unknown node(s) {bad}; choose from {', '.join(NODES)}")
    if "board_detector" in a.nodes and "calibrator" in a.nodes:
        ros = ros + RECORD_DECIMATED
    return a, ros


def ros_args(params, extra):
    out = ["--ros-args"] if (params or extra) else []
    if params:
        out += ["--params-file", str(params)]
    if extra:
        out += [x for x in extra if x != "--ros-args"]
    return out


def run_processes(nodes, args):
    children = []
    stop = {"now": False}

    def on_signal(signum, frame):
        stop["now"] = True

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        for n in nodes:
            children.append(subprocess.Popen([sys.executable, "-m", f"orthocal_ros.nodes.{n}", *args]))
        while not stop["now"] and all(c.poll() is None for c in children):
            time.sleep(0.2)
    finally:
        for c in children:
            if c.poll() is None:
                c.send_signal(signal.SIGINT)
        deadline = time.monotonic() + 5.0
        for c in children:
            try:
                c.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                c.kill()
                c.wait()
        for s, h in old.items():
            signal.signal(s, h)
    return max([abs(c.returncode or 0) for c in children] + [0]) if not stop["now"] else 0


def run_in_process(nodes, args):
    import rclpy
    from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor

    from .common import init_args

    rclpy.init(args=init_args(args))
    made = []
    try:
        facts = _factories()
        made = [facts[n]() for n in nodes]
        ex = MultiThreadedExecutor(num_threads=max(4, len(made) + 1))
        for n in made:
            ex.add_node(n)
        ex.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        for n in made:
            close = getattr(n, "close", None)
            if close:
                close()
            n.destroy_node()
        rclpy.try_shutdown()
    return 0


def main(argv=None):
    a, extra = parse(argv)
    args = ros_args(a.params, extra)
    if a.processes:
        return run_processes(a.nodes, args)
    return run_in_process(a.nodes, args)


if __name__ == "__main__":
    from orthocal_ros import ros_env
    ros_env.apply()
    raise SystemExit(main())
