"""Geometry as data: mechanism files (YAML) and `load_mechanism(NAME_OR_FILE)`.

A mechanism file holds (SI: m, joint limits of revolute joints in deg):

  family      orthoglide (linear actuators with fixed-length legs: the Orthoglide, and the
              linear Delta with parallel actuators, model/orthoglide.py) or delta (the rotary
              Delta, model/delta.py)
  joints      names (three), and limits: actuator_range (m for linear actuators, deg for
              revolute ones; null: none), the parallelograms' passive-joint limits
              (orthoglide: max_leg_angle_deg; delta: max_skew_deg, elbow_range_deg)
  geometry    the nominal geometry, base frame (the family's `from_geometry` keys for lengths,
              points and directions)
  workspace   box: [low, high] (the prototype's workspace cube), home: [x, y, z]
  camera      centre: [x, y, z], look_at: [x, y, z] (default: the box's centre)

The shipped files (orthocal_ros/data/mechanisms/NAME.yaml) are named orthoglide (the default),
delta and linear_delta; each cites where its nominal geometry comes from. A file with a missing
field or a non-physical value (a non-positive length, an empty box, an unreachable home, a
workspace box that reaches a singularity) is refused here, before anything runs, with one line
naming the field (InvalidInputError).
"""
from pathlib import Path

import numpy as np
import yaml

from ..errors import DegenerateParameterizationError, InvalidInputError
from ..parameters import text
from .delta import Delta
from .orthoglide import Orthoglide
from .hexapod import Hexapod
from .workspace import box_poses, transmission

MECHANISM_DIR = Path(__file__).resolve().parents[1] / "data" / "mechanisms"
SHIPPED = ("orthoglide", "delta", "linear_delta", "hexapod")
DEFAULT = "orthoglide"
MIN_SERIAL_MARGIN = 0.05        # leg_cosines anywhere in the box
MIN_PARALLEL_RATIO = 0.02       # smallest singular value of dq/dX in the box / at home
BOX_POINTS = 9                  # per axis, the grid the box is checked on (729 points)
CLASSES = {"orthoglide": Orthoglide, "delta": Delta, "hexapod": Hexapod}
# the fewest parameters a chain of any family has (6: the Orthoglide's, the linear Delta's):
# the static bound of the pose-count parameters; a mechanism's own is checked when it is known
FEWEST_PARAMS = min(cls.n_params for cls in CLASSES.values())
# per family: required geometry fields, those that are lengths (> 0), and the limits read
FAMILIES = {
    "orthoglide": (("leg_length",), ("leg_length",), ("actuator_range", "max_leg_angle_deg")),
    "delta": (("arm_length", "forearm_length", "base_radius", "platform_radius",
               "actuator_height"), ("arm_length", "forearm_length", "base_radius"),
              ("actuator_range", "max_skew_deg", "elbow_range_deg")),
    "hexapod": (("base_joints", "platform_joints", "home_height"), ("home_height",),
                ("actuator_range", "max_joint_angle_deg")),
}


def load_mechanism(name_or_file=DEFAULT):
    """The nominal mechanism of a shipped name (orthoglide, delta, linear_delta) or a file."""
    name = str(name_or_file)
    path = MECHANISM_DIR / f"{name}.yaml" if name in SHIPPED else Path(name)
    if not path.is_file():
        raise InvalidInputError(f"mechanism {name!r}: neither a shipped name "
                                f"({', '.join(SHIPPED)}) nor a file")
    try:
        doc = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise InvalidInputError(f"mechanism file {path}: not YAML ({exc.__class__.__name__})") \
            from exc
    return mechanism_from_dict(doc, str(path))


def _get(doc, dotted, source):
    node = doc
    for key in dotted.split("."):
        if not isinstance(node, dict) or key not in node:
            raise InvalidInputError(f"mechanism file {source}: missing field '{dotted}'")
        node = node[key]
    return node


def _vector(doc, dotted, source, n, default=None):
    try:
        value = _get(doc, dotted, source)
    except InvalidInputError:
        if default is None:
            raise
        return np.asarray(default, float)
    try:
        a = np.asarray(value, float)
    except (TypeError, ValueError):
        a = None
    if a is None or a.shape != (n,) or not np.all(np.isfinite(a)):
        raise InvalidInputError(f"mechanism file {source}: field '{dotted}' must be {n} finite "
                                f"numbers (got {value!r})")
    return a


