"""End to end over real DDS: every node its own process, services called as a user would.

One live run (configuration 1, C3, 18 poses, 3 chains, faster-than-real-time simulation) feeds
the checks: parameters within covariance bounds of the truth, the bag's contents, offline
identify == live, replay into a fresh calibrator == live, refusals; the last test kills the
calibrator midway and reads what it left.
"""
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from scipy import stats
import pytest

pytestmark = pytest.mark.ros

SEED = 7
PERTURBATION = 1.0


def _child_pids(pid):
    """Direct children of a process (from /proc), with their command lines."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            ppid = int(stat.rsplit(")", 1)[1].split()[1])
            if ppid == pid:
                out.append((int(d.name),
                            (d / "cmdline").read_bytes().replace(b"\0", b" ").decode()))
        except (OSError, ValueError, IndexError):
            continue
    return out


@pytest.fixture(scope="module")
def suite(tmp_path_factory):
    from orthocal_ros.demo import Client, Suite, suite_params
    d = tmp_path_factory.mktemp("e2e")
    params = suite_params(configuration=1, criterion="C3", poses=18, seed=SEED,
                          perturbation=PERTURBATION, restarts=3, bag_dir=d / "bags",
                          output_dir=d / "results", fast=True, planner={"tempering_walks": 0})
    s = Suite(params)
    client = Client("e2e_client")
    yield s, client, d
    client.close()
    s.stop()


@pytest.fixture(scope="module")
def live(suite):
    """One complete run; a second calibrate during it must be refused."""
    from orthocal_ros.records.results import load_result
    s, client, d = suite
    client.set_params("calibrator", {"run_name": "live"})
    res = client.call("plan_poses", timeout=120)
    assert res.success, res.message
    assert "C3=" in res.message and "C2=" in res.message
    refused = {}

    def progress(st):
        if "second" not in refused and st.values.get("state") == "moving":
            refused["second"] = client.call("calibrate")
            refused["plan"] = client.call("plan_poses")

    st = client.calibrate_until_done(timeout=180, progress=progress)
    assert st.values["state"] == "done", st
    result = load_result(st.values["result"])
    return {"status": st, "result": result, "bag": Path(st.values["bag"]),
            "result_path": Path(st.values["result"]), "refused": refused.get("second"), "dir": d,
            "plan_refused": refused.get("plan")}


def test_second_calibrate_is_refused(live):
    r = live["refused"]
    assert r is not None and not r.success and "in progress" in r.message


def test_plan_poses_during_a_run_is_refused_and_the_bag_holds_one_plan(live):
    from msg_bridge.bag import BagReader
    r = live["plan_refused"]
    assert r is not None and not r.success and "calibrator is moving (live)" in r.message
    with BagReader(live["bag"]) as b:
        assert b.topics["/orthocal/planned_poses"].count == 1


def test_identified_parameters_within_covariance_bounds(live):
    from orthocal_ros.study.truth_report import truth_params
    from orthocal_ros.model.kinematics import CHAIN_PARAMS
    from orthocal_ros.model.orthoglide import CHAINS
    from orthocal_ros.records.results import parameters_array
    res = live["result"]
    P = parameters_array(res)
    truth = truth_params(SEED, PERTURBATION)
    dof = len(res["pose_set"]["samples"]) - 6
    z = []
    for j, c in enumerate(CHAINS):
        cov = np.array(res["identification"]["chains"][c]["covariance"])
        d = P[j] - truth[j]
        # Mahalanobis distance of the 6-parameter error with the covariance's sigma^2 estimated
        # from the m - p = 12 residual degrees of freedom: m2 / 6 ~ F(6, 12); 99.99 % quantile
        m2 = float(d @ np.linalg.solve(cov, d))
        assert m2 < 6 * stats.f.ppf(0.9999, 6, dof), (c, m2)
        z += list(np.abs(d) / np.sqrt(np.diag(cov)))
        std = np.array([res["std"][c][p] for p in CHAIN_PARAMS])
        assert np.allclose(std, np.sqrt(np.diag(cov)))
    # each z ~ t(12); 18 of them: two-sided 99.99 % / 18 per value
    assert max(z) < stats.t.ppf(1 - 0.0001 / 36, dof), z
    assert len(res["pose_set"]["samples"]) == 18 and res["pose_set"]["skipped"] == []
    assert res["residual_rms_m"] < 2e-4


def _online_counts(bag):
    """Sample counts after which the live run must have published an online estimate: those
    whose first n samples (rebuilt from the bag: the same samples, bit for bit) pass the
    identifiability gate and converge (a first 7-pose set can be too ill-conditioned for LM
    to converge within its iteration budget, and then no estimate is published)."""
    from orthocal_ros.noise import configurations
    from orthocal_ros.records import offline, results
    from orthocal_ros.errors import OrthocalError
    from orthocal_ros.estimate.identifiability import identifiability
    from orthocal_ros.samples.store import SampleStore
    store, settings, *_ = offline.samples_from_bag(bag)
    cfg, s = configurations.context(settings.configuration, settings.chains)
    out = []
    for n in range(1, len(store) + 1):
        sub = SampleStore()
        for smp in store.samples[:n]:
            sub.add(smp)
        if identifiability(cfg.model, sub.X_cam, settings.chains, s) is not None:
            continue
        try:
            results.identify_samples(sub, settings)
        except OrthocalError:
            continue
        out.append(n)
    assert out and out[0] >= 7 and out[-1] == len(store) == 18
    return out


def test_bag_holds_every_topic_with_expected_counts(live):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore
    bag = live["bag"]
    ts = get_typestore(Stores.ROS2_JAZZY)
    counts = {}
    with Reader(bag) as r:
        for conn, _, raw in r.messages():
            ts.deserialize_cdr(raw, conn.msgtype)
            counts[conn.topic] = counts.get(conn.topic, 0) + 1
        dur = r.duration / 1e9
    ns = "/orthocal/"
    assert counts[ns + "planned_poses"] == 1
    assert counts[ns + "target"] == 18
    # each pose also commanded in joints (the a-priori model's inverse: the model in use)
    assert counts[ns + "joint_trajectory_controller/joint_trajectory"] == 18
    # an online estimate after every sample that identifies (from 7 on) + the final one
    assert counts[ns + "calibration"] == len(_online_counts(bag)) + 1
    assert counts[ns + "calibration_status"] >= 2 * 18 + 1
    assert counts[ns + "joint_states"] == pytest.approx(100 * dur, rel=0.15)
    assert counts[ns + "board_pose"] == pytest.approx(60 * dur, rel=0.2)
    with open(next(bag.glob("*.mcap")), "rb") as f:
        n = {}
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, ch, _, m in reader.iter_decoded_messages():
            n[ch.topic] = n.get(ch.topic, 0) + 1
    assert n == counts


def test_tf_static_carries_the_nominal_then_the_identified_frame(live, suite):
    """/tf_static: the bag holds base -> camera as the model in use had it at the start and,
    once the run is done, where the identified actuators put the base (Orthoglide.base_frame);
    a late joiner receives the identified one live (transient local)."""
    from tf2_msgs.msg import TFMessage
    from msg_bridge import tf
    from msg_bridge.bag import read_bag
    from msg_bridge.qos import tf_static_qos, to_rclpy_qos
    from orthocal_ros.noise.configurations import context
    from orthocal_ros.records.results import parameters_array
    nominal = context(1, (0, 1, 2))[0].model
    frames = [tf.camera_transform_from_tf_message(m.msg)
              for m in read_bag(live["bag"], ["/tf_static"])]
    assert len(frames) == 2
    np.testing.assert_allclose(frames[0][0], nominal.camera_centre, atol=1e-12)
    np.testing.assert_allclose(frames[0][1], nominal.R_bc, atol=1e-9)
    c_id, R_id = nominal.with_params(parameters_array(live["result"])).base_frame(nominal)
    np.testing.assert_allclose(frames[1][0], c_id, atol=1e-12)
    np.testing.assert_allclose(frames[1][1], R_id, atol=1e-9)
    moved = np.linalg.norm(c_id - nominal.camera_centre)
    assert 1e-4 < moved < 0.05          # the perturbed robot's base: mm from nominal
    _, client, _ = suite
    got = []
    sub = client.node.create_subscription(TFMessage, "/tf_static", got.append,
                                          to_rclpy_qos([tf_static_qos()]))
    try:
        client.wait_for(lambda: got, 20, "the latched /tf_static message")
    finally:
        client.node.destroy_subscription(sub)
    c, R = tf.camera_transform_from_tf_message(got[-1])
    np.testing.assert_allclose(c, c_id, atol=1e-12)
    np.testing.assert_allclose(R, R_id, atol=1e-9)


def test_online_estimates_and_final_calibration_message(live):
    from msg_bridge.bag import read_bag
    from msg_bridge.diagnostics import diagnostic_status_from_msg
    from orthocal_ros.records.results import parameters_array
    cals = [diagnostic_status_from_msg(m.msg)
            for m in read_bag(live["bag"], ["/orthocal/calibration"])]
    assert [int(c.values["n_poses"]) for c in cals] == _online_counts(live["bag"]) + [18]
    assert cals[-1].values["final"] == "true"
    P = parameters_array(live["result"])
    assert float(cals[-1].values["y_axis.L"]) == P[1, 0]


def test_offline_identify_equals_live(live, tmp_path):
    from orthocal_ros.records import offline
    from orthocal_ros.records.results import load_result, parameters_array
    out = tmp_path / "offline.yaml"
    assert offline.main(["--bag", str(live["bag"]), "--out", str(out),
                         "--compare", str(live["result_path"])]) == 0
    a, b = parameters_array(load_result(out)), parameters_array(live["result"])
    assert np.max(np.abs(a - b)) <= 1e-9
    assert load_result(out)["pose_set"]["samples"] == live["result"]["pose_set"]["samples"]


def test_replay_into_fresh_calibrator_equals_live(live, tmp_path):
    """bag_replay republishes the run's inputs under /rp; a calibrator there follows them."""
    from orthocal_ros.records.results import parameters_array
    from replay_check import replay_diff, replay_into_fresh_calibrator
    ra, rep = replay_into_fresh_calibrator(live["bag"], tmp_path)
    a, b = parameters_array(ra), parameters_array(live["result"])
    assert np.max(np.abs(a - b)) <= 1e-9, replay_diff(ra, live["result"], rep, tmp_path)
    assert ra["pose_set"]["samples"] == live["result"]["pose_set"]["samples"]


