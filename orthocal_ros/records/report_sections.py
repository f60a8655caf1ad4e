"""The report's sections, one builder per document kind; each returns (HTML parts, figures)
with the figures {file name: PNG bytes}, so the page embeds them and the PNGs go beside it.

Values are shown in mm, deg and the joint unit's milli-unit (mm or mrad); the documents stay SI.
"""
import numpy as np
from scipy import stats

from ..errors import OrthocalError
from ..estimate.result import JOINT_DISPLAY, residual_rms_of
from ..estimate.validation import window_variance
from ..model.mechanism import ANGLES
from ..noise.configurations import context, nominal
from ..samples.settings import RunSettings
from ..samples.store import Sample
from . import report_figures as figs
from .html_page import paragraph, png_tag, table
from .results import criterion_values, result_mechanism

CRITERIA_MEANING = {
    "C1": "s_max / s_min (eq. 9), minimized",
    "C2": "s_max / s_min^2 (eq. 10), minimized",
    "C3": "C2 x ||d eps||_sup (eq. 13-14), minimized",
    "D": "det(J^T J)^(1/p), D-optimality", "A": "trace (J^T J)^-1, A-optimality",
    "E": "1 / lambda_min, E-optimality", "O1": "Borm & Menq, maximized",
    "O2": "inverse condition number, maximized", "O3": "minimum singular value, maximized",
    "O4": "noise amplification index, maximized", "O5": "1 / sum(1/s_i), maximized",
    "noise_bound": "||d eps||_sup of eq. 14 (m)", "sigma_max": "largest singular value",
    "sigma_min": "smallest singular value",
}


def display(name, value):
    """(value in display units, unit): lengths in mm, angles (ANGLES) in degrees."""
    return (float(np.degrees(value)), "deg") if name in ANGLES else (float(value) * 1e3, "mm")


def _f(v, digits=4):
    return "n/a" if v is None or not np.isfinite(v) else f"{v:.{digits}f}"


def figure(parts, store, name, png, alt):
    store[name] = png
    parts.append(png_tag(png, alt))


def run_summary(doc, kind):
    run = doc.get("run") or {}
    rows = [("document", kind), ("run", run.get("name", "")), ("state", run.get("state", "")),
            ("reason", run.get("reason", "") or "-"), ("bag", run.get("bag", "") or "-"),
            ("mechanism", result_mechanism(doc)),
            ("measurement configuration", doc.get("configuration", "?"))]
    out = ["<h2>Run</h2>", table(("", "value"), rows, text_columns=2)]
    for w in doc.get("warnings", []):
        out.append(paragraph(f"warning: {w}", "warn"))
    return out


def settings_of(doc):
    s = dict(doc.get("settings") or {})
    s.setdefault("mechanism", result_mechanism(doc))
    return RunSettings(**{k: v for k, v in s.items() if k in RunSettings.__dataclass_fields__})


def noise_section(doc):
    """The noise model the configuration assumes (noise/configurations.py) and the run's
    averaging: a sample is the mean of samples_per_pose board poses."""
    st = settings_of(doc)
    cfg, _ = context(st.configuration, st.chains, st.mechanism)
    cam = cfg.camera_noise
    lo, hi = cfg.sigma_range_xy()
    rows = [("camera model", type(cam).__name__),
            ("sigma_xy(d) = intercept + slope d", f"{cam.intercept * 1e3:.4f} mm + "
                                                  f"{cam.slope * 1e3:.4f} mm/m x d"),
            ("sigma_z / sigma_xy", f"{cam.depth_ratio:g}"),
            ("sigma_xy over the workspace", f"{lo * 1e3:.3f} - {hi * 1e3:.3f} mm"),
            ("encoder sigma (one reading)", f"{st.encoder_sigma * 1e3:.4f} "
                                            f"{JOINT_DISPLAY[cfg.model.joint_unit][0]}"),
            ("board poses averaged per sample", st.samples_per_pose),
            ("identification", "weighted (eq. 3-4)" if st.weighted_identification
             else "ordinary least squares (eq. 2)")]
    return ["<h2>Noise model</h2>", paragraph(cfg.description),
            table(("", "value"), rows, text_columns=2)]


