"""Files that parameters name, whole and broken one field at a time: a calibration result
(model_file, next_pose_from) and a camera noise model (noise_model_file). Shared by the
ROS-free sweep (test_file_checks.py) and the one through real nodes (test_file_checks_ros.py).

Each case is (id, edit, what the refusal says): `edit` takes the parsed document and returns
the broken one (or raw text/bytes, written as they are)."""
import copy
import math

import numpy as np
import yaml

from orthocal_ros.estimate.validation import held_out_poses
from orthocal_ros.noise import configurations
from orthocal_ros.noise.qualify import QualifiedNoiseModel, save_noise_model
from orthocal_ros.noise.measurement import SystematicPart
from orthocal_ros.noise.pose_noise import PerAxisRotationNoise
from orthocal_ros.records import results
from orthocal_ros.samples.settings import RunSettings
from orthocal_ros.samples.store import Sample, SampleStore
from orthocal_ros.sim.robot import true_model

MECHANISMS = ("orthoglide", "delta")
DUMPER = getattr(yaml, "CSafeDumper", yaml.SafeDumper)


def result_doc(mechanism="orthoglide", seed=3, n=20, state="done"):
    """A result (results.build_result) identified from exact samples of a seeded truth."""
    cfg, _ = configurations.context(1, (0, 1, 2), mechanism)
    truth = true_model(seed, 1.0, cfg.model)
    cand = cfg.candidates_base[configurations.reachable_candidates(cfg)]
    P = held_out_poses(cand, n, seed=seed)
    X = truth.base_to_camera(P)
    q = truth.inverse(X)
    store = SampleStore()
    for k in range(len(P)):
        store.add(Sample(k, P[k], 0, 0, 0, 0, 1, X[k], q[k]))
    settings = RunSettings(mechanism=mechanism)
    ident = results.identify_samples(store, settings)
    doc = yaml.safe_load(yaml.safe_dump(results.build_result(
        ident, store, settings, P, name="good", state=state), sort_keys=False))
    # the YAML alias made both one object: two, as a hand-edited file has them
    doc["identification"]["parameters"] = copy.deepcopy(doc["parameters"])
    return doc, truth


def _set(path, value):
    """An edit: the field at dotted `path` (a chain or parameter name may be '{chain}' /
    '{length}': the first chain, the mechanism's first link length) set to `value`."""
    def edit(doc):
        keys = path.split(".")
        d = doc
        for k in keys[:-1]:
            d = d[_name(doc, k)]
        d[_name(doc, keys[-1])] = value(d[_name(doc, keys[-1])]) if callable(value) else value
        return doc
    return edit


def _name(doc, key):
    first = next(iter(doc["parameters"]))
    return {"{chain}": first, "{length}": "L" if "L" in doc["parameters"][first]
            else "Lb"}.get(key, key)


def _drop(path):
    def edit(doc):
        *head, last = path.split(".")
        d = doc
        for k in head:
            d = d[_name(doc, k)]
        del d[_name(doc, last)]
        return doc
    return edit


def _both(path, value):
    """The same edit on parameters and on its copy identification.parameters."""
    def edit(doc):
        _set(path, value)(doc)
        return _set("identification." + path, value)(doc)
    return edit


def _rename_param(doc):
    for vals in (doc["parameters"], doc["identification"]["parameters"]):
        chain = next(iter(vals))
        vals[chain]["extra"] = vals[chain].pop(next(iter(vals[chain])))
    return doc


def _values_reordered(doc):
    """Each chain's values written in reverse order under the names in order: what a writer
    with another parameter order makes (the names no longer say what the values are)."""
    for vals in (doc["parameters"], doc["identification"]["parameters"]):
        for c, row in vals.items():
            vals[c] = dict(zip(row, reversed(list(row.values()))))
    return doc


def _other_mechanism(doc):
    doc["mechanism"] = "linear_delta" if doc["mechanism"] != "linear_delta" else "orthoglide"
    return doc


def _drop_chain(doc):
    for vals in (doc["parameters"], doc["identification"]["parameters"]):
        vals.pop(next(iter(vals)))
    return doc


def _extra_chain(doc):
    for vals in (doc["parameters"], doc["identification"]["parameters"]):
        vals["chain_4"] = dict(next(iter(vals.values())))
    return doc


