"""Systematic PnP error: the mean measured board position minus the renderer's truth.

The qualification (qualify.py) measures repeatability; this measures the bias that averaging
never removes. Per pose, the noise-free image is rendered once (render_clean) and each frame adds
fresh pixel noise and the 8-bit rounding of render(), so n frames cost one render plus n
detections. The bias is reported with its standard error s / sqrt(n).

Factors are varied one at a time against the default pipeline (FACTORS): the corner refinement
(2x bicubic, none, 4x), findChessboardCornersSB, blur, pixel noise 0, lens distortion 0 and the
renderer's supersampling.
"""
from dataclasses import dataclass, replace

import cv2
import numpy as np

from ..errors import InvalidInputError
from .detect import estimate_pose, order_corners, refine_corners
from .geometry import tilted
from .render import RenderSettings, render_clean


@dataclass(frozen=True)
class Variant:
    """One pipeline: corner method ("subpix" or "sb"), upsampling (on undistorted pixel
    coordinates when `undistort`), lens, render settings."""

    method: str = "subpix"
    upsample: int = 2
    undistort: bool = False
    distortion: bool = True
    blur_sigma_px: float = 0.8
    noise_sigma: float = 2.0
    oversample: int = 4


FACTORS = {
    "default (classic + 2x cornerSubPix; 4x render grid)": Variant(),
    "no upsampling": Variant(upsample=1),
    "4x upsampling": Variant(upsample=4),
    "findChessboardCornersSB": Variant(method="sb"),
    "blur 1.5 px": Variant(blur_sigma_px=1.5),
    "blur 0.5 px": Variant(blur_sigma_px=0.5),
    "pixel noise 0": Variant(noise_sigma=0.0),
    "lens distortion 0": Variant(distortion=False),
    "undistorted 2x patch": Variant(undistort=True),
    "render supersampling 2 (the former default)": Variant(oversample=2),
    "render supersampling 8": Variant(oversample=8),
    "supersampling 8 + undistorted patch": Variant(oversample=8, undistort=True),
    "supersampling 8 + 4x upsampling": Variant(oversample=8, upsample=4),
}


def bias_poses(distances=(0.35, 0.55, 0.8), tilts=(0.0, 30.0), offsets=(0.0, 0.25)):
    """(label, R, t) over distance x tilt x off-axis (lateral offset / distance)."""
    out = []
    for d in distances:
        for tilt in tilts:
            for off in offsets:
                out.append((f"d {d:.2f} m, tilt {tilt:.0f} deg, off-axis {off:.2f}",
                            tilted(tilt, 30.0), np.array([off * d, -0.6 * off * d, d])))
    return out


def _corners(image, board, variant, camera):
    if variant.method == "sb":
        found, c = cv2.findChessboardCornersSB(
            image, board.pattern_size,
            flags=cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY)
        return c.reshape(-1, 2).astype(float) if found else None
    if variant.method != "subpix":
        raise InvalidInputError(f"unknown corner method {variant.method!r}")
    found, c = cv2.findChessboardCorners(image, board.pattern_size, flags=0)
    if not found:
        return None
    return refine_corners(image, board, c.reshape(-1, 2).astype(float), variant.upsample,
                          camera=camera if variant.undistort else None)


def pose_bias(camera, board, R, t, variant, n_frames, rng):
    """(bias (3,), standard error (3,), frames detected) of the PnP position at pose (R, t).

    With noise 0 every frame is the same image: one frame, standard error 0.
    """
    cam = camera if variant.distortion else replace(camera, k1=0.0, k2=0.0, k3=0.0, p1=0.0,
                                                    p2=0.0)
    st = RenderSettings(blur_sigma_px=variant.blur_sigma_px, noise_sigma=variant.noise_sigma,
                        oversample=variant.oversample)
    clean = render_clean(cam, board, R, t, st)
    n = 1 if st.noise_sigma == 0 else int(n_frames)
    T = []
    for _ in range(n):
        img = clean if st.noise_sigma == 0 else clean + st.noise_sigma * rng.standard_normal(
            clean.shape, dtype=np.float32)
        img = np.clip(np.rint(img), 0, 255).astype(np.uint8)
        c = _corners(img, board, variant, cam)
        if c is None:
            continue
        T.append(estimate_pose(order_corners(img, board, c), cam, board).t)
    if not T:
        return np.full(3, np.nan), np.full(3, np.nan), 0
    T = np.array(T)
    se = T.std(axis=0, ddof=1) / np.sqrt(len(T)) if len(T) > 1 else np.zeros(3)
    return T.mean(axis=0) - t, se, len(T)


def bias_table(camera, board, variants, poses, n_frames, seed=0):
    """Per variant: per-pose bias and s.e. (m), and the median and max |bias| per camera axis
    with the s.e. of the pose that attains the max."""
    out = {}
    for name, v in variants.items():
        rng = np.random.default_rng(seed)
        b, se, n = zip(*(pose_bias(camera, board, R, t, v, n_frames, rng) for _, R, t in poses))
        b, se = np.array(b), np.array(se)
        a = np.abs(b)
        k = np.nanargmax(a, axis=0)
        out[name] = {"bias_m": b, "se_m": se, "frames": np.array(n),
                     "median_abs_m": np.nanmedian(a, axis=0), "max_abs_m": a[k, range(3)],
                     "max_se_m": se[k, range(3)], "max_pose": k}
    return out
