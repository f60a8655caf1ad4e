"""The paper's two measurement configurations (sec. 4.2 and 4.3) as ready-made objects.

Both are built for any mechanism (a shipped name or a mechanism file, model/geometry.py; the
Orthoglide by default), from its nominal geometry: its prototype's workspace box, its camera
placement, its reach and singularity margins. The figures below are the Orthoglide's.

Configuration 1: the prototype's workspace cube [-126.79, 73.21]^3 mm (an 11^3 grid of
candidates), camera sigma_xy 0.13 mm at the cube point nearest the camera and 0.23 mm at the
farthest (457 mm and 795 mm away).

Configuration 2: a workspace bounded only by the serial singularities, with a margin: every
chain's leg makes at most SERIAL_MARGIN_DEG with its actuator axis (|dq_j/dX| <= 1/cos 75 deg
= 3.9). Points beyond the parallel singularities that lie along the (-,-,-) diagonal are left
out too (smallest singular value of dq/dX at least MIN_DIRECT_TRANSMISSION times its value at
home, model/workspace.py; the Orthoglide's is 1 there), and so is every
pocket not connected to the isotropic point through the grid: the robot cannot cross a
parallel singularity from its assembly mode, and the direct model used in the validation
needs them excluded. Candidates: a 25 mm grid of that volume (several thousand points). The distance
slope is five times configuration 1's and sigma_xy starts at 0.18 mm at the nearest point; the
range it reaches at the farthest point is reported (the paper's 0.18 -> 0.40 mm is not
attainable with a 5x slope over this volume, see the report).
"""
from dataclasses import dataclass, field

import numpy as np

from ..errors import InvalidInputError
from .measurement import CameraNoiseModel, EncoderNoiseModel
from ..model.geometry import DEFAULT as DEFAULT_MECHANISM, load_mechanism
from ..model.scaling import extremal_scaling
from ..model.workspace import (box_poses, home_transmission, measurement_dim, pose_region_grid,
                               singularity_bounded_grid, transmission)
from .pose_noise import PoseNoiseModel, RotationNoiseModel

SERIAL_MARGIN_DEG = 75.0
MIN_DIRECT_TRANSMISSION = 0.2
CONFIG2_SPACING = 0.025      # m
CONFIG1_POINTS_PER_AXIS = 11
# a 6-D mechanism (the hexapod): configuration 1's orientation noise, dtheta_xy, at the box
# point nearest / farthest from the camera (chosen as the positions' 0.13 -> 0.23 mm: a PnP
# tilt error of the order of sim/camera's ORIENTATION_SIGMA), and configuration 2's grid
CONFIG1_ROTATION_SIGMA = (np.radians(0.05), np.radians(0.09))
CONFIG2_POSE_SPACING = 0.02  # m


@dataclass
class Configuration:
    """A workspace (candidate poses, base frame), the a-priori model and the noise models."""

    name: str
    model: object            # a model.mechanism.Mechanism (the a-priori model)
    candidates_base: np.ndarray
    camera_noise: CameraNoiseModel
    encoder_noise: EncoderNoiseModel = field(default_factory=EncoderNoiseModel)
    description: str = ""

    @property
    def candidates_cam(self):
        return self.model.base_to_camera(self.candidates_base)

    def camera_distances(self, X_base=None):
        X = self.candidates_base if X_base is None else np.asarray(X_base, float)
        return np.linalg.norm(X[..., :3] - self.model.camera_centre, axis=-1)

    def sigma_range_xy(self):
        s = self.camera_noise.sigma(self.candidates_cam)[:, 0]
        return float(s.min()), float(s.max())


def _cube_corner_distances(model):
    lo, hi = model.workspace_box
    corners = np.array([[x, y, z] for x in (lo, hi) for y in (lo, hi) for z in (lo, hi)])
    d = np.linalg.norm(corners - model.camera_centre, axis=1)
    return d.min(), d.max()


_NOMINAL = {}


def nominal(mechanism=DEFAULT_MECHANISM):
    """The a-priori model of a mechanism (shipped name or file), loaded once per process."""
    key = str(mechanism)
    if key not in _NOMINAL:
        _NOMINAL[key] = load_mechanism(key)
    return _NOMINAL[key]


def configuration_1(points_per_axis=CONFIG1_POINTS_PER_AXIS, model=None,
                    mechanism=DEFAULT_MECHANISM):
    model = nominal(mechanism) if model is None else model
    d_near, d_far = _cube_corner_distances(model)
    noise = CameraNoiseModel.through(d_near, 0.13e-3, d_far, 0.23e-3)
    if measurement_dim(model) == 6:
        noise = PoseNoiseModel(noise, RotationNoiseModel.through(d_near, CONFIG1_ROTATION_SIGMA[0],
                                                                 d_far, CONFIG1_ROTATION_SIGMA[1]))
    return Configuration("1", model, box_poses(model, points_per_axis), noise,
                         description="prototype workspace cube, sigma_xy 0.13-0.23 mm")


