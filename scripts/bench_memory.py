"""Memory of a long session and of a bag's finalise (issue 22 item 6).

    .venv/bin/python scripts/bench_memory.py watch [--seconds 120] [--joint-hz 2000]
        [--pose-hz 200] [--code DIR] [--json]
    .venv/bin/python scripts/bench_memory.py core [--messages 1000000] [--code DIR]
    .venv/bin/python scripts/bench_memory.py finalise [--mb 25 100 200] [--joints 3]
        [--no-hold] [--json]

watch: a real calibrator process (`python -m orthocal_ros.nodes.calibrator`, its code from
--code: this tree by default, another checkout to compare) in run_mode watch, with a model
file calibrated here first (a simulated planned run, as test_watch does), fed by
bench_calibrator_load's publisher process (pre-serialised joint_states at --joint-hz and
board_pose at --pose-hz, reliable; the joints never stand still, the worst case for what a
stream keeps). The calibrator's RSS (/proc VmRSS) is sampled every second; reported: RSS
after warm-up (the first fifth of the stream) and at the end, and the growth per million
joint messages.

core: the same session without ROS (a WatchRun fed readings in-process, ticked every 10 ms
of stamps), so the streams' growth is measured without the losses a loaded machine causes:
RSS and the streams' row counts every tenth of --messages.

finalise: for each size, a child process records a bag of that many MB of 3-joint
JointState messages with msg_bridge.bag.BagRecorder and closes it (the journal streamed into
the final bag): its peak RSS (ru_maxrss) before and after close(). For comparison, another
child reads that bag whole (msg_bridge.bag.stream.read_mcap, as close() read its journal
before) and writes it again: the memory that holding the messages costs.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CODE = Path(os.environ.get("ORTHOCAL_BENCH_CODE", ROOT))   # core --code: another checkout's
if str(CODE) not in sys.path:
    sys.path.insert(0, str(CODE))

from orthocal_ros import ros_env

ros_env.apply()                   # loopback DDS before rclpy is imported (children inherit it)

NS = "/orthocal"
LOAD = ROOT / "scripts" / "bench_calibrator_load.py"


def rss_mb(pid):
    """Resident set size of a process [MB] (VmRSS), None once it is gone."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


# ------------------------------------------------------------------------------ watch
def _model_file(d):
    """A calibration result of the simulated cell (the model the watch session checks)."""
    sys.path.insert(0, str(ROOT / "test"))
    from test_runs import Cell                     # the simulated cell of the unit tests
    from orthocal_ros.calibrator.actions import WriteFile
    from orthocal_ros.calibrator.planned import CalibrationRun
    from orthocal_ros.calibrator.qualification import qualification_poses
    from orthocal_ros.records import results
    from orthocal_ros.samples.settings import RunSettings
    run = CalibrationRun("cal", RunSettings(samples_per_pose=4, settle_time=0.03),
                         qualification_poses(1, 18), 10.0, move_timeout=2.0, topic_timeout=0.5,
                         bag="bags/cal", result_path=str(d / "cal.yaml"))
    cell = Cell(run, seed=3).start().advance(limit_s=60)
    (w,) = cell.of(WriteFile)
    results.write_result(d / "cal.yaml", w.content)
    return d / "cal.yaml"


