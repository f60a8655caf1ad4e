"""`orthocal bringup` as a user starts it: the default layout keeps the streams at their rates
while the planner computes, a run driven from an outside client ends `done`, signals stop every
node cleanly, and a node that dies is named and restarted (or, past the bound, the suite is
stopped).

The planner gets 200 restarts so that plan_poses lasts seconds (several hundred joint_states)
and the rates are measured over a window worth measuring; motion and settling are fast
(demo.suite_params(fast=True) without its faster camera) so the run stays short. Stream rates
count messages by stamp (what the simulators published), so a slow client cannot fail them;
a miss needs the publishing processes to lose more than 10 % of their timer ticks, i.e. over
0.3 s of CPU denied per 3 s of planning (the window is asserted to be at least that long).
That is what the planner's own process cannot do to them here; other jobs that load the
machine well beyond its cores can, and then this test fails with the rates they left.
"""
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.ros

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))

TOLERANCE = 0.10          # the bound on the rates while planning
MIN_PLAN_WINDOW_S = 3.0   # shorter, and +-1 message at the edges is no longer small


def _children(pid):
    """{pid: command line} of the direct children of a process (from /proc)."""
    out = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            if ppid == pid:
                out[int(d.name)] = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except (OSError, ValueError, IndexError):
            continue
    return out


def _alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:      # a zombie awaiting its parent's wait() is dead too
        return (Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]) != "Z"
    except OSError:
        return False


def _params(d, restarts):
    from orthocal_ros.demo import suite_params
    # restarts alone, all of them (no tempering, a budget they fit in)
    p = suite_params(configuration=1, criterion="C3", poses=18, restarts=restarts,
                     bag_dir=str(d / "bags"), output_dir=str(d / "results"),
                     planner={"tempering_walks": 0, "time_budget": 120.0})
    fast = suite_params(fast=True)
    for node in ("/orthocal/encoder_sim", "/orthocal/calibrator"):
        p[node]["ros__parameters"].update(
            {k: v for k, v in fast[node]["ros__parameters"].items()
             if k in ("max_speed", "settle_time", "samples_per_pose", "move_timeout")})
    return p


def _stop(proc, sig=signal.SIGINT, timeout=20.0):
    if proc.poll() is None:
        proc.send_signal(sig)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
            raise
    return proc.returncode


@pytest.fixture(scope="module")
def bringup(tmp_path_factory):
    from bench_bringup import StreamMonitor, start_bringup, stop_bringup, wait_streams
    from orthocal_ros.demo import Client
    d = tmp_path_factory.mktemp("bringup")
    params = _params(d, restarts=200)
    proc = start_bringup(params, "processes", d, log=open(d / "bringup.log", "w"))
    client = Client("bringup_test_client")
    monitor = StreamMonitor(client.node)
    try:
        wait_streams(client, monitor)
        yield proc, client, monitor, params, d
    finally:
        client.close()
        stop_bringup(proc)


@pytest.fixture(scope="module")
def run(bringup):
    from bench_bringup import one_run
    _, client, monitor, _, _ = bringup
    return one_run(client, monitor, run_timeout=120.0)


def test_default_bringup_is_one_process_per_node(bringup):
    proc = bringup[0]
    cmds = sorted(c.split("--child orthocal_ros.nodes.")[1].split()[0]
                  for c in _children(proc.pid).values() if "--child" in c)
    assert cmds == ["calibrator", "camera_sim", "encoder_sim", "planner", "visualizer"]


def test_run_from_an_outside_client_ends_done(run):
    assert run["state"] == "done", run
    assert int(run["samples"]) == 18


def test_stream_rates_stay_nominal_while_planning(bringup, run):
    _, _, _, params, _ = bringup
    nominal = {"joint_states": params["/orthocal/encoder_sim"]["ros__parameters"]["rate_hz"],
               "board_pose": params["/orthocal/camera_sim"]["ros__parameters"]["rate_hz"]}
    assert run["plan_s"] >= MIN_PLAN_WINDOW_S, run["plan_s"]
    for s, hz in nominal.items():
        got = run["planning"][s]["rate_hz"]
        assert abs(got / hz - 1) <= TOLERANCE, (s, got, hz, run["planning"], run["plan_s"])


def test_sigint_stops_every_node_and_exits_0(bringup, run):
    """Last user of the module's bringup: Ctrl-C as a terminal would send it."""
    proc = bringup[0]
    kids = list(_children(proc.pid))
    assert len(kids) == 5
    assert _stop(proc, signal.SIGINT) == 0
    assert not [k for k in kids if _alive(k)]


def _small_bringup(tmp_path, nodes, *flags):
    """bringup of `nodes` (with both simulators), up and streaming; (proc, client)."""
    from bench_bringup import StreamMonitor, wait_streams
    from orthocal_ros.demo import Client
    proc = subprocess.Popen([sys.executable, "-m", "orthocal_ros.nodes.bringup", "--nodes", nodes,
                             *flags],
                            stdout=subprocess.DEVNULL, stderr=open(tmp_path / "stderr.log", "w"),
                            start_new_session=True)
    client = Client("bringup_small_client")
    try:
        wait_streams(client, StreamMonitor(client.node))
    except Exception:
        client.close()
        _stop(proc)
        raise
    return proc, client


