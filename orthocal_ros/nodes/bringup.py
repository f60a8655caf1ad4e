"""bringup: every orthocal node at once, one process each (as a launch file would start them).

    orthocal bringup [--params FILE] [--mechanism NAME] [--nodes a,b,...] [--single-process]
                     [--respawn-delay S] [--max-restarts N] [--restart-window S]
                     [--namespace NS [--write-params OUT]] [--ros-args ...]

Default: one child process per node, running the node's own main() (as `ros2 run` does) with
`--ros-args --params-file FILE ...`, so the planner's DETMAX and the calibrator's
identification never hold the simulators' interpreter lock. A child whose callback meets the
context already shut down by the stop signal (a publish racing the shutdown) counts as
stopped, not failed. On SIGINT, SIGTERM or SIGHUP the children are stopped one at a time, last
started first: each gets SIGTERM (rclpy shuts a node down on it as on Ctrl-C; a child still
importing just exits quietly) and has exited before the next one gets its own: stopped all
at once, a child deleting its DDS participant while a sibling's went away could hang in Fast
DDS for good (docs/faults.md, "Stopping the suite"). Each child has its own process group,
so a terminal's Ctrl-C reaches it only through bringup, and it gets SIGTERM if bringup itself
dies. bringup waits for them and exits 0.

A child that exits on its own is named on stderr with its exit code and restarted with the
same arguments after --respawn-delay s (launch's respawn / respawn_delay); the other nodes
keep running and keep their state (a calibrator's run sees the gap: topic_timeout ends it
with ERROR and the reason, or it goes on with the restarted node's data). After
--max-restarts restarts of one node within --restart-window s, or when a child exits with
status 2 (its parameters are bad: a restart cannot help), bringup gives up: it names the node,
stops the others and exits non-zero. --max-restarts 0: the first death stops the suite.

--single-process: all nodes on one MultiThreadedExecutor in this process (fewer processes and
less memory; every node's callbacks share one interpreter lock, so a long plan_poses or
identification delays the streams: see --help and docs/benchmarks.md for its measured limits).

Parameters from FILE in the standard `ros__parameters` layout (default: config/orthocal.yaml
of the source tree, when present). board_detector is started (by default) when FILE puts
camera_sim in vision mode; with it, the calibrator records its decimated `image_recorded` in
place of the full-rate image_raw (a remapping). visualizer (the live markers) is started by
default; leave it out with --nodes, or set its `markers` parameter false.

--namespace NS: the suite as one cell of several on a network, every node in NS (default
/orthocal) and every frame prefixed with it (cell1/base, cell1/camera), FILE's sections
rewritten for it (cell_params.py); --write-params OUT writes that file and exits (for
`ros2 launch ... namespace:=NS params_file:=OUT`).
"""
import argparse
import ctypes
import faulthandler
import importlib
import os
import signal
import subprocess
import sys
import tempfile
import time


from .. import files, ros_env
from ..errors import OrthocalError
from ..model import load_mechanism
from ..paths import default_params_file
from ..records.run_topics import namespace_arg
from .cell_params import camera_mode, write_cell_params
from .restart_policy import MAX_RESTARTS, RESPAWN_DELAY_S, RESTART_WINDOW_S, RestartPolicy

NODES = ("encoder_sim", "camera_sim", "board_detector", "planner", "calibrator", "visualizer")
DEFAULT_PARAMS = default_params_file()
RECORD_DECIMATED = ["-r", "calibrator:image_raw:=image_recorded"]
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
STOP_NUDGE_S = 5.0          # a child still running this long after SIGTERM gets another
STOP_GRACE_S = 10.0         # a child still running this long after SIGTERM is killed
PR_SET_PDEATHSIG = 1


def _factories():
    from .board_detector import BoardDetectorNode  # rclpy: never in the supervisor
    from .calibrator import Calibrator  # rclpy: never in the supervisor
    from .camera_sim import CameraSimNode  # rclpy: never in the supervisor
    from .encoder_sim import EncoderSim  # rclpy: never in the supervisor
    from .planner import Planner  # rclpy: never in the supervisor
    from .visualizer import Visualizer  # rclpy: never in the supervisor
    return {"encoder_sim": EncoderSim, "camera_sim": CameraSimNode, "planner": Planner,
            "calibrator": Calibrator, "board_detector": BoardDetectorNode,
            "visualizer": Visualizer}


