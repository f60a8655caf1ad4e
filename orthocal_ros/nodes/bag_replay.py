"""bag_replay: republish a recorded bag on its topics, with its timing (what `ros2 bag play` does).

    orthocal replay BAG [--rate R] [--topics T ...] [--wait-for-subscribers N] [--wait-timeout S]
                        [--trust-data-file] [--namespace NS] [--clock [HZ]]
    bag_replay BAG ... [--ros-args -r /orthocal/joint_states:=/other]

Messages go out as the raw CDR bytes stored in the bag (no deserialization), on publishers
offering the recorded QoS: transient local where the recording offered it (so late joiners get
the latched value), reliable where it was reliable, with a deep queue for the streams. The
gaps between log times are kept, divided by --rate. With --wait-for-subscribers N the replay
starts once every replayed topic has N subscriptions, or after --wait-timeout s (a warning).
At the end it waits (bounded) until reliable subscribers acknowledged everything, then exits.
A truncated or damaged bag is replayed as far as it reads, with a warning, and so is a bag
with no CRC (an edit in it cannot be detected); a replay that publishes nothing exits 1 with
the reason. A bag whose metadata.yaml disagrees with its data file
(msg_bridge.bag.consistency) is refused before any node starts (exit 1, every mismatch
named), or with --trust-data-file replayed as the data file says, with a warning.

Topics go out under their recorded names, so a run recorded in /cell1 replays into /cell1.
--namespace NS moves the run's topics (those under the namespace its calibration_status is
in, records/run_topics.py) into NS; global topics (/tf_static) keep their names. A bag with no
calibration_status, or with it under two namespaces, has no one namespace to move: refused.

With --clock [HZ] (40 Hz alone) the bag's time goes out on /clock at --rate, as `ros2 bag
play --clock` does (replay_clock.py), for nodes with use_sim_time.
"""
from __future__ import annotations

import argparse
import itertools
import sys
import threading
import time

import rclpy
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy
from rclpy.utilities import remove_ros_args

from msg_bridge.bag import BagReader
from msg_bridge.messages import message_class
from msg_bridge.qos import to_rclpy_qos
from ..errors import BagError, BridgeError, OrthocalError
from ..records.run_topics import namespace_arg, remapped, run_namespace
from .replay_clock import CLOCK_TOPIC, DEFAULT_HZ, ReplayClock

NODE_NAME = "bag_replay"
REPLAY_DEPTH = 1000          # publisher queue of the volatile streams: 1 s at 1 kHz
SPIN_SLEEP_MAX = 0.05        # s; longest single sleep, so stop() is honoured quickly