def test_sigterm_stops_every_node_and_exits_0(tmp_path):
    proc, client = _small_bringup(tmp_path, "encoder_sim,camera_sim")
    client.close()
    kids = list(_children(proc.pid))
    assert len(kids) == 2
    assert _stop(proc, signal.SIGTERM) == 0, (tmp_path / "stderr.log").read_text()
    assert not [k for k in kids if _alive(k)]


def _child(pid, node):
    (k,) = [k for k, c in _children(pid).items() if f"orthocal_ros.nodes.{node} " in c + " "]
    return k


def _wait(pred, timeout, what):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        got = pred()
        if got:
            return got
        time.sleep(0.05)
    raise TimeoutError(what)


def _new_child(pid, node, old):
    def new():
        try:
            k = _child(pid, node)
        except ValueError:
            return None
        return k if k != old else None
    return _wait(new, 30, f"{node} restarted")


def test_a_node_that_dies_is_named_and_restarted_and_the_others_keep_running(tmp_path):
    from bench_bringup import StreamMonitor
    proc, client = _small_bringup(tmp_path, "encoder_sim,camera_sim", "--respawn-delay", "0.5")
    try:
        enc, cam = _child(proc.pid, "encoder_sim"), _child(proc.pid, "camera_sim")
        t0 = time.monotonic()
        os.kill(cam, signal.SIGKILL)
        cam2 = _new_child(proc.pid, "camera_sim", cam)
        restarted_s = time.monotonic() - t0
        monitor = StreamMonitor(client.node)
        client.wait_for(lambda: len(monitor.seen["board_pose"]) >= 5, 60,
                        "board_pose from the restarted camera_sim")
        back_s = time.monotonic() - t0
        assert proc.poll() is None and _alive(enc) and _child(proc.pid, "encoder_sim") == enc
        err = (tmp_path / "stderr.log").read_text()
        assert "node camera_sim exited with signal SIGKILL; restarting it in 0.5 s" in err, err
        assert f"node camera_sim restarted (pid {cam2}; restart 1 of at most 3 within 60 s)" \
            in err, err
        print(f"camera_sim restarted {restarted_s:.2f} s after kill -9, board_pose back after "
              f"{back_s:.2f} s")
    finally:
        client.close()
        code = _stop(proc)
    assert code == 0, (tmp_path / "stderr.log").read_text()


def test_bringup_gives_up_after_max_restarts_and_stops_the_others(tmp_path):
    proc, client = _small_bringup(tmp_path, "encoder_sim,camera_sim", "--respawn-delay", "0.2",
                                  "--max-restarts", "1")
    client.close()
    try:
        enc, cam = _child(proc.pid, "encoder_sim"), _child(proc.pid, "camera_sim")
        os.kill(cam, signal.SIGKILL)
        cam2 = _new_child(proc.pid, "camera_sim", cam)
        os.kill(cam2, signal.SIGKILL)
        code = proc.wait(30)
    finally:
        _stop(proc)
    err = (tmp_path / "stderr.log").read_text()
    assert code != 0
    assert ("node camera_sim exited with signal SIGKILL; restarted 1 times within 60 s "
            "(--max-restarts 1): giving up, stopping the others") in err, err
    assert not _alive(enc) and not _alive(cam2)


def test_max_restarts_0_stops_the_suite_at_the_first_death(tmp_path):
    proc, client = _small_bringup(tmp_path, "encoder_sim,camera_sim", "--max-restarts", "0")
    client.close()
    kids = _children(proc.pid)
    try:
        os.kill(_child(proc.pid, "camera_sim"), signal.SIGKILL)
        code = proc.wait(15)
    finally:
        _stop(proc)
    err = (tmp_path / "stderr.log").read_text()
    assert code != 0
    assert "node camera_sim exited with signal SIGKILL; restarts are off (--max-restarts 0)" \
        in err, err
    assert not [k for k in kids if _alive(k)]


