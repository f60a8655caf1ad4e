"""The calibrator's parameters in one place: their specs, the run settings they make, their
checks and the paths they resolve to inside the data root (ROS-free; nodes/calibrator
declares them, services.py decides with them)."""
import re
from dataclasses import fields
from pathlib import Path

from .. import files
from ..errors import InvalidInputError, OrthocalError
from ..noise import configurations
from ..parameters import (Spec, chain_list, check_values, choice, flag, integer, non_empty, real,
                          text)
from ..records import history, results
from ..estimate.identifiability import MIN_SAMPLES_ONLINE, min_samples_online
from ..model.geometry import MECHANISM_PARAM
from ..samples.settings import check_settings, RunSettings

TRAJECTORY_TOPIC = "joint_trajectory_controller/joint_trajectory"
TRAJECTORY_ACTION = "joint_trajectory_controller/follow_joint_trajectory"
# joint_names' default is the mechanism's joints (nodes/common.declare_for_mechanism); the
# default mechanism's here
JOINT_NAMES = tuple(configurations.nominal().chain_names)
ALL_CHAINS = (0, 1, 2)                 # every mechanism has three chains
RUN_MODES = ("planned", "adaptive", "monitor", "watch")


def _probability(name, v):
    ok = isinstance(v, float) and 0.0 < v < 1.0
    return None if ok else f"{name} must be a probability in (0, 1), not {v!r}"


RUN_MODE_PARAMS = {
    "run_mode": choice("planned", "what calibrate starts: planned (the planner's poses), "
                                  "adaptive (next best pose until target_accuracy), monitor "
                                  "(drift monitoring of the model in use at commanded poses) "
                                  "or watch (the same, passively, at the poses where someone "
                                  "else stops the robot)", RUN_MODES),
    "target_accuracy": real(2.0e-4, "adaptive: stop once the predicted 95 % bound of the "
                                    "workspace RMS positioning error is at most this [m]",
                            low=0, open_low=True),
    "max_poses": integer(40, "adaptive: at most this many samples (then WARN: target not "
                             "reached)", low=MIN_SAMPLES_ONLINE),
    "monitor_window": integer(10, "monitor, watch: samples per chi-square test window", low=1),
    "monitor_alpha": Spec(1.0e-4, "monitor, watch: false-alarm probability per window",
                          _probability, (0.0, 1.0)),
    "monitor_poses": integer(0, "monitor: poses visited, watch: samples taken, before the "
                                "session ends (0: until cancel)", low=0),
    "monitor_seed": integer(0, "monitor: seed of the visited workspace poses", low=0),
    "watch_move_threshold": real(1.0e-3, "watch: a new sample only once some joint moved more "
                                         "than this from the last sample's [m; rad]",
                                 low=0, open_low=True),
}


RUN_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9._-]{0,99}")


def _plain_name(name, v):
    """A run name becomes a folder and a file name: letters, digits, '.', '_', '-' only, not
    starting with '.' or '-' (no hidden files, no option-like names), at most 100 characters."""
    if v and not RUN_NAME.fullmatch(v):
        return (f"{name} must be letters, digits, '.', '_' or '-' (not first: '.', '-'), at most "
                f"100 characters, not {v!r}")
    return None


def frame_name(name, v):
    """A tf2 frame id: no leading '/' (tf2 refuses it); a cell's prefix is allowed, REP 105
    style, `cell1/base` (two cells' frames on one /tf_static must differ), no empty part."""
    return None if v and all(p.strip() == p and p for p in v.split("/")) else (
        f"{name} must be a tf frame name (no leading '/', no empty part; a cell's prefix "
        f"as in cell1/base), not {v!r}")


def _names(default, description, count):
    def check(name, v):
        x = None if isinstance(v, str) else list(v) if hasattr(v, "__iter__") else None
        ok = (x is not None and len(x) == count and all(isinstance(e, str) and e for e in x)
              and len(set(x)) == count)
        return None if ok else f"{name} must be {count} distinct joint names, not {v!r}"
    return Spec([str(n) for n in default], description, check)


