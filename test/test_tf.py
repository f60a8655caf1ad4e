"""base -> camera on /tf_static: the conversion, the generated tf2_msgs package, live DDS, bags.

tf2_msgs has no wheel: `make` generates it into the venv (scripts/build_interfaces.py). The
conversion tests need no ROS graph; the live ones publish as tf2_ros' static broadcaster does
and receive in another process that joins late.
"""
import json
import os
import subprocess
import sys
import sysconfig
import time
from pathlib import Path

import numpy as np
import pytest

from msg_bridge import cdr, tf
from msg_bridge.bag import BagReader, BagRecorder, read_bag, type_hash, typestore
from msg_bridge.qos import to_rclpy_qos, tf_static_qos
from msg_bridge.errors import InvalidMessageError
from orthocal_ros.model.orthoglide import CAMERA_CENTRE_BASE, WORKSPACE_CENTRE_BASE, Orthoglide

RNG = np.random.default_rng(20250107)
PACKAGE_DIR = Path(sysconfig.get_paths()["purelib"]) / "tf2_msgs"


def random_rotation(rng):
    q = rng.normal(size=4)
    return tf.quaternion_to_rotation(q), q / np.linalg.norm(q) * np.sign(q[3])


def rot(axis, angle):
    """Rodrigues: rotation by `angle` about the unit `axis`."""
    k = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


# ------------------------------------------------------------------ quaternion <-> matrix
@pytest.mark.parametrize("axis,angle,expect", [
    ((1, 0, 0), 0.0, (0, 0, 0, 1)),
    ((0, 0, 1), np.pi / 2, (0, 0, np.sqrt(0.5), np.sqrt(0.5))),
    ((1, 0, 0), np.pi, (1, 0, 0, 0)),                 # trace -1: the w branch is useless here
    ((0, 1, 0), np.pi, (0, 1, 0, 0)),
    ((0, 0, 1), np.pi, (0, 0, 1, 0)),
    ((1, 1, 1), 2 * np.pi / 3, (0.5, 0.5, 0.5, 0.5)),   # x -> y -> z -> x
    ((1, -2, 0.5), -1.0, None),
])
def test_rotation_to_quaternion_known(axis, angle, expect):
    R = rot(axis, angle)
    q = tf.rotation_to_quaternion(R)
    if expect is None:                                # q = (sin(a/2) k, cos(a/2)), w >= 0
        k = np.asarray(axis, float) / np.linalg.norm(axis)
        expect = np.r_[np.sin(angle / 2) * k, np.cos(angle / 2)] * np.sign(np.cos(angle / 2))
    np.testing.assert_allclose(q, expect, atol=1e-15)
    np.testing.assert_allclose(tf.quaternion_to_rotation(q), R, atol=1e-15)


def test_rotation_round_trip_at_every_angle():
    # Random rotations plus ones within 1e-9 rad of a half turn, where a trace-based formula
    # loses all accuracy.
    mats = [random_rotation(RNG)[0] for _ in range(300)]
    mats += [rot(RNG.normal(size=3), np.pi - RNG.uniform(0, 1e-9)) for _ in range(100)]
    for R in mats:
        q = tf.rotation_to_quaternion(R)
        assert q[3] >= 0 and abs(np.linalg.norm(q) - 1) < 1e-15
        np.testing.assert_allclose(tf.quaternion_to_rotation(q), R, atol=2e-15)
    for _ in range(300):                             # and from the quaternion side (sign fixed)
        R, q = random_rotation(RNG)
        np.testing.assert_allclose(tf.rotation_to_quaternion(R), q, atol=1e-14)


@pytest.mark.parametrize("bad,match", [
    (np.diag([1.0, 1.0, -1.0]), "proper rotation"),            # a reflection
    (1.01 * np.eye(3), "proper rotation"),                      # scaled
    (np.eye(3) + 1e-4, "proper rotation"),                      # not orthonormal
    (np.full((3, 3), np.nan), "rotation"),
    (np.eye(4), "3x3"),
])
def test_rotation_to_quaternion_rejects(bad, match):
    with pytest.raises(InvalidMessageError, match=match):
        tf.rotation_to_quaternion(bad)


