"""camera_sim: the simulated camera looking at the board on the end effector.

Subscribes `sim/true_pose` (the only node allowed to). Two modes (`mode`):

model (default): publishes `board_pose` (PoseWithCovarianceStamped, frame `camera`) at
  `rate_hz`, stamped with the stamp of the true pose it measured (the exposure time:
  joint_states carries the same stamp). Position noise: the configuration's anisotropic,
  distance-dependent CameraNoiseModel; covariance position block = CameraNoiseModel.covariance
  at the board (camera frame, m^2); orientation block = orientation_sigma^2 I (rad^2, rotation
  vector about the camera axes), off-diagonal blocks 0.

vision: a camera driver. At `vision_rate_hz` (default 12 Hz: see docs/benchmarks.md's benchmark
  section for what the chain sustains on 2 cores) the board (vision.Chessboard, 9 x 6 inner
  corners, 15 mm squares) is placed at the true position, mounted with a fixed rotation
  (`board_mounting: fixed` = vision.geometry.FACING, board square to the optical axis -- the
  Orthoglide only translates, so that is how a rigidly mounted board is seen everywhere) or
  turned to face the camera centre (`line_of_sight`, vision.geometry.facing_line_of_sight),
  and rendered wherever it is, with blur (`blur_sigma_px`) and pixel noise (`pixel_noise`,
  grey levels). Published as a driver does: `image_raw` (sensor_msgs/Image mono8, full
  resolution, sensor-data QoS: best effort, volatile, depth 5) and `camera_info` (each frame,
  same stamp and frame_id; reliable and latched, so a recorder or a detector joining late
  has the intrinsics), both stamped with the exposure time. No board_pose: board_detector
  measures the board in the images, as it does with a real camera's.
  Intrinsics (fx, fy, cx, cy, width, height in px) and plumb_bob distortion
  ([k1, k2, p1, p2, k3]) are parameters (defaults: vision.PinholeCamera).

Parameters: mode, configuration (1 or 2), rate_hz (30), seed (camera noise), orientation_sigma
(rad); vision mode: vision_rate_hz, board_mounting, blur_sigma_px, pixel_noise, fx, fy, cx, cy,
width, height, distortion, vision_worker.
vision_worker (default true): each frame is rendered in one spawned worker process (no rclpy
there); while it works the timer skips ticks (a busy camera drops frames, it never queues
them) and the image is published from the next tick, stamped with its exposure time. This
keeps the executor free and, when several nodes share one process (bringup without
--processes), keeps the ~25 ms of numpy per frame off their GIL. Changing intrinsics, seed or
mode at run time rebuilds the camera (a new worker: ~1-3 s).
"""
import array
import multiprocessing
from concurrent.futures import ProcessPoolExecutor

import numpy as np
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo, Image

from msg_bridge import poses, stamps
from ..calibrator.settings import frame_name
from ..model.geometry import MECHANISM_PARAM
from ..noise.configurations import configuration
from ..errors import BridgeError, OrthocalError
from ..parameters import check_values, choice, flag, integer, real, reals, text
from ..vision import PinholeCamera as _PinholeCamera
from ..vision import RenderSettings as _RenderSettings

from .common import NAMESPACE, TOPICS, declare_for_mechanism, merged, run, validating_callback
from ..sim.camera import ORIENTATION_SIGMA, CameraSim
from ..sim.vision_camera import (VisionCamera, camera_from_params, vision_worker_init,
                                 vision_worker_render)

_C, _R = _PinholeCamera(), _RenderSettings()      # defaults of the vision parameters

MODES = ("model", "vision")
MOUNTINGS = ("fixed", "line_of_sight")
VISION_RATE_HZ = 12.0

