"""The calibration result: one function builds it (live and offline alike), one schema, YAML I/O.

Schema `orthocal.calibration/1` (every length in m, every angle in rad, stamps in ns):

    schema: orthocal.calibration/1
    run:            {name, state ("done" | "partial" | "error"), reason, bag}
    configuration:  1 | 2                 measurement configuration (configurations.py)
    settings:       RunSettings (samples/settings.py): chains, samples_per_pose, settle_time [s],
                    settle_tolerance [m], weighted_identification, encoder_sigma [m]
    weighted:       whether the identification was generalized least squares (eq. 3-4) with
                    each sample's X_cov and encoder_sigma
    reduced_chi2:   {chain: eps_w^T eps_w / (N - p)} (weighted only; 1 expected when the
                    covariances are right)
    mechanism:      the mechanism's name or file (settings.mechanism)
    units:          {length: m, angle: rad, joint: m or rad (revolute actuators)}
    identification: IdentificationResult.to_dict() (estimate/result.py): parameters
                    {chain: {L, mb_x, mb_y, mb_z, psi, theta}} (camera frame, SI), per
                    identified chain:
                    parameters, std, covariance (6x6), scaling, residuals_m, residual_rms_m, ...
    parameters:     {chain: {name: value}}   (copy of identification.parameters, all 3 chains)
    std:            {chain: {name: value}}   identified chains only
    residual_rms_m: RMS of all residuals (every identified chain, every pose); a mechanism
                    with revolute joints: residual_rms_rad (and _rad in identification)
    criteria:       every criterion of the *measured* pose set (criteria.report: C1, C2, C3, D,
                    A, E, O1..O5, noise_bound [m], sigma_max, sigma_min), a-priori model,
                    configuration scaling
    pose_set:       {planned_base: [[x, y, z], ...], samples: [Sample.as_dict(), ...],
                     skipped: [index, ...]}; a sample's X_cov (3x3, m^2, the covariance of its
                    mean) is absent in results written before it existed (sample_store reads
                    both)
"""
import numpy as np
import yaml

from ..design.criteria import pose_data, report
from ..errors import InvalidInputError, OrthocalError
from ..estimate.identify import IdentificationProblem, solve
from ..files import write_atomic
from ..model.plausible import check_plausible
from ..noise import configurations
from ..noise.configurations import DEFAULT_MECHANISM, context
from ..samples.store import Sample, SampleStore

SCHEMA = "orthocal.calibration/1"

def identify_samples(store, settings):
    """Identify the run's chains from a SampleStore with the configuration's scaling; with
    settings.weighted_identification by generalized least squares on the samples' X_cov
    (covariances of their means) and the sigma of their mean joints, encoder_sigma (one
    reading's) / sqrt(samples_per_pose) (InvalidInputError when a sample has no X_cov)."""
    cfg, s = context(settings.configuration, settings.chains, settings.mechanism)
    if settings.weighted_identification:
        sigma_q = settings.encoder_sigma / np.sqrt(settings.samples_per_pose)
        return solve(IdentificationProblem(cfg.model, store.X_cam, store.q,
                                           chains=settings.chains, scaling=s,
                                           X_cov=store.X_cov, encoder_sigma=sigma_q))
    return solve(IdentificationProblem(cfg.model, store.X_cam, store.q, chains=settings.chains,
                                       scaling=s))


def sample_store(result):
    """The SampleStore of a result dict (this schema), old results (no X_cov) included."""
    try:
        rows = result["pose_set"]["samples"]
    except (KeyError, TypeError) as err:
        raise InvalidInputError(f"the result lacks its samples ({err!r})") from None
    store = SampleStore()
    for d in rows:
        store.add(Sample.from_dict(d))
    return store


def criterion_values(settings, X_base):
    cfg, s = context(settings.configuration, settings.chains, settings.mechanism)
    X_base = np.asarray(X_base, float).reshape(-1, 3)
    if len(X_base) < cfg.model.n_params:
        return {}
    data = pose_data(cfg.model, X_base, cfg.camera_noise, cfg.encoder_noise,
                     settings.chains, scaling=s)
    return {k: float(v) for k, v in report(data, np.arange(len(X_base))).items()}


