"""Refused stream messages through the real nodes (issue 22 items 1, 4, 7).

encoder_sim and camera_sim publish on raw/*; this test relays them to the calibrator and
injects faults on the way: malformed copies beside the good messages (every kind of bad
value, stamp and frame, on both streams: each is counted as refused.<topic>.<reason> on
calibration_status and in the result, and the run still ends done from the good ones), a
burst of NaN board poses (the run ends naming the refusals, not a silent camera) and clock
jumps of the encoder (refused, the pose in progress skipped, the bag re-derives the result).
Every node its own process; fast simulation.
"""
import math
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import yaml

pytestmark = [pytest.mark.ros, pytest.mark.fault]

SEED = 7
NS = "/orthocal"
POSES = 12
HOUR_NS = 3600 * 10**9


def _stamp(m, ns):
    m.header.stamp.sec, m.header.stamp.nanosec = int(ns // 10**9), int(ns % 10**9)


def _ns(m):
    return m.header.stamp.sec * 10**9 + m.header.stamp.nanosec


def _pos(m, x):
    m.pose.pose.position.x = x


def _quat(m, q):
    o = m.pose.pose.orientation
    o.x, o.y, o.z, o.w = q


def _cov(m, i, v):
    c = list(m.pose.covariance)
    c[i] = v
    m.pose.covariance = c


def _names(m, names, positions=None):
    m.name = list(names)
    if positions is not None:
        m.position = list(positions)


# (topic, reason, fault injected, mutation of a copy of a good message)
BAD = [
    ("board_pose", "position_nonfinite", "position x NaN", lambda m: _pos(m, math.nan)),
    ("board_pose", "position_nonfinite", "position x +inf", lambda m: _pos(m, math.inf)),
    ("board_pose", "quaternion_zero", "orientation (0, 0, 0, 0)",
     lambda m: _quat(m, (0.0, 0.0, 0.0, 0.0))),
    ("board_pose", "quaternion_not_unit", "orientation (0, 0, 0, 2)",
     lambda m: _quat(m, (0.0, 0.0, 0.0, 2.0))),
    ("board_pose", "quaternion_nonfinite", "orientation w NaN",
     lambda m: _quat(m, (0.0, 0.0, 0.0, math.nan))),
    ("board_pose", "covariance_nonfinite", "covariance xx NaN", lambda m: _cov(m, 0, math.nan)),
    ("board_pose", "covariance_negative", "covariance xx -1e-6 m^2",
     lambda m: _cov(m, 0, -1e-6)),
    ("board_pose", "covariance_asymmetric", "covariance xy != yx",
     lambda m: _cov(m, 1, 1e-6)),
    ("board_pose", "stamp_zero", "stamp 0", lambda m: _stamp(m, 0)),
    ("board_pose", "stamp_future", "stamp an hour ahead", lambda m: _stamp(m, _ns(m) + HOUR_NS)),
    ("board_pose", "frame", "frame_id 'elsewhere'",
     lambda m: setattr(m.header, "frame_id", "elsewhere")),
    ("joint_states", "names_length", "3 names, 2 positions",
     lambda m: setattr(m, "position", list(m.position)[:2])),
    ("joint_states", "names_duplicate", "a joint name twice",
     lambda m: _names(m, [m.name[0], m.name[0], m.name[2]])),
    ("joint_states", "names_missing", "other joint names",
     lambda m: _names(m, ["a", "b", "c"])),
    ("joint_states", "names_missing", "a joint missing",
     lambda m: _names(m, m.name[:2], list(m.position)[:2])),
    ("joint_states", "position_nonfinite", "a position NaN",
     lambda m: setattr(m, "position", [math.nan] + list(m.position)[1:])),
    ("joint_states", "position_nonfinite", "a position -inf",
     lambda m: setattr(m, "position", [-math.inf] + list(m.position)[1:])),
    ("joint_states", None, "names permuted (taken by name: no refusal)",
     lambda m: _names(m, m.name[::-1], list(m.position)[::-1])),
    ("joint_states", "stamp_zero", "stamp 0", lambda m: _stamp(m, 0)),
    ("joint_states", "stamp_future", "stamp an hour ahead",
     lambda m: _stamp(m, _ns(m) + HOUR_NS)),
]
COPIES = 3                 # bad copies of each kind, one beside every EVERY-th good message
EVERY = 4


def _start(module, params_file, log, *ros_args):
    return subprocess.Popen(
        [sys.executable, "-m", f"orthocal_ros.nodes.{module}", "--ros-args",
         "--params-file", str(params_file), *ros_args],
        stdout=log, stderr=subprocess.STDOUT, start_new_session=True, env=dict(os.environ))


class Injector:
    """What the relay does to the streams: `mode` None (relay), 'sweep' (bad copies of BAD's
    kinds beside the good messages, COPIES of each), 'burst' (every board pose's position NaN)
    or a clock shift of the encoder's stamps (`shift_ns` for `span_s` from the start of the
    next `jump`: span None = for good)."""

    def __init__(self, pubs):
        from rclpy.serialization import deserialize_message, serialize_message
        self.pubs, self.mode, self.n = pubs, None, {"joint_states": 0, "board_pose": 0}
        self.sent = {i: 0 for i in range(len(BAD))}
        self.copy = lambda m: deserialize_message(serialize_message(m), type(m))
        self.shift_ns, self.span_s, self.t_jump, self.topic = 0, None, None, "joint_states"

    def relay(self, topic, m):
        self.n[topic] += 1
        if self.mode == "burst" and topic == "board_pose":
            _pos(m, math.nan)
        if self.mode == "jump" and topic == self.topic:
            self.t_jump = self.t_jump or time.monotonic()
            if self.span_s is None or time.monotonic() - self.t_jump < self.span_s:
                _stamp(m, _ns(m) + self.shift_ns)
        self.pubs[topic].publish(m)
        if self.mode == "sweep" and self.n[topic] % EVERY == 0:
            todo = [i for i, b in enumerate(BAD) if b[0] == topic and self.sent[i] < COPIES]
            if todo:
                i = min(todo, key=lambda i: self.sent[i])
                bad = self.copy(m)
                BAD[i][3](bad)
                self.pubs[topic].publish(bad)
                self.sent[i] += 1


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    from geometry_msgs.msg import PoseArray, PoseWithCovarianceStamped
    from sensor_msgs.msg import JointState
    from msg_bridge.poses import pose_array_to_msg
    from orthocal_ros.calibrator.qualification import qualification_poses
    from orthocal_ros.demo import Client, suite_params
    from orthocal_ros.nodes.common import TOPICS
    d = tmp_path_factory.mktemp("refusals")
    params = suite_params(seed=SEED, bag_dir=d / "bags", output_dir=d / "results", fast=True)
    params[f"{NS}/calibrator"]["ros__parameters"].update(topic_timeout=1.5)
    pfile = d / "params.yaml"
    pfile.write_text(yaml.safe_dump(params))
    log = open(d / "nodes.log", "w")
    procs = [_start("encoder_sim", pfile, log, "-r", "joint_states:=raw/joint_states"),
             _start("camera_sim", pfile, log, "-r", "board_pose:=raw/board_pose"),
             _start("calibrator", pfile, log)]
    client = Client("refusals_client")
    node = client.node
    classes = {"joint_states": JointState, "board_pose": PoseWithCovarianceStamped}
    pubs = {t: node.create_publisher(c, t, TOPICS[t][1]) for t, c in classes.items()}
    inject = Injector(pubs)
    for t, c in classes.items():
        node.create_subscription(c, f"raw/{t}", lambda m, t=t: inject.relay(t, m), TOPICS[t][1])
    plan_pub = node.create_publisher(PoseArray, "planned_poses", TOPICS["planned_poses"][1])
    plan_pub.publish(pose_array_to_msg(qualification_poses(1, POSES)))
    try:
        client.wait_for(lambda: all(p.get_subscription_count() >= 1 for p in pubs.values())
                        and plan_pub.get_subscription_count() >= 1, 60,
                        "the calibrator to subscribe the relayed streams and the plan")
        yield {"client": client, "inject": inject, "dir": d}
    finally:
        client.close()
        for p in procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGINT)
        for p in procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
        log.close()


