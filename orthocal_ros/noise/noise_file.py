"""A camera noise-model file (qualify.py's YAML) checked as a whole before it is used: every
field's type and range, so that reading one raises InvalidInputError with one line naming the
field, and nothing else (a noise_model_file is read inside the planner's callbacks). Version
1 files (frame camera only, no random_bound, no systematic part) read as before; the optional
`rotation` part (the board orientation's noise, 6-D mechanisms: pose_noise.py) is new in
version 2 files, which without it read as before."""
import numpy as np

from ..errors import InvalidInputError
from ..files import NOISE_MODEL_MARKER
from .measurement import FRAMES, RANDOM_BOUNDS
from .pose_noise import PerAxisRotationNoise, RotationNoiseModel

AXES = ("x", "y", "z")
READABLE_VERSIONS = (1, 2)
KINDS = ("per_axis_linear", "xy_depth_ratio")
ROTATION_KINDS = ("per_axis_linear", "xy_inplane_ratio")


def _number(path, field, v, low=None):
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
        raise InvalidInputError(f"{path}: {field} is {v!r}, not a finite number")
    if low is not None and v < low:
        raise InvalidInputError(f"{path}: {field} is {v!r}, must be >= {low:g}")
    return float(v)


def _mapping(path, field, v):
    if not isinstance(v, dict):
        raise InvalidInputError(f"{path}: {field} is {v!r}, not a mapping")
    return v


def _lines(path, body, kind):
    """(intercepts, slopes) per camera axis of the body's kind (sigma_axis = a + b d)."""
    if kind == "per_axis_linear":
        axes = _mapping(path, "axes", body.get("axes"))
        rows = [_mapping(path, f"axes.{a}", axes.get(a)) for a in AXES]
        return (tuple(_number(path, f"axes.{a}.intercept", r.get("intercept"))
                      for a, r in zip(AXES, rows)),
                tuple(_number(path, f"axes.{a}.slope", r.get("slope")) for a, r in zip(AXES, rows)))
    a, b = (_number(path, k, body.get(k)) for k in ("intercept", "slope"))
    r = _number(path, "depth_ratio", body.get("depth_ratio"))
    if not r > 0:
        raise InvalidInputError(f"{path}: depth_ratio is {r:g}, must be positive")
    return (a, a, r * a), (b, b, r * b)           # measurement.CameraNoiseModel's shape


def _valid_range(path, body, prefix=""):
    valid = body.get("valid_distance_m")
    if valid is None:
        return None
    if not isinstance(valid, list) or len(valid) != 2:
        raise InvalidInputError(f"{path}: {prefix}valid_distance_m is {valid!r}, not "
                                "[d_min, d_max]")
    lo, hi = (_number(path, f"{prefix}valid_distance_m[{i}]", v) for i, v in enumerate(valid))
    if not 0 < lo <= hi:
        raise InvalidInputError(f"{path}: {prefix}valid_distance_m is {valid!r}: 0 < d_min <= "
                                "d_max expected [m]")
    return lo, hi


def _systematic(path, body):
    """(ratio, ratio_std, estimate) of the `systematic` mapping (measurement.SystematicPart)."""
    if not isinstance(body, dict) or body.get("kind") != "ratio_to_sigma":
        raise InvalidInputError(f"{path}: systematic part of unknown kind "
                                f"{body.get('kind') if isinstance(body, dict) else body!r} "
                                "(ratio_to_sigma)")
    ratio = _mapping(path, "systematic.ratio", body.get("ratio"))
    ratio = tuple(_number(path, f"systematic.ratio.{a}", ratio.get(a), low=0) for a in AXES)
    std = body.get("ratio_std")
    if std is not None:
        std = _mapping(path, "systematic.ratio_std", std)
        std = tuple(_number(path, f"systematic.ratio_std.{a}", std.get(a), low=0) for a in AXES)
    estimate = body.get("estimate")
    if estimate is not None:
        _mapping(path, "systematic.estimate", estimate)
    return ratio, std, estimate


def rotation_section(model):
    """The file's `rotation` mapping of a RotationNoiseModel or PerAxisRotationNoise."""
    kind = "per_axis_linear" if isinstance(model, PerAxisRotationNoise) else "xy_inplane_ratio"

    def plain(v):                  # numpy scalars as YAML's plain numbers
        if isinstance(v, dict):
            return {k: plain(x) for k, x in v.items()}
        return [plain(x) for x in v] if isinstance(v, (list, tuple)) else (
            v if isinstance(v, bool) else float(v))
    return {"kind": kind, **plain(model.as_dict())}