def build_result(ident, store, settings, planned_base, name="", state="done", reason="",
                 bag="", skipped=()):
    """The result dict (schema above) from an IdentificationResult and its samples."""
    d = ident.to_dict()
    res = np.asarray(ident.residuals, float)
    return {
        "schema": SCHEMA,
        "run": {"name": str(name), "state": str(state), "reason": str(reason), "bag": str(bag)},
        "mechanism": str(settings.mechanism),
        "configuration": int(settings.configuration),
        "settings": settings.as_dict(),
        "units": {"length": "m", "angle": "rad", "joint": ident.joint_unit},
        "parameters": d["parameters"],
        "std": {c: v["std"] for c, v in d["chains"].items()},
        f"residual_rms_{ident.joint_unit}": float(np.sqrt(np.mean(res ** 2))),
        "weighted": bool(ident.weighted),
        **({"reduced_chi2": {c: v["reduced_chi2"] for c, v in d["chains"].items()}}
           if ident.weighted else {}),
        "criteria": criterion_values(settings, [s.target_base for s in store.samples]),
        "pose_set": {"planned_base": np.asarray(planned_base, float).reshape(-1, 3).tolist(),
                     "samples": store.as_list(), "skipped": [int(i) for i in skipped]},
        "identification": d,
    }


def parameters_array(result):
    """(n_chains, p) parameters of a result dict (schema above), in model.params order: chains
    as listed in `parameters`, parameters in identification.parameter_order."""
    order = result["identification"]["parameter_order"]
    return np.array([[vals[p] for p in order] for vals in result["parameters"].values()])


def write_result(path, result):
    """Write a result document (this schema or validation's) atomically; an existing file is
    replaced only if it is a result of the same schema (files.write_atomic: never a file
    orthocal did not write, never half a file on a full disk)."""
    return write_atomic(path, yaml.safe_dump(result, sort_keys=False, width=100),
                        result["schema"])


# libyaml's safe loader where PyYAML has it (the same documents, ~10x faster: a result is read
# on every model_file / next_pose_from check)
SAFE_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


def load_result(path):
    with open(path) as f:
        return yaml.load(f, Loader=SAFE_LOADER)


def read_result(path):
    """load_result, or InvalidInputError (one line) when the file cannot be read as YAML."""
    try:
        return load_result(path)
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as err:
        raise InvalidInputError(f"cannot read the result {path}: "
                                f"{' '.join(str(err).split())}") from None


def result_mechanism(result):
    """The mechanism a result dict was identified for (results before the field: the
    Orthoglide, the only one there was)."""
    settings = result.get("settings")
    return str(result.get("mechanism") or (settings.get("mechanism") if isinstance(
        settings, dict) else None) or DEFAULT_MECHANISM)


def refused_of_status(values):
    """{topic: {reason: count}} of a calibration_status's `refused.<topic>.<reason>` values:
    the live result's `refused`. Read from the bag's final status, not re-derived: a refused
    message is neither recorded nor fed (calibrator/intake.py), so the status is its only
    trace in the bag (messages refused after the run closed are in neither)."""
    out = {}
    for key, n in sorted(values.items()):
        parts = key.split(".")
        if len(parts) == 3 and parts[0] == "refused":
            out.setdefault(parts[1], {})[parts[2]] = int(n)
    return out


def refused_mismatch(offline, live):
    """'' when the live result's `refused` equals the offline one (or the live file predates
    the counts), else one line with both."""
    if not isinstance(live, dict) or "refused" not in live:
        return ""
    theirs = live["refused"] or {}
    mine = offline.get("refused") or {}
    return "" if theirs == mine else f"refused counts differ: offline {mine}, live {theirs}"


# a model in use comes from a run that ended done: an error result's parameters are what the
# run had when it failed, a cancelled or partial one's are of fewer poses than planned
DONE = ("done",)


