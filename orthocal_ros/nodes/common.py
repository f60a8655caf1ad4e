"""What every node shares: the interface table (names, types, QoS), parameter helpers, main().

The table is DESIGN.md's contract; tests check the running graph against it.
"""
import sys

import rclpy
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

NAMESPACE = "orthocal"

# Streams: reliable (a calibration must not silently lose samples; the bag holds what arrived;
# the calibrator subscribes best effort only to match a best-effort publisher, see its _match_qos),
# volatile, a deep queue so a busy subscriber does not drop readings: 2000 is 20 s of 100 Hz
# joint states (a starved CPU stalled a replayed calibrator for more than 200 readings).
QOS_STREAM = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=2000,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)
QOS_COMMAND = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
# Latched: a late joiner gets the latest value.
QOS_LATCHED = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)

# Images: reliable (what the bag holds is what was sent) but shallow.
QOS_IMAGE = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)

# topic (relative to the namespace) -> (type string, QoS)
TOPICS = {
    "joint_states": ("sensor_msgs/msg/JointState", QOS_STREAM),
    "board_pose": ("geometry_msgs/msg/PoseWithCovarianceStamped", QOS_STREAM),
    "target": ("geometry_msgs/msg/PointStamped", QOS_COMMAND),
    "sim/true_pose": ("geometry_msgs/msg/PoseStamped", QOS_STREAM),
    "planned_poses": ("geometry_msgs/msg/PoseArray", QOS_LATCHED),
    "calibration_status": ("diagnostic_msgs/msg/DiagnosticStatus", QOS_LATCHED),
    "calibration": ("diagnostic_msgs/msg/DiagnosticStatus", QOS_LATCHED),
    # camera_sim vision mode (issue 4): the rendered image (downscaled, every n-th frame; kept
    # shallow so a slow subscriber never holds megabytes), its CameraInfo (latched: a late
    # joiner and a bag get the intrinsics) and why a frame gave no board_pose (latched).
    "image_raw": ("sensor_msgs/msg/Image", QOS_IMAGE),
    "camera_info": ("sensor_msgs/msg/CameraInfo", QOS_LATCHED),
    "camera_status": ("diagnostic_msgs/msg/DiagnosticStatus", QOS_LATCHED),
    # the robot command (calibrator -> the controller, encoder_sim in simulation): the default
    # of the `trajectory_topic` parameters, joint_trajectory_controller's own topic
    "joint_trajectory_controller/joint_trajectory": ("trajectory_msgs/msg/JointTrajectory",
                                                     QOS_COMMAND),
}
SERVICES = {
    "plan_poses": "std_srvs/srv/Trigger",
    "calibrate": "std_srvs/srv/Trigger",
    "identify": "std_srvs/srv/Trigger",
    "qualify_noise": "std_srvs/srv/Trigger",
    "validate": "std_srvs/srv/Trigger",
    "cancel": "std_srvs/srv/Trigger",
}


def describe(spec):
    """The ParameterDescriptor of a parameters.Spec: its description, read_only, and the
    range ROS enforces itself (before any callback) when the spec has bounds."""
    d = ParameterDescriptor(description=spec.description, read_only=spec.read_only)
    if spec.bounds is not None:
        lo, hi = spec.bounds
        if isinstance(spec.default, float):
            d.floating_point_range = [FloatingPointRange(from_value=float(lo), to_value=float(hi),
                                                         step=0.0)]
        elif isinstance(spec.default, int):
            d.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=1)]
    return d


def declare(node, specs):
    """Declare {name: parameters.Spec}; returns {name: value}."""
    for name, spec in specs.items():
        node.declare_parameter(name, spec.default, describe(spec))
    return {name: node.get_parameter(name).value for name in specs}


def validating_callback(node, validate):
    """add_on_set_parameters_callback that asks validate(new_values: dict) for a reason.

    validate returns None (accept) or a str (reject, the reason goes back to the caller)."""
    def cb(params):
        new = {p.name: p.value for p in params}
        try:
            reason = validate(new)
        except Exception as err:          # a validator that raises rejects, never crashes
            reason = f"{type(err).__name__}: {err}"
        if reason:
            node.get_logger().warn(f"rejected parameter change {new}: {reason}")
            return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)
    node.add_on_set_parameters_callback(cb)


def merged(node, names, new):
    """Current parameter values with `new` applied on top."""
    cur = {n: node.get_parameter(n).value for n in names}
    cur.update({k: v for k, v in new.items() if k in cur})
    return cur


def init_args(argv):
    """rclpy.init args for an entry point called with what follows the program name."""
    argv = list(sys.argv[1:] if argv is None else argv)
    return ["orthocal"] + argv


def run(node_factory, argv=None):
    """main() of a node: rclpy.init with the ROS args (as `ros2 run` passes them), spin."""
    rclpy.init(args=init_args(argv))
    node = None
    try:
        node = node_factory()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            close = getattr(node, "close", None)
            if close:
                close()
            node.destroy_node()
        if rclpy.ok():
            rclpy.try_shutdown()
    return 0