def watch(seconds=120.0, joint_hz=2000.0, pose_hz=200.0, code=None):
    import yaml
    from orthocal_ros.demo import Client
    sys.path.insert(0, str(ROOT / "scripts"))
    from bench_calibrator_load import _next_report, _reports
    tmp = tempfile.TemporaryDirectory(prefix="bench_memory_")
    d = Path(tmp.name)
    model = _model_file(d)
    pfile = d / "params.yaml"
    pfile.write_text(yaml.safe_dump({f"{NS}/calibrator": {"ros__parameters": {
        "data_root": str(d), "bag_dir": str(d / "bags"), "output_dir": str(d / "results"),
        "run_name": "watch", "run_mode": "watch", "model_file": str(model),
        "topic_timeout": 60.0}}}))
    src = Path(code).resolve() if code else ROOT
    env = dict(os.environ, PYTHONPATH=str(src))
    # cwd too: `python -m` puts the working directory before PYTHONPATH on sys.path
    cal = subprocess.Popen([sys.executable, "-m", "orthocal_ros.nodes.calibrator", "--ros-args",
                            "--params-file", str(pfile)], stdout=subprocess.DEVNULL,
                           stderr=subprocess.STDOUT, start_new_session=True, env=env, cwd=src)
    pub = subprocess.Popen([sys.executable, str(LOAD), "--publisher", "--seconds", str(seconds),
                            "--joint-hz", str(joint_hz), "--pose-hz", str(pose_hz)],
                           stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    client = Client("memory_driver")
    samples = []
    try:
        reports = _reports(pub)
        ready = _next_report(client, reports, 60)
        if not ready or "ready" not in ready:
            raise RuntimeError(f"publisher failed: {ready}")
        res = client.call("calibrate")
        if not res.success:
            raise RuntimeError(f"calibrate refused: {res.message}")
        client.wait_for(lambda: client.status is not None
                        and client.status.values.get("state") == "watching", 60, "watching")
        pub.stdin.write("go\n")
        pub.stdin.flush()
        t0 = time.monotonic()
        report = None
        while report is None:
            client.spin_for(1.0)
            samples.append((time.monotonic() - t0, rss_mb(cal.pid)))
            try:
                report = reports.get_nowait()
            except Exception:      # queue.Empty: still streaming
                report = None
        client.spin_for(2.0)
        samples.append((time.monotonic() - t0, rss_mb(cal.pid)))
        status = client.status
        client.call("cancel")
    finally:
        try:
            pub.stdin.write("\n")
            pub.stdin.flush()
        except (BrokenPipeError, ValueError):
            pass
        client.close()
        for p in (cal, pub):
            if p.poll() is None:
                if p is cal:
                    os.killpg(p.pid, signal.SIGINT)
                try:
                    p.wait(30)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
        tmp.cleanup()
    sent = report["sent"]["joint_states"]
    warm = [r for t, r in samples if t >= seconds / 5 and r is not None]
    first, last = warm[0], warm[-1]
    return {"seconds": seconds, "joint_hz": joint_hz, "pose_hz": pose_hz,
            "code": str(code or ROOT), "joint_messages": sent,
            "rss_mb": [[round(t, 1), r] for t, r in samples],
            "rss_after_warmup_mb": first, "rss_end_mb": last, "rss_max_mb": max(warm),
            "growth_percent": 100 * (last - first) / first,
            "growth_mb_per_million": (last - first) / (sent * 0.8 / 1e6),
            "state": status.values.get("state") if status else None,
            "status": status.message if status else None}


# ------------------------------------------------------------------------------- core
def _child_core(n, joint_hz=2000.0, pose_hz=200.0):
    """Child: a WatchRun (no ROS) fed n moving joint readings and the board poses between,
    ticked every 10 ms of stamps: RSS every n / 10 readings and the streams' row counts."""
    import numpy as np
    from orthocal_ros.calibrator.monitor import WatchRun, calibration_covariance
    from orthocal_ros.noise import configurations
    from orthocal_ros.records import results
    from orthocal_ros.samples.settings import RunSettings
    with tempfile.TemporaryDirectory() as d:
        res = results.load_result(_model_file(Path(d)))
    cfg, _ = configurations.context(1, (0, 1, 2))
    model = cfg.model.with_params(results.parameters_array(res))
    run = WatchRun("w", RunSettings(), 0.0, model, "cal.yaml",
                   calibration_covariance(res, model), 10, 1e-4, 1e-3, 0, bag="b",
                   result_path="r.yaml", topic_timeout=1e9)
    run.start(0.0, 0)
    q = np.array([0.0, 0.01, -0.02])
    cov = np.eye(3) * 1e-8
    dt, every = int(1e9 / joint_hz), int(round(joint_hz / pose_hz))
    rows = []
    for k in range(n):
        t = 10**9 + k * dt
        q[0] = 1e-3 * (k % 1000)                     # always moving
        run.joint_reading(t, q, 1.0)
        if k % every == 0:
            run.board_pose(t, np.array([0.0, 0.0, 0.5]), 1.0, cov)
        if k % int(joint_hz / 100) == 0:
            run.tick(1.0, t)
        if (k + 1) % (n // 10) == 0:
            rows.append([k + 1, rss_mb(os.getpid()), len(run.joints), len(run.boards)])
    print(json.dumps({"code": str(CODE), "rows": rows}))


def core(n=1_000_000, code=None):
    env = dict(os.environ, ORTHOCAL_BENCH_CODE=str(Path(code).resolve() if code else ROOT))
    out = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--child-core",
                          str(n)], capture_output=True, text=True, check=True, env=env)
    r = json.loads(out.stdout.strip().splitlines()[-1])
    warm, end = r["rows"][1][1], r["rows"][-1][1]
    r.update(growth_percent=100 * (end - warm) / warm,
             growth_mb_per_million=(end - warm) / ((r["rows"][-1][0] - r["rows"][1][0]) / 1e6))
    return r


# --------------------------------------------------------------------------- finalise
def _child_record(path, mb, joints=3):
    """Child: record `mb` MB of joint_states (of `joints` joints) and close; peak RSS
    before/after close [MB]."""
    import numpy as np
    from msg_bridge.bag import BagRecorder
    from msg_bridge.cdr import to_cdr
    from msg_bridge.joints import joint_state_to_msg
    from orthocal_ros.model.orthoglide import CHAINS
    names = CHAINS if joints == 3 else [f"joint_{i}" for i in range(joints)]
    raw = bytes(to_cdr(joint_state_to_msg(0, np.linspace(0.1, 0.3, joints), names)))
    n = int(mb * 1e6 / (len(raw) + 40))           # + the journal's per-message record
    rec = BagRecorder(path, {"/j": "sensor_msgs/msg/JointState"}, metadata_interval=None)
    for k in range(n):
        rec.write("/j", raw, 10**18 + k * 500_000)
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    t = time.monotonic()
    rec.close()
    after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    size = sum(f.stat().st_size for f in Path(path).glob("*.mcap")) / 1e6
    print(json.dumps({"messages": n, "bag_mb": size, "peak_before_close_mb": before,
                      "peak_after_close_mb": after, "close_s": time.monotonic() - t}))