class BagReplayNode(Node):
    """A node with one raw publisher per replayed topic; play() does the replay."""

    def __init__(self, bag, *, rate=1.0, topics=None, wait_for_subscribers=0,
                 wait_timeout=10.0, ack_timeout=5.0, node_name=NODE_NAME,
                 trust_data_file=False, namespace=None, clock_hz=0.0, **node_kwargs):
        if not rate > 0:
            raise BagError(f"--rate must be > 0, got {rate}")
        if wait_for_subscribers < 0:
            raise BagError("--wait-for-subscribers must be >= 0")
        if clock_hz is not None and clock_hz < 0:
            raise BagError(f"--clock must be > 0 Hz, got {clock_hz}")
        super().__init__(node_name, **node_kwargs)
        self.rate = float(rate)
        self.wait_for_subscribers_count = int(wait_for_subscribers)
        self.wait_timeout = float(wait_timeout)
        self.ack_timeout = float(ack_timeout)
        self._stop = threading.Event()
        self.reader = (bag if isinstance(bag, BagReader)
                       else BagReader(bag, trust_data_file=trust_data_file))
        if self.reader.disagreement:
            self.get_logger().warn(self.reader.disagreement)
        for note in self.reader.consistency.notes:
            self.get_logger().info(f"bag check: {note}")
        if self.reader.truncated:
            self.get_logger().warn(f"bag is truncated or damaged, replaying what is readable: "
                                   f"{self.reader.problem}")
        if self.reader.unchecked:
            self.get_logger().warn(self.reader.unchecked)
        available = dict(self.reader.topics)
        if clock_hz:             # the bag's own /clock is not replayed (ros2 bag play --clock)
            if topics and any(t.lstrip("/") == CLOCK_TOPIC[1:] for t in topics):
                raise BagError(f"--clock publishes {CLOCK_TOPIC} itself: leave it out of "
                               "--topics")
            available.pop(CLOCK_TOPIC, None)
        if topics:
            wanted = [t if t.startswith("/") else "/" + t for t in topics]
            unknown = [t for t in wanted if t not in available]
            if unknown:
                raise BagError(f"bag {self.reader.path} has no topic(s) {unknown}; "
                               f"it has {sorted(available)}")
        else:
            wanted = sorted(available)
        self.topics = {t: available[t] for t in wanted}
        self.out_topics = self._moved(namespace)
        self.publishers_by_topic = {}
        for name, info in self.topics.items():
            qos = to_rclpy_qos(info.qos, min_depth=1)
            if qos.durability != DurabilityPolicy.TRANSIENT_LOCAL:
                qos.depth = max(qos.depth, REPLAY_DEPTH)
            self.publishers_by_topic[name] = self.create_publisher(
                message_class(info.msgtype), self.out_topics[name], qos)
        self.published = {t: 0 for t in self.topics}
        self.clock = ReplayClock(self, clock_hz, self.rate) if clock_hz else None

    def _moved(self, namespace):
        """{bag topic: topic it goes out on}: as recorded, or moved into `namespace`."""
        if namespace is None:
            return {t: t for t in self.topics}
        new = namespace_arg(namespace)
        old = run_namespace(self.reader.topics, str(self.reader.path))
        if old is None:
            raise BagError(f"--namespace {namespace}: bag {self.reader.path} has no "
                           "calibration_status topic telling its run's namespace; remap "
                           "topics with --ros-args -r FROM:=TO")
        return {t: remapped(t, old, new) for t in self.topics}

    # -- control
    def stop(self):
        """Ask play() to return early (thread safe)."""
        self._stop.set()

    def wait_for_subscribers(self) -> bool:
        """Wait until every topic with messages has N subscriptions; False on timeout."""
        n = self.wait_for_subscribers_count
        if n <= 0:
            return True
        pubs = [p for t, p in self.publishers_by_topic.items() if self.topics[t].count]
        deadline = time.monotonic() + self.wait_timeout
        while not self._stop.is_set():
            if all(p.get_subscription_count() >= n for p in pubs):
                return True
            if time.monotonic() >= deadline:
                missing = {t: p.get_subscription_count()
                           for t, p in self.publishers_by_topic.items()
                           if self.topics[t].count and p.get_subscription_count() < n}
                self.get_logger().warn(
                    f"waited {self.wait_timeout:.1f} s for {n} subscriber(s); still short on "
                    f"{missing}; replaying anyway")
                return False
            self._stop.wait(0.02)
        return False

    def play(self) -> dict:
        """Publish the bag with its timing / rate; returns counts and timing statistics."""
        t_wait = time.monotonic()
        messages = self.reader.messages(list(self.topics), decode=False)
        head = next(messages, None)
        if self.clock is not None and head is not None:
            self.clock.hold(head.log_time_ns)       # waiting subscribers' clocks start there
        subscribers_ok = self.wait_for_subscribers()
        waited = time.monotonic() - t_wait
        first_log = None
        wall0 = None
        late_max = 0.0
        for m in itertools.chain([head] if head is not None else [], messages):
            if self._stop.is_set() or not self.context.ok():
                break
            if first_log is None:
                first_log, wall0 = m.log_time_ns, time.monotonic()
                if self.clock is not None:
                    self.clock.run_from(first_log, wall0)
            due = wall0 + (m.log_time_ns - first_log) * 1e-9 / self.rate
            while True:
                ahead = due - time.monotonic()
                if ahead <= 0 or self._stop.is_set():
                    break
                self._stop.wait(min(ahead, SPIN_SLEEP_MAX))
            if self._stop.is_set():
                break
            late_max = max(late_max, time.monotonic() - due)
            self.publishers_by_topic[m.topic].publish(m.data)
            self.published[m.topic] += 1
        played = time.monotonic() - wall0 if wall0 is not None else 0.0
        acked = all(p.wait_for_all_acked(Duration(seconds=self.ack_timeout))
                    for p in self.publishers_by_topic.values())
        if not acked:
            self.get_logger().warn(f"not every message was acknowledged within "
                                   f"{self.ack_timeout:.1f} s")
        stats = {"published": dict(self.published), "messages": sum(self.published.values()),
                 "wall_s": played, "bag_s": self.reader.duration_ns * 1e-9, "rate": self.rate,
                 "late_max_s": late_max, "waited_s": waited, "subscribers_ok": subscribers_ok,
                 "acked": acked, "truncated": self.reader.truncated,
                 "stopped": self._stop.is_set(),
                 "clock_published": 0 if self.clock is None else self.clock.published}
        self.get_logger().info(
            f"replayed {stats['messages']} messages on {len(self.topics)} topics in "
            f"{played:.2f} s (bag {stats['bag_s']:.2f} s, rate {self.rate:g})")
        return stats

    def destroy_node(self):
        if self.clock is not None:
            self.clock.close()
        self.reader.close()
        return super().destroy_node()


