"""The demo's report against the simulator's truth: identified parameters vs the truth,
flatness (sec. 5.3) before and after, the true positioning error of held-out poses. The
simulator's seeded truth is read here for the report only: the calibrator never sees it."""
import sys

import numpy as np

from ..design.criteria import PLANNER_CRITERIA, TABLE
from ..estimate.result import joint_text, residual_rms_of
from ..model.mechanism import ANGLES
from ..noise.configurations import DEFAULT_MECHANISM, nominal as nominal_model
from ..noise.measurement import EncoderNoiseModel
from ..records.results import model_from_result, parameters_array
from ..sim.robot import true_model
from .flatness import flatness, joint_readings, plane_points


def truth_params(seed, perturbation, mechanism=DEFAULT_MECHANISM):
    """The simulator's true parameters (encoder_sim's seed and perturbation)."""
    return true_model(seed, perturbation, nominal_model(mechanism)).params


def flatness_report(identified, seed, perturbation, mechanism=DEFAULT_MECHANISM):
    """Flatness [m] of the a-priori and identified models on the simulated plane (sec. 5.3),
    a plane through the mechanism's workspace box."""
    nominal = nominal_model(mechanism)
    truth = true_model(seed, perturbation, nominal)
    lo, hi = nominal.workspace_box
    plane = plane_points(centre=np.full(3, 0.5 * (lo + hi)), low=lo, high=hi)
    q = joint_readings(truth, plane, EncoderNoiseModel(), np.random.default_rng([seed, 5]))
    return {"a_priori": flatness(nominal, q),
            "identified": flatness(nominal.with_params(identified), q),
            "true_model": flatness(truth, q)}


def true_positioning_rms(seed, perturbation, samples, model, mechanism=DEFAULT_MECHANISM):
    """RMS [m] of the simulator's true positioning error at the validation's poses when they
    are commanded with `model` (the report's check, never seen by the calibrator)."""
    nominal = nominal_model(mechanism)
    truth = true_model(seed, perturbation, nominal)
    P = np.array([s["target_base"] for s in samples]).reshape(-1, 3)
    q = model.inverse(model.base_to_camera(P))
    e = nominal.camera_to_base(truth.direct(q, X0_cam=nominal.base_to_camera(P))) - P
    return float(np.sqrt(np.mean(np.sum(e ** 2, axis=1))))


def print_validation(columns, out=sys.stdout):
    """Positioning error side by side: columns [(title, validation result, true RMS [m])]."""
    w, mm = out.write, 1e3
    rows = [("RMS", lambda r: f"{r['rms_m'] * mm:.4f}"),
            ("max", lambda r: f"{r['max_m'] * mm:.4f}")]
    rows += [(f"RMS {a}", lambda r, i=i: f"{r['rms_axis_m'][i] * mm:.4f}")
             for i, a in enumerate("xyz")]
    rows += [("camera share", lambda r: f"{r['camera_rms_m'] * mm:.4f}"),
             ("RMS w/o camera", lambda r: f"{r['rms_corrected_m'] * mm:.4f}"),
             ("  95 % interval", lambda r: "{:.4f}-{:.4f}".format(
                 *(v * mm for v in r["rms_corrected_95_m"])))]
    w(f"\npositioning error on {columns[0][1]['report']['n_poses']} held-out poses "
      "(measured by the camera, mm)\n")
    w(f"{'':<16}" + "".join(f"{t:>22}" for t, _, _ in columns) + "\n")
    for name, f in rows:
        w(f"{name:<16}" + "".join(f"{f(res['report']):>22}" for _, res, _ in columns) + "\n")
    w(f"{'truth (sim) RMS':<16}" + "".join(f"{t * mm:>22.4f}" for _, _, t in columns) + "\n")


def print_report(result, truth, flat, out=sys.stdout, mechanism=DEFAULT_MECHANISM):
    P = parameters_array(result)
    nominal = nominal_model(mechanism)
    nom = nominal.params
    w = out.write
    w("\nidentified parameters vs the simulator's truth (camera frame; mm and deg)\n")
    w(f"{'parameter':<14}{'a priori':>12}{'identified':>12}{'truth':>12}{'error':>10}{'std':>9}"
      f"{'a-priori err':>14}\n")
    for j, c in enumerate(nominal.chain_names):
        std = result["std"].get(c, {})
        for i, p in enumerate(nominal.param_names):
            f = np.degrees(1.0) if p in ANGLES else 1e3
            s = std.get(p, float("nan"))
            w(f"{c + '.' + p:<14}{nom[j, i] * f:12.4f}{P[j, i] * f:12.4f}{truth[j, i] * f:12.4f}"
              f"{(P[j, i] - truth[j, i]) * f:10.4f}{s * f:9.4f}"
              f"{(nom[j, i] - truth[j, i]) * f:14.4f}\n")
    w(f"\nresidual RMS: {joint_text(*residual_rms_of(result))} over "
      f"{len(result['pose_set']['samples'])} poses "
      f"(skipped: {result['pose_set']['skipped'] or 'none'})\n")
    w(f"flatness (sec. 5.3): a priori {flat['a_priori'] * 1e3:.4f} mm -> identified "
      f"{flat['identified'] * 1e3:.4f} mm (true model {flat['true_model'] * 1e3:.4f} mm)\n")
    c = result.get("criteria", {})
    if c:
        w("criteria of the measured pose set: " + ", ".join(
            f"{k}={c[k] * 1e3:.4g} mm" if TABLE[k].unit == "m" else f"{k}={c[k]:.4g}"
            for k in PLANNER_CRITERIA if k in c) + "\n")


def model_in_use(model_file, mechanism=DEFAULT_MECHANISM):
    """The model a validation commanded with: a result's, or the a-priori model."""
    nominal = nominal_model(mechanism)
    return model_from_result(model_file, nominal, mechanism) if model_file else nominal