def _child_hold(path):
    """Child: read the bag whole and write it again (the former finalise); peak RSS [MB]."""
    from msg_bridge.bag.metadata import TopicInfo
    from msg_bridge.bag.stream import read_mcap
    from msg_bridge.bag.typesys import type_hash
    from msg_bridge.bag.writer import write_bag
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    mcap = next(Path(path).glob("*.mcap"))
    res = read_mcap(mcap)
    typ = "sensor_msgs/msg/JointState"
    topics = {ch.topic: TopicInfo(ch.topic, typ, 0, [], type_hash(typ))
              for ch in res.channels.values()}
    out = Path(path).parent / (Path(path).name + "_again")
    out.mkdir()
    write_bag(out, topics, ((res.channel_topics[m.channel_id], m.log_time, m.data)
                            for m in res.messages), {})
    after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(json.dumps({"peak_before_mb": before, "peak_after_mb": after}))


def _child(args):
    out = subprocess.run([sys.executable, str(Path(__file__).resolve()), *args],
                         capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def finalise(sizes=(25, 100, 200), joints=3, hold=True):
    rows = []
    for mb in sizes:
        with tempfile.TemporaryDirectory(prefix="bench_finalise_") as d:
            bag = str(Path(d) / "bag")
            r = _child(["--child-record", bag, str(mb), str(joints)])
            h = _child(["--child-hold", bag]) if hold else {"peak_after_mb": float("nan"),
                                                            "peak_before_mb": 0.0}
            rows.append({"bag_mb": r["bag_mb"], "messages": r["messages"],
                         "close_s": r["close_s"],
                         "streamed_close_extra_mb": r["peak_after_close_mb"]
                         - r["peak_before_close_mb"],
                         "streamed_peak_mb": r["peak_after_close_mb"],
                         "held_peak_extra_mb": h["peak_after_mb"] - h["peak_before_mb"]})
    return rows


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "--child-record":
        return _child_record(argv[1], float(argv[2]), int(argv[3]))
    if argv and argv[0] == "--child-core":
        return _child_core(int(argv[1]))
    if argv and argv[0] == "--child-hold":
        return _child_hold(argv[1])
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", choices=("watch", "core", "finalise"))
    ap.add_argument("--messages", type=int, default=1_000_000, help="core: joint readings")
    ap.add_argument("--seconds", type=float, default=120.0)
    ap.add_argument("--joint-hz", type=float, default=2000.0)
    ap.add_argument("--pose-hz", type=float, default=200.0)
    ap.add_argument("--code", default=None, help="the calibrator's code (another checkout)")
    ap.add_argument("--mb", type=float, nargs="+", default=[25, 100, 200])
    ap.add_argument("--joints", type=int, default=3,
                    help="joints per finalise message (more: bigger messages, fewer of them)")
    ap.add_argument("--no-hold", action="store_true", help="finalise: skip the comparison")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    if a.what == "watch":
        r = watch(a.seconds, a.joint_hz, a.pose_hz, a.code)
        if a.json:
            print(json.dumps(r))
        else:
            print(f"watch session {r['seconds']:g} s, {r['joint_messages']} joint_states at "
                  f"{r['joint_hz']:g} Hz ({r['code']}): RSS {r['rss_after_warmup_mb']:.1f} MB "
                  f"after warm-up, {r['rss_end_mb']:.1f} MB at the end (max "
                  f"{r['rss_max_mb']:.1f}): {r['growth_percent']:+.1f} %, "
                  f"{r['growth_mb_per_million']:+.1f} MB per million messages; {r['status']}")
        return 0
    if a.what == "core":
        r = core(a.messages, a.code)
        if a.json:
            print(json.dumps(r))
        else:
            for k, rss, nj, nb in r["rows"]:
                print(f"{k:>9} joint readings: RSS {rss:.1f} MB, streams {nj} joint / {nb} "
                      "board rows")
            print(f"{r['code']}: {r['growth_percent']:+.1f} % after warm-up, "
                  f"{r['growth_mb_per_million']:+.1f} MB per million readings")
        return 0
    rows = finalise(a.mb, a.joints, not a.no_hold)
    if a.json:
        print(json.dumps(rows))
    else:
        for r in rows:
            print(f"bag {r['bag_mb']:.0f} MB ({r['messages']} messages): streamed close "
                  f"+{r['streamed_close_extra_mb']:.1f} MB over the recording's peak (peak "
                  f"{r['streamed_peak_mb']:.0f} MB, {r['close_s']:.1f} s); holding it whole "
                  f"+{r['held_peak_extra_mb']:.0f} MB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
