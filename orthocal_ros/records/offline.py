"""`orthocal identify --bag BAG`: re-identify a recorded run offline, with no ROS graph.

The samples are rebuilt from the recorded messages by the calibrator's own code
(store.extract_samples, i.e. store.try_extract, on the bag's target / joint_states /
board_pose streams, with the run settings and skipped poses read from the last
calibration_status message), then identified
and written with results.build_result. Same messages, same code: the parameters equal the live
run's to the last bit (the tests check 1e-9).

    orthocal identify --bag BAG [--weighted | --no-weighted] [--encoder-sigma S]
                      [--out FILE.yaml] [--compare LIVE.yaml] [--trust-data-file]
    orthocal validate --bag BAG [--out FILE.yaml] [--compare LIVE.yaml] [--trust-data-file]

A bag whose metadata.yaml disagrees with its data file (msg_bridge.bag.consistency: another
run's data file swapped in, edited counts, topics or times) is refused, naming each field
and both values; --trust-data-file identifies the data file as it is, with a warning (in the
result's `warnings` too).

The identification is the run's own (its settings weighted_identification and encoder_sigma,
recorded with the others); `--weighted` / `--no-weighted` and `--encoder-sigma` identify the
same samples otherwise (each sample's X_cov is rebuilt from the recorded board_pose
covariances, as the live run built it).

A watching session's bag (run_mode watch: no targets) is rebuilt by the still-period rule
(still.still_samples, with the move threshold and sample limit of its last status).
`validate` recomputes a validation run's positioning error (the `validate` service's bag) from
its samples, rebuilt the same way.
"""
import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np

from msg_bridge.bag import BagReader
from msg_bridge.diagnostics import diagnostic_status_from_msg
from msg_bridge.joints import joint_state_from_msg, joint_trajectory_from_msg
from msg_bridge.poses import (point_stamped_from_msg, pose_array_from_msg,
                              pose_with_covariance_from_msg, position_covariance)

from ..errors import BagError, BridgeError, InvalidInputError, OrthocalError
from ..progress import Progress
from ..estimate.result import joint_text, residual_rms_of
from ..model.mechanism import ANGLES
from ..estimate.validation import SCHEMA as VALIDATION_SCHEMA
from ..estimate.validation import build_validation_result, report_from_samples, report_text
from ..noise.configurations import commanded_joints, context, nominal
from ..samples.settings import RunSettings
from ..samples.still import still_samples
from ..samples.store import SampleStore, extract_samples
from ..samples.streams import BOARD_WIDTH, Stream, board_row
from .bag_args import TRUST_HELP, command_paths, print_checked
from .results import (SCHEMA, build_result, identify_samples, parameters_array,
                      refused_mismatch, refused_of_status, write_result)
from .result_files import same_run
from .run_topics import STATUS, relative, run_namespace

LARGE_BAG = 20_000           # messages: a few seconds of reading, so progress is shown
TRAJECTORY_TYPE = "trajectory_msgs/msg/JointTrajectory"


def open_bag(bag_path, trust_data_file=False, checked=None):
    """BagReader of a run's bag, refused (BagError) when metadata.yaml and the data file
    disagree unless trust_data_file; `checked` (a list) gets what the check says: 'warning:
    ...' for a trusted disagreement or a data file with no CRC, 'note: ...' for what it could
    not compare."""
    reader = BagReader(bag_path, trust_data_file=trust_data_file)
    if checked is not None:
        if reader.disagreement:
            checked.append(f"warning: {reader.disagreement}")
        checked.extend(f"note: {n}" for n in reader.consistency.notes)
        if reader.unchecked:             # no CRC: an edit in it cannot be detected
            checked.append(f"warning: {reader.unchecked}")
    return reader


