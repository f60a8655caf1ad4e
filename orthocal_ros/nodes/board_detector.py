"""board_detector: the calibration board's pose in any camera driver's image stream.

Subscribes `image_raw` (sensor_msgs/Image: mono8, bgr8 or rgb8) and `camera_info` (plumb_bob
intrinsics of that image); publishes `board_pose` (PoseWithCovarianceStamped) stamped with
the image's stamp and in the image's own frame_id (e.g. camera_color_optical_frame), with
the first-order PnP covariance (vision.Detection.pose_covariance_ros: position block in m^2,
rotation about the camera axes in rad^2), and `camera_status` (DiagnosticStatus, latched):
the reason when a frame gives no pose (no camera_info yet, bad encoding, corners not found,
too oblique, too far, at the image edge, reprojection error too large), the frame counts
and the per-frame cost. It publishes no pose it does not trust. The work per frame is
vision.detector.BoardDetector's; this node only wires it to ROS.

QoS matched to the publishers, as `ros2 bag record` does: each subscription starts best
effort + volatile (it matches any publisher) and, at start and whenever the set of
publishers changes (checked every second), is re-created with what they offer -- best
effort if any of them is, transient local only if all are (msg_bridge.qos.to_rclpy_qos).
So a driver's sensor-data stream and a latched camera_info both arrive.

Frames are detected on one worker thread (OpenCV releases the GIL; no 1.3 MB copy to another
process), so a frame never holds the executor. An image that arrives while the worker is
busy is dropped, and counted (`dropped`), rather than queued: a stale frame only adds latency.

Every `record_every`-th processed frame is republished on `image_recorded` (reliable, depth
5): the stream a recorder records instead of the full-rate image_raw (bringup remaps the
calibrator's image_raw to it). 0 records none.

Parameters: board_cols, board_rows (inner corners), square_size (m), detector (classic,
adaptive, sb), max_tilt_deg, min_square_px, max_rms_px (vision.VisibilityLimits),
record_every.
"""
import threading
from concurrent.futures import ThreadPoolExecutor

from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseWithCovarianceStamped
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, Image

from msg_bridge import diagnostics, poses, stamps
from msg_bridge.fields import rotation_to_quaternion
from msg_bridge.qos import to_rclpy_qos, to_rosbags_qos
from ..errors import OrthocalError
from ..parameters import check_values, choice, integer, real
from ..vision import Chessboard, VisibilityLimits
from ..vision.detect import DETECTORS
from ..vision.detector import BoardDetector, camera_from_info

from .clock import now_s, wall_clock
from .common import NAMESPACE, TOPICS, declare, merged, run, validating_callback

STATUS_NAME = "orthocal/board_detector"
_L = VisibilityLimits()
PARAMS = {
    "board_cols": integer(9, "inner corners along the board's x (OpenCV pattern width)", low=3),
    "board_rows": integer(6, "inner corners along the board's y (one of cols, rows odd)", low=3),
    "square_size": real(0.015, "chessboard square side [m]", low=0, open_low=True),
    "detector": choice("classic", f"corner detector: {', '.join(DETECTORS)}", DETECTORS),
    "max_tilt_deg": real(_L.max_tilt_deg, "board normal to line of sight above which no pose "
                                          "[deg]", low=0, open_low=True),
    "min_square_px": real(_L.min_square_px, "smallest square side in the image for a pose [px]",
                          low=0, open_low=True),
    "max_rms_px": real(_L.max_rms_px, "reprojection RMS above which a detection is refused "
                                      "[px]", low=0, open_low=True),
    "record_every": integer(10, "republish every n-th processed frame on image_recorded "
                                "(0: none)", low=0),
}
# before any publisher is known: best effort, volatile matches every publisher
FALLBACK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=2,
                          reliability=ReliabilityPolicy.BEST_EFFORT,
                          durability=DurabilityPolicy.VOLATILE)
DEPTH = {"image_raw": 2, "camera_info": 1}     # the newest frame is the only one worth having
QOS_CHECK_S = 1.0


