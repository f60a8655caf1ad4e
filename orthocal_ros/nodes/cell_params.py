"""A suite's parameters file for one cell of several on one network (ROS-free: bringup's).

Two cells in one domain need two namespaces (/cell1, /cell2: every topic and service apart)
and two sets of frame names: /tf_static is global, so two calibrators publishing base ->
camera both in frames `base` and `camera` leave tf one of the two. The frames take the cell's
namespace as a prefix, REP 105 style (`cell1/base`, `cell1/camera`; /plant/cell_7 gives
`plant/cell_7/base`): the same names in every message the cell stamps, so each cell's tree is
whole and the two never meet.

A parameters file names its nodes by full name (`/orthocal/calibrator`): in /cell1 those
sections would silently not apply. `cell_params` rewrites them for the cell's namespace and
sets each framing node's base_frame / camera_frame to the cell's (unless the file names a
frame of its own): `orthocal bringup --namespace cell1` starts from it, and `--write-params
FILE` writes it for `ros2 launch orthocal_ros orthocal.launch.xml namespace:=cell1
params_file:=FILE`.
"""
import yaml

from ..errors import InvalidInputError

DEFAULT_NAMESPACE = "/orthocal"      # nodes/common.NAMESPACE (common imports rclpy)
DEFAULT_FRAMES = {"base_frame": "base", "camera_frame": "camera"}
# the nodes that name frames, and which; board_detector stamps its poses with the image's own
FRAMED = {"encoder_sim": ("base_frame",), "camera_sim": ("base_frame", "camera_frame"),
          "planner": ("base_frame",), "calibrator": ("base_frame", "camera_frame"),
          "visualizer": ("base_frame",)}


def load_sections(params):
    """The `node: {ros__parameters: ...}` mapping of parameters file `params` (None: {})."""
    if params is None:
        return {}
    try:
        with open(params) as f:
            doc = yaml.safe_load(f) or {}
    except yaml.YAMLError as err:
        raise InvalidInputError(f"--params {params}: not YAML ({type(err).__name__})") from None
    if not isinstance(doc, dict):
        raise InvalidInputError(f"--params {params}: not a node: ros__parameters mapping")
    return doc


def camera_mode(params):
    """camera_sim's `mode` in a parameters file (default model)."""
    for key, val in load_sections(params).items():
        if str(key).strip("/").split("/")[-1] == "camera_sim" and isinstance(val, dict):
            return (val.get("ros__parameters") or {}).get("mode", "model")
    return "model"


def cell_frames(namespace):
    """{base_frame, camera_frame} of the cell in `namespace` ('/cell1' -> 'cell1/base')."""
    prefix = namespace.strip("/")
    return {k: f"{prefix}/{v}" for k, v in DEFAULT_FRAMES.items()}


def cell_params(params, namespace, nodes=tuple(FRAMED)):
    """The parameters document (dict) of the suite in `namespace` ('/cell1'): `params`' sections
    of the default namespace moved into it (others, wildcards `/**` too, kept as they are),
    and every framing node of `nodes` given the cell's frames where the file left the
    default (a frame the file names otherwise is the user's: kept)."""
    doc = load_sections(params)
    out = {}
    for key, val in doc.items():
        k = "/" + str(key).strip("/")
        ns, _, node = k.rpartition("/")
        out[f"{namespace}/{node}" if ns == DEFAULT_NAMESPACE else key] = val
    frames = cell_frames(namespace)
    for node in nodes:
        if node not in FRAMED:
            continue
        section = out.setdefault(f"{namespace}/{node}", {})
        if not isinstance(section, dict):
            raise InvalidInputError(f"--params {params}: section {node} is not a mapping")
        values = section.setdefault("ros__parameters", {}) or {}
        section["ros__parameters"] = values
        for name in FRAMED[node]:
            if values.get(name, DEFAULT_FRAMES[name]) == DEFAULT_FRAMES[name]:
                values[name] = frames[name]
    return out


def write_cell_params(path, params, namespace, nodes=tuple(FRAMED)):
    """cell_params written to `path` (a YAML file ROS reads with --params-file); `path`."""
    with open(path, "w") as f:
        f.write(f"# {params or 'no parameters file'}, for the cell in namespace {namespace} "
                "(orthocal bringup --namespace: nodes/cell_params.py)\n")
        yaml.safe_dump(cell_params(params, namespace, nodes), f, sort_keys=False)
    return path