def test_quaternion_round_trip_at_every_angle():
    """rotation -> quaternion -> rotation gives the rotation back, w >= 0, unit norm: random
    rotations, near and at half turns (every branch of Shepperd's method), the identity and the
    nominal camera (the one quaternion on /tf_static)."""
    mats = [random_rotation(RNG)[0] for _ in range(500)]
    mats += [rot(RNG.normal(size=3), np.pi - RNG.uniform(0, 1e-9)) for _ in range(100)]
    mats += [rot(axis, np.pi) for axis in np.eye(3)] + [np.eye(3), Orthoglide.nominal().R_bc]
    for R in mats:
        q = tf.rotation_to_quaternion(R)
        assert q[3] >= 0 and abs(np.linalg.norm(q) - 1) < 1e-15
        np.testing.assert_allclose(tf.quaternion_to_rotation(q), R, atol=1e-14)


# --------------------------------------------------------------- base -> camera transform
def test_nominal_camera_transform_rep103():
    model = Orthoglide.nominal()
    msg = tf.camera_transform_to_msg(model.camera_centre, model.R_bc, stamp_ns=5 * 10**9 + 7)
    assert (msg.header.frame_id, msg.child_frame_id) == ("base", "camera")
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (5, 7)
    t, r = msg.transform.translation, msg.transform.rotation
    np.testing.assert_array_equal([t.x, t.y, t.z], CAMERA_CENTRE_BASE)       # metres
    R = tf.quaternion_to_rotation([r.x, r.y, r.z, r.w])
    # tf's transform base -> camera maps camera coordinates into base: X_b = t + R X_c.
    X_cam = RNG.normal(size=(20, 3))
    np.testing.assert_allclose(X_cam @ R.T + [t.x, t.y, t.z], model.camera_to_base(X_cam),
                               atol=1e-15)
    # Right-handed optical frame: z towards the workspace centre, y ("image down") has a
    # negative base z component, x = y x z.
    view = WORKSPACE_CENTRE_BASE - CAMERA_CENTRE_BASE
    np.testing.assert_allclose(R[:, 2], view / np.linalg.norm(view), atol=1e-15)
    assert R[2, 1] < 0
    np.testing.assert_allclose(np.cross(R[:, 1], R[:, 2]), R[:, 0], atol=1e-15)


def test_camera_transform_round_trip_rclpy_and_bag():
    R, _ = random_rotation(RNG)
    centre = RNG.normal(size=3)
    msg = tf.camera_transform_to_msg(centre, R, 123)
    tfm = tf.tf_message_to_msg([msg])
    bag_form = typestore().deserialize_cdr(cdr.to_cdr(tfm), tf.TF_MESSAGE_TYPE)
    for m in (tfm, bag_form):
        got_c, got_R = tf.camera_transform_from_tf_message(m)
        np.testing.assert_array_equal(got_c, centre)
        np.testing.assert_allclose(got_R, R, atol=2e-15)


def test_camera_transform_checks():
    model = Orthoglide.nominal()
    with pytest.raises(InvalidMessageError, match="camera_centre"):
        tf.camera_transform_to_msg([0, np.nan, 0], model.R_bc)
    with pytest.raises(InvalidMessageError, match="proper rotation"):
        tf.camera_transform_to_msg(model.camera_centre, -model.R_bc)
    with pytest.raises(InvalidMessageError, match="other than frame_id"):
        tf.camera_transform_to_msg(model.camera_centre, model.R_bc, child_frame_id="base")
    msg = tf.camera_transform_to_msg(model.camera_centre, model.R_bc, child_frame_id="cam2")
    with pytest.raises(InvalidMessageError, match="child_frame_id"):
        tf.camera_transform_from_msg(msg)
    with pytest.raises(InvalidMessageError, match="no base -> camera"):
        tf.camera_transform_from_tf_message(tf.tf_message_to_msg([msg]))


