"""The nodes' time: the ROS clock wherever the robot's time is measured, so `use_sim_time`
makes a node follow /clock (a bag replayed at another rate, a cell in Gazebo).

What measures the robot's time (settle windows, move and stale-stream timeouts, the
simulators' motion, status throttles) reads `now_s`: the node's ROS clock under use_sim_time,
else time.monotonic() (the system clock can be stepped; a timeout must not jump with it).
A bag's log time (`log_ns`, `receive_ns`) is what rosbag2's recorder writes
(rosbag2_transport recorder.cpp): node->now() under use_sim_time, else the middleware's
received_timestamp (the wall clock). Discovery and acknowledgement waits stay wall time.
"""
import time

from rclpy.clock import Clock, ClockType

NO_CLOCK_S = 2.0     # wall seconds between the "no /clock yet" lines

NO_CLOCK = "use_sim_time is true and no /clock has arrived: time stands still until one does"


def simulated(node):
    """Whether the node follows /clock (use_sim_time true)."""
    return bool(getattr(node.get_clock(), "ros_time_is_active", False))


def clock_started(node):
    """False only under use_sim_time before the first /clock message (the clock reads 0)."""
    return not simulated(node) or node.get_clock().now().nanoseconds > 0


def clock_refusal(node):
    """[why] a run may not start now, or []: on sim time before the first /clock (its
    durations would start at 0 and every timeout fire when the clock arrives)."""
    return [] if clock_started(node) else [NO_CLOCK.split(":")[0]]


def now_s(node):
    """Seconds for durations: the ROS clock under use_sim_time, else time.monotonic()."""
    if simulated(node):
        return node.get_clock().now().nanoseconds * 1e-9
    return time.monotonic()


def log_ns(node):
    """A bag log time for a message written now: the ROS clock under use_sim_time, else
    the wall clock (ns since the epoch)."""
    return node.get_clock().now().nanoseconds if simulated(node) else time.time_ns()


def receive_ns(node, info):
    """A received message's bag log time, as rosbag2 records it: the ROS clock under
    use_sim_time, else rclpy's MessageInfo received_timestamp (the wall clock at reception)."""
    if simulated(node):
        return node.get_clock().now().nanoseconds
    return (info or {}).get("received_timestamp") or time.time_ns()


def wall_clock():
    """The clock of a timer that schedules work, not the robot's time (taking queued
    messages, matching QoS to the graph's publishers): it runs with no /clock, or a stopped
    one, and at the wall's pace whatever the replay's rate."""
    return Clock(clock_type=ClockType.STEADY_TIME)


def watch_clock(node, period_s=NO_CLOCK_S):
    """A wall-clock timer that says, every `period_s` until the first /clock arrives, that a
    node on simulated time is waiting for one (rclpy's own timers stand still meanwhile, so
    without it the node would be silent). Returns the timer."""
    def check():
        if simulated(node) and not clock_started(node):
            node.get_logger().warning(NO_CLOCK)
    return node.create_timer(period_s, check, clock=wall_clock())