def read_run(bag_path, warnings=None, lost_ranges=None, progress=False, trust_data_file=False,
             checked=None):
    """(settings, planned (N, 3), targets [(t, k, P)], joints Stream, boards Stream, skipped,
    last status values, run name, q_cmd_of) from a run's bag.

    q_cmd_of(P) gives the joints the run commanded for target P: read from the recorded joint
    trajectory of the same stamp (the model in use inverted it live), or, in a bag with no
    trajectory topic, the a-priori inverse. Frames are not checked again: the calibrator
    recorded only the messages it accepted (in its base_frame / camera_frame).

    A damaged chunk or a message that does not decode is skipped, not fatal: what was lost
    is appended to `warnings` (a list) so that the caller says the result is from the rest,
    and the log times it covered to `lost_ranges`. Targets are then numbered by the planned
    pose they name, since a lost target would shift a count. progress: show the reading of a
    bag of LARGE_BAG messages or more (progress.py: a bar on a terminal, lines in a log).
    trust_data_file, checked: see open_bag. The run's topics are found in whatever namespace
    it ran (run_topics.run_namespace: where its calibration_status is); a bag of two
    namespaces' runs is refused, naming them.
    """
    with open_bag(bag_path, trust_data_file, checked) as reader:
        ns = run_namespace(reader.topics, str(bag_path))    # the run's, from its topics
        messages = []
        with Progress(reader.message_count, f"reading {Path(bag_path).name}",
                      enabled=progress and reader.message_count >= LARGE_BAG) as bar:
            for m in reader.messages(skip_undecodable=True):
                messages.append(m)
                bar.update()
        lost = list(reader.warnings)
        if reader.truncated and not reader.skipped_chunks:
            lost.append(f"bag cut short or damaged: {reader.problem}")
        ranges = list(reader.lost_ranges)
    if warnings is not None:
        warnings.extend(lost)
    if lost_ranges is not None:
        lost_ranges.extend(ranges)
    statuses = [diagnostic_status_from_msg(m.msg).values for m in messages
                if relative(m.topic, ns) == STATUS]
    runs = [v for v in statuses if "setting.configuration" in v]
    if not runs and lost:
        raise BagError(f"{bag_path}: no calibration_status message with the run settings "
                       f"survived ({'; '.join(lost)}); nothing left to identify")
    if not runs:
        raise BagError(f"{bag_path} has no calibration_status message with the run settings; "
                       "is it a bag recorded by the calibrator?")
    last = runs[-1]
    settings = RunSettings.from_strings(last)
    names = (tuple(n for n in last.get("joint_names", "").split(",") if n)   # older bags: none
             or nominal(settings.mechanism).chain_names)
    joints, boards = Stream(3), Stream(BOARD_WIDTH)
    targets, planned, commanded, any_trajectory = [], None, {}, False
    for m in messages:
        name = relative(m.topic, ns)
        if name == "joint_states":
            s = joint_state_from_msg(m.msg, names)
            joints.append(s.stamp_ns, s.positions)
        elif name == "board_pose":
            s = pose_with_covariance_from_msg(m.msg, frame_id=None)
            boards.append(s.stamp_ns, board_row(s.position,
                                                position_covariance(s.covariance)))
        elif name == "target":
            t = point_stamped_from_msg(m.msg)
            targets.append((t.stamp_ns, len(targets), np.asarray(t.point)))
        elif name == "planned_poses":
            planned = pose_array_from_msg(m.msg, frame_id=None)
        elif m.msgtype == TRAJECTORY_TYPE:
            g = joint_trajectory_from_msg(m.msg, names)
            commanded[g.stamp_ns] = g.positions[-1]
            any_trajectory = True
    skipped = [int(i) for i in last.get("skipped", "").split(",") if i]
    if planned is None:
        planned = np.array([P for _, _, P in targets]).reshape(-1, 3)
    elif ranges and len(planned):
        targets = [(t, _planned_index(planned, P, k), P) for t, k, P in targets]
    by_point = {P.tobytes(): commanded.get(t) for t, _, P in targets}

    def q_cmd_of(P):
        if not any_trajectory:
            return commanded_joints(settings.configuration, P, settings.mechanism)
        q = by_point.get(np.asarray(P, float).tobytes())
        if q is None:                    # the model in use had no inverse: nothing was sent
            raise InvalidInputError(f"no joint trajectory was recorded for target {P.tolist()}")
        return q
    return (settings, planned, targets, joints, boards, skipped, last, last.get("run", ""),
            q_cmd_of)