def calibration_sections(doc):
    """Parameters (a priori, identified, sigma, 95 % interval), residuals, criteria."""
    parts, pngs = [], {}
    ident = doc.get("identification") or {}
    order = ident.get("parameter_order") or list(next(iter(doc["parameters"].values())))
    apriori_model = nominal(result_mechanism(doc))
    apriori = {c: dict(zip(apriori_model.param_names, row))
               for c, row in zip(apriori_model.chain_names, apriori_model.params)}
    weighted = bool(doc.get("weighted"))
    n_poses = int(ident.get("n_poses") or len(doc["pose_set"]["samples"]))
    dof = n_poses - len(order)
    # 95 % interval: +-t sigma; sigma from sigma^2 (J^T J)^-1 (eq. 5-7) is estimated with
    # N - p degrees of freedom (Student t); weighted, the variances are given (normal)
    k95 = float(stats.norm.ppf(0.975)) if weighted or dof < 1 else float(stats.t.ppf(0.975, dof))
    parts += ["<h2>Parameters per chain</h2>", paragraph(
        f"Camera frame, lengths in mm, angles in deg. 95 % interval = identified +- {k95:.3f} "
        f"sigma ({'normal: weighted, variances given' if weighted else f'Student t, {dof} dof'})"
        "; chains not identified keep the a-priori value.")]
    rows, fig_rows = [], []
    for c, vals in doc["parameters"].items():
        std = (doc.get("std") or {}).get(c, {})
        for p in order:
            v, unit = display(p, vals[p])
            a = display(p, apriori.get(c, {}).get(p, np.nan))[0]
            s = display(p, std[p])[0] if p in std else np.nan
            rows.append((c, p, unit, _f(a), _f(v), _f(s), _f(v - k95 * s), _f(v + k95 * s)))
            if p in std:
                fig_rows.append((f"{c}.{p}", v - a, k95 * s))
    parts.append(table(("chain", "parameter", "unit", "a priori", "identified", "sigma",
                        "95 % low", "95 % high"), rows, text_columns=3))
    if fig_rows:
        figure(parts, pngs, "parameters.png", figs.parameter_figure(fig_rows), "parameters")
    rms, unit = residual_rms_of(doc)
    uname, factor = JOINT_DISPLAY[unit]
    chains = ident.get("chains") or {}
    res = {c: v.get(f"residuals_{unit}", []) for c, v in chains.items()}
    parts += ["<h2>Residuals per pose and chain</h2>", paragraph(
        f"eps_i = q_i - q_c(X_i, xi) (eq. 1) at the solution, in {uname}; overall RMS "
        f"{rms * factor:.4f} {uname}.")]
    if res and any(res.values()):
        samples = doc["pose_set"]["samples"]
        idx = [s.get("index", k) for k, s in enumerate(samples)]
        rows = [(str(idx[i] if i < len(idx) else i),) + tuple(_f(res[c][i] * factor)
                                                           for c in res)
                for i in range(len(next(iter(res.values()))))]
        rows.append(("RMS",) + tuple(_f(v.get(f"residual_rms_{unit}", np.nan) * factor)
                                     for v in chains.values()))
        figure(parts, pngs, "residuals.png", figs.residuals_figure(res, uname, factor),
               "residuals")
        parts.append(table(("pose",) + tuple(res), rows))
    parts += criteria_section(doc)
    return parts, pngs


def criteria_section(doc):
    """The criteria of the plan (its planned poses) and of the measured poses (the result's)."""
    measured = doc.get("criteria") or {}
    planned_base = (doc.get("pose_set") or {}).get("planned_base") or []
    try:
        plan = criterion_values(settings_of(doc), planned_base) if planned_base else {}
    except OrthocalError as err:          # a plan the a-priori model cannot evaluate
        plan = {}
        note = f"the plan's criteria could not be evaluated: {err}"
    else:
        note = ""
    names = list(measured or plan)
    rows = [(k, CRITERIA_MEANING.get(k, ""), _f(plan.get(k), 5), _f(measured.get(k), 5))
            for k in names]
    out = ["<h2>Criteria</h2>", paragraph(
        f"Of the {len(planned_base)} planned poses and of the "
        f"{len((doc.get('pose_set') or {}).get('samples') or [])} measured ones, at the "
        "a-priori model with the configuration's scaling and noise bound.")]
    if note:
        out.append(paragraph(note, "warn"))
    return out + [table(("criterion", "meaning", "plan", "measured"), rows, text_columns=2)]


def validation_sections(doc):
    """The positioning error per held-out pose and axis, with the camera's interval."""
    rep, parts, pngs = doc["report"], [], {}
    e = np.asarray(rep["errors_m"], float).reshape(-1, 3) * 1e3
    samples = [Sample.from_dict(d) for d in doc.get("samples", [])]
    R = nominal(result_mechanism(doc)).R_bc        # camera -> base rotation of the frames
    # each sample's camera-frame variance (validation.window_variance) carried into the base
    # frame: Cov_base = R diag(var) R^T; the half-width of a component is 1.96 sigma
    var = window_variance(samples) if samples else np.zeros((0, 3))
    cov = np.einsum("ij,nj,kj->nik", R, var, R) if len(var) == len(e) else None
    half = (1.96 * np.sqrt(np.einsum("nii->ni", cov)) * 1e3 if cov is not None
            else np.full_like(e, np.nan))
    label = (doc.get("model_in_use") or {}).get("file") or "the a-priori (nominal) model"
    parts += ["<h2>Positioning error on held-out poses</h2>", paragraph(
        f"Model in use: {label}. e = X - P (measured minus commanded, base frame), mm; the "
        "interval of each component is +-1.96 sigma of its averaged camera measurement (the "
        "window's spread / sqrt(n) per camera axis, carried into the base frame).")]
    rows = [("RMS", _f(rep["rms_m"] * 1e3)), ("max", _f(rep["max_m"] * 1e3))]
    rows += [(f"RMS {a}", _f(r * 1e3)) for a, r in zip("xyz", rep["rms_axis_m"])]
    rows += [(f"mean {a}", _f(r * 1e3)) for a, r in zip("xyz", rep["mean_m"])]
    if "camera_rms_m" in rep:
        lo, hi = rep["rms_corrected_95_m"]
        rows += [("camera share (RMS)", _f(rep["camera_rms_m"] * 1e3)),
                 ("RMS without the camera's noise", _f(rep["rms_corrected_m"] * 1e3)),
                 ("its 95 % interval (Student t over the poses)",
                  f"{lo * 1e3:.4f} - {hi * 1e3:.4f}")]
    parts.append(table(("over the poses", "mm"), rows))
    figure(parts, pngs, "validation.png", figs.validation_figure(e, half), "validation")
    rows = [(str(k),) + tuple(f"{e[k, a]:.4f} +- {half[k, a]:.4f}" for a in range(3))
            + (_f(float(np.linalg.norm(e[k]))),) for k in range(len(e))]
    parts.append(table(("pose", "x", "y", "z", "|e|"), rows))
    return parts, pngs