def parse(argv):
    argv = list(sys.argv[1:] if argv is None else argv)
    ros = []
    if "--ros-args" in argv:
        i = argv.index("--ros-args")
        argv, ros = argv[:i], argv[i:]
    ap = argparse.ArgumentParser(prog="orthocal bringup", description=__doc__.splitlines()[0])
    ap.add_argument("--params", help="parameters YAML (ros__parameters layout)")
    ap.add_argument("--mechanism", help="every node's `mechanism` parameter (orthoglide, delta, "
                                        "linear_delta or a mechanism file), over --params")
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument("--single-process", action="store_true",
                      help="all nodes in this process on one MultiThreadedExecutor. They share "
                           "one interpreter lock: measured on 2 cores, joint_states fell to "
                           "45-95 Hz of 100 while planning (median 83) and to 73-85 Hz during "
                           "runs, and a long plan took up to 2x longer (docs/benchmarks.md, Speed)")
    mode.add_argument("--processes", action="store_true",
                      help="one process per node (the default; kept for older scripts)")
    ap.add_argument("--nodes", help="comma-separated subset of " + ", ".join(NODES)
                    + " (default: all; board_detector when camera_sim is in vision mode)")
    ap.add_argument("--respawn-delay", type=_non_negative, default=RESPAWN_DELAY_S, metavar="S",
                    help="a node that exits is restarted after S seconds (default %(default)g)")
    ap.add_argument("--max-restarts", type=_count, default=MAX_RESTARTS, metavar="N",
                    help="restarts of one node within --restart-window before bringup gives "
                         "up and stops everything (default %(default)d; 0: never restart)")
    ap.add_argument("--restart-window", type=_non_negative, default=RESTART_WINDOW_S,
                    metavar="S", help="window of --max-restarts [s] (default %(default)g)")
    ap.add_argument("--namespace", type=_namespace, metavar="NS",
                    help="run the suite as the cell in namespace NS (frames NS/base, NS/camera)")
    ap.add_argument("--write-params", metavar="OUT",
                    help="with --namespace: write the cell's parameters file to OUT and exit")
    a = ap.parse_args(argv)
    if a.write_params and not a.namespace:
        ap.error("--write-params needs --namespace")
    if a.params is None and DEFAULT_PARAMS.exists():
        a.params = str(DEFAULT_PARAMS)
    if a.params is not None:
        files.input_file(a.params, "--params")
    if a.mechanism:                   # else each node refuses it on its own line, after start-up
        load_mechanism(a.mechanism)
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
    if a.mechanism:
        ros = ros + ["-p", f"mechanism:={a.mechanism}"]
    return a, ros


def _non_negative(text):
    try:
        v = float(text)
    except ValueError:
        v = -1.0
    if not v >= 0 or v == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a number of seconds >= 0, not {text!r}")
    return v


def _namespace(text):
    try:
        return namespace_arg(text)
    except OrthocalError as err:
        raise argparse.ArgumentTypeError(str(err).removeprefix("--namespace ")) from None


def _count(text):
    if not text.isdigit():
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, not {text!r}")
    return int(text)


def ros_args(params, extra):
    out = ["--ros-args"] if (params or extra) else []
    if params:
        out += ["--params-file", str(params)]
    if extra:
        out += [x for x in extra if x != "--ros-args"]
    return out


def _child_setup():
    """In the child before exec: its own process group (signals come from bringup, once) and
    SIGTERM when bringup dies, so no node outlives it."""
    os.setpgid(0, 0)
    try:
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
    except (OSError, AttributeError):
        pass


def _exit_text(code):
    return f"signal {signal.Signals(-code).name}" if code < 0 else f"code {code}"


def _say(text):
    print(f"orthocal bringup: {text}", file=sys.stderr, flush=True)


def run_processes(nodes, args, policy=None):
    """One child per node, restarted by `policy` when it dies; returns 0 when stopped by a
    signal and every child stopped cleanly."""
    policy = policy or RestartPolicy()
    children = {}
    stop = {"signal": None}

    def on_signal(signum, frame):
        if stop["signal"] is None:
            stop["signal"] = signum
        else:                               # a second signal while stopping: no more grace
            for c in children.values():
                if c.poll() is None:
                    c.kill()

    def spawn(n):
        cmd = [sys.executable, "-m", "orthocal_ros.nodes.bringup",
               "--child", f"orthocal_ros.nodes.{n}", *args]
        children[n] = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, preexec_fn=_child_setup)

    old = {s: signal.signal(s, on_signal) for s in STOP_SIGNALS}
    died = []
    unclean = []
    due = {}                                # node -> monotonic time of its restart
    try:
        for n in nodes:
            if stop["signal"] is not None:
                break
            spawn(n)
        while stop["signal"] is None and not died:
            now = time.monotonic()
            for n, c in list(children.items()):
                if n in due or c.poll() is None:
                    continue
                why = policy.give_up(n, c.returncode, now)
                if why:
                    _say(f"node {n} exited with {_exit_text(c.returncode)}; {why}: giving up, "
                         "stopping the others")
                    died.append(n)
                    break
                due[n] = now + policy.delay
                _say(f"node {n} exited with {_exit_text(c.returncode)}; restarting it in "
                     f"{policy.delay:g} s")
            for n, t in list(due.items()):
                if not died and time.monotonic() >= t and stop["signal"] is None:
                    del due[n]
                    k = policy.restarted(n, time.monotonic())
                    spawn(n)
                    _say(f"node {n} restarted (pid {children[n].pid}; restart {k} of at most "
                         f"{policy.limit} within {policy.window:g} s)")
            if not died:
                time.sleep(0.1)
    finally:
        # one at a time, last started first (see the module docstring: Fast DDS)
        for n in reversed(list(children)):
            if not _stop_child(n, children[n]):
                unclean.append(n)
        for s, h in old.items():
            signal.signal(s, h)
    if died:
        return max(1, *(abs(children[n].returncode) for n in died))
    # a child still starting up (before rclpy took over the handler) dies of our SIGTERM
    clean = (0, -signal.SIGINT, -signal.SIGTERM)
    for n, c in children.items():
        if n in due:
            _say(f"node {n} was not running (awaiting its restart) when the suite stopped")
            unclean.append(n)
        elif n not in unclean and c.returncode not in clean:
            _say(f"node {n} stopped with {_exit_text(c.returncode)}")
            unclean.append(n)
    return 1 if unclean else 0