def configuration_2(spacing=CONFIG2_SPACING, serial_margin_deg=SERIAL_MARGIN_DEG,
                    min_direct_transmission=MIN_DIRECT_TRANSMISSION, model=None,
                    mechanism=DEFAULT_MECHANISM):
    model = nominal(mechanism) if model is None else model
    if measurement_dim(model) == 6:
        return _pose_configuration_2(model, min_direct_transmission)
    n = int(round(2 * model.reach / spacing)) + 1
    pts = singularity_bounded_grid(model, n, np.cos(np.radians(serial_margin_deg)),
                                   min_direct_transmission)
    slope1 = configuration_1(model=model).camera_noise.slope
    d_near = np.linalg.norm(pts - model.camera_centre, axis=1).min()
    noise = CameraNoiseModel.through(d_near, 0.18e-3, slope=5.0 * slope1)
    return Configuration(
        "2", model, pts, noise,
        description=("singularity-bounded workspace (leg/actuator angle <= "
                     f"{serial_margin_deg:g} deg), 5x distance slope from 0.18 mm"))


def _pose_configuration_2(model, min_direct_transmission):
    """Configuration 2 of a 6-D mechanism: twice the prototype's box and orientation range,
    bounded by the joint limits and the parallel margin (workspace.pose_region_grid); the
    noise 5x configuration 1's distance slope from 0.18 mm (positions) and from 0.18 / 0.13 of
    configuration 1's nearest orientation sigma (rotations), as for positions."""
    pts = pose_region_grid(model, CONFIG2_POSE_SPACING, 2.0, min_direct_transmission)
    c1 = configuration_1(model=model).camera_noise
    d = np.linalg.norm(pts[:, :3] - model.camera_centre, axis=1)
    pos = CameraNoiseModel.through(d.min(), 0.18e-3, slope=5.0 * c1.position.slope)
    r1 = c1.rotation
    s_near = (r1.intercept + r1.slope * d.min()) * 0.18 / 0.13
    rot = RotationNoiseModel(s_near - 5.0 * r1.slope * d.min(), 5.0 * r1.slope,
                             r1.inplane_ratio)
    return Configuration("2", model, pts, PoseNoiseModel(pos, rot),
                         description="twice the prototype's box and tilts, bounded by the joint "
                                     "limits and the parallel margin, 5x distance slope")


def configuration(name, **kwargs):
    """Configuration '1' or '2' by name."""
    name = str(name)
    if name == "1":
        return configuration_1(**kwargs)
    if name == "2":
        return configuration_2(**kwargs)
    raise InvalidInputError(f"unknown measurement configuration {name!r}: use 1 or 2")


# ---------------------------------------------------------------- facts derived per configuration
_CONFIG_CACHE = {}


def context(config, chains, mechanism=DEFAULT_MECHANISM):
    """(Configuration, scaling (c, p)) for a configuration, chains and mechanism, cached (pure)."""
    key = (str(mechanism), int(config), tuple(chains))
    if key not in _CONFIG_CACHE:
        cfg = configuration(str(int(config)), mechanism=mechanism)
        s = extremal_scaling(cfg.model, cfg.candidates_cam, tuple(chains))
        _CONFIG_CACHE[key] = (cfg, s)
    return _CONFIG_CACHE[key]


def commanded_joints(config, P_base, mechanism=DEFAULT_MECHANISM):
    """q_cmd: what the robot's (nominal-model) controller drives the joints to for P_base."""
    cfg, _ = context(config, (0, 1, 2), mechanism)
    return cfg.model.inverse(cfg.model.base_to_camera(np.asarray(P_base, float)))


def reachable_candidates(cfg, steps=24, min_transmission=0.1):
    """Indices of candidates the robot reaches from its home (the Orthoglide's: the isotropic
    point) along a straight line that crosses no singularity (a-priori model; transmission at
    least `min_transmission` times home's, model/workspace.py). Configuration 2's grid is
    already the region connected to home, but the simulator moves along straight Cartesian
    lines, which may still cross a singular region between two connected points; the
    planner must not select a pose the simulator would refuse."""
    home = cfg.model.home_base
    s = np.linspace(0.0, 1.0, steps)[:, None, None]
    pts = home + s * (cfg.candidates_base[None] - home)                  # (steps, M, 3)
    sv = transmission(cfg.model, cfg.model.base_to_camera(pts))
    with np.errstate(invalid="ignore"):
        ok = np.all(np.isfinite(sv) & (sv >= min_transmission * home_transmission(cfg.model)),
                    axis=0)
    return np.flatnonzero(ok)