def matched_qos(offered, depth):
    """Subscription QoS for publishers offering `offered` (rclpy QoSProfiles), as rosbag2."""
    if not offered:
        return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                          reliability=FALLBACK_QOS.reliability,
                          durability=FALLBACK_QOS.durability)
    q = to_rclpy_qos(to_rosbags_qos(list(offered)))
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=q.reliability, durability=q.durability)


class BoardDetectorNode(Node):
    def __init__(self, **kw):
        super().__init__("board_detector", namespace=kw.pop("namespace", NAMESPACE), **kw)
        p = declare(self, PARAMS)
        why = self._check(p)
        if why:
            raise ValueError(why)
        self.p, self.core = p, self._core(p)
        self.camera, self.info_key, self.info_reason = None, None, "no camera_info yet"
        self.pool = ThreadPoolExecutor(1, thread_name_prefix="board_detector")
        self.busy = False
        self.finished = None                      # (future, image msg), set by the worker
        self.lock = threading.Lock()
        self.n = dict(frames=0, processed=0, detected=0, dropped=0, recorded=0)
        self.ms = {}                              # moving averages of the frame's stages
        self.last_status = (None, 0.0)
        self.pub_pose = self.create_publisher(PoseWithCovarianceStamped, "board_pose",
                                              TOPICS["board_pose"][1])
        self.pub_status = self.create_publisher(DiagnosticStatus, "camera_status",
                                                TOPICS["camera_status"][1])
        self.pub_rec = self.create_publisher(Image, "image_recorded", TOPICS["image_recorded"][1])
        self.done = self.create_guard_condition(self._on_done)
        self.subs, self.sub_qos = {}, {}
        for name, cls, cb in (("camera_info", CameraInfo, self._on_info),
                              ("image_raw", Image, self._on_image)):
            self._subscribe(name, cls, cb, matched_qos([], DEPTH[name]))
        self._match_qos()
        self.create_timer(QOS_CHECK_S, self._match_qos, clock=wall_clock())   # graph, not robot
        validating_callback(self, lambda new: self._check(merged(self, PARAMS, new)))
        self.add_post_set_parameters_callback(self._apply)
        self._status("no image yet", None, force=True)

    # -- parameters -------------------------------------------------------------------
    @staticmethod
    def _check(p):
        why = check_values(PARAMS, p)
        if why:
            return why
        if (p["board_cols"] + p["board_rows"]) % 2 == 0:
            return ("board_cols + board_rows must be odd (one odd, one even count), or the "
                    "board looks the same turned by 180 deg")
        return None

    @staticmethod
    def _core(p):
        board = Chessboard(cols=p["board_cols"], rows=p["board_rows"],
                           square=float(p["square_size"]))
        limits = VisibilityLimits(max_tilt_deg=float(p["max_tilt_deg"]),
                                  min_square_px=float(p["min_square_px"]),
                                  max_rms_px=float(p["max_rms_px"]))
        return BoardDetector(board, limits, p["detector"])

    def _apply(self, params):
        self.p = merged(self, PARAMS, {})
        self.core = self._core(self.p)            # the frame in flight keeps the old one

    # -- QoS --------------------------------------------------------------------------
    def _subscribe(self, name, cls, cb, qos):
        old = self.subs.get(name)
        if old is not None:
            self.destroy_subscription(old[0])
        self.subs[name] = (self.create_subscription(cls, name, cb, qos), cls, cb)
        self.sub_qos[name] = (qos.reliability, qos.durability)

    def _match_qos(self):
        """Re-subscribe when the publishers' offered QoS asks for other policies."""
        for name, (sub, cls, cb) in list(self.subs.items()):
            topic = sub.topic_name
            offered = [i.qos_profile for i in self.get_publishers_info_by_topic(topic)]
            if not offered:
                continue                          # keep what matched the last publishers
            qos = matched_qos(offered, DEPTH[name])
            if (qos.reliability, qos.durability) != self.sub_qos[name]:
                self._subscribe(name, cls, cb, qos)
                self.get_logger().info(
                    f"{topic}: subscribed {qos.reliability.name.lower()}, "
                    f"{qos.durability.name.lower()} to match {len(offered)} publisher(s)")

    # -- frames -----------------------------------------------------------------------
    def _on_info(self, msg):
        key = (tuple(msg.k), tuple(msg.d), msg.width, msg.height, msg.distortion_model,
               msg.binning_x, msg.binning_y, msg.roi.width, msg.roi.height)
        if key == self.info_key:
            return
        self.info_key = key
        try:
            self.camera = camera_from_info(msg.k, msg.d, msg.width, msg.height,
                                           msg.distortion_model, msg.binning_x, msg.binning_y,
                                           msg.roi.width, msg.roi.height)
            self.info_reason = ""
        except OrthocalError as err:
            self.camera, self.info_reason = None, f"unusable camera_info: {err}"

    def _on_image(self, msg):
        self.n["frames"] += 1
        if self.busy:
            self.n["dropped"] += 1                # the worker is on an older frame
            return
        if self.camera is None:
            self._status(self.info_reason, msg)
            return
        self.busy = True
        fut = self.pool.submit(self.core.process, self.camera, msg.encoding, msg.height,
                               msg.width, msg.step, msg.data)
        fut.add_done_callback(lambda f, m=msg: self._finish(f, m))

    def _finish(self, fut, msg):
        """Worker thread: hand the result to the executor."""
        with self.lock:
            self.finished = (fut, msg)
        self.done.trigger()

    def _on_done(self):
        with self.lock:
            item, self.finished = self.finished, None
        if item is None:
            return
        fut, msg = item
        self.busy = False
        try:
            res = fut.result()
        except Exception as err:                  # a bug in the worker: report, keep going
            self.get_logger().error(f"detection failed: {err!r}")
            self._status(f"detection failed: {err!r}", msg)
            return
        self.n["processed"] += 1
        for k in ("detect_ms", "pnp_ms", "total_ms"):
            v = getattr(res, k)
            self.ms[k] = v if k not in self.ms else 0.9 * self.ms[k] + 0.1 * v
        every = self.p["record_every"]
        if every and (self.n["processed"] - 1) % every == 0:
            self.pub_rec.publish(msg)
            self.n["recorded"] += 1
        det = res.detection
        if res.ok:
            self.n["detected"] += 1
            self.pub_pose.publish(poses.pose_with_covariance_to_msg(
                stamps.stamp_ns(msg), det.position, rotation_to_quaternion(det.R),
                det.pose_covariance_ros(), frame_id=msg.header.frame_id))
        self._status(res.reason, msg, det if res.ok else None)

    def _status(self, reason, msg, det=None, force=False):
        """camera_status on a change of state, else at most once a second."""
        now = now_s(self)
        last_reason, last_t = self.last_status
        if not force and reason == last_reason and now - last_t < 1.0:
            return
        self.last_status = (reason, now)
        vals = {"state": "not_detected" if reason else "detected", "reason": reason, **self.n,
                "detect_ms": self.ms.get("detect_ms", 0.0), "pnp_ms": self.ms.get("pnp_ms", 0.0),
                "frame_ms": self.ms.get("total_ms", 0.0),
                "image_qos": self.sub_qos["image_raw"][0].name.lower()}
        if msg is not None:
            vals.update(stamp_ns=str(stamps.stamp_ns(msg)), frame_id=msg.header.frame_id,
                        encoding=msg.encoding)
        if det is not None:
            vals.update(reprojection_rms_px=float(det.reprojection_rms),
                        tilt_deg=float(det.tilt_deg))
        text = f"no board_pose: {reason}" if reason else "board detected"
        if reason and msg is not None:
            self.get_logger().warn(text, throttle_duration_sec=2.0)
        self.pub_status.publish(diagnostics.diagnostic_status_to_msg(
            diagnostics.WARN if reason else diagnostics.OK, STATUS_NAME, text, vals))

    def close(self):
        """On shutdown: let the worker finish its frame."""
        self.pool.shutdown(wait=True, cancel_futures=True)


def main(argv=None):
    return run(BoardDetectorNode, argv)


if __name__ == "__main__":
    raise SystemExit(main())