def test_a_bad_parameter_is_not_restarted(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "orthocal_ros.nodes.bringup", "--nodes",
                           "encoder_sim,planner", "--ros-args", "-p", "num_poses:=-3"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert "orthocal planner: bad parameter num_poses: must be an integer >= 7, not -3" in \
        proc.stderr
    assert ("node planner exited with code 2; its parameters are bad, a restart cannot help: "
            "giving up") in proc.stderr
    assert "restarting" not in proc.stderr


def start_run(client):
    """plan_poses, then calibrate once the plan has reached the calibrator; the run's name."""
    r = client.call("plan_poses", timeout=120)
    assert r.success, r.message
    end = time.monotonic() + 20
    while True:
        r = client.call("calibrate")
        if r.success or "no planned poses" not in r.message or time.monotonic() > end:
            break
        client.spin_for(0.2)
    assert r.success, r.message
    return r.message.split()[2].rstrip(":")


@pytest.mark.fault
@pytest.mark.parametrize("topic_timeout", [3.0, 10.0])
def test_camera_killed_mid_run_never_gives_a_bad_done(tmp_path, topic_timeout, fault):
    """kill -9 camera_sim during a run: it is restarted, the calibrator keeps its process and
    its run, and the run ends either done with parameters within bounds or with ERROR. With
    the default topic_timeout (3 s) the gap ends the run; with 10 s the run goes on with the
    restarted camera (a new writer, not a second suite) and must end done and right."""
    import numpy as np

    from bench_bringup import StreamMonitor, start_bringup, wait_streams
    from orthocal_ros.demo import Client
    from orthocal_ros.study.truth_report import truth_params
    from orthocal_ros.records.results import load_result, parameters_array
    params = _params(tmp_path, restarts=2)
    params["/orthocal/calibrator"]["ros__parameters"]["topic_timeout"] = topic_timeout
    proc = start_bringup(params, "processes", tmp_path, log=open(tmp_path / "stderr.log", "w"))
    client = Client("bringup_kill_client")
    try:
        wait_streams(client, StreamMonitor(client.node))
        cal, cam = _child(proc.pid, "calibrator"), _child(proc.pid, "camera_sim")
        run = start_run(client)
        client.wait_for(lambda: client.status.values.get("run") == run and int(
            client.status.values.get("samples_collected", 0)) >= 3, 120, "3 samples")
        os.kill(cam, signal.SIGKILL)
        _new_child(proc.pid, "camera_sim", cam)
        client.wait_for(lambda: client.status.values.get("run") == run and
                        client.status.values.get("state") in ("done", "error"), 180,
                        f"run {run} to end")
        st = client.status.values
        far = []                          # done: |error| / sigma >= 6 or a large residual
        if st["state"] == "done":
            res = load_result(st["result"])
            enc = params["/orthocal/encoder_sim"]["ros__parameters"]
            truth = truth_params(enc["seed"], enc["perturbation"])
            P = parameters_array(res)
            far = [(c, P[j] - truth[j]) for j, c in enumerate(res["std"]) if np.any(
                np.abs(P[j] - truth[j]) >= 6 * np.array(list(res["std"][c].values())))]
            far += [("residual_rms_m", res["residual_rms_m"])] * (res["residual_rms_m"] >= 2e-4)
        fault(f"camera_sim killed mid-run (topic_timeout {topic_timeout:g} s)", "kill -9",
              f"restarted by bringup; run ended {st['state']}"
              + (f" ({st['reason'].split(' (')[0]})" if st["state"] == "error" else
                 ", parameters within 6 sigma"), wrong_as_good=bool(far))
        assert _child(proc.pid, "calibrator") == cal and proc.poll() is None
        err = (tmp_path / "stderr.log").read_text()
        assert "node camera_sim exited with signal SIGKILL; restarting it in 1 s" in err, err
        assert not far, far
        assert st["state"] == "done" or "camera_sim" in st["reason"], st
        if topic_timeout > 5:
            assert st["state"] == "done", st
        print(f"run {run} after camera_sim was killed: {st['state']} ({st['reason']})")
    finally:
        client.close()
        _stop(proc)


@pytest.mark.fault
def test_a_killed_calibrator_is_restarted_idle_and_its_bag_recovers(tmp_path, fault):
    from bench_bringup import StreamMonitor, start_bringup, wait_streams
    from msg_bridge.bag import BagReader
    from msg_bridge.bag.recovery import main as recover
    from orthocal_ros.demo import Client
    proc = start_bringup(_params(tmp_path, restarts=2), "processes", tmp_path,
                         log=open(tmp_path / "stderr.log", "w"))
    client = Client("bringup_kill_cal_client")
    try:
        wait_streams(client, StreamMonitor(client.node))
        enc, cal = _child(proc.pid, "encoder_sim"), _child(proc.pid, "calibrator")
        run = start_run(client)
        client.wait_for(lambda: client.status.values.get("run") == run and int(
            client.status.values.get("samples_collected", 0)) >= 2, 120, "2 samples")
        bag = client.status.values["bag"]
        old = client.status.values["instance"]
        os.kill(cal, signal.SIGKILL)
        _new_child(proc.pid, "calibrator", cal)
        client.wait_for(lambda: client.status.values.get("instance") != old, 60,
                        "the restarted calibrator's status")
        assert client.status.values["state"] == "idle" and client.status.level == 0, \
            client.status.values
        assert _child(proc.pid, "encoder_sim") == enc
    finally:
        client.close()
        _stop(proc)
    with BagReader(bag) as rd:
        before = sum(1 for _ in rd.messages(decode=False))
    assert recover([bag]) == 0
    with BagReader(bag) as rd:
        after = sum(1 for _ in rd.messages(decode=False))
        fault("calibrator killed mid-run", "kill -9", f"restarted idle by bringup; its "
              f"journal recovered, {after} messages kept", lost=max(0, before - after))
        assert not rd.truncated
        assert sum(1 for _ in rd.messages("/orthocal/joint_states", decode=False)) > 0