def model_file_check(name, v, mechanism=configurations.DEFAULT_MECHANISM):
    """A result YAML of `mechanism` the model in use can be built from (checked when set),
    or ""."""
    if not isinstance(v, str):
        return f"{name} must be a path, not {v!r}"
    if v:
        try:
            results.model_from_result(v, configurations.nominal(mechanism), mechanism)
        except OrthocalError as err:
            return f"{name}: {err}"
    return None


def _path(name, v):
    """A path parameter's type; where it points is checked against the data root
    (check_params: files.inside) before the file system is asked anything about it."""
    return None if isinstance(v, str) else f"{name} must be a path, not {v!r}"


S = RunSettings                   # the run settings' defaults are RunSettings' own
PARAMS = {
    "mechanism": MECHANISM_PARAM,
    "configuration": choice(S.configuration, "measurement configuration (1 or 2): a-priori "
                                             "model and scaling", (1, 2)),
    "chains": chain_list(S.chains, "chains to identify (0, 1, 2: the mechanism's joints in "
                                   "order, the Orthoglide's x_axis, y_axis, z_axis)"),
    "samples_per_pose": integer(S.samples_per_pose, "board_pose samples averaged per pose",
                                low=1),
    "settle_time": real(S.settle_time, "joints within settle_tolerance of the command for "
                                       "this long [s]", low=0),
    "settle_tolerance": real(S.settle_tolerance, "settle tolerance per joint [m; rad]", low=0,
                             open_low=True),
    "weighted_identification": flag(S.weighted_identification, "identify by generalized "
                                    "least squares with each sample's camera covariance "
                                    "(board_pose) and encoder_sigma"),
    "encoder_sigma": real(S.encoder_sigma, "encoder noise of one reading, 1 sigma [m; rad], in "
                                           "the weights of weighted_identification", low=0),
    "move_timeout": real(15.0, "a pose not settled after this long is skipped [s]", low=0,
                         open_low=True),
    "topic_timeout": real(3.0, "no joint_states/board_pose for this long ends the run [s]",
                          low=0, open_low=True),
    "data_root": text("", "folder every file path parameter (bag_dir, output_dir, "
                          "noise_model_file, model_file) must resolve inside; relative paths "
                          "are relative to it; empty: the working directory at start",
                      read_only=True),
    "bag_dir": text("bags", "folder of the run bags (inside data_root)", non_empty),
    "output_dir": text("results", "folder of the result YAML files (inside data_root)",
                       non_empty),
    "run_name": text("", "name of the next run (bag folder and result file); empty: a "
                         "timestamp", _plain_name),
    "follow_targets": flag(False, "follow received `target` messages instead of publishing "
                                  "them"),
    "tick_hz": real(50.0, "rate at which the run checks its streams [Hz]", low=0,
                    open_low=True),
    "qualify_count": integer(8, "qualify_noise: static poses spread over the workspace (>= 3)",
                             low=3),
    "qualify_samples": integer(20, "qualify_noise: board_pose measurements per static pose "
                                   "(>= 5)", low=5),
    "noise_model_file": text("", "qualify_noise output YAML (inside data_root; replaces only "
                                 "an orthocal noise model); empty: output_dir/noise_model.yaml",
                             _path),
    "record_images": flag(True, "record image_raw, camera_info, camera_status (vision-mode "
                                "camera) in the run bag when they are published"),
    "base_frame": text("base", "frame of target, planned_poses and the trajectory's poses",
                       frame_name),
    "camera_frame": text("camera", "frame board_pose must be in (others are refused)",
                         frame_name),
    "joint_names": _names(JOINT_NAMES, "the controller's joints, in chain order (default: the "
                                       "mechanism's)", len(JOINT_NAMES)),
    "trajectory_topic": text(TRAJECTORY_TOPIC, "JointTrajectory command topic (relative to the "
                                               "namespace), as joint_trajectory_controller "
                                               "takes it", non_empty, read_only=True),
    "command_interface": choice("topic", "how each pose is commanded: topic (JointTrajectory on "
                                         "trajectory_topic; the settle test alone decides) or "
                                         "action (a FollowJointTrajectory goal on "
                                         "trajectory_action: its result and the settle test)",
                                ("topic", "action"), read_only=True),
    "trajectory_action": text(TRAJECTORY_ACTION, "FollowJointTrajectory action (relative to "
                                                 "the namespace), as joint_trajectory_"
                                                 "controller serves it", non_empty,
                              read_only=True),
    "goal_tolerance": real(1e-4, "action: each joint's goal position tolerance [m; rad] "
                                 "(0: the controller's default)", low=0),
    "path_tolerance": real(0.0, "action: each joint's path position tolerance [m; rad] "
                                "(0: the controller's default)", low=0),
    "goal_time_tolerance": real(1.0, "action: time after the trajectory's end the joints may "
                                     "take to be within goal_tolerance [s] (0: the "
                                     "controller waits on)", low=0),
    "move_duration": real(1.0, "time_from_start of each commanded pose [s] (the controller's "
                               "minimum move time)", low=0, open_low=True),
    "model_file": text("", "the model in use: a calibration result YAML (orthocal.calibration"
                           "/1, inside data_root); history:last: robot_id's last done "
                           "calibration in data_root/orthocal.db; empty: the a-priori model",
                       _path),
    "robot_id": text("robot", "the robot calibrated: each calibration, validation and "
                              "monitoring result gets a row in data_root/orthocal.db under "
                              "this name; empty: no history", _plain_name, read_only=True),
    "validate_count": integer(10, "validate: held-out poses visited", low=2),
    "validate_seed": integer(0, "validate: seed of the held-out pose draw", low=0),
}
PARAMS.update(RUN_MODE_PARAMS)             # run_mode and the adaptive / monitor settings
SETTING_NAMES = tuple(f.name for f in fields(RunSettings))
RUN_FIXED = set(SETTING_NAMES) | {"follow_targets", "model_file", "base_frame", "camera_frame",
                                  "joint_names"} | set(RUN_MODE_PARAMS)