def mechanism_from_dict(doc, source="<dict>"):
    """A nominal mechanism from a mechanism file's content; InvalidInputError naming the field."""
    if not isinstance(doc, dict):
        raise InvalidInputError(f"mechanism file {source}: not a mapping of fields")
    family = _get(doc, "family", source)
    if family not in FAMILIES:
        raise InvalidInputError(f"mechanism file {source}: field 'family' must be one of "
                                f"{sorted(FAMILIES)} (got {family!r})")
    required, lengths, limit_keys = FAMILIES[family]
    geometry = dict(_get(doc, "geometry", source))
    for key in required:
        _get(doc, f"geometry.{key}", source)
    for key in lengths:
        value = np.asarray(geometry[key], float)
        if not np.all(np.isfinite(value)) or np.any(value <= 0):
            raise InvalidInputError(f"mechanism file {source}: field 'geometry.{key}' must be a "
                                    f"positive length (got {geometry[key]!r})")
    box = _vector(doc, "workspace.box", source, 2)
    if not box[0] < box[1]:
        raise InvalidInputError(f"mechanism file {source}: field 'workspace.box' must be "
                                f"[low, high] with low < high (got {box.tolist()})")
    cls = CLASSES[family]
    home = _vector(doc, "workspace.home", source, int(getattr(cls, "measurement_dim", 3)))
    centre = _vector(doc, "camera.centre", source, 3)
    look = _vector(doc, "camera.look_at", source, 3, np.full(3, 0.5 * (box[0] + box[1])))
    names, n = _get(doc, "joints.names", source), len(cls.chain_names)   # the family's chains
    if not (isinstance(names, list) and len(names) == n and len(set(map(str, names))) == n):
        raise InvalidInputError(f"mechanism file {source}: field 'joints.names' must be {n} "
                                f"distinct joint names (got {names!r})")
    limits = _limits(_get(doc, "joints", source), family, limit_keys, source)
    geometry.update(camera_centre=centre, look_at=look, home=home,
                    workspace_box=(float(box[0]), float(box[1])),
                    joint_names=tuple(str(n) for n in names), **limits)
    try:
        model = cls.from_geometry(geometry)
    except DegenerateParameterizationError as exc:
        raise InvalidInputError(f"mechanism file {source}: field 'camera': {exc}") from exc
    except (KeyError, TypeError, ValueError) as exc:
        raise InvalidInputError(f"mechanism file {source}: field 'geometry': {exc}") from exc
    _check_workspace(model, source)
    return model


def _limits(joints, family, keys, source):
    """The joint limits of the file, as from_geometry takes them."""
    out = {}
    rng = joints.get("actuator_range")
    if rng is not None:
        a = np.asarray(rng, float)
        if a.shape != (2,) or not np.all(np.isfinite(a)) or not a[0] < a[1]:
            raise InvalidInputError(f"mechanism file {source}: field 'joints.actuator_range' "
                                    f"must be [min, max] with min < max (got {rng!r})")
        out["actuator_range_deg" if family == "delta" else "actuator_range"] = a.tolist()
    for key in keys[1:]:
        value = joints.get(key)
        if value is None:
            continue
        a = np.asarray(value, float)
        if not np.all(np.isfinite(a)) or np.any(a <= 0) or np.any(a > 180):
            raise InvalidInputError(f"mechanism file {source}: field 'joints.{key}' must be "
                                    f"angles in (0, 180] deg (got {value!r})")
        out[key] = a.tolist() if a.ndim else float(a)
    return out


def _check_workspace(model, source):
    """Refuse an unreachable home and a workspace box that is unreachable or singular."""
    home = model.base_to_camera(model.home_base)
    with np.errstate(invalid="ignore", divide="ignore"):
        if not bool(model.reachable(home)):
            raise InvalidInputError(f"mechanism file {source}: field 'workspace.home' "
                                    f"{model.home_base.tolist()} is not reachable within the "
                                    "joint limits by this geometry")
        sv_home = float(transmission(model, home))
        pts = box_poses(model, BOX_POINTS)
        X = model.base_to_camera(pts)
        bad = ~model.reachable(X)
        if np.any(bad):
            raise InvalidInputError(
                f"mechanism file {source}: field 'workspace.box': the point "
                f"{np.round(pts[np.argmax(bad)], 4).tolist()} is not reachable within the joint "
                "limits; shrink the box or check the geometry")
        margin = np.min(model.leg_cosines(X), axis=-1)
        sv = transmission(model, X)
    if np.min(margin) < MIN_SERIAL_MARGIN:
        i = int(np.argmin(margin))
        raise InvalidInputError(
            f"mechanism file {source}: field 'workspace.box' reaches a serial singularity at "
            f"{np.round(pts[i], 4).tolist()} (margin {margin[i]:.3g} < {MIN_SERIAL_MARGIN})")
    if np.min(sv) < MIN_PARALLEL_RATIO * sv_home:
        i = int(np.argmin(sv))
        raise InvalidInputError(
            f"mechanism file {source}: field 'workspace.box' reaches a parallel singularity at "
            f"{np.round(pts[i], 4).tolist()} (smallest singular value of dq/dX {sv[i]:.3g}, "
            f"{sv[i] / sv_home:.3g} of home's < {MIN_PARALLEL_RATIO})")


def _mechanism_check(name, v):
    if not v:
        return f"{name} must be a shipped mechanism ({', '.join(SHIPPED)}) or a mechanism file"
    try:
        load_mechanism(v)
    except InvalidInputError as err:
        return f"{name}: {err}"
    return None


# Every node's `mechanism` parameter: read-only, since the joint names, frames, candidates and
# noise configurations of a running node follow it.
MECHANISM_PARAM = text(DEFAULT, "the mechanism: a shipped name (orthoglide, delta, "
                                "linear_delta) or a mechanism file (YAML, see the README); "
                                "joint names, frames, candidates and noise configurations "
                                "follow it", _mechanism_check, read_only=True)
