"""The `orthocal` command: one entry point that dispatches to the module that does the job.

    orthocal study [--quick] [--out DIR]       reproduce the paper's simulation study
    orthocal demo                              the whole simulated calibration over ROS 2
    orthocal run NODE [--ros-args ...]         what `ros2 run orthocal_ros NODE` does
    orthocal run NODE --help                   the node's parameters (or options), nothing started
    orthocal bringup [--params FILE]           every node, one process each (or --single-process)
    orthocal replay BAG [--rate R]             what `ros2 bag play BAG` does
    orthocal identify --bag BAG                re-identify a recorded run offline, no ROS graph
    orthocal validate --bag BAG                a validation run's positioning error, offline
    orthocal systematic --bag BAG --noise-model FILE   the camera's systematic error, into the model
    orthocal recover BAG [--out DIR]           rewrite a killed, cut or damaged bag
    orthocal history [--robot ID] [--plot rms --out F.png]   a robot's runs (data_root/orthocal.db)
    orthocal report RESULT_OR_BAG [--out DIR]  one HTML page (images embedded) and its PNGs

Each subcommand's module is imported only when used, so `orthocal study` never loads rclpy.
An error a command raises on purpose, or an OSError (a path that cannot be read or written),
is one line `orthocal COMMAND: ...` on stderr and exit 1, never a traceback.
"""
import importlib
import sys

from msg_bridge.errors import BridgeError

from . import files, ros_env
from .errors import OrthocalError
from .nodes import NODES

# subcommand -> (module, function, one-line help)
COMMANDS = {
    "study": ("orthocal_ros.study.cli", "main",
              "reproduce the paper's Table 1, Fig. 2-3, flatness"),
    "demo": ("orthocal_ros.demo", "main", "simulated calibration end to end over ROS 2"),
    "bringup": ("orthocal_ros.nodes.bringup", "main", "start all nodes, one process each"),
    "replay": ("orthocal_ros.nodes.bag_replay", "main", "republish a bag on its topics"),
    "identify": ("orthocal_ros.records.offline", "main", "re-identify from a bag, offline"),
    "validate": ("orthocal_ros.records.offline", "validate_main",
                 "positioning error from a bag, offline"),
    "systematic": ("orthocal_ros.records.systematic_bag", "main",
                   "the camera's systematic error from run bags, into the noise model"),
    "history": ("orthocal_ros.records.history_cli", "main",
                "a robot's calibrations, validations and drift alarms (orthocal.db)"),
    "recover": ("orthocal_ros.records.recover_progress", "main",
                "rewrite a killed, cut or damaged bag"),
    "report": ("orthocal_ros.records.report_html", "main",
               "an HTML report of a result, validation, monitoring report or bag"),
}


def _usage():
    lines = ["usage: orthocal COMMAND [ARGS]", "", "commands:"]
    lines += [f"  {name:<10} {help_}" for name, (_, _, help_) in COMMANDS.items()]
    lines += [f"  {'run':<10} run one node: {', '.join(NODES)}"]
    return "\n".join(lines)


def node_help(name):
    """`orthocal run NAME --help`: the node's first doc line and its parameters with their
    defaults and descriptions; a node with options of its own (bag_replay, bringup) prints
    its argparse help. Imports the node's module (and rclpy) but starts nothing."""
    module = importlib.import_module(f"orthocal_ros.nodes.{name}")
    params = getattr(module, "PARAMS", None)
    if params is None:
        try:
            return int(module.main(["--help"]) or 0)
        except SystemExit as stop:                 # argparse's --help exits 0
            return int(stop.code or 0)
    print(f"usage: orthocal run {name} [--ros-args -p NAME:=VALUE ...]\n")
    print((module.__doc__ or name).strip().splitlines()[0])
    print("\nparameters:")
    for key, spec in params.items():
        print(f"  {key} (default {spec.default!r}): {spec.description}")
    return 0


def one_line(err):
    """An error as one line: an OSError as `path: reason`, any other as its text."""
    if isinstance(err, OSError) and err.filename is not None and err.strerror:
        names = " -> ".join(str(f) for f in (err.filename, err.filename2) if f is not None)
        return f"{names}: {err.strerror}"
    return " ".join(str(err).split()) or type(err).__name__


def main(argv=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage())
        return 0
    cmd, rest = argv[0], argv[1:]
    name = cmd                                    # errors say `orthocal NAME: ...`
    if cmd == "run":
        if not rest or rest[0] not in NODES:
            print(f"orthocal run: name a node: {', '.join(NODES)}", file=sys.stderr)
            return 2
        if rest[1:] in (["-h"], ["--help"]):
            return node_help(rest[0])
        name, module, func, rest = rest[0], f"orthocal_ros.nodes.{rest[0]}", "main", rest[1:]
    elif cmd in COMMANDS:
        module, func, _ = COMMANDS[cmd]
    else:
        print(f"orthocal: unknown command {cmd!r}\n\n{_usage()}", file=sys.stderr)
        return 2
    try:
        if cmd in ("run", "bringup", "replay"):
            files.ros_arg_files(rest)
        if cmd in ("demo", "run", "bringup", "replay"):
            ros_env.apply()
        result = getattr(importlib.import_module(module), func)(rest)
    except (OSError, OrthocalError, BridgeError) as err:
        print(f"orthocal {name}: {one_line(err)}", file=sys.stderr)
        return 1
    return int(result or 0)


if __name__ == "__main__":
    sys.exit(main())
