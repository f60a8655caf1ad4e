"""msg_bridge.convert and msg_bridge.qos: round trips, validation, rclpy vs rosbags messages."""
import numpy as np
import pytest

from msg_bridge import convert as c
from msg_bridge.bag import typestore
from msg_bridge.qos import (make_qos, to_rclpy_qos, to_rosbags_qos, transient_local_qos)
from orthocal_ros.errors import BagError, InvalidInputError
from orthocal_ros.model.orthoglide import CHAINS

RNG = np.random.default_rng(20240611)


def decoded(msg):
    """The same message as rosbags decodes it from a bag (a dataclass, not an rclpy object)."""
    return typestore().deserialize_cdr(c.to_cdr(msg), c.msgtype_of(msg))


# ------------------------------------------------------------------------------- time
@pytest.mark.parametrize("ns", [0, 1, 999_999_999, 1_000_000_000, 1_718_000_000_123_456_789])
def test_time_round_trip(ns):
    t = c.ns_to_time(ns)
    assert 0 <= t.nanosec < 1_000_000_000
    assert c.time_to_ns(t) == ns


@pytest.mark.parametrize("bad", [-1, 1.5, float("nan"), "x", None, True])
def test_time_rejects(bad):
    with pytest.raises(InvalidInputError, match="stamp_ns"):
        c.ns_to_time(bad)


# ---------------------------------------------------------- PoseWithCovarianceStamped
def test_pose_with_covariance_round_trip_rclpy_and_bag():
    a = RNG.normal(size=(6, 6))
    cov = a @ a.T
    q = RNG.normal(size=4)
    msg = c.pose_with_covariance_to_msg(123_456_789_012, [0.1, -0.2, 0.9], q, cov)
    assert msg.header.frame_id == c.FRAME_CAMERA
    for m in (msg, decoded(msg)):
        s = c.pose_with_covariance_from_msg(m)
        assert s.stamp_ns == 123_456_789_012
        np.testing.assert_array_equal(s.position, [0.1, -0.2, 0.9])
        np.testing.assert_allclose(s.quaternion, q / np.linalg.norm(q))
        np.testing.assert_array_equal(s.covariance, cov)        # row-major 6x6, exact
        assert s.covariance.shape == (6, 6) and s.quaternion.shape == (4,)


def test_pose_with_covariance_position_block():
    p3 = np.diag([1e-8, 2e-8, 9e-8])
    msg = c.pose_with_covariance_to_msg(1, [0, 0, 1], covariance=p3)
    s = c.pose_with_covariance_from_msg(msg)
    np.testing.assert_array_equal(c.position_covariance(s.covariance), p3)
    assert np.all(np.diag(s.covariance)[3:] == c.UNKNOWN_ROTATION_VARIANCE)


@pytest.mark.parametrize("field,kwargs", [
    ("position", dict(position=[0, np.nan, 1])),
    ("quaternion", dict(quaternion=[0, 0, np.inf, 1])),
    ("covariance", dict(covariance=np.full((6, 6), np.nan))),
])
def test_pose_with_covariance_non_finite_names_field(field, kwargs):
    args = dict(stamp_ns=1, position=[0, 0, 1])
    args.update(kwargs)
    with pytest.raises(InvalidInputError, match=field):
        c.pose_with_covariance_to_msg(**args)


def test_pose_with_covariance_reading_checks():
    msg = c.pose_with_covariance_to_msg(1, [0, 0, 1])
    msg.pose.pose.position.y = float("nan")
    with pytest.raises(InvalidInputError, match="pose.position"):
        c.pose_with_covariance_from_msg(msg)
    msg = c.pose_with_covariance_to_msg(1, [0, 0, 1], frame_id="base")
    with pytest.raises(InvalidInputError, match="frame_id"):
        c.pose_with_covariance_from_msg(msg)
    assert c.pose_with_covariance_from_msg(msg, frame_id=None).stamp_ns == 1
    with pytest.raises(InvalidInputError, match="symmetric"):
        c.pose_with_covariance_to_msg(1, [0, 0, 1], covariance=np.triu(np.ones((6, 6))))
    with pytest.raises(InvalidInputError, match="zero norm"):
        c.pose_with_covariance_to_msg(1, [0, 0, 1], quaternion=[0, 0, 0, 0])


