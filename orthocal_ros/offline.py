"""`orthocal identify --bag BAG`: re-identify a recorded run offline, with no ROS graph.

The samples are rebuilt from the recorded messages by the calibrator's own code
(session.extract_samples, i.e. session.try_extract, on the bag's target / joint_states /
board_pose streams, with the run settings and skipped poses read from the last
calibration_status message), then identified
and written with results.build_result. Same messages, same code: the parameters equal the live
run's to the last bit (the tests check 1e-9).

    orthocal identify --bag BAG [--out FILE.yaml] [--compare LIVE.yaml]
"""
import argparse
import sys

import numpy as np

from .errors import BagError, OrthocalError
from .configurations import commanded_joints
from .results import build_result, identify_samples, load_result, parameters_array, write_result
from .session import RunSettings, SampleStore, Stream, extract_samples

STATUS = "calibration_status"


def _suffix(topic):
    return topic.rsplit("/orthocal/", 1)[-1].lstrip("/")


def read_run(bag_path, warnings=None, lost_ranges=None):
    """(settings, planned (N, 3), targets [(t, k, P)], joints Stream, boards Stream, skipped,
    last status values, run name) from a run's bag.

    A damaged chunk or a message that does not decode is skipped, not fatal: what was lost
    is appended to `warnings` (a list) so that the caller says the result is from the rest,
    and the log times it covered to `lost_ranges`. Targets are then numbered by the planned
    pose they name, since a lost target would shift a count.
    """
    from msg_bridge import convert
    from msg_bridge.bag import BagReader

    joints, boards = Stream(3), Stream(3)
    targets, planned, statuses = [], None, []
    with BagReader(bag_path) as reader:
        messages = list(reader.messages(skip_undecodable=True))
        lost = list(reader.warnings)
        if reader.truncated and not reader.skipped_chunks:
            lost.append(f"bag cut short or damaged: {reader.problem}")
        ranges = list(reader.lost_ranges)
    if warnings is not None:
        warnings.extend(lost)
    if lost_ranges is not None:
        lost_ranges.extend(ranges)
    for m in messages:
        name = _suffix(m.topic)
        if name == "joint_states":
            s = convert.joint_state_from_msg(m.msg)
            joints.append(s.stamp_ns, s.positions)
        elif name == "board_pose":
            s = convert.pose_with_covariance_from_msg(m.msg)
            boards.append(s.stamp_ns, s.position)
        elif name == "target":
            t = convert.point_stamped_from_msg(m.msg, frame_id=convert.FRAME_BASE)
            targets.append((t.stamp_ns, len(targets), np.asarray(t.point)))
        elif name == "planned_poses":
            planned = convert.pose_array_from_msg(m.msg)
        elif name == STATUS:
            statuses.append(convert.diagnostic_status_from_msg(m.msg).values)
    runs = [v for v in statuses if "setting.configuration" in v]
    if not runs and lost:
        raise BagError(f"{bag_path}: no calibration_status message with the run settings "
                       f"survived ({'; '.join(lost)}); nothing left to identify")
    if not runs:
        raise BagError(f"{bag_path} has no calibration_status message with the run settings; "
                       "is it a bag recorded by the calibrator?")
    last = runs[-1]
    settings = RunSettings.from_strings(last)
    skipped = [int(i) for i in last.get("skipped", "").split(",") if i]
    if planned is None:
        planned = np.array([P for _, _, P in targets]).reshape(-1, 3)
    elif ranges and len(planned):
        targets = [(t, _planned_index(planned, P, k), P) for t, k, P in targets]
    return settings, planned, targets, joints, boards, skipped, last, last.get("run", "")


def _planned_index(planned, P, fallback):
    """Index of the planned pose that target P names (its count when none matches)."""
    d = np.linalg.norm(np.asarray(planned, float) - P, axis=1)
    return int(np.argmin(d)) if d.min() < 1e-9 else fallback


def samples_from_bag(bag_path, warnings=None):
    """(SampleStore, settings, planned, skipped, last status, run name) rebuilt from the bag.

    From a bag with a hole (a skipped chunk or message) each pose is extracted on its own,
    and a pose whose data (target to the joint sample after its last board pose) overlaps
    the hole is dropped (counted in `warnings`): its settle test, board window or joint
    interpolation could otherwise reach across the missing data.
    """
    ranges = []
    settings, planned, targets, joints, boards, skipped, last, name = read_run(
        bag_path, warnings, ranges)
    store = SampleStore()
    q_cmd = lambda P: commanded_joints(settings.configuration, P)   # noqa: E731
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


def identify_bag(bag_path):
    """The result dict (results.py schema) of a recorded run, identified offline.

    From a damaged bag it is identified from what is readable: `warnings` lists what was
    lost and run.reason says so.
    """
    lost = []
    store, settings, planned, skipped, last, name = samples_from_bag(bag_path, lost)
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
                       state=state if state in ("done", "error") else "partial",
                       reason=reason, bag=str(bag_path), skipped=skipped)
    if lost:
        res["warnings"] = lost
    return res


def main(argv=None):
    ap = argparse.ArgumentParser(prog="orthocal identify", description=__doc__.splitlines()[0])
    ap.add_argument("--bag", required=True, help="run bag folder (rosbag2 MCAP)")
    ap.add_argument("--out", help="write the result YAML here")
    ap.add_argument("--compare", help="a live result YAML to compare the parameters with")
    a = ap.parse_args(argv)
    try:
        res = identify_bag(a.bag)
    except OrthocalError as err:
        print(f"orthocal identify: {err}", file=sys.stderr)
        return 1
    P = parameters_array(res)
    for w in res.get("warnings", []):
        print(f"orthocal identify: warning: {w}", file=sys.stderr)
    print(f"{a.bag}: {len(res['pose_set']['samples'])} samples, residual RMS "
          f"{res['residual_rms_m'] * 1e3:.4f} mm")
    for c, vals in res["parameters"].items():
        std = res["std"].get(c, {})
        print(f"  {c}: " + ", ".join(
            f"{k}={v * (1e3 if k in ('L', 'mb_x', 'mb_y', 'mb_z') else np.degrees(1)):.4f}"
            f"(+-{std.get(k, float('nan')) * (1e3 if k in ('L', 'mb_x', 'mb_y', 'mb_z') else np.degrees(1)):.4f})"
            for k, v in vals.items()) + "  [mm, deg]")
    if a.out:
        write_result(a.out, res)
        print(f"result: {a.out}")
    if a.compare:
        d = float(np.max(np.abs(P - parameters_array(load_result(a.compare)))))
        print(f"max |offline - live| = {d:.3g} (m or rad)")
        return 0 if d <= 1e-9 else 3
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
