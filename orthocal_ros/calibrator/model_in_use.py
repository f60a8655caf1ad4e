"""The calibrator's model in use: the a-priori model, or a result file's checked whole
(results.checked_model) when model_file is set, and checked again when a run starts: the file
may have changed on disk since (a run commands with, and its result names, the model the
parameter named as it was checked). ROS-free; services.py holds one."""
from dataclasses import dataclass

import numpy as np

from ..errors import InvalidInputError, OrthocalError
from ..noise import configurations
from ..records import results
from .settings import ALL_CHAINS, model_label, resolve_paths


@dataclass(frozen=True)
class ModelInUse:
    a_priori: object          # the configuration's a-priori model (its frames)
    model: object             # what the runs command with
    label: str                # what statuses and results name it by ("" : a-priori)
    path: object              # the resolved result file, or None
    result: dict              # that file's document as checked (None: a-priori)


def load(p):
    """The ModelInUse of parameters p (raises InvalidInputError: a file that is no model)."""
    base = configurations.context(p["configuration"], ALL_CHAINS, p["mechanism"])[0].model
    path = resolve_paths(p)["model_file"]                     # inside the data root
    model, doc = (results.checked_model(path, p["mechanism"], base) if path else (base, None))
    return ModelInUse(base, model, model_label(p, path), path, doc)


def reload(current, p):
    """(ModelInUse, refusal or None) once model_file or configuration were set: the new one,
    or, when the file no longer loads (it changed since the check at set time), `current`
    and why (the node logs it; a start is refused until the file is set again)."""
    try:
        return load(p), None
    except (OrthocalError, OSError, ValueError) as err:
        return current, (f"model_file: {err}; the model in use stays "
                         f"{current.label or 'the a-priori model'}")


def unchanged(current, mechanism, why=None):
    """Raise InvalidInputError (`why`, when the model in use is not model_file's: reload)
    unless the file of the model in use still loads as the same model (checked when a run
    starts)."""
    if why:
        raise InvalidInputError(why)
    if current.path is None:
        return
    model = results.checked_model(current.path, mechanism, current.a_priori)[0]
    if not np.array_equal(model.params, current.model.params):
        raise InvalidInputError(f"model_file {current.path} changed on disk since it was set; "
                                "set model_file again to use it")