def _planned_index(planned, P, fallback):
    """Index of the planned pose that target P names (its count when none matches)."""
    d = np.linalg.norm(np.asarray(planned, float) - P, axis=1)
    return int(np.argmin(d)) if d.min() < 1e-9 else fallback


def samples_from_bag(bag_path, warnings=None, progress=False, trust_data_file=False,
                     checked=None):
    """(SampleStore, settings, planned, skipped, last status, run name) rebuilt from the bag.

    From a bag with a hole (a skipped chunk or message) each pose is extracted on its own,
    and a pose whose data (target to the joint sample after its last board pose) overlaps
    the hole is dropped (counted in `warnings`): its settle test, board window or joint
    interpolation could otherwise reach across the missing data.
    """
    ranges = []
    settings, planned, targets, joints, boards, skipped, last, name, q_cmd = read_run(
        bag_path, warnings, ranges, progress, trust_data_file, checked)
    store = SampleStore()
    if last.get("monitor.watching") == "true":
        return (_watched(store, settings, joints, boards, last, ranges, warnings), settings,
                planned, skipped, last, name)
    if not ranges:
        for s in extract_samples(targets, joints, boards, settings, q_cmd, skipped):
            store.add(s)
        return store, settings, planned, skipped, last, name
    jt = np.asarray(joints.t)
    dropped = []
    for t, k, P in sorted(targets, key=lambda x: x[0]):
        for s in extract_samples([(t, k, P)], joints, boards, settings, q_cmd, skipped):
            end = jt[min(np.searchsorted(jt, s.t_last), len(jt) - 1)]
            if any(a <= end and b >= t for a, b in ranges):
                dropped.append(k)
            else:
                store.add(s)
    sampled = {smp.index for smp in store.samples}
    missing = [k for k in range(len(planned)) if k not in sampled and k not in set(skipped)]
    if (dropped or missing) and warnings is not None:
        warnings.append(f"poses without a sample: {missing} of {len(planned)} planned "
                        f"({len(dropped)} dropped as their data spans the lost part)")
    return store, settings, planned, skipped, last, name


def _watched(store, settings, joints, boards, last, ranges, warnings):
    """The samples of a watching session's bag (still.py), at most its sample limit; from a bag
    with a hole, those whose still period or window overlaps it are dropped."""
    try:
        threshold = float(last["watch.move_threshold_m"])
        limit = int(last.get("samples_planned", 0))
        cuts = [int(c) for c in last.get("watch.clock_cuts", "").split(",") if c]
    except (KeyError, ValueError) as err:
        raise BagError(f"a watching session's status lacks its move threshold ({err!r})"
                       ) from None
    samples = still_samples(joints, boards, settings, threshold, cuts)
    samples = samples[:limit] if limit else samples
    jt = np.asarray(joints.t)
    dropped = 0
    for s in samples:
        end = jt[min(np.searchsorted(jt, s.t_last), len(jt) - 1)]
        if any(a <= end and b >= s.t_target for a, b in ranges):
            dropped += 1
        else:
            store.add(s)
    if dropped and warnings is not None:
        warnings.append(f"{dropped} of {len(samples)} watched samples dropped as their data "
                        "spans the lost part")
    return store


