"""What every node shares: the interface table (names, types, QoS), parameter helpers, main().

The table is DESIGN.md's contract; tests check the running graph against it.
"""
import dataclasses
import re
import sys
import time

import rclpy
import yaml
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.callback_groups import CallbackGroup
from rclpy.exceptions import (InvalidParameterTypeException, InvalidParameterValueException,
                              ParameterException)
from rclpy.impl.implementation_singleton import rclpy_implementation as rcl_impl
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_srvs.srv import Trigger

from msg_bridge.qos import matching_reliability

from .. import files
from ..model.workspace import measurement_dim
from ..noise import configurations
from .clock import watch_clock

RCLError = rcl_impl.RCLError        # rclpy.init's error for arguments rcl cannot take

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
# Services: a request queue deep enough for every client a cell can have at once. rclpy's
# default (services_default: keep last 10) drops the 11th request of a burst unanswered, and
# its client then waits forever (50 concurrent calls lost 13 of them).
QOS_SERVICE = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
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
    "next_pose": ("geometry_msgs/msg/PointStamped", QOS_LATCHED),
    "calibration_status": ("diagnostic_msgs/msg/DiagnosticStatus", QOS_LATCHED),
    "calibration": ("diagnostic_msgs/msg/DiagnosticStatus", QOS_LATCHED),
    # The camera (camera_sim vision mode or a driver) publishes image_raw (full rate, sensor-data
    # QoS: board_detector matches whatever a publisher offers) and its CameraInfo (camera_sim:
    # latched, so a late joiner and a bag get the intrinsics); board_detector publishes why a
    # frame gave no board_pose (latched) and every n-th frame on image_recorded. The QoS here
    # is the recorder's: reliable and shallow, so a slow subscriber never holds megabytes.
    "image_raw": ("sensor_msgs/msg/Image", QOS_IMAGE),
    "image_recorded": ("sensor_msgs/msg/Image", QOS_IMAGE),
    "camera_info": ("sensor_msgs/msg/CameraInfo", QOS_LATCHED),
    "camera_status": ("diagnostic_msgs/msg/DiagnosticStatus", QOS_LATCHED),
    # the robot command (calibrator -> the controller, encoder_sim in simulation): the default
    # of the `trajectory_topic` parameters, joint_trajectory_controller's own topic
    "joint_trajectory_controller/joint_trajectory": ("trajectory_msgs/msg/JointTrajectory",
                                                     QOS_COMMAND),
    # visualizer: the live markers, one latched MarkerArray per concern (calibrator/markers.py)
    **{f"markers/{c}": ("visualization_msgs/msg/MarkerArray", QOS_LATCHED) for c in (
        "workspace", "poses", "target", "samples", "validation", "drift")},
}
SERVICES = {
    "plan_poses": "std_srvs/srv/Trigger",
    "next_pose": "std_srvs/srv/Trigger",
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


# parameters whose default is the mechanism's (so a parameters file leaves them out)
FOLLOW_MECHANISM = {"joint_names": lambda model: [str(n) for n in model.chain_names]}


def declare_for_mechanism(node, specs):
    """Declare `mechanism` (read-only) first, then the other specs; those that follow the
    mechanism take its value as their default (joint_names: its joints), so mechanism:=delta
    alone sets up a Delta. Returns ({name: value}, the mechanism's a-priori model); a mechanism
    that does not load raises ValueError naming the parameter (run: one line, status 2)."""
    name = declare(node, {"mechanism": specs["mechanism"]})["mechanism"]
    why = specs["mechanism"].reason("mechanism", name)
    if why:
        raise ValueError(why)
    model = configurations.nominal(name)
    if measurement_dim(model) != 3 or len(model.chain_names) != 3:
        raise ValueError(f"mechanism: {name!r} is measured in {measurement_dim(model)}-D with "
                         f"{len(model.chain_names)} chains; the nodes take three-chain "
                         "mechanisms measured by the board's position (the hexapod runs in the "
                         "ROS-free core: model, design, estimate)")
    rest = {k: (dataclasses.replace(s, default=FOLLOW_MECHANISM[k](model))
                if k in FOLLOW_MECHANISM else s) for k, s in specs.items() if k != "mechanism"}
    return dict(declare(node, rest), mechanism=name), model


def trigger_service(node, name, callback):
    """A std_srvs/Trigger service with QOS_SERVICE's queue (every request of a burst kept)."""
    return node.create_service(Trigger, name, callback, qos_profile=QOS_SERVICE)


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


# rclpy fixes a call site's severity and throttle at its first call: one site each
_LOGS = {("info", False): lambda log, t: log.info(t),
         ("warn", False): lambda log, t: log.warning(t),
         ("error", False): lambda log, t: log.error(t),
         ("info", True): lambda log, t: log.info(t, throttle_duration_sec=1.0),
         ("warn", True): lambda log, t: log.warning(t, throttle_duration_sec=1.0),
         ("error", True): lambda log, t: log.error(t, throttle_duration_sec=1.0)}


def log(node, severity, text, throttled=False):
    """Log at "info", "warn" or "error", throttled to once a second when asked."""
    _LOGS[severity, bool(throttled)](node.get_logger(), text)


class PolledGroup(CallbackGroup):
    """A callback group the executor never runs: its subscriptions are not in the wait set
    and their messages are taken by `take_all` (from a timer). At kHz rates rclpy's
    executor spends ~150-200 us of Python per wake-up building its wait set (more than
    decoding and recording a message); taking a timer's worth of messages per wake-up
    removes that cost per message."""

    def can_execute(self, entity):
        return False

    def beginning_execution(self, entity):
        return False

    def ending_execution(self, entity):
        pass


def wait_subscribed(publishers, timeout):
    """True once every publisher has a subscriber, False after `timeout` seconds (no spinning:
    discovery runs in the middleware's own threads)."""
    deadline = time.monotonic() + float(timeout)
    while any(p.get_subscription_count() < 1 for p in publishers):
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True


def take_all(sub, handle, limit=5000):
    """Take up to `limit` waiting messages of `sub` (raw or decoded, as created), calling
    handle(msg, info) for each (info: rclpy's MessageInfo dict: source/received timestamps,
    publication_sequence_number); returns how many. This is what rclpy's executor does for
    one message (Subscription.handle.take_message), in a loop."""
    n = 0
    with sub.handle:
        while n < limit:
            got = sub.handle.take_message(sub.msg_type, sub.raw)
            if got is None:
                break
            handle(*got)
            n += 1
    return n


class MatchedSubscriptions:
    """Raw subscriptions whose reliability follows the publishers' offers, as `ros2 bag
    record` does (msg_bridge.qos.matching_reliability: best effort as soon as one publisher
    offers it, else reliable, so a reliable stream stays reliable). `match()` re-evaluates;
    call it on a timer and whenever the publisher set matters (a run's start).

    `groups` gives a subscription a callback group (e.g. a PolledGroup), `depths` a history
    depth other than the table's; `before_replace` (name, old subscription) is called before
    one is replaced, to take what it still holds (its history dies with it)."""

    def __init__(self, node, specs, groups=None, before_replace=None, depths=None):
        self.node, self.specs = node, dict(specs)     # name -> (message class, callback)
        self.groups, self.before_replace = dict(groups or {}), before_replace
        self.depths = dict(depths or {})
        self.subs, self.reliability = {}, {}
        for name in self.specs:
            self._create(name, "reliable")

    def _create(self, name, reliability):
        if name in self.subs:
            if self.before_replace is not None:
                self.before_replace(name, self.subs[name])
            self.node.destroy_subscription(self.subs[name])
        base = TOPICS[name][1]
        qos = QoSProfile(history=base.history, depth=self.depths.get(name, base.depth),
                         durability=base.durability,
                         reliability=ReliabilityPolicy.BEST_EFFORT
                         if reliability == "best_effort" else ReliabilityPolicy.RELIABLE)
        cls, cb = self.specs[name]
        self.subs[name] = self.node.create_subscription(cls, name, cb, qos, raw=True,
                                                        callback_group=self.groups.get(name))
        self.reliability[name] = reliability

    def match(self):
        for name, sub in list(self.subs.items()):
            offers = [i.qos_profile for i in self.node.get_publishers_info_by_topic(
                sub.topic_name)]
            want = matching_reliability(offers)
            if want != self.reliability[name]:
                log(self.node, "info", f"{sub.topic_name}: subscribing {want} to match its "
                                       f"{len(offers)} publisher(s)")
                self._create(name, want)


def init_args(argv):
    """rclpy.init args for an entry point called with what follows the program name."""
    argv = list(sys.argv[1:] if argv is None else argv)
    return ["orthocal"] + argv


BAD_PARAMETERS = 2          # exit status of a node started with bad parameters
CALLBACKS_GRACE_S = 5.0     # release(): how long a stop waits for callbacks in flight


def _typed(text):
    """A value as rclpy printed it in an exception, back as a Python value (yaml rules)."""
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError:
        return text


def startup_error(node_name, err, specs):
    """The one line a node started with bad parameters exits with, or None for another error.

    `err` is rclpy's (a value outside the declared range, a wrong type) or the node's own
    ValueError (its parameter checks); the reason is the parameters.Spec's when the parameter
    has one, i.e. what a `ros2 param set` of that value is answered."""
    head = f"orthocal {node_name}: bad parameter"
    if isinstance(err, ValueError):
        text = str(err).replace("\n", " ")
        name = text.split(" ", 1)[0].rstrip(":")
        return (f"{head} {name}: {text[len(name):].lstrip(': ')}" if name in specs else
                f"{head}s: {text}")
    if not isinstance(err, ParameterException):
        return None
    text = str(err)
    name = text.rsplit(": ", 1)[-1]
    text = text[:-(len(name) + 2)] if text.endswith(": " + name) else text
    value = None
    if isinstance(err, InvalidParameterValueException):
        m = re.match(r"Invalid parameter value \((.*)\) for parameter\. Reason: (.*)", text, re.S)
        if m:
            value, text = _typed(m.group(1)), m.group(2)
    elif isinstance(err, InvalidParameterTypeException):
        m = re.match(r"Trying to set parameter '.*?' to '(.*)' of type", text, re.S)
        if m:
            value = _typed(m.group(1))
    why = specs[name].reason(name, value) if name in specs and value is not None else None
    why = (why or text).replace("\n", " ")
    if why.startswith(name + " "):
        why = why[len(name) + 1:]
    return f"{head} {name}: {why}"


def node_label(node_factory):
    """The node's module name (calibrator, planner, ...), also when run as `python -m`."""
    mod = sys.modules.get(node_factory.__module__)
    spec = getattr(mod, "__spec__", None)
    return (spec.name if spec is not None else node_factory.__module__).rsplit(".", 1)[-1]


def rcl_error(err):
    """rcl's error for its arguments in one line: `--params-file F: what rcl found`."""
    text = " ".join(str(err).split())
    m = re.search(r"Couldn't parse params file: '(.*?)'\. Error: (.*?)(?:, at /|$)", text)
    return f"{m.group(1)}: {m.group(2)}" if m else text.split(", at /")[0]


def run(node_factory, argv=None, specs=None):
    """main() of a node: rclpy.init with the ROS args (as `ros2 run` passes them), spin.

    Bad parameters at start end the process with status 2 and one line (startup_error),
    `specs` being the node's parameters.Spec table (default: its module's PARAMS); so does a
    --params-file that is missing or that rcl cannot parse (files.params_yaml, rcl_error)."""
    try:
        files.ros_arg_files(init_args(argv))
        rclpy.init(args=init_args(argv))
    except (files.PathArgumentError, RCLError) as err:
        print(f"orthocal {node_label(node_factory)}: {rcl_error(err)}", file=sys.stderr,
              flush=True)
        return BAD_PARAMETERS
    node = executor = None
    if specs is None:
        specs = getattr(sys.modules.get(node_factory.__module__), "PARAMS", {})
    try:
        try:
            node = node_factory()
        except Exception as err:
            line = startup_error(node_label(node_factory), err, specs)
            if line is None:
                raise
            print(line, file=sys.stderr, flush=True)
            return BAD_PARAMETERS
        watch_clock(node)       # use_sim_time with no /clock: said, not a silent node
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        release(executor, [node] if node is not None else [])
        if rclpy.ok():
            rclpy.try_shutdown()
    return 0


def release(executor, nodes):
    """Shut `executor` down, then close and destroy `nodes` (rclpy.spin's order: the executor
    lets go of the node before it is destroyed). Executor.shutdown drops its wait generator,
    which, left suspended at a waitable (every publisher and subscription has QoS event
    handlers), holds every entity handle of the node: destroy_node would then only defer their
    destruction to the generator's garbage collection. A stop that still hangs in destroy_node
    is Fast DDS's (bringup's docstring). Callbacks still running in other threads (a
    MultiThreadedExecutor) get CALLBACKS_GRACE_S to finish."""
    if executor is not None:
        executor.shutdown(timeout_sec=CALLBACKS_GRACE_S)
    for node in nodes:
        close = getattr(node, "close", None)
        if close:
            close()
        node.destroy_node()