PARAMS = {
    "mechanism": MECHANISM_PARAM,
    "mode": choice("model", "model: noise-model board_pose; vision: rendered image_raw + "
                            "camera_info (board_detector measures them)", MODES),
    "configuration": choice(1, "measurement configuration (1 or 2): the camera noise model",
                            (1, 2)),
    "rate_hz": real(30.0, "board_pose rate in model mode [Hz]", low=0, open_low=True),
    "seed": integer(0, "seed of the camera noise", low=0),
    "base_frame": text("base", "frame sim/true_pose must be in (a cell's prefix as in "
                               "cell1/base: bringup --namespace sets it)", frame_name,
                       read_only=True),
    "camera_frame": text("camera", "frame of board_pose, image_raw and camera_info (a cell's "
                                   "prefix as in cell1/camera)", frame_name, read_only=True),
    "orientation_sigma": real(float(ORIENTATION_SIGMA), "board orientation noise, 1 sigma [rad]",
                              low=0),
    "vision_rate_hz": real(VISION_RATE_HZ, "frame rate in vision mode [Hz]", low=0,
                           open_low=True),
    "board_mounting": choice("fixed", "board rotation: fixed (square to the optical axis) or "
                                      "line_of_sight (facing the camera centre)", MOUNTINGS),
    "blur_sigma_px": real(float(_R.blur_sigma_px), "Gaussian lens blur, 1 sigma [px]", low=0),
    "pixel_noise": real(float(_R.noise_sigma), "sensor noise, 1 sigma [grey levels of 255]",
                        low=0),
    "fx": real(float(_C.fx), "focal length x [px]", low=0, open_low=True),
    "fy": real(float(_C.fy), "focal length y [px]", low=0, open_low=True),
    "cx": real(float(_C.cx), "principal point x [px]"),
    "cy": real(float(_C.cy), "principal point y [px]"),
    "width": integer(int(_C.width), "image width [px]", low=1),
    "height": integer(int(_C.height), "image height [px]", low=1),
    "distortion": reals([float(v) for v in _C.dist], "plumb_bob distortion [k1, k2, p1, p2, k3]",
                        5),
    "vision_worker": flag(True, "vision mode: render in a worker process, so the frame's ~25 ms "
                                "hold neither this node's executor nor the GIL of nodes sharing "
                                "the process (bringup without --processes)"),
}
# a driver's image stream: best effort, volatile, keep_last 5 (a late frame is worth nothing)
IMAGE_QOS = qos_profile_sensor_data
VISION_KEYS = ("fx", "fy", "cx", "cy", "width", "height", "distortion", "blur_sigma_px",
               "pixel_noise", "board_mounting", "mode", "seed", "vision_worker")


def camera_info_msg(info, stamp_ns):
    """sensor_msgs/CameraInfo from PinholeCamera.to_camera_info()'s dict."""
    m = CameraInfo()
    m.header.stamp = stamps.ns_to_time(stamp_ns)
    m.header.frame_id = info["header"]["frame_id"]
    m.height, m.width = int(info["height"]), int(info["width"])
    m.distortion_model = info["distortion_model"]
    m.d = [float(v) for v in info["d"]]
    m.k = [float(v) for v in info["k"]]
    m.r = [float(v) for v in info["r"]]
    m.p = [float(v) for v in info["p"]]
    return m


def image_msg(img, stamp_ns, frame_id=stamps.FRAME_CAMERA):
    """sensor_msgs/Image mono8 of a (rows, cols) uint8 array."""
    img = np.ascontiguousarray(img, dtype=np.uint8)
    m = Image()
    m.header.stamp = stamps.ns_to_time(stamp_ns)
    m.header.frame_id = frame_id
    m.height, m.width = int(img.shape[0]), int(img.shape[1])
    m.encoding = "mono8"
    m.is_bigendian = 0
    m.step = int(img.shape[1])
    m.data = array.array("B", img.tobytes())
    return m


