"""Simulated time over real DDS: `orthocal replay --clock` publishes the bag's time on /clock,
nodes with use_sim_time follow it, and a live run replayed at 0.5x and 2x on sim time into a
fresh calibrator reproduces the live samples exactly; a node on sim time with no /clock says
so; the clock helpers (nodes/clock.py, nodes/replay_clock.py) on real nodes."""
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402

from orthocal_ros.nodes import clock as node_clock  # noqa: E402
from orthocal_ros.nodes.bag_replay import build_parser  # noqa: E402
from orthocal_ros.nodes.bringup import NODES  # noqa: E402
from orthocal_ros.nodes.replay_clock import CLOCK_QOS, DEFAULT_HZ, ReplayClock  # noqa: E402

pytestmark = pytest.mark.ros

SEED = 5
JOINTS = "/orthocal/joint_states"


@pytest.fixture(scope="module")
def ctx():
    context = rclpy.Context()
    rclpy.init(context=context)
    yield context
    context.try_shutdown()


def spin_until(node, done, timeout):
    ex = SingleThreadedExecutor(context=node.context)
    ex.add_node(node)
    deadline = time.monotonic() + timeout
    try:
        while not done() and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.02)
    finally:
        ex.remove_node(node)
    return done()


def stop(*procs):
    """SIGINT to every node process (a clean rclpy shutdown), then a kill after 10 s each."""
    for proc in procs:
        proc.send_signal(signal.SIGINT)
    for proc in procs:
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()


def publish_clock(pub, t_ns):
    msg = Clock()
    msg.clock.sec, msg.clock.nanosec = divmod(int(t_ns), 10**9)
    pub.publish(msg)


# -- the clock helpers on real nodes


def test_wall_clock_node_reads_monotonic_and_the_received_timestamp(ctx):
    node = Node("clock_wall", context=ctx)
    try:
        assert not node_clock.simulated(node) and node_clock.clock_started(node)
        t0 = time.monotonic()
        assert t0 <= node_clock.now_s(node) <= time.monotonic()
        w0 = time.time_ns()
        assert w0 <= node_clock.log_ns(node) <= time.time_ns()
        assert node_clock.receive_ns(node, {"received_timestamp": 1234}) == 1234
        assert w0 <= node_clock.receive_ns(node, {}) <= time.time_ns()
    finally:
        node.destroy_node()


def test_sim_time_node_follows_clock_and_ignores_the_wall(ctx):
    node = Node("clock_sim", context=ctx,
                parameter_overrides=[Parameter("use_sim_time", value=True)])
    src = Node("clock_src", context=ctx)
    try:
        assert node_clock.simulated(node)
        assert not node_clock.clock_started(node) and node_clock.now_s(node) == 0.0
        pub = src.create_publisher(Clock, "/clock", CLOCK_QOS)
        t = 1_700_000_123_456_789_000

        def arrived():
            publish_clock(pub, t)
            return node.get_clock().now().nanoseconds == t
        assert spin_until(node, arrived, 20), "no /clock reached the node"
        assert node_clock.clock_started(node)
        assert node_clock.now_s(node) == t * 1e-9
        assert node_clock.log_ns(node) == t
        assert node_clock.receive_ns(node, {"received_timestamp": 99}) == t
    finally:
        node.destroy_node()
        src.destroy_node()


def test_replay_clock_holds_then_advances_at_the_rate(ctx):
    node = Node("replay_clock_unit", context=ctx)
    try:
        for rate in (0.5, 1.0, 2.0):
            c = ReplayClock(node, 40.0, rate)
            assert c.now_ns() is None
            c.hold(5 * 10**9)
            assert c.now_ns() == c.now_ns(wall=1e9) == 5 * 10**9   # held: the wall is ignored
            c.run_from(5 * 10**9, 100.0)
            assert c.now_ns(wall=100.0) == 5 * 10**9
            assert c.now_ns(wall=103.0) == 5 * 10**9 + round(3.0 * rate * 1e9)
            c.close()
        with pytest.raises(ValueError, match="--clock must be > 0 Hz"):
            ReplayClock(node, 0.0, 1.0)
    finally:
        node.destroy_node()


def test_replay_clock_option_parses_as_ros2_bag_play():
    p = build_parser()
    assert p.parse_args(["b"]).clock == 0.0                   # no /clock by default
    assert p.parse_args(["b", "--clock"]).clock == DEFAULT_HZ == 40.0
    assert p.parse_args(["b", "--clock", "100"]).clock == 100.0