def _stop_child(n, c):
    """SIGTERM to child `n` and wait for it: another SIGTERM after STOP_NUDGE_S, its threads
    and SIGKILL after STOP_GRACE_S. False when it had to be killed."""
    if c.poll() is not None:
        return True
    t0 = time.monotonic()
    c.send_signal(signal.SIGTERM)
    # rclpy once left a planner (no timers) blocked in its executor's wait after SIGTERM,
    # its context shut down; a second signal may wake it (rclpy keeps its handler)
    if _exited(c, t0 + STOP_NUDGE_S):
        return True
    _say(f"node {n} still running {STOP_NUDGE_S:g} s after SIGTERM; sending another")
    c.send_signal(signal.SIGTERM)
    if _exited(c, t0 + STOP_GRACE_S):
        return True
    _say(f"node {n} still running {STOP_GRACE_S:g} s after SIGTERM; its threads, then SIGKILL:")
    c.send_signal(signal.SIGUSR1)
    _exited(c, time.monotonic() + 1.0)
    c.kill()
    c.wait()
    return False


def _exited(c, deadline):
    """True once child `c` has exited, False if it still runs at `deadline`."""
    try:
        c.wait(max(0.0, deadline - time.monotonic()))
    except subprocess.TimeoutExpired:
        return False
    return True


def run_child(module, args):
    """A node module's main(args) in a bringup child; a stop that races a callback is clean.

    rclpy's signal handler shuts the context down from another thread, so a timer callback
    (or a node still being built) can meet an invalid context and raise RCLError out of
    spin(); the node's main has already cleaned up by then."""
    from rclpy._rclpy_pybind11 import RCLError  # rclpy: in a child, which runs a node

    faulthandler.register(signal.SIGUSR1, all_threads=True)   # bringup asks before a kill

    main = importlib.import_module(module).main
    try:
        return main(args)
    except RCLError as err:
        if not _shut_down_under(err):
            raise
        return 0


def _shut_down_under(err):
    """True when an RCLError says the context was shut down under the call (nothing else
    shuts it down but a stop signal)."""
    text = str(err)
    return "context" in text and ("is invalid" in text or "is not valid" in text)


def run_in_process(nodes, args):
    import rclpy  # rclpy: never in the supervisor
    from rclpy._rclpy_pybind11 import RCLError  # rclpy: never in the supervisor
    from rclpy.executors import (  # rclpy: never in the supervisor
        ExternalShutdownException, MultiThreadedExecutor)

    from .common import (  # rclpy: never in the supervisor
        BAD_PARAMETERS, init_args, node_label, release, startup_error)

    rclpy.init(args=init_args(args))
    made, ex = [], None
    try:
        facts = _factories()
        for n in nodes:
            try:
                made.append(facts[n]())
            except Exception as err:
                mod = sys.modules[facts[n].__module__]
                line = startup_error(node_label(facts[n]), err, getattr(mod, "PARAMS", {}))
                if line is None:
                    raise
                print(line, file=sys.stderr, flush=True)
                return BAD_PARAMETERS
        ex = MultiThreadedExecutor(num_threads=max(4, len(made) + 1))
        for n in made:
            ex.add_node(n)
        ex.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RCLError as err:
        if not _shut_down_under(err):
            raise
    finally:
        release(ex, made)
        rclpy.try_shutdown()
    return 0


def main(argv=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["--child"]:
        return run_child(argv[1], argv[2:])
    try:
        a, extra = parse(argv)
    except OrthocalError as err:
        sys.exit(f"orthocal bringup: {err}")      # one line on stderr, exit 1
    if a.namespace is None:
        return _run(a, ros_args(a.params, extra))
    if a.write_params:
        write_cell_params(files.output_file(a.write_params, "--write-params"), a.params,
                          a.namespace, a.nodes)
        return 0
    with tempfile.TemporaryDirectory(prefix="orthocal_cell_") as d:   # read by each restart
        cell = write_cell_params(os.path.join(d, "params.yaml"), a.params, a.namespace, a.nodes)
        return _run(a, ros_args(cell, ["-r", f"__ns:={a.namespace}", *extra]))


def _run(a, args):
    if a.single_process:
        return run_in_process(a.nodes, args)
    return run_processes(a.nodes, args, RestartPolicy(a.respawn_delay, a.max_restarts,
                                                      a.restart_window))


if __name__ == "__main__":
    ros_env.apply()
    raise SystemExit(main())