def test_bad_parameters_are_rejected_at_set_time(suite):
    _, client, _ = suite
    for node, values in (("planner", {"criterion": "C9"}), ("planner", {"num_poses": 3}),
                         ("planner", {"chains": [0, 5]}), ("planner", {"configuration": 3}),
                         ("calibrator", {"samples_per_pose": 0}),
                         ("calibrator", {"configuration": 4}), ("camera_sim", {"configuration": 0}),
                         ("encoder_sim", {"max_speed": -1.0})):
        (r,) = client.set_params(node, values)
        assert not r.successful and r.reason, (node, values)
    (r,) = client.set_params("planner", {"criterion": "C2"})
    assert r.successful
    (r,) = client.set_params("planner", {"criterion": "C3"})


def test_unreachable_or_non_finite_target_is_refused_and_robot_stays(suite):
    from geometry_msgs.msg import PoseStamped
    from msg_bridge.poses import point_stamped_to_msg
    from geometry_msgs.msg import PointStamped
    from orthocal_ros.nodes.common import TOPICS
    _, client, _ = suite
    node = client.node
    seen = []
    sub = node.create_subscription(PoseStamped, "sim/true_pose",
                                   lambda m: seen.append((m.pose.position.x, m.pose.position.y,
                                                          m.pose.position.z)),
                                   TOPICS["sim/true_pose"][1])
    pub = node.create_publisher(PointStamped, "target", TOPICS["target"][1])
    try:
        client.wait_for(lambda: pub.get_subscription_count() >= 1 and len(seen) > 5, 20,
                        "encoder_sim to subscribe target")
        before = np.array(seen[-1])
        for P in ([1.0, 1.0, 1.0], [float("nan"), 0.0, 0.0]):
            msg = point_stamped_to_msg(time.time_ns(), [0.0, 0.0, 0.0])
            msg.point.x, msg.point.y, msg.point.z = P      # convert refuses NaN; a raw user may not
            pub.publish(msg)
        n = len(seen)
        client.wait_for(lambda: len(seen) > n + 50, 20, "sim/true_pose")
        assert np.allclose(np.array(seen[n:]), before, atol=1e-12)
    finally:
        node.destroy_subscription(sub)
        node.destroy_publisher(pub)


