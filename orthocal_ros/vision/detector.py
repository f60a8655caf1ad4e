"""board_detector's work on one camera frame, without ROS: the fields of a sensor_msgs/Image and
the CameraInfo intrinsics in, a Detection (or the reason there is none) and its times out.

Any driver can feed it: 8-bit mono, BGR or RGB images (colour is converted to grey, which is
what the corner detector works on), intrinsics with plumb_bob distortion. Other encodings
(Bayer, 16-bit, YUV) are refused with the reason rather than guessed at: debayer first
(image_proc), or have the driver publish mono8.
"""
import time
from dataclasses import dataclass

import cv2
import numpy as np

from ..errors import InvalidInputError
from .board import Chessboard
from .camera import PinholeCamera
from .detect import DETECTORS, Detection, detect
from .geometry import VisibilityLimits

CHANNELS = {"mono8": 1, "bgr8": 3, "rgb8": 3}
TO_GREY = {"bgr8": cv2.COLOR_BGR2GRAY, "rgb8": cv2.COLOR_RGB2GRAY}


def grey_image(encoding, height, width, step, data):
    """(height, width) uint8 view/copy of an Image's data; InvalidInputError if unusable."""
    n = CHANNELS.get(encoding)
    if n is None:
        raise InvalidInputError(
            f"image encoding {encoding!r} is not supported: publish one of "
            f"{', '.join(CHANNELS)} (debayer with image_proc first)")
    height, width, step = int(height), int(width), int(step)
    if height < 1 or width < 1 or step < width * n:
        raise InvalidInputError(f"image {width}x{height} {encoding} with step {step} is malformed")
    buf = np.frombuffer(data, np.uint8)
    if buf.size < step * height:
        raise InvalidInputError(f"image data holds {buf.size} bytes, {step * height} expected "
                                f"({height} rows of {step})")
    rows = buf[:step * height].reshape(height, step)[:, :width * n]
    if n == 1:
        return rows
    return cv2.cvtColor(rows.reshape(height, width, n), TO_GREY[encoding])


def camera_from_info(k, d, width, height, distortion_model="plumb_bob", binning_x=0,
                     binning_y=0, roi_width=0, roi_height=0):
    """PinholeCamera of CameraInfo fields; InvalidInputError for what PnP cannot use as is."""
    if max(int(binning_x), int(binning_y)) > 1 or int(roi_width) or int(roi_height):
        raise InvalidInputError(
            "camera_info describes a binned or cropped image (binning / roi set): publish the "
            "full-resolution image the intrinsics were calibrated on")
    if not np.any(np.asarray(k, float)):
        raise InvalidInputError("camera_info has an all-zero K: the camera is not calibrated")
    return PinholeCamera.from_camera_info({"k": list(k), "d": list(d), "width": int(width),
                                           "height": int(height),
                                           "distortion_model": distortion_model or "plumb_bob"})


@dataclass
class FrameResult:
    """One frame's outcome: the Detection (None if the image was unusable), why there is no
    pose ("" when there is one), and where the time went (ms)."""

    detection: Detection
    reason: str
    convert_ms: float = 0.0
    detect_ms: float = 0.0
    pnp_ms: float = 0.0
    total_ms: float = 0.0

    @property
    def ok(self):
        return self.detection is not None and self.detection.ok


class BoardDetector:
    """Board geometry, acceptance limits and detector variant, applied frame after frame."""

    def __init__(self, board=Chessboard(), limits=VisibilityLimits(), detector="classic"):
        if detector not in DETECTORS:
            raise InvalidInputError(f"unknown detector {detector!r}: use one of {DETECTORS}")
        self.board, self.limits, self.detector = board, limits, detector

    def process(self, camera, encoding, height, width, step, data):
        """FrameResult of one image (Image fields) taken by `camera` (PinholeCamera)."""
        t0 = time.perf_counter()
        try:
            grey = grey_image(encoding, height, width, step, data)
            t1 = time.perf_counter()
            det = detect(grey, camera, self.board, limits=self.limits, detector=self.detector)
        except InvalidInputError as err:
            ms = 1e3 * (time.perf_counter() - t0)
            return FrameResult(None, str(err), total_ms=ms)
        t2 = time.perf_counter()
        return FrameResult(det, "" if det.ok else det.reason, convert_ms=1e3 * (t1 - t0),
                           detect_ms=det.extra["detect_ms"], pnp_ms=det.extra["pnp_ms"],
                           total_ms=1e3 * (t2 - t0))