def identify_bag(bag_path, weighted=None, encoder_sigma=None, progress=False,
                 trust_data_file=False, checked=None):
    """The result dict (results.py schema) of a recorded run, identified offline.

    weighted / encoder_sigma None: as the run was (its recorded settings); else they replace
    the run's weighted_identification / encoder_sigma (the result's settings say so).
    From a damaged bag it is identified from what is readable: `warnings` lists what was
    lost and run.reason says so; from a trusted disagreeing bag (open_bag) `warnings` says
    what metadata.yaml claimed.
    """
    lost, checked = [], [] if checked is None else checked
    store, settings, planned, skipped, last, name = samples_from_bag(
        bag_path, lost, progress, trust_data_file, checked)
    change = {k: v for k, v in (("weighted_identification", weighted),
                                ("encoder_sigma", encoder_sigma)) if v is not None}
    if change:
        settings = dataclasses.replace(settings, **change)
    try:
        ident = identify_samples(store, settings)
    except OrthocalError as err:
        if not lost:
            raise
        raise BagError(f"{bag_path}: too little survived to identify ({err}); lost: "
                       + "; ".join(lost)) from err
    state = last.get("state", "")
    reason = last.get("reason", "")
    if lost:
        reason = "; ".join(filter(None, [reason, "identified from a damaged bag: "
                                         + "; ".join(lost)]))
    res = build_result(ident, store, settings, planned, name=name,
                       state=state if state in ("done", "error", "cancelled") else "partial",
                       reason=reason, bag=str(bag_path), skipped=skipped)
    res["refused"] = refused_of_status(last)      # the live result's (results.py: why)
    trusted = [c.removeprefix("warning: ") for c in checked if c.startswith("warning: ")]
    if lost or trusted:
        res["warnings"] = trusted + lost
    return res


def validate_bag(bag_path, progress=False, trust_data_file=False, checked=None):
    """The validation result (validation.py schema orthocal.validation/1) of a recorded
    validation run, recomputed offline: the same samples, the same report (trust_data_file,
    checked: see open_bag)."""
    store, settings, planned, skipped, last, name = samples_from_bag(
        bag_path, None, progress, trust_data_file, checked)
    if last.get("kind") != "validation":
        raise BagError(f"{bag_path} is not a validation run's bag (calibration_status kind "
                       f"{last.get('kind', 'calibration')!r}); use orthocal identify --bag")
    if len(store) == 0:
        raise BagError(f"{bag_path} holds no measured held-out pose")
    label = last.get("validate.model", "")
    cfg, _ = context(settings.configuration, settings.chains, settings.mechanism)
    model = cfg.model
    if last.get("validate.model_params"):
        p = np.array([float(v) for v in last["validate.model_params"].split(",")])
        model = model.with_params(p.reshape(np.shape(model.params)))
    state = last.get("state", "")
    rep = report_from_samples(store.samples, model)
    res = build_validation_result(rep, store, settings, planned, model, label, name=name,
                                  state=state if state in ("validated", "error", "cancelled")
                                  else "partial", reason=last.get("reason", ""),
                                  bag=str(bag_path), skipped=skipped)
    res["refused"] = refused_of_status(last)
    trusted = [c.removeprefix("warning: ") for c in checked or () if c.startswith("warning: ")]
    if trusted:
        res["warnings"] = trusted
    return res


