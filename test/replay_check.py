"""Replaying a recorded run into a fresh calibrator (follow mode), shared by the e2e tests."""
import signal
import subprocess
import sys
import time

INPUT_TOPICS = ["/orthocal/planned_poses", "/orthocal/target", "/orthocal/joint_states",
                "/orthocal/board_pose"]


def replay_into_fresh_calibrator(bag, tmp_path, ns="/rp", topics=INPUT_TOPICS, params=(),
                                 replay_args=(), replay_timeout=120):
    """bag_replay republishes the run's inputs under `ns`; a calibrator there follows them
    (with `params`, e.g. the live run's model_file:=...; bag_replay with `replay_args`, e.g.
    --rate 2 --clock).

    Returns (the replayed result dict, the bag_replay CompletedProcess).
    """
    from orthocal_ros.records.results import load_result
    remaps = [x for t in topics for x in ("-r", f"{t}:={ns}/{t.rsplit('/', 1)[1]}")]
    cal = subprocess.Popen(
        [sys.executable, "-m", "orthocal_ros.nodes.calibrator", "--ros-args", "-r", f"__ns:={ns}",
         "-p", "follow_targets:=true", "-p", f"data_root:={tmp_path}",
         "-p", f"bag_dir:={tmp_path / 'bags'}",
         "-p", f"output_dir:={tmp_path / 'results'}", "-p", "run_name:=replayed",
         # topic_timeout is liveness only (the samples are decided from stamps): with margin
         # for a reliable stream that stalls on a retransmission on a starved machine
         "-p", "samples_per_pose:=6", "-p", "settle_time:=0.05", "-p", "topic_timeout:=10.0",
         *(x for kv in params for x in ("-p", kv))],
        stdout=subprocess.DEVNULL, stderr=open(tmp_path / "calibrator.log", "w"))
    try:
        rep = subprocess.run(
            [sys.executable, "-m", "orthocal_ros.nodes.bag_replay", str(bag), "--topics",
             *topics, "--wait-for-subscribers", "1", "--wait-timeout", "30", *replay_args,
             "--ros-args", *remaps],
            capture_output=True, text=True, timeout=replay_timeout)
        assert rep.returncode == 0, rep.stderr[-2000:]
        out = tmp_path / "results" / "replayed.yaml"
        end = time.monotonic() + 30
        while not out.exists() and time.monotonic() < end and cal.poll() is None:
            time.sleep(0.1)          # waiting for a file the calibrator writes, not discovery
        assert out.exists(), "the fresh calibrator wrote no result"
        while time.monotonic() < end and not _complete(out):
            time.sleep(0.1)          # written, not yet whole (a long run's file)
    finally:
        cal.send_signal(signal.SIGINT)
        try:
            cal.wait(10)
        except subprocess.TimeoutExpired:
            cal.kill()
    return load_result(out), rep


def _complete(path):
    """Whether the result file is whole: it parses and ends with its last section."""
    from orthocal_ros.records.results import load_result
    try:
        return "identification" in (load_result(path) or {})
    except Exception:
        return False


def replay_diff(replayed, live, rep, tmp_path):
    """Which samples differ between the replayed and the live result (for the failure text)."""
    sa, sb = replayed["pose_set"]["samples"], live["pose_set"]["samples"]
    bi = {s["index"]: s for s in sb}
    lines = [f"replayed run {replayed['run']}: {len(sa)} samples skipped "
             f"{replayed['pose_set']['skipped']}; live "
             f"{len(sb)} skipped {live['pose_set']['skipped']}"]
    for s in sa:
        o = bi.get(s["index"])
        if o != s:
            keys = ("t_settle_ns", "t_first_ns", "t_last_ns", "n")
            lines.append(f"sample {s['index']}: replayed "
                         f"{ {k: s[k] for k in keys} } "
                         f"live {o and {k: o[k] for k in keys} }")
    log = (tmp_path / "calibrator.log").read_text()[-3000:]
    return "\n".join(lines) + "\nreplay: " + rep.stderr[-1500:] + "\ncalibrator log:\n" + log
