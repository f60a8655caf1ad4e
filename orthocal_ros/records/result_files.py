"""Whole-file checks of the result documents a command line names (`identify --compare`,
`validate --compare`, `report FILE`), as every file a parameter names is checked
(results.check_result, model/plausible.py): a broken, foreign, other-mechanism or non-result
file is one line naming the file and the field, before any work, not a traceback or a
report of a half-read document.

Checked: the schema; run.state one the writer gives; the mechanism one that loads; the
configuration 1 or 2; a calibration's parameters (check_result, every state: a live result
compared may be of a cancelled run) and their plausibility; a validation's model in use and
report numbers; a monitoring report's windows. `same_run` then checks a compared file
against the bag's offline result (mechanism, configuration, schema).
"""
import numpy as np
import yaml

from ..errors import InvalidInputError, OrthocalError
from ..estimate.validation import SCHEMA as VALIDATION_SCHEMA
from ..model.plausible import check_plausible
from ..noise import configurations
from .results import SCHEMA, SAFE_LOADER, check_result, result_mechanism

MONITOR_SCHEMA = "orthocal.monitoring/1"        # calibrator/monitor.py's (a higher layer)
STATES = {SCHEMA: ("done", "error", "cancelled", "partial"),
          VALIDATION_SCHEMA: ("validated", "error", "cancelled", "partial"),
          MONITOR_SCHEMA: ("done", "error", "cancelled", "partial")}


def read_document(path, source):
    """The YAML document at `path`; InvalidInputError (one line, `source` first) else."""
    try:
        with open(path, encoding="utf-8") as f:
            return yaml.load(f, Loader=SAFE_LOADER)
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as err:
        raise InvalidInputError(f"{source}: cannot read it ({' '.join(str(err).split())})"
                                ) from None


def checked_document(path, source, schemas=tuple(STATES)):
    """The document at `path`, checked whole (module doc) as one of `schemas`."""
    doc = read_document(path, source)
    schema = doc.get("schema") if isinstance(doc, dict) else None
    if schema not in schemas:
        raise InvalidInputError(f"{source} is not an orthocal result of schema "
                                f"{' or '.join(schemas)} (its schema: {schema!r})")
    check_document(doc, source)
    return doc


def _number(v, where, source, low=None):
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or (
            low is not None and v < low):
        raise InvalidInputError(f"{source}: {where} is {v!r}, not a finite number"
                                + (f" >= {low:g}" if low is not None else ""))
    return float(v)


def _vector(v, n, where, source):
    if not isinstance(v, list) or len(v) != n:
        raise InvalidInputError(f"{source}: {where} is {v!r}, not {n} numbers")
    return [_number(x, f"{where}[{i}]", source) for i, x in enumerate(v)]


def _mapping(doc, key, source):
    v = doc.get(key)
    if not isinstance(v, dict):
        raise InvalidInputError(f"{source}: {key} is {'missing' if v is None else repr(v)}, "
                                "not a mapping")
    return v


def _common(doc, source):
    """The nominal model of the document's mechanism, after run.state and configuration."""
    run = doc.get("run")
    state = run.get("state") if isinstance(run, dict) else None
    states = STATES[doc["schema"]]
    if state not in states:
        raise InvalidInputError(f"{source}: run.state is "
                                f"{'missing' if state is None else repr(state)}, not one of "
                                f"{', '.join(states)}")
    config = doc.get("configuration")
    if isinstance(config, bool) or config not in (1, 2):
        raise InvalidInputError(f"{source}: configuration is {config!r}, not 1 or 2")
    try:
        return configurations.nominal(result_mechanism(doc))
    except (OrthocalError, OSError, ValueError) as err:
        raise InvalidInputError(f"{source}: mechanism {result_mechanism(doc)!r}: "
                                f"{' '.join(str(err).split())}") from None


def _params(nominal, value, where, source):
    p = np.asarray(nominal.params, float)
    rows = value if isinstance(value, list) else None
    if rows is None or len(rows) != p.shape[0]:
        raise InvalidInputError(f"{source}: {where} is not {p.shape[0]} rows of parameters")
    for j, row in enumerate(rows):
        _vector(row, p.shape[1], f"{where}[{j}]", source)
    return np.array(rows, float)


def check_document(doc, source):
    """InvalidInputError (one line naming the field) unless `doc` is whole (module doc)."""
    nominal = _common(doc, source)
    schema = doc["schema"]
    if schema == SCHEMA:
        params = check_result(doc, result_mechanism(doc), source, STATES[SCHEMA])
        _plausible(nominal, params, source, "parameters")
        return
    model_in_use = _mapping(doc, "model_in_use", source)
    _plausible(nominal, _params(nominal, model_in_use.get("parameters"),
                                "model_in_use.parameters", source), source,
               "model_in_use.parameters")
    if not isinstance(doc.get("samples"), list):
        raise InvalidInputError(f"{source}: samples is {doc.get('samples')!r}, not a list")
    if schema == VALIDATION_SCHEMA:
        rep = _mapping(doc, "report", source)
        n = rep.get("n_poses")
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise InvalidInputError(f"{source}: report.n_poses is {n!r}, not a count >= 1")
        for key in ("rms_m", "max_m"):
            _number(rep.get(key), f"report.{key}", source, low=0.0)
        for key in ("rms_axis_m", "mean_m"):
            _vector(rep.get(key), 3, f"report.{key}", source)
        for key in ("camera_rms_m", "rms_corrected_m"):
            if key in rep:
                _number(rep[key], f"report.{key}", source, low=0.0)
        if "rms_corrected_95_m" in rep:
            _vector(rep["rms_corrected_95_m"], 2, "report.rms_corrected_95_m", source)
        return
    windows = doc.get("windows")
    if not isinstance(windows, list):
        raise InvalidInputError(f"{source}: windows is {windows!r}, not a list")
    if not isinstance(doc.get("drifting"), bool):
        raise InvalidInputError(f"{source}: drifting is {doc.get('drifting')!r}, not a bool")
    for k, w in enumerate(windows):
        if not isinstance(w, dict) or not isinstance(w.get("alarm"), bool):
            raise InvalidInputError(f"{source}: windows[{k}] has no alarm true/false")
        for key in ("statistic", "threshold", "dof"):
            _number(w.get(key), f"windows[{k}].{key}", source, low=0.0)


def _plausible(nominal, params, source, where):
    try:
        check_plausible(nominal.with_params(params), nominal)
    except (OrthocalError, ValueError) as err:
        raise InvalidInputError(f"{source}: {where}: {' '.join(str(err).split())}") from None


def same_run(live, res, source):
    """InvalidInputError unless the compared file `live` is of the bag's mechanism and
    configuration (`res`: the offline result)."""
    for what, mine, theirs in (("mechanism", result_mechanism(res), result_mechanism(live)),
                               ("configuration", res.get("configuration"),
                                live.get("configuration"))):
        if mine != theirs:
            raise InvalidInputError(f"{source} is of {what} {theirs!r}; the bag's run is of "
                                    f"{mine!r}")