def main(argv=None):
    ap = argparse.ArgumentParser(prog="orthocal identify", description=__doc__.splitlines()[0])
    ap.add_argument("--bag", required=True, help="run bag folder (rosbag2 MCAP)")
    ap.add_argument("--out", help="write the result YAML here")
    ap.add_argument("--weighted", action=argparse.BooleanOptionalAction, default=None,
                    help="generalized least squares with each sample's camera covariance "
                         "(--no-weighted: ordinary least squares); default: as the run did")
    ap.add_argument("--encoder-sigma", type=float, metavar="S",
                    help="encoder noise, 1 sigma [m], for --weighted; default: the run's "
                         "setting (1e-5 in runs recorded before it existed)")
    ap.add_argument("--compare", help="a live result YAML to compare the parameters with")
    ap.add_argument("--trust-data-file", action="store_true", help=TRUST_HELP)
    a = ap.parse_args(argv)
    checked = []
    try:
        live = command_paths(a, SCHEMA)
        res = identify_bag(a.bag, a.weighted, a.encoder_sigma, True, a.trust_data_file,
                           checked)
        if live is not None:
            same_run(live, res, f"--compare {a.compare}")
    except (OrthocalError, BridgeError) as err:
        print_checked("orthocal identify", checked)
        print(f"orthocal identify: {err}", file=sys.stderr)
        return 1
    P = parameters_array(res)
    print_checked("orthocal identify", [c for c in checked if c.startswith("note: ")])
    for w in res.get("warnings", []):
        print(f"orthocal identify: warning: {w}", file=sys.stderr)
    print(f"{a.bag}: {len(res['pose_set']['samples'])} samples, residual RMS "
          f"{joint_text(*residual_rms_of(res))}"
          + (", weighted (encoder_sigma {:g} {}): reduced chi-square ".format(
              res["settings"]["encoder_sigma"], res["units"].get("joint", "m")) + ", ".join(
              f"{c} {v:.3g}" for c, v in res["reduced_chi2"].items()) if res["weighted"] else ""))

    def unit(k):                                  # lengths in mm, angles in degrees
        return np.degrees(1) if k in ANGLES else 1e3

    for c, vals in res["parameters"].items():
        std = res["std"].get(c, {})
        print(f"  {c}: " + ", ".join(
            f"{k}={v * unit(k):.4f}(+-{std.get(k, float('nan')) * unit(k):.4f})"
            for k, v in vals.items()) + "  [mm, deg]")
    if a.out:
        write_result(a.out, res)
        print(f"result: {a.out}")
    if a.compare:
        d = float(np.max(np.abs(P - parameters_array(live))))
        print(f"max |offline - live| = {d:.3g} (m or rad)")
        return 0 if d <= 1e-9 and not said_mismatch(res, live) else 3
    return 0


def validate_main(argv=None):
    ap = argparse.ArgumentParser(prog="orthocal validate",
                                 description="recompute a validation run's positioning error "
                                             "from its bag, offline")
    ap.add_argument("--bag", required=True, help="validation run bag folder (rosbag2 MCAP)")
    ap.add_argument("--out", help="write the validation YAML here")
    ap.add_argument("--compare", help="the live validation YAML to compare the report with")
    ap.add_argument("--trust-data-file", action="store_true", help=TRUST_HELP)
    a = ap.parse_args(argv)
    checked = []
    try:
        live = command_paths(a, VALIDATION_SCHEMA)
        res = validate_bag(a.bag, True, a.trust_data_file, checked)
        if live is not None:
            same_run(live, res, f"--compare {a.compare}")
    except (OrthocalError, BridgeError) as err:
        print_checked("orthocal validate", checked)
        print(f"orthocal validate: {err}", file=sys.stderr)
        return 1
    print_checked("orthocal validate", checked)
    model = res["model_in_use"]["file"] or "nominal model"
    print(f"{a.bag} ({model}): {report_text(res['report'])}")
    if a.out:
        write_result(a.out, res)
        print(f"result: {a.out}")
    if a.compare:
        whole, live = live, live["report"]
        keys = ("rms_m", "max_m", "rms_corrected_m")
        d = max(abs(res["report"][k] - live[k]) for k in keys if k in live)
        print(f"max |offline - live| = {d:.3g} m")
        return 0 if d <= 1e-12 and not said_mismatch(res, whole) else 3
    return 0


def said_mismatch(res, live):
    """Whether the refused counts differ from the live file's (said on stdout)."""
    text = refused_mismatch(res, live)
    if text:
        print(text)
    return bool(text)


if __name__ == "__main__":
    raise SystemExit(main())
