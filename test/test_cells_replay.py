"""Several cells: `orthocal replay` republishes a run into the namespace it was recorded in,
or with --namespace into another; /tf_static stays global (real rclpy, in process)."""
import time

import pytest

rclpy = pytest.importorskip("rclpy")
from diagnostic_msgs.msg import DiagnosticStatus  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from tf2_msgs.msg import TFMessage  # noqa: E402

from cell_bags import namespaced_copy  # noqa: E402
from orthocal_ros.errors import BagError  # noqa: E402
from orthocal_ros.nodes.bag_replay import BagReplayNode  # noqa: E402

pytestmark = pytest.mark.ros

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
STREAM = QoSProfile(depth=2000, reliability=ReliabilityPolicy.RELIABLE,
                    durability=DurabilityPolicy.VOLATILE)


@pytest.fixture(scope="module")
def ctx():
    context = rclpy.Context()
    rclpy.init(context=context)
    yield context
    context.try_shutdown()


@pytest.mark.parametrize("namespace, into", [(None, "/cell1"), ("cell9", "/cell9"),
                                             ("/plant/cell_2", "/plant/cell_2")])
def test_replay_goes_into_the_bags_namespace_or_the_one_asked(ctx, tmp_path, namespace, into):
    bag = namespaced_copy(tmp_path / "run", "/cell1")
    listener = Node("cells_listener", context=ctx)
    got = {"status": 0, "joints": 0, "elsewhere": 0, "tf": 0}

    def count(key):
        return lambda _msg: got.__setitem__(key, got[key] + 1)

    listener.create_subscription(DiagnosticStatus, f"{into}/calibration_status",
                                 count("status"), LATCHED)
    listener.create_subscription(JointState, f"{into}/joint_states", count("joints"), STREAM)
    other = "/cell9" if into != "/cell9" else "/cell1"
    listener.create_subscription(JointState, f"{other}/joint_states", count("elsewhere"), STREAM)
    listener.create_subscription(TFMessage, "/tf_static", count("tf"), LATCHED)
    node = BagReplayNode(bag, rate=50.0, wait_for_subscribers=1, wait_timeout=20.0,
                         namespace=namespace, context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(listener)
    try:
        stats = node.play()
        n_joints = stats["published"]["/cell1/joint_states"]
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and got["joints"] < n_joints:
            ex.spin_once(timeout_sec=0.05)
        assert sorted(node.out_topics.values()) == sorted(
            ["/tf_static"] + [f"{into}/{t}" for t in (
                "board_pose", "calibration", "calibration_status", "joint_states",
                "joint_trajectory_controller/joint_trajectory", "planned_poses", "target")])
        assert got["joints"] == n_joints > 0 and got["status"] >= 1 and got["tf"] >= 1, got
        assert got["elsewhere"] == 0
    finally:
        ex.shutdown()
        node.destroy_node()
        listener.destroy_node()


@pytest.mark.parametrize("space, message", [
    ("two", "2 namespaces (/cell1, /cell2)"),
    ("none", "no calibration_status topic"),
])
def test_replay_namespace_refuses_a_bag_with_no_one_namespace(ctx, tmp_path, space, message):
    bag = (namespaced_copy(tmp_path / "two", "/cell1", also="/cell2") if space == "two" else
           namespaced_copy(tmp_path / "none", "/cell1"))
    if space == "none":                       # a bag of streams only (a plain recording)
        from msg_bridge.bag import BagReader
        from msg_bridge.bag.writer import write_bag
        with BagReader(bag) as r:
            keep = {t: i for t, i in r.topics.items() if "calibration" not in t}
            msgs = [(m.topic, m.log_time_ns, m.data) for m in r.messages(list(keep),
                                                                           decode=False)]
            custom = r.custom_data
        write_bag(bag, keep, msgs, custom)
    with pytest.raises(BagError, match=message.replace("(", r"\(").replace(")", r"\)")):
        BagReplayNode(bag, namespace="/cell3", context=ctx)