def run_to_end(cell, mode=None, timeout=180, when=None, **kw):
    """A calibrate run with the injector in `mode` (from the first sample on, or once
    when(status) holds); its final status."""
    client, inject = cell["client"], cell["inject"]
    inject.mode, inject.t_jump = None, None
    for k, v in kw.items():
        setattr(inject, k, v)
    res = client.call("calibrate")
    assert res.success, res.message
    run = res.message.split()[2].rstrip(":")

    def ended():
        s = client.status
        if s is None or s.values.get("run") != run:
            return False
        if inject.mode is None and (when or (lambda s: int(s.values.get(
                "samples_collected", 0)) >= 1))(s):
            inject.mode = mode
        return s.values.get("state") in ("done", "cancelled", "error")
    try:
        client.wait_for(ended, timeout, f"run {run} to end")
    finally:
        inject.mode = None
    return client.status


def _offline_matches(status):
    """The run's bag, identified offline, gives the live result's samples and parameters."""
    from orthocal_ros.records import offline
    from orthocal_ros.records.results import load_result, parameters_array
    live = load_result(status.values["result"])
    again = offline.identify_bag(status.values["bag"])
    assert len(again["pose_set"]["samples"]) == len(live["pose_set"]["samples"])
    assert np.allclose(parameters_array(again), parameters_array(live), atol=1e-9)
    assert again["refused"] == live["refused"], (again["refused"], live["refused"])
    return live