@pytest.mark.fault
@pytest.mark.parametrize("bad", ["0", "-5", "nan", "inf", "fast"])
def test_replay_clock_option_refuses_a_non_frequency(bad, capsys, fault):
    with pytest.raises(SystemExit) as e:
        build_parser().parse_args(["b", "--clock", bad])
    err = capsys.readouterr().err
    fault(f"orthocal replay --clock {bad}", "not a frequency > 0",
          f"exit {e.value.code}: {err.strip().splitlines()[-1]}")
    assert e.value.code == 2
    assert "--clock: must be a frequency > 0 Hz" in err


@pytest.mark.fault
@pytest.mark.parametrize("name", NODES)
def test_every_node_on_sim_time_without_clock_says_so(name, tmp_path, fault):
    """Each node started with use_sim_time and no /clock logs why it stands still."""
    root = ["-p", f"data_root:={tmp_path}"] if name in ("calibrator", "planner") else []
    proc = subprocess.Popen(
        [sys.executable, "-m", f"orthocal_ros.nodes.{name}", "--ros-args",
         "-r", f"__ns:=/noclock_{name}", "-p", "use_sim_time:=true", *root],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline, seen = time.monotonic() + 60, ""
        while time.monotonic() < deadline and node_clock.NO_CLOCK not in seen:
            line = proc.stderr.readline()
            if not line and proc.poll() is not None:
                break
            seen += line
        fault(f"{name} with use_sim_time and no /clock", "no /clock publisher",
              "says so every 2 s" if node_clock.NO_CLOCK in seen else "silent")
        assert node_clock.NO_CLOCK in seen, seen[-2000:]
    finally:
        stop(proc)


@pytest.mark.fault
def test_calibrate_on_sim_time_waits_for_the_clock(ctx, tmp_path, fault):
    """calibrate before the first /clock is refused with the reason (a run begun at t = 0
    would time out the moment the clock arrives); once /clock ticks, that reason is gone."""
    from std_srvs.srv import Trigger
    proc = subprocess.Popen(
        [sys.executable, "-m", "orthocal_ros.nodes.calibrator", "--ros-args",
         "-r", "__ns:=/clockwait", "-p", "use_sim_time:=true", "-p", f"data_root:={tmp_path}"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    node = Node("clockwait_probe", context=ctx)
    cli = node.create_client(Trigger, "/clockwait/calibrate")
    pub = node.create_publisher(Clock, "/clock", CLOCK_QOS)

    def call():
        fut = cli.call_async(Trigger.Request())
        assert spin_until(node, fut.done, 60)
        return fut.result()
    try:
        assert cli.wait_for_service(timeout_sec=120)
        before = call()
        fault("calibrate on sim time before any /clock", "no /clock publisher",
              f"success={before.success}: {before.message}")
        assert not before.success
        assert before.message == "refused: use_sim_time is true and no /clock has arrived"
        spin_until(node, lambda: (publish_clock(pub, 10**18), False)[1], 2.0)
        after = call()               # no plan yet: refused, and no longer for the clock
        assert not after.success and "no /clock" not in after.message, after.message
    finally:
        node.destroy_node()
        stop(proc)


def test_simulators_stamp_with_the_clock(ctx):
    """encoder_sim and camera_sim on sim time: every joint_states, sim/true_pose and
    board_pose is stamped within the /clock published (year 2001), none on the wall."""
    from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
    from sensor_msgs.msg import JointState
    from orthocal_ros.nodes.common import TOPICS
    ns = "/simstamp"
    procs = [subprocess.Popen(
        [sys.executable, "-m", f"orthocal_ros.nodes.{n}", "--ros-args", "-r", f"__ns:={ns}",
         "-p", "use_sim_time:=true"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        for n in ("encoder_sim", "camera_sim")]
    node = Node("simstamp_probe", context=ctx)
    got = {}
    for topic, cls in (("joint_states", JointState), ("sim/true_pose", PoseStamped),
                       ("board_pose", PoseWithCovarianceStamped)):
        got[topic] = []
        node.create_subscription(cls, f"{ns}/{topic}", got[topic].append, TOPICS[topic][1])
    pub = node.create_publisher(Clock, "/clock", CLOCK_QOS)
    t0, step = 10**18, 10**7
    clock = {"t": t0}

    def enough():
        clock["t"] += step
        publish_clock(pub, clock["t"])
        return all(len(v) >= 20 for v in got.values())
    try:
        assert spin_until(node, enough, 60), {k: len(v) for k, v in got.items()}
        for topic, msgs in got.items():
            st = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in msgs]
            assert all(t0 <= t <= clock["t"] for t in st), (topic, min(st), max(st), clock)
    finally:
        node.destroy_node()
        stop(*procs)


# -- a live run replayed on sim time


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    from orthocal_ros.demo import Client, Suite, suite_params
    from orthocal_ros.records.results import load_result
    d = tmp_path_factory.mktemp("simtime")
    params = suite_params(configuration=1, criterion="C3", poses=18, seed=SEED,
                          perturbation=1.0, restarts=2, bag_dir=d / "bags",
                          output_dir=d / "results", fast=True, planner={"tempering_walks": 0})
    s = Suite(params)
    client = Client("simtime_client")
    try:
        # a loaded machine (other suites beside) can take more than 20 s to start the suite
        client.set_params("calibrator", {"run_name": "live"}, timeout=120)
        res = client.call("plan_poses", timeout=120)
        assert res.success, res.message
        st = client.calibrate_until_done(timeout=180)
        assert st.values["state"] == "done", st
        yield {"result": load_result(st.values["result"]), "bag": Path(st.values["bag"])}
    finally:
        client.close()
        s.stop()


@pytest.mark.fault
def test_replay_refuses_clock_in_topics_with_clock(live, fault):
    """--clock publishes /clock itself: asking to replay the bag's /clock as well is refused."""
    rep = subprocess.run([sys.executable, "-m", "orthocal_ros.nodes.bag_replay", str(live["bag"]),
                          "--clock", "--topics", "/clock", JOINTS],
                         capture_output=True, text=True, timeout=120)
    fault("orthocal replay --clock --topics /clock", "/clock asked twice",
          f"exit {rep.returncode}: {rep.stderr.strip()[-200:]}")
    assert rep.returncode == 1
    assert rep.stderr.strip() == ("orthocal replay: --clock publishes /clock itself: leave it "
                                  "out of --topics")


def log_times(bag, topic):
    """{raw message: log time ns} of a bag's topic (by its last name part)."""
    from msg_bridge.bag import BagReader
    with BagReader(bag) as r:
        name = next(t for t in r.topics if t.endswith(topic.rsplit("/", 1)[1]))
        return {bytes(m.data): m.log_time_ns for m in r.messages([name], decode=False)}


@pytest.mark.parametrize("rate", [0.5, 2.0])
def test_replay_with_clock_at_another_rate_reproduces_the_live_samples(live, tmp_path, rate):
    """bag_replay --clock --rate R into a fresh calibrator with use_sim_time:=true (follow
    mode): the same samples and parameters as live, and its bag logged in the bag's time."""
    from orthocal_ros.records.results import parameters_array
    from replay_check import replay_diff, replay_into_fresh_calibrator
    live_t = log_times(live["bag"], JOINTS)
    span = (max(live_t.values()) - min(live_t.values())) * 1e-9
    ra, rep = replay_into_fresh_calibrator(
        live["bag"], tmp_path, params=("use_sim_time:=true",),
        replay_args=("--rate", str(rate), "--clock"),
        replay_timeout=120 + span / rate)
    diff = replay_diff(ra, live["result"], rep, tmp_path)
    assert len(ra["pose_set"]["samples"]) == len(live["result"]["pose_set"]["samples"]), diff
    assert ra["pose_set"]["samples"] == live["result"]["pose_set"]["samples"], diff
    a, b = parameters_array(ra), parameters_array(live["result"])
    assert np.max(np.abs(a - b)) <= 1e-9, diff
    # the replayed calibrator logged each reading it received at its ROS clock, i.e. the
    # bag's time from /clock, as rosbag2 records under use_sim_time: the same message's log
    # time live and replayed differ by the delivery lag, not by the minutes since the live
    # run nor by a drift growing as (1 - 1/rate) * t on the wall
    bags = sorted((tmp_path / "bags").glob("**/metadata.yaml"))
    assert len(bags) == 1, bags
    got = log_times(bags[0].parent, JOINTS)
    lag = np.array([(t - live_t[raw]) * 1e-9 for raw, t in got.items() if raw in live_t])
    assert len(lag) >= 0.9 * len(got) > 0, (len(lag), len(got))
    head, tail = np.median(lag[:len(lag) // 2]), np.median(lag[len(lag) // 2:])
    assert -0.2 <= head <= 0.5 and -0.2 <= tail <= 0.5, (head, tail, rate, span)


def test_simulator_moves_on_sim_time(ctx):
    """encoder_sim with use_sim_time: nothing is published before /clock, its stamps are the
    clock's, and its drift ramp grows by rate * (sim time elapsed): 100 s of /clock in one
    jump gives 100 s of drift, 2 s of wall with 10 ms of clock give 10 ms of it."""
    from geometry_msgs.msg import PoseStamped
    from orthocal_ros.nodes.common import TOPICS
    rate = 1.0e-5                        # m/s on chain 0's leg
    proc = subprocess.Popen(
        [sys.executable, "-m", "orthocal_ros.nodes.encoder_sim", "--ros-args",
         "-r", "__ns:=/simenc", "-p", "use_sim_time:=true",
         "-p", f"drift_rate_leg_m_s:=[{rate}, 0.0, 0.0]"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    node = Node("simenc_probe", context=ctx)
    got = []
    node.create_subscription(PoseStamped, "/simenc/sim/true_pose", got.append,
                             TOPICS["sim/true_pose"][1])
    pub = node.create_publisher(Clock, "/clock", CLOCK_QOS)
    t0 = 1_800_000_000 * 10**9

    def pose_at(t_ns, timeout=30):
        def seen():
            publish_clock(pub, t_ns)
            return any(stamp(m) == t_ns for m in got)
        assert spin_until(node, seen, timeout), (t_ns, [stamp(m) for m in got[-3:]])
        return np.array([[m.pose.position.x, m.pose.position.y, m.pose.position.z]
                         for m in got if stamp(m) == t_ns][-1])

    def stamp(m):
        return m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
    try:
        assert spin_until(node, lambda: node.count_publishers("/simenc/sim/true_pose") > 0, 30)
        spin_until(node, lambda: False, 1.0)          # discovery done, no clock yet
        assert got == [], "published before any /clock"
        x0 = pose_at(t0)
        x1 = pose_at(t0 + 100 * 10**9)
        moved = np.linalg.norm(x1 - x0)
        # the Orthoglide's legs move the platform about 1:1 near its isotropic point
        assert 0.3 * rate * 100 < moved < 3 * rate * 100, moved
        spin_until(node, lambda: (publish_clock(pub, t0 + 100 * 10**9), False)[1], 2.0)
        x2 = pose_at(t0 + 100 * 10**9 + 10**7)     # 2 s of wall later, 10 ms of clock
        assert np.linalg.norm(x2 - x1) < 0.3 * rate * 1.0, np.linalg.norm(x2 - x1)
    finally:
        node.destroy_node()
        stop(proc)


@pytest.mark.fault
def test_a_followed_target_before_the_first_clock_waits_for_it(ctx, tmp_path, fault):
    """follow_targets on sim time: a target that arrives before the replay's first /clock (the
    two publishers are discovered in any order) is not refused but held, and handled once
    /clock ticks: the run it starts begins on the clock (refused before this, and a replay
    whose /clock was discovered after its target topic lost the run's first pose)."""
    from geometry_msgs.msg import PointStamped
    from rcl_interfaces.msg import Log
    proc = subprocess.Popen(
        [sys.executable, "-m", "orthocal_ros.nodes.calibrator", "--ros-args",
         "-r", "__ns:=/clockfollow", "-p", "use_sim_time:=true", "-p", "follow_targets:=true",
         "-p", f"data_root:={tmp_path}"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    node = Node("clockfollow_probe", context=ctx)
    said = []
    node.create_subscription(Log, "/rosout", lambda m: said.append(f"{m.name}: {m.msg}"), 100)
    pub = node.create_publisher(PointStamped, "/clockfollow/target", 10)
    clock = node.create_publisher(Clock, "/clock", CLOCK_QOS)
    try:
        assert spin_until(node, lambda: pub.get_subscription_count() > 0, 120)
        target = PointStamped()
        target.header.frame_id, target.header.stamp.sec = "base", 1000
        for _ in range(30):       # a volatile topic: repeated until the node surely matched
            pub.publish(target)
            spin_until(node, lambda: False, 0.1)
        spin_until(node, lambda: False, 1.0)
        early = [m for m in said if "not following" in m or "started run" in m]
        spin_until(node, lambda: (publish_clock(clock, 1000 * 10**9), False)[1], 3.0)
        late = [m for m in said if "not following" in m or "started run" in m]
        fault("a followed target before the first /clock", "the replay's /clock discovered "
              "after its target topic", f"before the clock: {early or 'held'}; after: {late}")
        assert early == [], early
        assert len(late) == 1 and "started run" in late[0], (late, said)
    finally:
        node.destroy_node()
        stop(proc)
