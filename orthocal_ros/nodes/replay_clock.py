"""/clock from a bag's time while it is replayed, as `ros2 bag play --clock [HZ]` does.

rosbag2's player (rosbag2_transport player.cpp, ros2bag verb play.py): `--clock` alone is
40 Hz; a wall-clock timer publishes rosgraph_msgs/Clock on /clock with rclcpp::ClockQoS
(keep last 1, best effort, volatile); the time published is the player's clock, the bag's
time advancing at --rate from the moment playback starts, so a message logged at t goes out
when /clock reads t; the bag's own /clock is not replayed. Nodes with use_sim_time then see
the recorded time at any rate. Here the clock's origin is the first replayed message (the
replay's timing is measured from it), held there while the replay waits for subscribers.
"""
import threading
import time

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock

CLOCK_TOPIC = "/clock"
DEFAULT_HZ = 40.0          # ros2 bag play --clock without a value
CLOCK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                       reliability=ReliabilityPolicy.BEST_EFFORT,
                       durability=DurabilityPolicy.VOLATILE)


class ReplayClock:
    """Publishes the bag's time on /clock every 1/hz wall seconds from its own thread
    (the replay's loop sleeps between messages; nothing spins the node)."""

    def __init__(self, node, hz, rate):
        if not hz > 0:
            raise ValueError(f"--clock must be > 0 Hz, got {hz}")
        self.pub = node.create_publisher(Clock, CLOCK_TOPIC, CLOCK_QOS)
        self.period, self.rate = 1.0 / float(hz), float(rate)
        self._lock = threading.Lock()
        self._origin = None          # (bag time ns, monotonic s of that time, running)
        self._done = threading.Event()
        self._thread = None
        self.published = 0

    def hold(self, t_ns):
        """Stand at bag time t_ns (before playback: the first message's time)."""
        with self._lock:
            self._origin = (int(t_ns), time.monotonic(), False)
        self._start_thread()

    def run_from(self, t_ns, wall):
        """Bag time t_ns is at monotonic `wall`; from then it advances at `rate`."""
        with self._lock:
            self._origin = (int(t_ns), float(wall), True)
        self._start_thread()
        self.publish()

    def now_ns(self, wall=None):
        """The bag time now (None before hold/run_from)."""
        with self._lock:
            origin = self._origin
        if origin is None:
            return None
        t_ns, wall0, running = origin
        if not running:
            return t_ns
        wall = time.monotonic() if wall is None else wall
        return t_ns + int(round((wall - wall0) * self.rate * 1e9))

    def publish(self):
        t = self.now_ns()
        if t is None:
            return
        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = divmod(max(t, 0), 10**9)
        self.pub.publish(msg)
        self.published += 1

    def _start_thread(self):
        if self._thread is None:
            self._thread = threading.Thread(target=self._loop, name="replay_clock", daemon=True)
            self._thread.start()

    def _loop(self):
        while not self._done.wait(self.period):
            self.publish()

    def close(self):
        """Stop publishing (the node is about to go)."""
        self._done.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