# --------------------------------------------------------------------------- JointState
def test_joint_state_round_trip_and_reorder():
    q = RNG.normal(scale=0.05, size=3)
    msg = c.joint_state_to_msg(42, q)
    assert list(msg.name) == list(CHAINS)
    for m in (msg, decoded(msg)):
        s = c.joint_state_from_msg(m)
        assert s.stamp_ns == 42 and s.names == tuple(CHAINS)
        np.testing.assert_array_equal(s.positions, q)
    shuffled = c.joint_state_to_msg(42, q[[2, 0, 1]], names=("z_axis", "x_axis", "y_axis"))
    np.testing.assert_array_equal(c.joint_state_from_msg(shuffled).positions, q)
    assert c.joint_state_from_msg(shuffled, names=None).names == ("z_axis", "x_axis", "y_axis")


def test_joint_state_validation():
    with pytest.raises(InvalidInputError, match="positions"):
        c.joint_state_to_msg(1, [0.0, np.nan, 0.0])
    with pytest.raises(InvalidInputError, match="positions"):
        c.joint_state_to_msg(1, [0.0, 0.0])
    msg = c.joint_state_to_msg(1, [0.0, 0.0], names=("x_axis", "y_axis"))
    with pytest.raises(InvalidInputError, match="z_axis"):
        c.joint_state_from_msg(msg)
    msg = c.joint_state_to_msg(1, [0.0, 1.0, 2.0])
    msg.position = [0.0, float("inf"), 2.0]
    with pytest.raises(InvalidInputError, match="joint_states.position"):
        c.joint_state_from_msg(msg)
    msg.position = [0.0, 1.0]
    with pytest.raises(InvalidInputError, match="3 names but 2 positions"):
        c.joint_state_from_msg(msg)


# ----------------------------------------------------------- Point / Pose / PoseArray
def test_point_pose_and_array_round_trip():
    x = RNG.uniform(-0.1, 0.1, size=(7, 3))
    pt = c.point_stamped_to_msg(5, x[0])
    ps = c.pose_stamped_to_msg(6, x[1])
    pa = c.pose_array_to_msg(x, stamp_ns=7)
    assert pt.header.frame_id == ps.header.frame_id == pa.header.frame_id == c.FRAME_BASE
    for m in (pt, decoded(pt)):
        s = c.point_stamped_from_msg(m, frame_id="base")
        assert (s.stamp_ns, s.frame_id) == (5, "base")
        np.testing.assert_array_equal(s.point, x[0])
    for m in (ps, decoded(ps)):
        s = c.pose_stamped_from_msg(m)
        np.testing.assert_array_equal(s.point, x[1])
        assert m.pose.orientation.w == 1.0
    for m in (pa, decoded(pa)):
        np.testing.assert_array_equal(c.pose_array_from_msg(m), x)
        assert all(p.orientation.w == 1.0 and p.orientation.x == 0.0 for p in m.poses)
    assert c.pose_array_from_msg(c.pose_array_to_msg(np.zeros((0, 3)))).shape == (0, 3)


def test_point_pose_validation():
    with pytest.raises(InvalidInputError, match="point"):
        c.point_stamped_to_msg(1, [0, np.nan, 0])
    with pytest.raises(InvalidInputError, match="positions"):
        c.pose_array_to_msg([[0, 0, np.inf]])
    with pytest.raises(InvalidInputError, match=r"\(N, 3\)"):
        c.pose_array_to_msg([0, 0, 1])
    with pytest.raises(InvalidInputError, match="frame_id"):
        c.pose_array_from_msg(c.pose_array_to_msg([[0, 0, 0]], frame_id="camera"))


