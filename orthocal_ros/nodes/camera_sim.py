"""camera_sim: the simulated camera looking at the board on the end effector.

Subscribes `sim/true_pose` (the only node allowed to); publishes `board_pose`
(PoseWithCovarianceStamped, frame `camera`) at `rate_hz`, stamped with the stamp of the true
pose it measured (the exposure time: joint_states carries the same stamp). Position noise: the
configuration's anisotropic, distance-dependent CameraNoiseModel; covariance position block
= CameraNoiseModel.covariance at the board (camera frame, m^2); orientation block =
orientation_sigma^2 I (rad^2, rotation vector about the camera axes), off-diagonal blocks 0.

Parameters: configuration (1 or 2), rate_hz (30), seed (camera noise), orientation_sigma (rad).
"""
import math

import numpy as np
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
from rclpy.node import Node

from msg_bridge import convert
from orthocal_ros.configurations import configuration
from orthocal_ros.errors import OrthocalError

from .common import NAMESPACE, TOPICS, declare, merged, run, validating_callback
from .simcore import ORIENTATION_SIGMA, CameraSim

PARAMS = {
    "configuration": (1, "measurement configuration (1 or 2): the camera noise model"),
    "rate_hz": (30.0, "board_pose rate [Hz]"),
    "seed": (0, "seed of the camera noise"),
    "orientation_sigma": (float(ORIENTATION_SIGMA), "board orientation noise, 1 sigma [rad]"),
}


class CameraSimNode(Node):
    def __init__(self, **kw):
        super().__init__("camera_sim", namespace=kw.pop("namespace", NAMESPACE), **kw)
        p = declare(self, PARAMS)
        why = self._check(p)
        if why:
            raise ValueError(why)
        self._build(p)
        self.latest = None
        self.last_sent = None
        self.pub = self.create_publisher(PoseWithCovarianceStamped, "board_pose",
                                         TOPICS["board_pose"][1])
        self.create_subscription(PoseStamped, "sim/true_pose", self._on_true,
                                 TOPICS["sim/true_pose"][1])
        self.timer = self.create_timer(1.0 / p["rate_hz"], self._tick)
        validating_callback(self, lambda new: self._check(merged(self, PARAMS, new)))
        self.add_post_set_parameters_callback(self._apply)

    @staticmethod
    def _check(p):
        if p["configuration"] not in (1, 2):
            return f"configuration must be 1 or 2, not {p['configuration']!r}"
        if not (isinstance(p["rate_hz"], (int, float)) and math.isfinite(p["rate_hz"])
                and p["rate_hz"] > 0):
            return f"rate_hz must be a positive number, not {p['rate_hz']!r}"
        if not isinstance(p["seed"], int) or p["seed"] < 0:
            return f"seed must be an integer >= 0, not {p['seed']!r}"
        if not (math.isfinite(p["orientation_sigma"]) and p["orientation_sigma"] >= 0):
            return "orientation_sigma must be a number >= 0"
        return None

    def _build(self, p):
        cfg = configuration(str(p["configuration"]))
        self.camera = CameraSim(cfg.camera_noise, p["seed"], p["orientation_sigma"])
        self.get_logger().info(f"camera: configuration {cfg.name} ({cfg.description}), "
                               f"{p['rate_hz']:g} Hz, seed {p['seed']}")

    def _apply(self, params):
        p = merged(self, PARAMS, {})
        self._build(p)
        if any(x.name == "rate_hz" for x in params):
            self.timer.cancel()
            self.destroy_timer(self.timer)
            self.timer = self.create_timer(1.0 / p["rate_hz"], self._tick)

    def _on_true(self, msg):
        self.latest = msg

    def _tick(self):
        msg = self.latest
        if msg is None:
            return
        try:
            s = convert.pose_stamped_from_msg(msg, frame_id=convert.FRAME_BASE)
        except OrthocalError as err:
            self.get_logger().error(f"bad sim/true_pose: {err}", throttle_duration_sec=1.0)
            return
        if s.stamp_ns == self.last_sent:
            return                      # nothing new to expose (camera faster than the sim)
        self.last_sent = s.stamp_ns
        p, q, cov = self.camera.measure(np.asarray(s.point))
        self.pub.publish(convert.pose_with_covariance_to_msg(s.stamp_ns, p, q, cov,
                                                             frame_id=convert.FRAME_CAMERA))


def main(argv=None):
    return run(CameraSimNode, argv)


if __name__ == "__main__":
    raise SystemExit(main())
