"""The run settings: everything besides the messages that decides a run's samples and their
identification, recorded on calibration_status when the run starts (so a bag replays it)."""
from dataclasses import dataclass, fields
from typing import get_args, get_origin

import numpy as np

from ..errors import InvalidInputError
from ..model.geometry import DEFAULT as DEFAULT_MECHANISM


def _as_field(ftype, value):
    """value as the field type says: bool, int, float, str, or tuple[int, ...]."""
    if ftype is str:
        if not isinstance(value, str):
            raise InvalidInputError(f"expected a text, not {value!r}")
        return value
    if ftype is bool:
        if not isinstance(value, (bool, np.bool_)):
            raise InvalidInputError(f"expected true or false, not {value!r}")
        return bool(value)
    if get_origin(ftype) is tuple:
        (item, _) = get_args(ftype)
        return tuple(item(v) for v in value)
    return ftype(value)


def _from_string(ftype, text):
    if ftype is bool:
        if text not in ("True", "False"):
            raise InvalidInputError(f"expected True or False, not {text!r}")
        return text == "True"
    if get_origin(ftype) is tuple:
        return _as_field(ftype, [v for v in text.split(",") if v])
    return _as_field(ftype, text)


@dataclass
class RunSettings:
    """Everything (besides the messages) that decides the samples and their identification;
    recorded at run start.

    The field types drive the conversions (node parameters, status strings), so a new
    setting is one field here plus its node parameter."""

    # the mechanism (a shipped name or a mechanism file, model/geometry.py): its a-priori
    # model, joint names and configurations
    mechanism: str = DEFAULT_MECHANISM
    configuration: int = 1
    chains: tuple[int, ...] = (0, 1, 2)
    samples_per_pose: int = 10
    settle_time: float = 0.2          # s
    settle_tolerance: float = 5.0e-5  # m, per joint, vs the commanded joints
    # generalized least squares with each sample's X_cov and this encoder sigma (identify.py)
    weighted_identification: bool = False
    encoder_sigma: float = 1.0e-5     # m, 1 sigma of a joint reading (encoder_sim's default)

    def __post_init__(self):
        for f in fields(self):
            setattr(self, f.name, _as_field(f.type, getattr(self, f.name)))
        check_settings(self)

    def to_strings(self):
        """Key/value strings for a DiagnosticStatus (floats via repr: exact round trip)."""
        def text(v):
            return (",".join(map(str, v)) if isinstance(v, tuple) else
                    v if isinstance(v, str) else repr(v))
        return {f"setting.{f.name}": text(getattr(self, f.name)) for f in fields(self)}

    @classmethod
    def from_strings(cls, kv):
        """Inverse of `to_strings` (ignores other keys)."""
        vals = {f.name: _from_string(f.type, kv[f"setting.{f.name}"])
                for f in fields(cls) if f"setting.{f.name}" in kv}
        if not vals:
            raise InvalidInputError("no run settings found (expected setting.* keys)")
        return cls(**vals)

    def as_dict(self):
        return {f.name: (list(v) if isinstance(v, tuple) else v)
                for f in fields(self) for v in [getattr(self, f.name)]}


def check_settings(s):
    """Raise InvalidInputError for settings that cannot work, saying which and why."""
    if not s.mechanism:
        raise InvalidInputError("mechanism must be a shipped mechanism name or a mechanism file")
    if s.configuration not in (1, 2):
        raise InvalidInputError(f"configuration must be 1 or 2, not {s.configuration}")
    if (not s.chains or any(c not in (0, 1, 2) for c in s.chains)
            or len(set(s.chains)) != len(s.chains)):
        raise InvalidInputError(f"chains must be distinct values among 0, 1, 2, not {s.chains}")
    if s.samples_per_pose < 1:
        raise InvalidInputError("samples_per_pose must be at least 1")
    if not (s.settle_time >= 0.0 and np.isfinite(s.settle_time)):
        raise InvalidInputError("settle_time must be a finite number of seconds >= 0")
    if not (s.settle_tolerance > 0.0 and np.isfinite(s.settle_tolerance)):
        raise InvalidInputError("settle_tolerance must be a positive length in m")
    if not (s.encoder_sigma >= 0.0 and np.isfinite(s.encoder_sigma)):
        raise InvalidInputError("encoder_sigma must be a finite length >= 0 in m")
