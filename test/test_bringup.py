"""`orthocal bringup` as a user starts it: the default layout keeps the streams at their rates
while the planner computes, a run driven from an outside client ends `done`, signals stop every
node cleanly, and a node that dies is named.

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
    p = suite_params(configuration=1, criterion="C3", poses=18, restarts=restarts,
                     bag_dir=str(d / "bags"), output_dir=str(d / "results"))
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
    assert cmds == ["calibrator", "camera_sim", "encoder_sim", "planner"]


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
    assert len(kids) == 4
    assert _stop(proc, signal.SIGINT) == 0
    assert not [k for k in kids if _alive(k)]


def _small_bringup(tmp_path, nodes):
    """bringup of `nodes` (with both simulators), up and streaming; (proc, client)."""
    from bench_bringup import StreamMonitor, wait_streams
    from orthocal_ros.demo import Client
    proc = subprocess.Popen([sys.executable, "-m", "orthocal_ros.nodes.bringup", "--nodes", nodes],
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


def test_a_node_that_dies_is_named_and_the_others_stopped(tmp_path):
    proc, client = _small_bringup(tmp_path, "encoder_sim,camera_sim")
    client.close()
    kids = _children(proc.pid)
    (cam,) = [k for k, c in kids.items() if "orthocal_ros.nodes.camera_sim" in c]
    try:
        os.kill(cam, signal.SIGKILL)
        code = proc.wait(15)
    finally:
        _stop(proc)
    err = (tmp_path / "stderr.log").read_text()
    assert code != 0
    assert "node camera_sim exited with signal SIGKILL" in err, err
    assert not [k for k in kids if _alive(k)]
