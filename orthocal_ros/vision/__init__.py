"""ROS-free vision core of the simulated camera: pinhole camera, chessboard, renderer,
corner detection + PnP with covariance, and the noise qualification of the whole chain.

Typical use (what camera_sim does per frame)::

    cam, board = PinholeCamera(), Chessboard()
    det = measure(cam, board, R, t, rng)          # visibility check, render, detect, PnP
    if det.ok: publish(det.t, det.position_covariance)
    else: log(det.reason)
"""
from .board import Chessboard
from .camera import PinholeCamera
from .detect import Detection, detect, estimate_pose, find_corners
from .geometry import (FACING, VisibilityLimits, facing_line_of_sight, tilt_deg, tilted,
                       visibility)
from .pipeline import measure
from .render import RenderSettings, render, render_clean

__all__ = ["Chessboard", "PinholeCamera", "Detection", "detect", "estimate_pose",
           "find_corners", "FACING", "VisibilityLimits", "facing_line_of_sight", "tilt_deg",
           "tilted", "visibility", "measure", "RenderSettings", "render", "render_clean"]