# (id, edit, what the one-line refusal contains)
RESULT_CASES = [
    ("not_yaml", lambda d: "schema: [unclosed\n  run: {\n", "cannot read"),
    ("binary", lambda d: b"\x00\xff\xfe" * 50, "cannot read"),
    ("a_list", lambda d: [1, 2], "not an orthocal result"),
    ("schema", _set("schema", "orthocal.validation/1"), "not an orthocal result"),
    ("run_missing", _drop("run"), "run.state is missing"),
    ("state_error", _set("run.state", "error"), "run.state is 'error'"),
    ("state_unknown", _set("run.state", "finished"), "run.state is 'finished'"),
    ("mechanism", _other_mechanism, "is a calibration of the mechanism"),
    ("configuration_3", _set("configuration", 3), "configuration is 3"),
    ("configuration_text", _set("configuration", "1"), "configuration is '1'"),
    ("order_missing", _drop("identification.parameter_order"), "parameter_order"),
    ("order_repeated", _set("identification.parameter_order", lambda o: [o[1]] + o[1:]),
     "parameter_order"),
    ("order_other_name", _set("identification.parameter_order", lambda o: o[:-1] + ["zz"]),
     "parameter_order"),
    ("parameters_missing", _drop("parameters"), "parameters has the chains"),
    ("chain_missing", _drop_chain, "parameters has the chains"),
    ("chain_extra", _extra_chain, "parameters has the chains"),
    ("param_missing", _both("parameters.{chain}", lambda row: dict(list(row.items())[1:])),
     "not the mechanism's"),
    ("param_renamed", _rename_param, "not the mechanism's"),
    ("copy_differs", _set("parameters.{chain}.psi", lambda v: v + 0.01),
     "differ from identification.parameters"),
    ("value_text", _both("parameters.{chain}.psi", "abc"), "not a finite number"),
    ("value_null", _both("parameters.{chain}.psi", None), "not a finite number"),
    ("value_bool", _both("parameters.{chain}.psi", True), "not a finite number"),
    ("value_nan", _both("parameters.{chain}.psi", math.nan), "not a finite number"),
    ("value_inf", _both("parameters.{chain}.psi", math.inf), "not a finite number"),
    ("length_negative", _both("parameters.{chain}.{length}", lambda v: -v),
     "must be positive"),
    ("length_zero", _both("parameters.{chain}.{length}", 0.0),
     "must be positive"),
    ("length_in_mm", _both("parameters.{chain}.{length}", lambda v: v * 1000), "home"),
    ("values_reordered", _values_reordered, ""),
]
# variants that are the same model: read by name, whatever the order of the file
SAME_MODEL = [
    ("order_reversed", _set("identification.parameter_order", lambda o: o[::-1])),
    ("keys_reversed", lambda d: {**d, "parameters": {c: dict(reversed(list(r.items())))
                                                     for c, r in d["parameters"].items()}}),
    ("chains_reversed", lambda d: _both("parameters", lambda p: dict(reversed(list(
        p.items()))))(d)),
]


def write_case(path, good, edit):
    """Write edit(copy of good) to path (YAML, or text / bytes as they are); returns path."""
    out = edit(copy.deepcopy(good))
    if isinstance(out, bytes):
        path.write_bytes(out)
    elif isinstance(out, str):
        path.write_text(out)
    else:
        path.write_text(yaml.dump(out, Dumper=DUMPER, sort_keys=False))
    return path


# ------------------------------------------------------------------------- noise models
def noise_doc(tmp_path):
    """A version 2 per-axis noise model with a qualified range, a systematic and a rotation
    part."""
    path = save_noise_model(tmp_path / "noise_good.yaml", QualifiedNoiseModel(
        (2e-5, 2e-5, 5e-5), (1e-4, 1e-4, 3e-4), (0.3, 1.0), "test",
        systematic=SystematicPart((0.3, 0.3, 0.3), (0.05, 0.05, 0.05)),
        rotation=PerAxisRotationNoise((1e-4, 1e-4, 3e-5), (5e-4, 5e-4, 1.5e-4), (0.3, 1.0))))
    return yaml.safe_load(path.read_text())


def _body(path, value):
    return _set_plain("orthocal_noise_model." + path, value)


def _set_plain(path, value):
    def edit(doc):
        *head, last = path.split(".")
        d = doc
        for k in head:
            d = d[k]
        if value is DROP:
            del d[last]
        else:
            d[last] = value(d[last]) if callable(value) else value
        return doc
    return edit