def test_no_plan_and_topic_timeout_give_clear_refusal_and_error(tmp_path):
    """A planner + calibrator alone under /lonely: no plan -> refused; no sensors -> ERROR."""
    from msg_bridge.bag import BagReader
    from orthocal_ros.demo import Client
    proc = subprocess.Popen(
        [sys.executable, "-m", "orthocal_ros.nodes.bringup", "--nodes", "planner,calibrator",
         "--ros-args", "-r", "__ns:=/lonely", "-p", "topic_timeout:=1.0", "-p", "restarts:=1",
         "-p", f"data_root:={tmp_path}",
         "-p", f"bag_dir:={tmp_path / 'bags'}", "-p", f"output_dir:={tmp_path / 'results'}"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    client = Client("lonely_client", namespace="/lonely")
    try:
        # the first call also waits for two node processes to start (imports: tens of s on a
        # loaded 2-core machine)
        r = client.call("calibrate", timeout=90)
        assert not r.success and "plan_poses first" in r.message
        r = client.call("identify", timeout=30)
        assert not r.success
        assert client.call("plan_poses", timeout=60).success
        # two tempering walks, one process each, from the planner node: a 7-pose plan in
        # configuration 2 no worse than its restarts alone, the same for the same seed
        base = {"num_poses": 7, "chains": [0], "configuration": 2, "tempering_walks": 0}
        assert all(r.successful for r in client.set_params("planner", base))
        c3 = _c3(client.call("plan_poses", timeout=60))
        assert all(r.successful for r in client.set_params(
            "planner", {"tempering_steps": 300, "tempering_walks": 2, "time_budget": 120.0}))
        r = client.call("plan_poses", timeout=120)
        assert "300 tempering steps x 2 walks" in r.message, r.message
        assert _c3(r) <= c3 and _c3(client.call("plan_poses", timeout=120)) == _c3(r)
        (bad,) = client.set_params("planner", {"tempering_walks": 3})
        assert not bad.successful and "tempering_walks" in bad.reason
        assert all(r.successful for r in client.set_params(
            "planner", {"tempering_steps": 0, "tempering_walks": 0, "num_poses": 18,
                        "chains": [0, 1, 2], "configuration": 1}))
        assert client.call("plan_poses", timeout=60).success
        st = client.calibrate_until_done(timeout=30)
        assert st.values["state"] == "error" and st.level == 2
        assert "joint_states" in st.values["reason"] and "encoder_sim" in st.values["reason"]
        with BagReader(st.values["bag"]) as b:
            assert b.topics["/lonely/target"].count == 1
    finally:
        client.close()
        os.killpg(proc.pid, signal.SIGINT)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)


def _c3(response):
    """C3 [m] of a successful plan_poses response."""
    assert response.success, response.message
    return float(re.search(r"C3=([0-9.eE+-]+)", response.message).group(1))


def test_killed_calibrator_leaves_a_readable_bag(suite, live):
    """Last: SIGKILL the calibrator process in the middle of a run (this ends the suite)."""
    from msg_bridge.bag import BagReader
    from orthocal_ros.records import offline
    s, client, d = suite
    client.set_params("calibrator", {"run_name": "killed"})
    r = client.call("calibrate")
    assert r.success, r.message
    client.wait_for(lambda: client.status is not None
                    and client.status.values.get("run") == "killed"
                    and int(client.status.values.get("samples_collected", 0)) >= 8, 60,
                    "8 samples of the run to be killed")
    pids = [p for p, cmd in _child_pids(s.proc.pid) if "orthocal_ros.nodes.calibrator" in cmd]
    assert len(pids) == 1
    os.kill(pids[0], signal.SIGKILL)
    bag = d / "bags" / "killed"
    with BagReader(bag) as b:
        assert b.truncated                     # no footer: killed before close()
        n = sum(1 for m in b.messages())       # every whole record decodes
        assert b.topics["/orthocal/target"].count >= 8
    assert n > 100
    store, *_ = offline.samples_from_bag(bag)
    assert len(store) >= 8                     # the samples already collected are in the bag
    res = offline.identify_bag(bag)
    assert res["run"]["state"] == "partial"