def _rotation(path, body):
    """The `rotation` mapping as a pose_noise rotation model, every sigma positive inside its
    qualified range (without one, its user checks its workspace, as for the position)."""
    body = _mapping(path, "rotation", body)
    kind = body.get("kind")
    if kind not in ROTATION_KINDS:
        raise InvalidInputError(f"{path}: unknown rotation noise kind {kind!r} "
                                f"({' or '.join(ROTATION_KINDS)})")
    if kind == "xy_inplane_ratio":
        a, b = (_number(path, f"rotation.{k}", body.get(k))
                for k in ("intercept_rad", "slope_rad_per_m"))
        r = _number(path, "rotation.inplane_ratio", body.get("inplane_ratio"))
        if not r > 0:
            raise InvalidInputError(f"{path}: rotation.inplane_ratio is {r:g}, must be positive")
        return RotationNoiseModel(a, b, r)
    axes = _mapping(path, "rotation.axes", body.get("axes"))
    rows = [_mapping(path, f"rotation.axes.{a}", axes.get(a)) for a in AXES]
    a = tuple(_number(path, f"rotation.axes.{x}.intercept_rad", r.get("intercept_rad"))
              for x, r in zip(AXES, rows))
    b = tuple(_number(path, f"rotation.axes.{x}.slope_rad_per_m", r.get("slope_rad_per_m"))
              for x, r in zip(AXES, rows))
    valid = _valid_range(path, body, "rotation.")
    extrapolate = body.get("extrapolate", False)
    if not isinstance(extrapolate, bool):
        raise InvalidInputError(f"{path}: rotation.extrapolate is {extrapolate!r}, not true or "
                                "false")
    for i, x in enumerate(AXES):
        for d in (valid or ()) if not extrapolate else ():
            if not a[i] + b[i] * d > 0:
                raise InvalidInputError(f"{path}: rotation sigma_{x} is {a[i] + b[i] * d:.3g} "
                                        f"rad at {d:g} m, inside valid_distance_m: a sigma must "
                                        "be positive")
    return PerAxisRotationNoise(a, b, valid, extrapolate)


def checked_body(path, doc):
    """The fields of a noise-model document, checked: {intercepts, slopes, valid, extrapolate,
    source, frame, random_bound, systematic ((ratio, std, estimate) or None), rotation (a
    pose_noise rotation model or None)}. A sigma that is
    not positive somewhere in the qualified range (valid_distance_m, not extrapolated) is
    refused here; outside it, or without one, its user checks its own workspace (the planner,
    design/planning.py)."""
    if not isinstance(doc, dict) or NOISE_MODEL_MARKER not in doc:
        raise InvalidInputError(f"{path}: not a noise-model file (no top key "
                                f"{NOISE_MODEL_MARKER!r})")
    body = _mapping(path, NOISE_MODEL_MARKER, doc[NOISE_MODEL_MARKER])
    version = body.get("format_version")
    if isinstance(version, bool) or version not in READABLE_VERSIONS:
        raise InvalidInputError(f"{path}: format_version {version!r}, this reader knows "
                                f"{', '.join(map(str, READABLE_VERSIONS))}")
    frame = body.get("frame", "camera")
    known = FRAMES if version >= 2 else ("camera",)
    if frame not in known:
        raise InvalidInputError(f"{path}: noise-model frame {frame!r} (version {version} "
                                f"knows {known})")
    bound = body.get("random_bound", "box") if version >= 2 else "box"
    if bound not in RANDOM_BOUNDS:
        raise InvalidInputError(f"{path}: random_bound {bound!r}, not one of {RANDOM_BOUNDS}")
    kind = body.get("kind")
    if kind not in KINDS:
        raise InvalidInputError(f"{path}: unknown noise-model kind {kind!r} "
                                "(per_axis_linear or xy_depth_ratio)")
    intercepts, slopes = _lines(path, body, kind)
    valid, extrapolate = _valid_range(path, body), body.get("extrapolate", False)
    if not isinstance(extrapolate, bool):
        raise InvalidInputError(f"{path}: extrapolate is {extrapolate!r}, not true or false")
    for i, a in enumerate(AXES):
        for d in (valid or ()) if not extrapolate else ():
            if not intercepts[i] + slopes[i] * d > 0:
                raise InvalidInputError(f"{path}: sigma_{a} is {intercepts[i] + slopes[i] * d:.3g}"
                                        f" m at {d:g} m, inside valid_distance_m: a sigma must "
                                        "be positive")
    systematic = (_systematic(path, body["systematic"])
                  if version >= 2 and "systematic" in body else None)
    rotation = (_rotation(path, body["rotation"])
                if version >= 2 and "rotation" in body else None)
    return {"intercepts": intercepts, "slopes": slopes, "valid": valid,
            "extrapolate": extrapolate, "source": str(body.get("source", path)),
            "frame": frame, "random_bound": bound, "systematic": systematic,
            "rotation": rotation}