def monitoring_sections(doc):
    """The drift test per window (drift.py) with its attribution, and the recommendation."""
    parts, pngs = [], {}
    w = doc.get("windows") or []
    test = doc.get("test") or {}
    first = doc.get("first_alarm_observation")
    verdict = ("drifting: first alarm at observation " + str(first)) if doc.get("drifting") \
        else "no drift detected"
    parts += ["<h2>Drift monitoring</h2>", paragraph(
        f"Windowed chi-square test (estimate/drift.py): windows of {test.get('window', '?')} "
        f"samples, {test.get('alpha_per_window', '?')} false alarms per window, prior learnt "
        f"over {test.get('baseline_windows', '?')} windows. Model in use: "
        f"{(doc.get('model_in_use') or {}).get('file') or 'a priori'}."),
        paragraph(verdict, "warn" if doc.get("drifting") else "ok")]
    if doc.get("recommendation"):
        parts.append(paragraph(doc["recommendation"], "warn"))
    if w:
        figure(parts, pngs, "drift.png", figs.drift_figure(
            [x["statistic"] for x in w], [x["threshold"] for x in w], [x["alarm"] for x in w]),
            "drift test")
    rows = []
    for k, x in enumerate(w, 1):
        sus = "; ".join(f"{n} {display(n.rsplit('.', 1)[-1], v)[0]:+.4f} "
                        f"{display(n.rsplit('.', 1)[-1], v)[1]} (z {z:.1f})"
                        for n, v, z in (x.get("suspects") or [])[:3])
        rows.append((str(k), "ALARM" if x["alarm"] else "-", f"{x['statistic']:.2f}",
                     f"{x['threshold']:.2f}", str(x["dof"]), str(x["n_obs"]),
                     _f(x.get("size_m", np.nan) * 1e3), sus or "-"))
    parts.append(table(("window", "alarm", "T", "threshold", "dof", "observations",
                        "drift size (mm)", "suspects: size (z)"), rows, text_columns=2))
    parts.append(paragraph("Suspects: each parameter alone fitted to the innovation, ranked by "
                           "|z| (drift.py); the drift size is the top suspect's workspace RMS "
                           "positioning change."))
    watch = doc.get("watch")
    if watch:
        un = {r: len(v) for r, v in (watch.get("unmonitored") or {}).items()}
        parts.append(paragraph(f"Watch session: move threshold "
                               f"{watch.get('move_threshold_m', 0) * 1e3:.3f} mm; samples not "
                               f"monitored: {un or 'none'}."))
    return parts, pngs


def integrity_section(info):
    """What reading the bag found (msg_bridge.bag.bag_info): CRCs, completeness, losses."""
    ok = not info["truncated"] and not info["warnings"]
    rows = [("bag", info["path"]), ("state (custom_data)", info.get("state") or "-"),
            ("messages", info["message_count"]),
            ("duration", f"{info['duration_ns'] / 1e9:.3f} s"),
            ("chunk CRCs checked", "yes" if info["crc_checked"] else "no"),
            ("complete", "yes" if not info["truncated"] else "no"),
            ("damaged chunks skipped", info["skipped_chunks"]),
            ("messages lost in them", info["skipped_messages"])]
    out = ["<h2>Bag integrity</h2>",
           paragraph("complete, every CRC held" if ok else
                     f"damaged: {info.get('problem') or '; '.join(info['warnings'])}",
                     "ok" if ok else "warn"),
           table(("", "value"), rows, text_columns=2)]
    out += [paragraph(f"warning: {w}", "warn") for w in info["warnings"]]
    topics = [(t, v["type"], v["count"]) for t, v in sorted(info["topics"].items())]
    return out + [table(("topic", "type", "messages"), topics, text_columns=2)]