DROP = object()
NOISE_CASES = [
    ("not_yaml", lambda d: "orthocal_noise_model: [\n", "cannot read"),
    ("binary", lambda d: b"\x00\xff\xfe" * 50, "cannot read"),
    ("no_top_key", lambda d: {"noise": d["orthocal_noise_model"]}, "not a noise-model file"),
    ("body_not_mapping", lambda d: {"orthocal_noise_model": 3}, "not a mapping"),
    ("version_9", _body("format_version", 9), "format_version 9"),
    ("version_bool", _body("format_version", True), "format_version True"),
    ("version_missing", _body("format_version", DROP), "format_version None"),
    ("frame", _body("frame", "world"), "noise-model frame 'world'"),
    ("frame_v1", lambda d: _body("frame", "line_of_sight")(_body("format_version", 1)(d)),
     "version 1"),
    ("random_bound", _body("random_bound", "sphere"), "random_bound 'sphere'"),
    ("kind", _body("kind", "quadratic"), "unknown noise-model kind"),
    ("axes_missing", _body("axes", DROP), "axes is None"),
    ("axis_missing", _body("axes.y", DROP), "axes.y is None"),
    ("intercept_text", _body("axes.x.intercept", "abc"), "axes.x.intercept is 'abc'"),
    ("slope_nan", _body("axes.z.slope", math.nan), "axes.z.slope is nan"),
    ("slope_missing", _body("axes.z.slope", DROP), "axes.z.slope is None"),
    ("sigma_negative", _body("axes.x.intercept", -1e-3), "a sigma must be positive"),
    ("range_one_value", _body("valid_distance_m", [0.5]), "not [d_min, d_max]"),
    ("range_negative", _body("valid_distance_m", [-0.5, 1.0]), "0 < d_min <= d_max"),
    ("range_reversed", _body("valid_distance_m", [1.0, 0.3]), "0 < d_min <= d_max"),
    ("range_text", _body("valid_distance_m", ["a", 1.0]), "valid_distance_m[0]"),
    ("extrapolate_text", _body("extrapolate", "yes"), "extrapolate is 'yes'"),
    ("systematic_kind", _body("systematic.kind", "offsets"), "systematic part of unknown kind"),
    ("systematic_negative", _body("systematic.ratio.y", -0.1), "systematic.ratio.y"),
    ("systematic_missing_axis", _body("systematic.ratio.z", DROP), "systematic.ratio.z"),
    ("systematic_std_nan", _body("systematic.ratio_std.x", math.nan), "systematic.ratio_std.x"),
    ("systematic_estimate", _body("systematic.estimate", [1, 2]), "systematic.estimate"),
    ("rotation_not_mapping", _body("rotation", [1, 2]), "rotation is [1, 2]"),
    ("rotation_kind", _body("rotation.kind", "quaternion"), "unknown rotation noise kind"),
    ("rotation_axes_missing", _body("rotation.axes", DROP), "rotation.axes is None"),
    ("rotation_axis_missing", _body("rotation.axes.z", DROP), "rotation.axes.z is None"),
    ("rotation_intercept_text", _body("rotation.axes.x.intercept_rad", "abc"),
     "rotation.axes.x.intercept_rad is 'abc'"),
    ("rotation_slope_nan", _body("rotation.axes.y.slope_rad_per_m", math.nan),
     "rotation.axes.y.slope_rad_per_m is nan"),
    ("rotation_sigma_negative", _body("rotation.axes.z.intercept_rad", -1e-2),
     "rotation sigma_z"),
    ("rotation_range_reversed", _body("rotation.valid_distance_m", [1.0, 0.3]),
     "rotation.valid_distance_m"),
    ("rotation_extrapolate_text", _body("rotation.extrapolate", "no"),
     "rotation.extrapolate is 'no'"),
    ("rotation_inplane_ratio_zero", _body("rotation", {
        "kind": "xy_inplane_ratio", "intercept_rad": 1e-4, "slope_rad_per_m": 5e-4,
        "inplane_ratio": 0.0}), "rotation.inplane_ratio is 0"),
    ("rotation_xy_missing", _body("rotation", {"kind": "xy_inplane_ratio", "intercept_rad": 1e-4}),
     "rotation.slope_rad_per_m is None"),
    ("depth_ratio_zero", lambda d: {"orthocal_noise_model": {
        "format_version": 1, "kind": "xy_depth_ratio", "intercept": 5e-5, "slope": 1e-4,
        "depth_ratio": 0.0}}, "depth_ratio is 0"),
]


def params_of(doc):
    """Parameters (n_chains, p) of a result document in its mechanism's order."""
    nominal = configurations.nominal(doc["mechanism"])
    return np.array([[doc["parameters"][c][p] for p in nominal.param_names]
                     for c in nominal.chain_names])