QUALIFY_FIXED = {"configuration", "qualify_count", "qualify_samples", "noise_model_file",
                 "model_file"}
VALIDATE_MIN_DISTANCE = 0.02      # m: a held-out pose is at least this far from every planned one


# the parameters whose change re-checks a file (model_file loads, the noise model's target)
MODEL_CHECKED = {"model_file", "configuration", "data_root"}
NOISE_CHECKED = {"noise_model_file", "output_dir", "data_root"}


def settings_from(p):
    """The run settings (samples.settings.RunSettings) of parameters p."""
    return RunSettings(**{k: p[k] for k in SETTING_NAMES})


def resolve_paths(p, model=True):
    """The path parameters resolved inside the data root (files.inside): {bag_dir, output_dir,
    noise_model_file (its default: output_dir/noise_model.yaml), model_file (None: a-priori)}.
    Raises InvalidInputError with the one refusal text for a path outside. model_file
    history:last is looked up in the robot's history (history.last_result_path) only with
    `model` (else None: whoever does not load the model does not depend on the database)."""
    root = files.data_root(p.get("data_root", ""))
    out = {}
    for name in ("bag_dir", "output_dir", "noise_model_file", "model_file"):
        value = p[name]
        if value == history.LAST and name == "model_file":
            value = model and history.last_result_path(root.real, p.get("robot_id", ""),
                                                       p["mechanism"])
        if not value:
            out[name] = None
            continue
        out[name], why = files.inside(root, name, value)
        if why:
            raise InvalidInputError(why)
    if out["noise_model_file"] is None and out["output_dir"] is not None:
        out["noise_model_file"] = out["output_dir"] / "noise_model.yaml"
    return out


