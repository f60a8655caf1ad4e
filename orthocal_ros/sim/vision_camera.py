"""ROS-free core of the simulated camera in vision mode: the board rendered into the camera's
image (a camera, not a measurement: board_detector measures), and the worker-process functions
camera_sim renders with.
"""
import time

import numpy as np

from ..errors import OrthocalError
from ..model.geometry import DEFAULT, load_mechanism
from ..vision import FACING, Chessboard, PinholeCamera, RenderSettings, facing_line_of_sight
from ..vision.render import render


def camera_from_params(p):
    """vision.PinholeCamera of the node's intrinsics parameters (raises on bad values)."""
    d = list(p["distortion"])
    if len(d) != 5:
        raise ValueError(f"distortion must be [k1, k2, p1, p2, k3], got {len(d)} values")
    return PinholeCamera(fx=float(p["fx"]), fy=float(p["fy"]), cx=float(p["cx"]),
                         cy=float(p["cy"]), width=int(p["width"]), height=int(p["height"]),
                         k1=d[0], k2=d[1], p1=d[2], p2=d[3], k3=d[4])


class VisionCamera:
    """ROS-free part of vision mode: true position (base) -> the camera's image (uint8).

    A camera, not a measurement: the board is rendered wherever it is (partly or not at all in
    view, oblique, far); what can be measured in the image is board_detector's business.
    """

    def __init__(self, p, nominal=None):
        self.camera = camera_from_params(p)
        self.board = Chessboard()
        self.settings = RenderSettings(blur_sigma_px=float(p["blur_sigma_px"]),
                                       noise_sigma=float(p["pixel_noise"]))
        self.mounting = p["board_mounting"]
        self.nominal = (load_mechanism(p.get("mechanism", DEFAULT)) if nominal is None
                        else nominal)
        self.rng = np.random.default_rng([int(p["seed"]), 3])
        self.camera.undistortion_map             # build once now, not on the first frame

    def rotation(self, X_cam):
        return FACING if self.mounting == "fixed" else facing_line_of_sight(X_cam)

    def render(self, X_base_true):
        """(image (height, width) uint8, true board pose (R, t) camera <- board)."""
        X_cam = self.nominal.base_to_camera(np.asarray(X_base_true, float))
        R = self.rotation(X_cam)
        return render(self.camera, self.board, R, X_cam, self.rng, self.settings), (R, X_cam)


_WORKER_CAMERA = None


def vision_worker_init(p):
    """Worker process initializer: the VisionCamera of the node's parameters."""
    global _WORKER_CAMERA
    _WORKER_CAMERA = VisionCamera(p)


def vision_worker_render(point, camera=None):
    """One frame: (image uint8 or None, failure reason, ms)."""
    cam = _WORKER_CAMERA if camera is None else camera
    t0 = time.perf_counter()
    try:
        img, reason = cam.render(point)[0], ""
    except OrthocalError as err:        # e.g. a pose the renderer refuses: report, never guess
        img, reason = None, f"render failed: {err}"
    return img, reason, 1e3 * (time.perf_counter() - t0)