def test_tf_message_holds_one_transform_per_child():
    model = Orthoglide.nominal()
    nominal = tf.camera_transform_to_msg(model.camera_centre, model.R_bc, 1)
    other = tf.camera_transform_to_msg([0, 0, 1], np.eye(3), 1, child_frame_id="board")
    identified = tf.camera_transform_to_msg(model.camera_centre + 1e-3, model.R_bc, 2)
    tfm = tf.tf_message_to_msg([nominal, other, identified])
    assert [t.child_frame_id for t in tfm.transforms] == ["camera", "board"]
    np.testing.assert_allclose(tf.camera_transform_from_tf_message(tfm)[0],
                               model.camera_centre + 1e-3)


# ---------------------------------------------------------- the generated tf2_msgs package
def test_generated_tf2_msgs_is_installed_like_the_wheels():
    from tf2_msgs.msg import TF2Error, TFMessage

    assert Path(sys.modules["tf2_msgs"].__file__).parent == PACKAGE_DIR
    assert TF2Error.TIMEOUT_ERROR == 5 and TFMessage().transforms == []
    # The type hash of the generated code is Jazzy's (rosbags' typestore holds upstream's).
    for name in ("TFMessage", "TF2Error"):
        desc = json.loads((Path(sys.prefix) / "share/tf2_msgs/msg" / f"{name}.json").read_text())
        assert desc["type_hashes"][0]["hash_string"] == type_hash(f"tf2_msgs/msg/{name}")
    # Registered in the ament index where the wheels' packages are.
    env = dict(os.environ, AMENT_PREFIX_PATH=sys.prefix)
    out = subprocess.run([sys.executable, "-c", (
        "from ament_index_python import get_package_prefix, get_resource\n"
        "print(get_package_prefix('tf2_msgs'), get_package_prefix('geometry_msgs'))\n"
        "print(get_resource('rosidl_interfaces', 'tf2_msgs')[0])")],
        env=env, capture_output=True, text=True, check=True).stdout.split("\n")
    assert out[0].split() == [sys.prefix, sys.prefix]
    assert {"msg/TFMessage.msg", "msg/TF2Error.msg"} <= set(out[1:])
    # Every generated library resolves all it needs in a venv process's own environment.
    libs = sorted(Path(sys.prefix, "lib").glob("libtf2_msgs__*.so")) + sorted(
        PACKAGE_DIR.glob("*.so"))
    assert len(libs) == 8, libs
    for lib in libs:
        ldd = subprocess.run(["ldd", str(lib)], capture_output=True, text=True, check=True)
        assert "not found" not in ldd.stdout, (lib, ldd.stdout)