def check_params(p, changed=None):
    """None, or why parameters p cannot work. `changed` (names) limits the file checks (the
    model file loads, the noise model's target is not a foreign file) to the changes that
    touch them; None: everything (at start)."""
    why = check_values(PARAMS, p)
    if why:
        return why
    model = changed is None or bool(set(changed) & MODEL_CHECKED)
    try:
        paths = resolve_paths(p, model)
    except OrthocalError as err:
        return str(err)
    if model:
        why = model_file_check("model_file", str(paths["model_file"] or ""), p["mechanism"])
        if why:
            return why
    if changed is None or set(changed) & NOISE_CHECKED:
        why = files.overwrite_refusal(paths["noise_model_file"], files.NOISE_MODEL_MARKER)
        if why:
            return f"noise_model_file: {why}"
    why = unwritable(p, paths, changed)
    if why:
        return why
    try:
        check_settings(settings_from(p))
    except (OrthocalError, TypeError, ValueError) as err:
        return str(err)
    need = min_samples_online(configurations.nominal(p["mechanism"]).n_params)
    if p["max_poses"] < need:
        return (f"max_poses must be at least {need} for the mechanism {p['mechanism']} (its "
                f"parameters per chain plus one redundant pose), not {p['max_poses']}")
    return None


# what the calibrator writes into (the history database only with a robot_id): checked at
# start and when one of WRITE_CHECKED changes, so a read-only folder is said then, not at
# the end of a run; model_file and the planner's inputs may be in read-only folders
WRITE_CHECKED = {"bag_dir", "output_dir", "noise_model_file", "data_root", "robot_id"}


def unwritable(p, paths, changed=None):
    """Why the calibrator could not write where parameters p say (files.write_refusal: the
    parameter and the folder named), or None."""
    if changed is not None and not set(changed) & WRITE_CHECKED:
        return None
    targets = [("bag_dir", paths["bag_dir"], True), ("output_dir", paths["output_dir"], True),
               ("noise_model_file", paths["noise_model_file"], False)]
    if p.get("robot_id"):
        targets.append(("data_root", files.data_root(p.get("data_root", "")).real, True))
    for name, path, folder in targets:
        why = path is not None and files.write_refusal(path, name, folder)
        if why:
            return why + (" (the history database orthocal.db; robot_id:='' turns it off)"
                          if name == "data_root" else "")
    return None


def model_label(p, path):
    """What names the model in use in statuses and results: model_file as set, or the file
    history:last resolved to (`path`)."""
    return str(path) if p["model_file"] == history.LAST else p["model_file"]


def run_mode_refusal(p, model_label):
    """None, or why `calibrate` cannot start the parameters' run mode."""
    mode = p["run_mode"]
    if mode == "planned" or p["follow_targets"]:
        return None
    if tuple(sorted(p["chains"])) != ALL_CHAINS:
        return (f"run_mode {mode} predicts the positioning accuracy of the whole robot: set "
                f"chains:=[0, 1, 2] (not {list(p['chains'])})")
    if mode in ("monitor", "watch") and not model_label:
        return (f"run_mode {mode} checks a calibrated model: set model_file to a calibration "
                "result (the a-priori model is known to be off by millimetres)")
    return None


def unique_name(paths, name, suffix=""):
    """The next run's name: `name` + suffix, made unique in the (resolved) folders."""
    return unique_run_name(paths["bag_dir"], paths["output_dir"], name + suffix)


def unique_run_name(bag_dir, output_dir, name):
    """`name`, or name_1, name_2, ... : the first with neither a bag folder nor a result file."""
    bag_path, k = Path(bag_dir) / name, 1
    while bag_path.exists() or (Path(output_dir) / f"{bag_path.name}.yaml").exists():
        bag_path = Path(bag_dir) / f"{name}_{k}"
        k += 1
    return bag_path.name


def frame_refusal(topic, frame_id, param, p):
    """None if `frame_id` is the frame parameter `param` names, else what to set."""
    if frame_id == p[param]:
        return None
    return (f"{topic} is in frame {frame_id!r} but the calibrator's {param} is {p[param]!r}; "
            f"set {param}:={frame_id} if that frame is meant")