class CameraSimNode(Node):
    def __init__(self, **kw):
        super().__init__("camera_sim", namespace=kw.pop("namespace", NAMESPACE), **kw)
        p, _ = declare_for_mechanism(self, PARAMS)
        why = self._check(p)
        if why:
            raise ValueError(why)
        self.vision = None                        # in-process VisionCamera (vision_worker false)
        self.pool = None                          # worker process (vision_worker true)
        self.inflight = None                      # (future, stamp_ns)
        self.vision_mode = False
        self.latest = None
        self.last_sent = None
        self.frames = 0
        self.frame_ms = None                      # moving average of the render time
        # only the mode's own topics are offered (a recorder records what is published)
        self.pub = self.pub_image = self.pub_info = None
        self._build(p)
        self.create_subscription(PoseStamped, "sim/true_pose", self._on_true,
                                 TOPICS["sim/true_pose"][1])
        self.timer = self.create_timer(1.0 / self._rate(p), self._tick)
        validating_callback(self, lambda new: self._check(merged(self, PARAMS, new)))
        self.add_post_set_parameters_callback(self._apply)

    @staticmethod
    def _rate(p):
        return p["vision_rate_hz"] if p["mode"] == "vision" else p["rate_hz"]

    @staticmethod
    def _check(p):
        why = check_values(PARAMS, p)
        if why:
            return why
        try:
            camera_from_params(p)
        except (OrthocalError, ValueError, TypeError) as err:
            return f"bad camera intrinsics: {err}"
        return None

    def _build(self, p, rebuild_vision=True):
        cfg = configuration(str(p["configuration"]), mechanism=p["mechanism"])
        self.camera = CameraSim(cfg.camera_noise, p["seed"], p["orientation_sigma"], cfg.model)
        self.p = p
        if p["mode"] == "vision":
            if self.pub is not None:
                self.destroy_publisher(self.pub)
                self.pub = None
            if self.pub_image is None:
                self.pub_image = self.create_publisher(Image, "image_raw", IMAGE_QOS)
                self.pub_info = self.create_publisher(CameraInfo, "camera_info",
                                                      TOPICS["camera_info"][1])
            if rebuild_vision or not self.vision_mode:
                self._stop_worker()
                self.vision = None
                if p["vision_worker"]:
                    # spawn: a fresh interpreter, no copy of this process' DDS threads
                    self.pool = ProcessPoolExecutor(
                        1, mp_context=multiprocessing.get_context("spawn"),
                        initializer=vision_worker_init, initargs=(p,))
                else:
                    self.vision = VisionCamera(p, self.camera.nominal)
                self.info = camera_from_params(p).to_camera_info(p["camera_frame"])
                # latched at once: a detector has the intrinsics before the first frame
                self.pub_info.publish(camera_info_msg(self.info,
                                                      self.get_clock().now().nanoseconds))
            self.vision_mode = True
            cam = camera_from_params(p)
            self.get_logger().info(
                f"camera: vision mode ({'worker process' if self.pool else 'in process'}), "
                f"{cam.width}x{cam.height} px, fx {cam.fx:g}, {p['vision_rate_hz']:g} Hz, "
                f"mounting {p['board_mounting']}, seed {p['seed']}")
        else:
            self._stop_worker()
            self.vision = None
            self.vision_mode = False
            for pub in (self.pub_image, self.pub_info):
                if pub is not None:
                    self.destroy_publisher(pub)
            self.pub_image = self.pub_info = None
            if self.pub is None:
                self.pub = self.create_publisher(PoseWithCovarianceStamped, "board_pose",
                                                 TOPICS["board_pose"][1])
            self.get_logger().info(f"camera: configuration {cfg.name} ({cfg.description}), "
                                   f"{p['rate_hz']:g} Hz, seed {p['seed']}")

    def _apply(self, params):
        p = merged(self, PARAMS, {})
        names = {x.name for x in params}
        self._build(p, rebuild_vision=bool(names & set(VISION_KEYS)))
        if names & {"rate_hz", "vision_rate_hz", "mode"}:
            self.timer.cancel()
            self.destroy_timer(self.timer)
            self.timer = self.create_timer(1.0 / self._rate(p), self._tick)

    def _on_true(self, msg):
        self.latest = msg

    def _stop_worker(self):
        if self.pool is not None:
            self.pool.shutdown(wait=False, cancel_futures=True)
            self.pool = None
        self.inflight = None

    def close(self):
        """On shutdown: stop the worker process."""
        self._stop_worker()

    def _collect(self):
        """Publish the worker's finished frame; True while it is still busy."""
        if self.inflight is None:
            return False
        fut, stamp_ns = self.inflight
        if not fut.done():
            return True
        self.inflight = None
        try:
            img, reason, ms = fut.result()
        except Exception as err:          # a dead worker: say so, restart it on the next frame
            self.get_logger().error(f"vision worker failed: {err!r}; restarting it")
            self._stop_worker()
            self._build(self.p)
            return False
        self._publish_frame(stamp_ns, img, reason, ms)
        return False

    def _tick(self):
        if self.pool is not None and self._collect():
            return                      # the camera is still exposing/processing a frame
        msg = self.latest
        if msg is None:
            return
        try:
            s = poses.pose_stamped_from_msg(msg, frame_id=self.p["base_frame"])
        except (OrthocalError, BridgeError) as err:
            self.get_logger().error(f"bad sim/true_pose: {err}", throttle_duration_sec=1.0)
            return
        if s.stamp_ns == self.last_sent:
            return                      # nothing new to expose (camera faster than the sim)
        self.last_sent = s.stamp_ns
        if self.vision_mode:
            self._vision_frame(s)
            return
        p, q, cov = self.camera.measure(np.asarray(s.point))
        self.pub.publish(poses.pose_with_covariance_to_msg(s.stamp_ns, p, q, cov,
                                                           frame_id=self.p["camera_frame"]))

    def _vision_frame(self, s):
        self.frames += 1
        point = np.asarray(s.point, float)
        if self.pool is not None:
            self.inflight = (self.pool.submit(vision_worker_render, point), s.stamp_ns)
            return
        self._publish_frame(s.stamp_ns, *vision_worker_render(point, self.vision))

    def _publish_frame(self, stamp_ns, img, reason, ms):
        """image_raw and its camera_info, as a driver publishes them."""
        self.frame_ms = ms if self.frame_ms is None else 0.9 * self.frame_ms + 0.1 * ms
        if img is None:
            self.get_logger().warn(f"no image: {reason}", throttle_duration_sec=2.0)
            return
        self.pub_image.publish(image_msg(img, stamp_ns, self.p["camera_frame"]))
        self.pub_info.publish(camera_info_msg(self.info, stamp_ns))


def main(argv=None):
    return run(CameraSimNode, argv)


if __name__ == "__main__":
    raise SystemExit(main())