# ---------------------------------------------------------------------- DiagnosticStatus
def test_diagnostic_round_trip():
    values = {"state": "collecting", "samples": 12, "rms": 1.2345678901234567e-5, "ok": True}
    msg = c.diagnostic_status_to_msg(c.WARN, "calibrator", "12 of 30", values)
    for m in (msg, decoded(msg)):
        s = c.diagnostic_status_from_msg(m)
        assert (s.level, s.name, s.message) == (c.WARN, "calibrator", "12 of 30")
        assert s.values == {"state": "collecting", "samples": "12",
                            "rms": repr(values["rms"]), "ok": "true"}
        assert float(s.values["rms"]) == values["rms"]        # lossless


def test_diagnostic_validation():
    with pytest.raises(InvalidInputError, match="'rms'"):
        c.diagnostic_status_to_msg(0, "n", values={"rms": float("nan")})
    with pytest.raises(InvalidInputError, match="level"):
        c.diagnostic_status_to_msg(7, "n")
    with pytest.raises(InvalidInputError, match="'obj'"):
        c.diagnostic_status_to_msg(0, "n", values={"obj": object()})


def test_to_plain_rclpy_equals_bag_decoded_and_cdr():
    msgs = [c.joint_state_to_msg(1, [1, 2, 3]), c.diagnostic_status_to_msg(2, "a", "b", {"k": 1}),
            c.pose_with_covariance_to_msg(3, [1, 2, 3], covariance=np.eye(6))]
    for m in msgs:
        assert c.to_plain(decoded(m)) == c.to_plain(m)
        assert c.to_plain(c.from_cdr(c.to_cdr(m), c.msgtype_of(m))) == c.to_plain(m)


def test_message_class():
    from sensor_msgs.msg import JointState

    assert c.message_class("sensor_msgs/msg/JointState") is JointState
    assert c.message_class("sensor_msgs/JointState") is JointState
    with pytest.raises(InvalidInputError):
        c.message_class("nope_msgs/msg/Nope")


# ------------------------------------------------------------------------------- QoS
def test_qos_descriptions():
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    (q,) = to_rosbags_qos(latched)
    assert q == transient_local_qos(1)._replace(liveliness=q.liveliness)   # rclpy: system_default
    assert to_rosbags_qos({"durability": "transient_local", "depth": 1}) == [transient_local_qos()]
    back = to_rclpy_qos([q])
    assert back.durability == DurabilityPolicy.TRANSIENT_LOCAL and back.depth == 1
    assert back.reliability == ReliabilityPolicy.RELIABLE
    # a graph-reported offer (history unknown, depth 0, infinite durations) replays keep_last 10
    from rclpy.duration import Infinite
    graph = QoSProfile(depth=0, history=3, deadline=Infinite, lifespan=Infinite)
    (g,) = to_rosbags_qos(graph)
    assert g.deadline.sec == 9223372036 and g.deadline.nsec == 854775807   # rmw infinite
    assert to_rclpy_qos([g]).depth == 10
    mixed = to_rclpy_qos([q, make_qos(reliability="best_effort")])
    assert mixed.durability == DurabilityPolicy.VOLATILE
    assert mixed.reliability == ReliabilityPolicy.BEST_EFFORT
    with pytest.raises(BagError, match="reliability"):
        to_rosbags_qos({"reliability": "sometimes"})


def test_subscription_reliability_matches_the_publishers_offers():
    """As `ros2 bag record`: best effort as soon as one publisher offers it, else reliable."""
    from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
    from msg_bridge.qos import matching_reliability
    reliable = QoSProfile(depth=10)
    assert matching_reliability([]) == "reliable"                 # nobody yet: stay reliable
    assert matching_reliability([reliable, reliable]) == "reliable"
    assert matching_reliability([reliable, qos_profile_sensor_data]) == "best_effort"
    assert matching_reliability([{"reliability": "best_effort"}]) == "best_effort"
    other = QoSProfile(depth=5, reliability=ReliabilityPolicy.SYSTEM_DEFAULT)
    assert matching_reliability([other]) == "reliable"
