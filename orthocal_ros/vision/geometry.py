"""Board poses (camera <- board) and the checks that say whether a camera can measure one.

A pose is (R, t): X_cam = R X_board + t, so t is the board origin M in the camera frame.
"""
from dataclasses import dataclass

import cv2
import numpy as np

from ..errors import InvalidInputError, require_finite

#: Board facing the camera squarely: board z (out of the print) along -z_C, board x along x_C.
#: The Orthoglide only translates, so this is the board's orientation everywhere when it is
#: mounted square to the optical axis; its tilt to the line of sight is the off-axis angle.
FACING = np.diag([1.0, -1.0, -1.0])


@dataclass(frozen=True)
class VisibilityLimits:
    """What the detector can be trusted with.

    max_tilt_deg: angle between the board normal and the line of sight; beyond ~60 deg the
      foreshortened squares make corner detection unreliable and PnP ill-conditioned.
    min_square_px: smallest projected square side. Measured detection rate (classic detector,
      default render settings): 100 % from 9 px, 97 % at 8-9 px, 89 % at 7-8, 53 % at 6-7.
    border_px: the whole squared area must lie this far inside the image (the outer squares
      are needed to find the outer corners).
    max_rms_px: reprojection RMS above which a detection is called a misdetection.
    """

    max_tilt_deg: float = 60.0
    min_square_px: float = 8.0
    border_px: float = 2.0
    max_rms_px: float = 1.0


def rotation_from_rvec(rvec):
    return cv2.Rodrigues(np.asarray(rvec, float).reshape(3, 1))[0]


def axis_angle(axis, angle):
    axis = np.asarray(axis, float)
    return rotation_from_rvec(axis / np.linalg.norm(axis) * angle)


def tilted(tilt_deg, azimuth_deg=0.0, base=FACING):
    """`base` turned by tilt_deg about the board-plane axis at azimuth_deg from board x."""
    az = np.radians(azimuth_deg)
    return base @ axis_angle([np.cos(az), np.sin(az), 0.0], np.radians(tilt_deg))


def facing_line_of_sight(t, roll_deg=0.0):
    """Rotation whose board normal points exactly at the camera centre from position t."""
    t = np.asarray(t, float)
    z = -t / np.linalg.norm(t)
    x = np.array([1.0, 0.0, 0.0]) - z[0] * z
    x /= np.linalg.norm(x)
    R = np.column_stack([x, np.cross(z, x), z])
    return R @ axis_angle([0, 0, 1], np.radians(roll_deg))


def tilt_deg(R, t):
    """Angle (deg) between the board normal and the direction from the board to the camera.

    0 = seen squarely, 90 = edge-on, > 90 = seen from behind.
    """
    R = np.asarray(R, float)
    t = np.asarray(t, float)
    c = -R[:, 2] @ t / np.linalg.norm(t)
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def check_pose(R, t):
    R = require_finite("board rotation", R).reshape(3, 3)
    t = require_finite("board position", t).reshape(3)
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise InvalidInputError("R is not a rotation matrix (orthonormal, det +1)")
    return R, t


def visibility(camera, board, R, t, limits=VisibilityLimits()):
    """None when the camera can measure the board at pose (R, t), else the reason in words.

    Checked in this order: behind the camera, outside the image (wholly, then partly: every
    corner and the outer squares must be in view), seen from behind, too oblique, too far
    (squares too small to detect).
    """
    R, t = check_pose(R, t)
    outline = board.outline() @ R.T + t
    corners = board.object_points @ R.T + t
    if np.any(outline[:, 2] <= 1e-3) or np.any(corners[:, 2] <= 1e-3):
        return "board behind the camera"
    uv_c = camera.project(corners)
    uv_o = camera.project(outline)
    out_c = ~camera.in_image(uv_c, limits.border_px)
    if np.all(out_c):
        return "board outside the image"
    if np.any(out_c) or np.any(~camera.in_image(uv_o, limits.border_px)):
        return (f"board outside the image: partly ({int(out_c.sum())} of {board.n_corners} "
                "corners, or the outer squares, out of view)")
    tilt = tilt_deg(R, t)
    if tilt >= 90.0:
        return f"board seen from behind: {tilt:.0f} deg"
    if tilt > limits.max_tilt_deg:
        return f"board too oblique: {tilt:.0f} deg (limit {limits.max_tilt_deg:.0f} deg)"
    side = min_square_px(camera, board, R, t)
    if side < limits.min_square_px:
        return f"board too far: squares only {side:.1f} px (min {limits.min_square_px:g} px)"
    return None


def min_square_px(camera, board, R, t):
    """Shortest projected side (px) of the squares between inner corners."""
    uv = camera.project(board.object_points @ np.asarray(R).T + np.asarray(t)).reshape(
        board.rows, board.cols, 2)
    dx = np.linalg.norm(np.diff(uv, axis=1), axis=-1)
    dy = np.linalg.norm(np.diff(uv, axis=0), axis=-1)
    return float(min(dx.min(), dy.min()))