def check_result(res, mechanism, source, states=DONE, configuration=None):
    """The identified parameters (n_chains, p) of a result dict, in the mechanism's chain and
    parameter order, after checking it as a whole; else InvalidInputError, one line naming
    the field: the schema; run.state one of `states`; the mechanism; the configuration 1 or
    2, and `configuration` when given (a model_file needs none: both configurations share the
    mechanism's a-priori model and camera placement, configurations.py, and differ only in
    candidates and noise); each chain's parameters exactly the mechanism's names, and
    identification.parameter_order a permutation of them (values are read by name, so a
    reordered file gives the same model; a name missing, extra or repeated is refused);
    `parameters` equal to identification.parameters; every value a finite number."""
    if not isinstance(res, dict) or res.get("schema") != SCHEMA:
        raise InvalidInputError(f"{source} is not an orthocal result (schema {SCHEMA} expected)")
    run = res.get("run")
    state = run.get("state") if isinstance(run, dict) else None
    if state not in states:
        why = " ".join(str(run.get("reason") or "").split()) if isinstance(run, dict) else ""
        have = "missing" if state is None else repr(state)
        raise InvalidInputError(f"{source}: run.state is {have}, not {' or '.join(states)}: "
                                f"no model of a run that did not end so"
                                + (f" (its reason: {why})" if why else ""))
    if result_mechanism(res) != str(mechanism):
        raise InvalidInputError(f"{source} is a calibration of the mechanism "
                                f"{result_mechanism(res)!r}, not of {str(mechanism)!r}")
    config = res.get("configuration")
    if isinstance(config, bool) or config not in (1, 2):
        raise InvalidInputError(f"{source}: configuration is {config!r}, not 1 or 2")
    if configuration is not None and config != int(configuration):
        raise InvalidInputError(f"{source} is from configuration {config}, not {configuration}")
    nominal = configurations.nominal(mechanism)
    names, chains = list(nominal.param_names), list(nominal.chain_names)
    ident = res.get("identification")
    order = ident.get("parameter_order") if isinstance(ident, dict) else None
    if not isinstance(order, list) or sorted(map(str, order)) != sorted(names):
        raise InvalidInputError(f"{source}: identification.parameter_order is {order!r}, not "
                                f"the mechanism's {names} (in any order)")
    params = res.get("parameters")
    if not isinstance(params, dict) or sorted(map(str, params)) != sorted(chains):
        raise InvalidInputError(f"{source}: parameters has the chains "
                                f"{list(params) if isinstance(params, dict) else params!r}, "
                                f"not the mechanism's {chains}")
    if ident.get("parameters", params) != params:
        raise InvalidInputError(f"{source}: parameters differ from identification.parameters "
                                "(edited by hand?)")
    rows = []
    for chain in chains:
        vals = params[chain]
        if not isinstance(vals, dict) or sorted(map(str, vals)) != sorted(names):
            raise InvalidInputError(f"{source}: parameters.{chain} has "
                                    f"{list(vals) if isinstance(vals, dict) else vals!r}, not "
                                    f"the mechanism's {names}")
        for name in names:
            v = vals[name]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
                raise InvalidInputError(f"{source}: parameters.{chain}.{name} is {v!r}, not a "
                                        "finite number")
        rows.append([float(vals[name]) for name in names])
    return np.array(rows)


def checked_model(path, mechanism=DEFAULT_MECHANISM, base=None, states=DONE,
                  configuration=None):
    """(model, result dict) of a result YAML checked as a whole (check_result, then the
    model: with_params' parameterization checks and model.plausible: positive lengths, home
    reached, a direct model at home near the nominal home). `base`: the a-priori model whose
    frames the model takes (default the mechanism's). InvalidInputError, one line, when the
    file cannot be the model in use, so a parameter naming it is refused at set time."""
    res = read_result(path)
    nominal = configurations.nominal(mechanism)
    params = check_result(res, mechanism, path, states, configuration)
    try:
        model = (nominal if base is None else base).with_params(params)
        return check_plausible(model, nominal), res
    except (OrthocalError, ValueError) as err:
        raise InvalidInputError(f"{path}: {' '.join(str(err).split())}") from None


def model_from_result(path, base, mechanism=DEFAULT_MECHANISM):
    """The model in use from a result YAML: `base` (the a-priori model of `mechanism`: its
    frames) with the identified parameters, the file checked whole (checked_model)."""
    return checked_model(path, mechanism, base)[0]


def status_values(ident):
    """The `calibration` DiagnosticStatus values: parameters, std devs, RMS (floats via repr)."""
    v = {}
    for k, j in enumerate(ident.chains):
        c = ident.chain_names[j]
        for i, p in enumerate(ident.param_names):
            v[f"{c}.{p}"] = float(ident.params[j, i])
            v[f"{c}.{p}.std"] = float(ident.std[k, i])
        v[f"{c}.rms_{ident.joint_unit}"] = float(ident.rms[k])
        if ident.weighted:
            v[f"{c}.reduced_chi2"] = float(ident.reduced_chi2[k])
    v[f"residual_rms_{ident.joint_unit}"] = float(np.sqrt(np.mean(np.asarray(ident.residuals)
                                                                   ** 2)))
    v["n_poses"] = int(ident.n_poses)
    v["converged"] = bool(ident.success)
    v["weighted"] = bool(ident.weighted)
    return v


def scaled_error(params, truth, settings):
    """Parameter error in scaled units: ||s (xi - xi_true)|| over the identified chains [m].

    The paper's E (sec. 4.2) is the mean of this norm over runs.
    """
    _, s = context(settings.configuration, settings.chains, settings.mechanism)
    ch = list(settings.chains)
    d = (np.asarray(params, float)[ch] - np.asarray(truth, float)[ch]) * s
    return float(np.linalg.norm(d))