def _positive_hz(text):
    try:
        hz = float(text)
    except ValueError:
        hz = float("nan")
    if not hz > 0 or hz == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a frequency > 0 Hz, got {text!r}")
    return hz


def add_arguments(parser: argparse.ArgumentParser):
    """The replay options (shared with `orthocal replay`)."""
    parser.add_argument("bag", help="bag folder (metadata.yaml + NAME_0.mcap) or a .mcap file")
    parser.add_argument("--rate", "-r", type=float, default=1.0,
                        help="playback speed factor (2 = twice as fast); default 1")
    parser.add_argument("--topics", nargs="+", metavar="TOPIC",
                        help="replay only these topics (default: all in the bag)")
    parser.add_argument("--wait-for-subscribers", type=int, default=0, metavar="N",
                        help="start once every replayed topic has N subscriptions")
    parser.add_argument("--wait-timeout", type=float, default=10.0, metavar="S",
                        help="longest wait for subscribers, s (then replay anyway)")
    parser.add_argument("--ack-timeout", type=float, default=5.0, metavar="S",
                        help="longest wait at the end for reliable acknowledgements, s")
    parser.add_argument("--trust-data-file", action="store_true",
                        help="replay a bag whose metadata.yaml disagrees with its data file as "
                             "the data file says, with a warning (default: refuse it)")
    parser.add_argument("--namespace", metavar="NS",
                        help="replay the run's topics into namespace NS (default: the one "
                             "they were recorded in, e.g. /cell1); /tf_static stays global")
    parser.add_argument("--clock", type=_positive_hz, nargs="?", const=DEFAULT_HZ, default=0.0,
                        metavar="HZ", help="publish the bag's time on /clock at HZ (alone: "
                        f"{DEFAULT_HZ:g}), at --rate, as `ros2 bag play --clock` does, for "
                        "nodes with use_sim_time")
    return parser


def build_parser():
    """argparse parser of `bag_replay` / `orthocal replay`."""
    return add_arguments(argparse.ArgumentParser(
        prog="orthocal replay", description="Republish a bag on its topics with its timing."))


def run(args, ros_args=None) -> int:
    """Replay with parsed `args` (rclpy initialised here with `ros_args`); exit status. The
    bag is opened (and checked) first: a refused bag starts no node."""
    try:
        reader = BagReader(args.bag, trust_data_file=args.trust_data_file)
    except (OrthocalError, BridgeError) as err:
        print(f"orthocal replay: {err}", file=sys.stderr)
        return 1
    rclpy.init(args=["bag_replay", *(ros_args or [])])
    node = None
    try:
        node = BagReplayNode(reader, rate=args.rate, topics=args.topics,
                             wait_for_subscribers=args.wait_for_subscribers,
                             wait_timeout=args.wait_timeout, ack_timeout=args.ack_timeout,
                             namespace=args.namespace, clock_hz=args.clock)
        stats = node.play()
        if stats["messages"] == 0 and not stats["stopped"]:
            why = node.reader.problem or "it holds no messages"
            if args.topics:
                why = f"no messages on {args.topics}; {why}"
            print(f"orthocal replay: replayed nothing from {args.bag}: {why}", file=sys.stderr)
            return 1
        return 0
    except (OrthocalError, BridgeError) as err:
        print(f"orthocal replay: {err}", file=sys.stderr)
        return 1
    except (KeyboardInterrupt, ExternalShutdownException):
        return 130
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


def main(argv=None) -> int:
    """Entry point: `bag_replay BAG [--rate R] ... [--ros-args ...]` (argv without program)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(remove_ros_args(["bag_replay", *argv])[1:])
    return run(args, ros_args=argv)     # rcl picks the --ros-args sections, ignores the rest


if __name__ == "__main__":
    sys.exit(main())
