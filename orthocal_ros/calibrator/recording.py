"""The run bag a calibrator records (msg_bridge.bag.BagRecorder, MCAP) without ROS: one open
at a time, the latched messages (the frame on /tf_static, the camera's intrinsics and status)
a new bag records first, and its end with the final messages."""
import time

from msg_bridge.bag import BagRecorder


class RunBag:
    """The open run bag (None between runs) and the latest latched messages {name: (raw,
    t_ns)}; `camera`: the camera topics the open bag records (vision mode, when published)."""

    def __init__(self, latched=()):
        self.bag, self.camera, self.latched = None, (), {}
        self.latched_names = set(latched)    # camera topics whose latest message is kept

    def latch(self, name, raw, t_ns):
        self.latched[name] = (raw, t_ns)

    def camera_message(self, name, raw, t_ns):
        """A camera topic's message (kept when latched): whether the open bag records it."""
        if name in self.latched_names:
            self.latch(name, raw, t_ns)
        return name in self.camera

    def open(self, path, topics, run_name, camera=(), t_ns=None):
        """Open a bag at `path` for {topic: (type, QoS)}; the latched messages it records first
        [(name, raw, t_ns)]: the frame, then the camera's, logged at the opening (`t_ns`, now),
        as `ros2 bag record` logs a latched message when it subscribes (their stamps are their
        own): a bag's time range is the run's, not the node's life. Raises OSError, BagError."""
        self.bag = BagRecorder(path, topics, custom_data={"orthocal.run": run_name})
        self.camera = tuple(camera)
        t_ns = time.time_ns() if t_ns is None else t_ns
        return [(n, self.latched[n][0], t_ns) for n in ("tf_static", *self.camera)
                if n in self.latched]

    def write(self, topic, raw, t_ns=None):
        """A message into the open bag, if any, at log time t_ns (now; raises OSError)."""
        if self.bag is not None:
            self.bag.write(topic, raw, time.time_ns() if t_ns is None else t_ns)

    def finish(self, final=()):
        """Close the open bag with `final` [(topic, raw, t_ns)] as its last messages; if that
        fails the bag is closed as written (the journal stays recoverable) and the OSError
        raised."""
        bag, self.bag = self.bag, None
        if bag is not None:
            try:
                bag.close(final=list(final))
            except OSError:
                bag.abort()
                raise

    def close(self):
        """On shutdown: close an open bag so it is complete (as written if that fails)."""
        try:
            self.finish()
        except OSError:
            pass