@pytest.fixture(scope="module")
def swept(cell):
    from orthocal_ros.records.results import load_result
    st = run_to_end(cell, "sweep")
    return {"status": st, "sent": dict(cell["inject"].sent),
            "result": load_result(st.values["result"]) if st.values.get("result") else None}


@pytest.mark.parametrize("i", range(len(BAD)), ids=[f"{b[0]}-{b[2]}" for b in BAD])
def test_each_malformed_kind_is_counted_by_reason_and_the_run_is_done(swept, fault, i):
    topic, reason, injected, _ = BAD[i]
    st = swept["status"]
    key = f"refused.{topic}.{reason}"
    # every kind of the same reason adds to one counter: at least this kind's copies
    expect = sum(swept["sent"][j] for j, b in enumerate(BAD) if b[:2] == (topic, reason))
    got = int(st.values.get(key, 0))
    fault(f"refused message: {topic} {injected}", f"{swept['sent'][i]} malformed copies beside "
          "the good messages during a calibration",
          f"state {st.values['state']}, {key} = {got}, in the result "
          f"{(swept['result'] or {}).get('refused', {}).get(topic, {}).get(reason)}")
    assert swept["sent"][i] == COPIES
    assert st.values["state"] == "done", st.values["reason"]
    keys = {k for k in st.values if k.startswith("refused.")}
    assert keys == {f"refused.{t}.{r}" for t, r, _, _ in BAD if r}, keys
    if reason is None:
        return
    assert got == expect, (key, st.values)
    assert swept["result"]["refused"][topic][reason] == expect
    assert "refused" in st.message and reason in st.message


def test_the_swept_run_is_re_derived_from_its_bag(swept):
    assert int(swept["status"].values["samples_collected"]) == POSES
    _offline_matches(swept["status"])


def test_a_burst_of_nan_board_poses_ends_the_run_naming_the_refusals(cell, fault):
    st = run_to_end(cell, "burst")
    reason = st.values["reason"]
    fault("burst of NaN board poses", "every board_pose position NaN from the first sample on",
          f"{st.values['state']}: {reason}")
    assert st.values["state"] == "error"
    assert "refused" in reason and "position_nonfinite" in reason, reason
    assert "is the camera_sim running" not in reason
    assert int(st.values["refused.board_pose.position_nonfinite"]) >= 30


JUMPS = {f"{topic} {case}": (topic, *how) for topic in ("joint_states", "board_pose")
         for case, how in (("back 10 s for 0.4 s", (-10 * 10**9, 0.4, "stamp_backwards")),
                           ("ahead 10 s for 0.4 s", (10 * 10**9, 0.4, "stamp_jump")))}


@pytest.mark.parametrize("case", JUMPS)
def test_a_clock_glitch_is_refused_ends_the_sample_and_the_bag_re_derives_the_run(
        cell, fault, case):
    topic, shift, span, reason = JUMPS[case]
    st = run_to_end(cell, "jump", shift_ns=shift, span_s=span, topic=topic,
                    when=lambda s: int(s.values.get("samples_collected", 0)) >= 3)
    v = st.values
    key = f"refused.{topic}.{reason}"
    fault(f"clock jumps: {case}", f"{topic} stamps shifted mid-run",
          f"{v['state']}, {key} = {v.get(key)}, skipped {v['skipped']}")
    assert v["state"] == "done", v["reason"]
    assert int(v[key]) >= 1, v
    assert len(v["skipped"].split(",")) == 1 and reason.replace("_", " ") in v["reason"], v
    assert int(v["samples_collected"]) == POSES - 1
    _offline_matches(st)


def test_a_clock_that_jumps_back_for_good_ends_the_run_naming_it(cell, fault):
    """The original case: the driver's clock jumps back 10 s and stays there; before, the run
    ended done with samples its own bag did not re-derive."""
    st = run_to_end(cell, "jump", shift_ns=-10 * 10**9, span_s=None, topic="joint_states",
                    when=lambda s: int(s.values.get("samples_collected", 0)) >= 3)
    v = st.values
    fault("encoder clock jumps back 10 s for good", "joint_states stamps -10 s from mid-run on",
          f"{v['state']}: {v['reason']}")
    assert v["state"] == "error"
    assert "stamp_backwards" in v["reason"] and "refused" in v["reason"], v["reason"]
