"""Pinhole camera with OpenCV's plumb_bob (Brown-Conrady) distortion, and CameraInfo dicts.

Pixel convention (OpenCV's, and sensor_msgs/CameraInfo's): the centre of pixel (col, row) is at
(u, v) = (col, row); the image spans [-0.5, width - 0.5] x [-0.5, height - 0.5].

Default lens. The camera sits at (0.30, -0.30, 0.43) m in base and looks at the workspace centre.
Configuration 2's board positions lie 0.25-0.97 m away and up to 40 deg off the optical axis
(tan 0.94 horizontally, 0.72 vertically for the whole board), so the lens must be wide: a
1280 x 1024 sensor with 5.3 um pixels behind a 3.5 mm lens gives fx = fy = 660 px (88 x 75 deg).
Its mild barrel distortion (k1 = -0.10, k2 = 0.02) is typical of such a lens and keeps every
configuration-2 board fully in view; a 15 mm square is still ~10 px wide at 0.97 m.
"""
from dataclasses import asdict, dataclass, replace
from functools import cached_property

import numpy as np

from ..errors import InvalidInputError, require_finite

DISTORTION_MODEL = "plumb_bob"


@dataclass(frozen=True)
class PinholeCamera:
    """Intrinsics (px) and plumb_bob distortion (k1, k2, p1, p2, k3), as OpenCV orders them."""

    fx: float = 660.0
    fy: float = 660.0
    cx: float = 639.5
    cy: float = 511.5
    width: int = 1280
    height: int = 1024
    k1: float = -0.10
    k2: float = 0.02
    p1: float = 0.0
    p2: float = 0.0
    k3: float = 0.0

    def __post_init__(self):
        vals = [self.fx, self.fy, self.cx, self.cy, self.k1, self.k2, self.p1, self.p2, self.k3]
        require_finite("camera intrinsics", vals)
        if self.fx <= 0 or self.fy <= 0:
            raise InvalidInputError("focal lengths fx, fy must be positive (pixels)")
        if int(self.width) != self.width or int(self.height) != self.height \
                or self.width < 16 or self.height < 16:
            raise InvalidInputError("width and height must be whole pixel counts >= 16")

    # matrices ------------------------------------------------------------------------------
    @property
    def K(self):
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def dist(self):
        """OpenCV distortion vector (k1, k2, p1, p2, k3)."""
        return np.array([self.k1, self.k2, self.p1, self.p2, self.k3])

    @property
    def shape(self):
        """numpy image shape (rows, cols)."""
        return (int(self.height), int(self.width))

    def fov_deg(self):
        """Full horizontal and vertical field of view (deg) through the image edge midpoints."""
        ex = self.pixel_to_normalized(np.array([[-0.5, self.cy], [self.width - 0.5, self.cy]]))
        ey = self.pixel_to_normalized(np.array([[self.cx, -0.5], [self.cx, self.height - 0.5]]))
        return (float(np.degrees(np.arctan(-ex[0, 0]) + np.arctan(ex[1, 0]))),
                float(np.degrees(np.arctan(-ey[0, 1]) + np.arctan(ey[1, 1]))))

    # projection ----------------------------------------------------------------------------
    def distort(self, xy):
        """Undistorted normalized coordinates (..., 2) -> distorted normalized (..., 2)."""
        xy = np.asarray(xy, float)
        x, y = xy[..., 0], xy[..., 1]
        r2 = x * x + y * y
        radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3))
        xd = x * radial + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x)
        yd = y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y
        return np.stack([xd, yd], axis=-1)

    def normalized_to_pixel(self, xy):
        d = self.distort(xy)
        return np.stack([self.fx * d[..., 0] + self.cx, self.fy * d[..., 1] + self.cy], axis=-1)

    def project(self, X_cam):
        """Camera-frame points (..., 3) -> pixels (..., 2) (same model as cv2.projectPoints)."""
        X = np.asarray(X_cam, float)
        return self.normalized_to_pixel(X[..., :2] / X[..., 2:3])

    def pixel_to_normalized(self, uv, iterations=20):
        """Pixels (..., 2) -> undistorted normalized coordinates (..., 2), by Newton iterations.

        Exact to ~1e-13 inside the image for any sensible lens (the distortion is monotonic
        there); cv2.undistortPoints' fixed-point scheme is ~1e-6 at the corners of a wide lens.
        """
        uv = np.asarray(uv, float)
        xd = np.stack([(uv[..., 0] - self.cx) / self.fx, (uv[..., 1] - self.cy) / self.fy], -1)
        x, y = xd[..., 0].copy(), xd[..., 1].copy()
        k1, k2, k3, p1, p2 = self.k1, self.k2, self.k3, self.p1, self.p2
        for _ in range(iterations):
            r2 = x * x + y * y
            rad = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
            drad = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)          # d rad / d r2
            fx_ = x * rad + 2 * p1 * x * y + p2 * (r2 + 2 * x * x) - xd[..., 0]
            fy_ = y * rad + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y - xd[..., 1]
            a = rad + 2 * x * x * drad + 2 * p1 * y + 6 * p2 * x   # d fx / dx
            b = 2 * x * y * drad + 2 * p1 * x + 2 * p2 * y         # d fx / dy = d fy / dx
            c = rad + 2 * y * y * drad + 6 * p1 * y + 2 * p2 * x   # d fy / dy
            det = a * c - b * b
            dx = (c * fx_ - b * fy_) / det
            dy = (a * fy_ - b * fx_) / det
            x -= dx
            y -= dy
            if np.max(np.abs(dx), initial=0.0) < 1e-15 and np.max(np.abs(dy), initial=0.0) < 1e-15:
                break
        return np.stack([x, y], axis=-1)

    def in_image(self, uv, border=0.0):
        """True where pixel positions lie at least `border` px inside the image edges."""
        uv = np.asarray(uv, float)
        return ((uv[..., 0] >= -0.5 + border) & (uv[..., 0] <= self.width - 0.5 - border)
                & (uv[..., 1] >= -0.5 + border) & (uv[..., 1] <= self.height - 0.5 - border))

    @cached_property
    def undistortion_map(self):
        """Undistorted normalized coordinates of every pixel centre, (height, width, 2), cached.

        The renderer traces one ray per pixel from it; computed once per camera (~0.3 s).
        """
        cols, rows = np.meshgrid(np.arange(self.width, dtype=float),
                                 np.arange(self.height, dtype=float))
        return self.pixel_to_normalized(np.stack([cols, rows], -1))

    # CameraInfo ----------------------------------------------------------------------------
    def to_camera_info(self, frame_id="camera"):
        """A sensor_msgs/CameraInfo as a plain dict (ROS 2 field names: k, d, r, p)."""
        K = self.K
        P = np.hstack([K, np.zeros((3, 1))])   # monocular, unrectified: P = [K | 0]
        return {
            "header": {"frame_id": frame_id},
            "height": int(self.height),
            "width": int(self.width),
            "distortion_model": DISTORTION_MODEL,
            "d": [float(v) for v in self.dist],
            "k": [float(v) for v in K.ravel()],
            "r": [float(v) for v in np.eye(3).ravel()],
            "p": [float(v) for v in P.ravel()],
            "binning_x": 0,
            "binning_y": 0,
            "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False},
        }

    @classmethod
    def from_camera_info(cls, info):
        """From a CameraInfo-like dict (k/d or ROS 1's K/D keys); plumb_bob only."""
        def get(key):
            for k in (key, key.upper()):
                if k in info:
                    return info[k]
            raise InvalidInputError(f"CameraInfo dict has no {key!r} field")

        model = info.get("distortion_model", DISTORTION_MODEL)
        if model != DISTORTION_MODEL:
            raise InvalidInputError(
                f"distortion model {model!r} is not supported: recalibrate with plumb_bob "
                "(k1, k2, p1, p2, k3)")
        K = require_finite("CameraInfo k", get("k")).reshape(3, 3)
        d = list(require_finite("CameraInfo d", get("d")).ravel())
        if len(d) > 5:
            raise InvalidInputError(f"plumb_bob has 5 distortion coefficients, got {len(d)}")
        d += [0.0] * (5 - len(d))
        if abs(K[0, 1]) > 1e-12:
            raise InvalidInputError("skewed camera matrices (K[0,1] != 0) are not supported")
        return cls(fx=float(K[0, 0]), fy=float(K[1, 1]), cx=float(K[0, 2]), cy=float(K[1, 2]),
                   width=int(get("width")), height=int(get("height")),
                   k1=d[0], k2=d[1], p1=d[2], p2=d[3], k3=d[4])

    def as_dict(self):
        return asdict(self)

    def with_(self, **changes):
        return replace(self, **changes)