def load_build_script():
    import importlib.util

    path = Path(__file__).resolve().parent.parent / "scripts" / "build_interfaces.py"
    spec = importlib.util.spec_from_file_location("build_interfaces", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_build_script_says_what_is_missing(tmp_path):
    build = load_build_script()
    (tmp_path / "share" / "geometry_msgs" / "cmake").mkdir(parents=True)
    with pytest.raises(build.BuildError) as err:
        build._preflight(tmp_path)            # a prefix without the CMake packages
    for pip_name in ("ros-jazzy-ament-cmake-ros", "ros-jazzy-python-cmake-module",
                     "ros-jazzy-common-interfaces", "requirements-interfaces.txt"):
        assert pip_name in str(err.value)
    # The installed package's inputs hash is this venv's (what `make` checks to skip work).
    stamp = Path(sys.prefix) / "share" / "tf2_msgs" / build.STAMP_NAME
    assert stamp.read_text().strip() == build._inputs_digest("tf2_msgs", Path(sys.prefix))
    ours = build._inputs_digest("tf2_msgs", Path(sys.prefix))
    assert build._inputs_digest("tf2_msgs", tmp_path) != ours


# -------------------------------------------------------------------------------- bags
def test_tf_message_bag_round_trip(tmp_path):
    model = Orthoglide.nominal()
    tfm = tf.tf_message_to_msg([tf.camera_transform_to_msg(model.camera_centre, model.R_bc, 9)])
    with BagRecorder(tmp_path / "bag", {tf.TF_STATIC_TOPIC: (tf.TF_MESSAGE_TYPE,
                                                            tf_static_qos())}) as rec:
        rec.write(tf.TF_STATIC_TOPIC, cdr.to_cdr(tfm), 10)
    (m,) = list(read_bag(tmp_path / "bag"))
    assert (m.topic, m.msgtype, m.log_time_ns) == ("/tf_static", "tf2_msgs/msg/TFMessage", 10)
    got_c, got_R = tf.camera_transform_from_tf_message(m.msg)
    np.testing.assert_array_equal(got_c, model.camera_centre)
    np.testing.assert_allclose(got_R, model.R_bc, atol=2e-15)


# ---------------------------------------------------------------------------- live DDS
LATE_SUBSCRIBER = r"""
import json, sys, time
import rclpy
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from tf2_msgs.msg import TFMessage
rclpy.init()
node = Node("late_tf_listener")
got = []
# tf2_ros' static listener profile: reliable, transient local, depth 100.
qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                 durability=DurabilityPolicy.TRANSIENT_LOCAL)
node.create_subscription(TFMessage, "/tf_static", got.append, qos)
deadline = time.monotonic() + float(sys.argv[1])
while not got and time.monotonic() < deadline:
    rclpy.spin_once(node, timeout_sec=0.05)
out = [{"frame_id": t.header.frame_id, "child": t.child_frame_id,
        "stamp": [t.header.stamp.sec, t.header.stamp.nanosec],
        "t": [t.transform.translation.x, t.transform.translation.y, t.transform.translation.z],
        "q": [t.transform.rotation.x, t.transform.rotation.y, t.transform.rotation.z,
              t.transform.rotation.w]} for m in got for t in m.transforms]
print(json.dumps(out))
"""


@pytest.mark.ros
def test_tf_static_reaches_late_joiners_and_the_bag(tmp_path):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from tf2_msgs.msg import TFMessage

    from msg_bridge.record import attach_recorder

    model = Orthoglide.nominal()
    R = rot([0.3, -1.0, 0.2], 0.4) @ model.R_bc          # an "identified" camera pose
    centre = model.camera_centre + [1e-3, -2e-3, 5e-4]
    tfm = tf.tf_message_to_msg([tf.camera_transform_to_msg(centre, R, 42 * 10**9 + 1)])
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        pub_node = Node("tf_static_publisher", context=context)
        ex = SingleThreadedExecutor(context=context)
        ex.add_node(pub_node)
        pub = pub_node.create_publisher(TFMessage, tf.TF_STATIC_TOPIC,
                                        to_rclpy_qos([tf_static_qos()]))
        pub.publish(tfm)                       # once, before anyone listens: latched by DDS
        ex.spin_once(timeout_sec=0.2)
        time.sleep(0.3)
        late = subprocess.Popen([sys.executable, "-c", LATE_SUBSCRIBER, "30"],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        rec_node = Node("tf_static_recorder", context=context)
        ex.add_node(rec_node)
        recorder = BagRecorder(tmp_path / "bag",
                               {tf.TF_STATIC_TOPIC: (tf.TF_MESSAGE_TYPE, tf_static_qos())})
        attach_recorder(rec_node, recorder)
        deadline = time.monotonic() + 30
        while late.poll() is None or recorder.counts[tf.TF_STATIC_TOPIC] == 0:
            ex.spin_once(timeout_sec=0.05)
            if time.monotonic() > deadline:
                late.kill()
                break
        out, err = late.communicate(timeout=10)
        recorder.close()
    finally:
        context.try_shutdown()

    assert late.returncode == 0, err
    (t,) = json.loads(out.strip().splitlines()[-1])
    assert (t["frame_id"], t["child"], t["stamp"]) == ("base", "camera", [42, 1])
    np.testing.assert_array_equal(t["t"], centre)
    np.testing.assert_allclose(tf.quaternion_to_rotation(t["q"]), R, atol=2e-15)

    msgs = list(read_bag(tmp_path / "bag"))
    assert [m.msgtype for m in msgs] == ["tf2_msgs/msg/TFMessage"]
    got_c, got_R = tf.camera_transform_from_tf_message(msgs[0].msg)
    np.testing.assert_array_equal(got_c, centre)
    np.testing.assert_allclose(got_R, R, atol=2e-15)
    with BagReader(tmp_path / "bag") as reader:
        (topic,) = reader.topics.values()
    assert (topic.qos[0].durability.name, topic.qos[0].depth) == ("TRANSIENT_LOCAL", 1)
