"""An action server's own words about a goal it rejected, from /rosout.

A ROS 2 action rejection carries no reason; joint_trajectory_controller says why in its log
(validate_trajectory_msg's RCLCPP_ERROR lines, ros2_controllers jazzy ed360c9), as encoder_sim
does. The warnings and errors of the node serving the action, received since a goal was sent,
are that goal's reason.
"""
import time
from collections import deque

from rcl_interfaces.msg import Log
from rclpy.action.graph import get_action_server_names_and_types_by_node
from rclpy.qos import QoSProfile, ReliabilityPolicy

WARN_LEVEL = 30                  # rcl_interfaces/Log: WARN, ERROR, FATAL count
KEPT = 50


class ServerLog:
    def __init__(self, node, action):
        self.node, self.action = node, action        # action: its full name
        self.lines = deque(maxlen=KEPT)              # (monotonic time, logger name, text)
        self.logger = None                           # the server's logger name, once found
        node.create_subscription(Log, "/rosout", self._on_log,
                                 QoSProfile(depth=KEPT, reliability=ReliabilityPolicy.RELIABLE))

    def _on_log(self, msg):
        if msg.level >= WARN_LEVEL:
            self.lines.append((time.monotonic(), msg.name, msg.msg))

    def _server_logger(self):
        """The logger name of the node serving the action (its namespace dotted, its name)."""
        for name, ns in self.node.get_node_names_and_namespaces():
            served = get_action_server_names_and_types_by_node(self.node, name, ns)
            if any(a == self.action for a, _ in served):
                return ".".join([*ns.strip("/").split("/"), name]).lstrip(".")
        return None

    def words_since(self, t_mono):
        """The server's warnings and errors received since monotonic time t_mono, joined."""
        self.logger = self._server_logger() or self.logger
        return "; ".join(text for t, name, text in self.lines
                         if t >= t_mono and name == self.logger)
