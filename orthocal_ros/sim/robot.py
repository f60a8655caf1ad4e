"""ROS-free core of the simulated robot (any mechanism; the Orthoglide by default): its true
geometry, its motion, its encoders.

Robot: the true geometry is `model.perturbation.perturbed_model(nominal, seed, perturbation)`
(independent Gaussian errors, LENGTH_SIGMA = 2 mm on L and MB' and ANGLE_SIGMA = 1 deg on psi
and theta, times `perturbation`; 0 gives the nominal robot). Like a real robot, its controller
only knows the a-priori (nominal) model: for a target P (base frame) it drives the joints to
q_cmd = nominal inverse model of P, so the end effector really ends at the *true* direct model
of q_cmd, a few mm from P. That model error is what the calibration identifies.

Motion: along a straight line in Cartesian space (nominal model), or through the workspace
centre when the line would take the true robot through a singularity, with a cosine (smooth
start and stop) profile whose peak Cartesian speed (nominal model) is `max_speed`; duration
T = (pi/2) path length / max_speed. The joints follow the nominal inverse model of the path and
end exactly at q_cmd. The simulated camera is sim.camera (sim.vision_camera in vision mode).
"""
import numpy as np

from ..errors import InfeasiblePoseError, InvalidInputError
from ..model.geometry import load_mechanism
from ..model.perturbation import perturbed_model
from ..noise.measurement import EncoderNoiseModel

# Smallest leg/actuator cosine a target may need (serial-singularity margin, 80 deg): refuse
# targets closer to a singularity than that even if the inverse model has a root.
MIN_LEG_COSINE = np.cos(np.radians(80.0))


def true_model(seed, perturbation=1.0, nominal=None):
    """The simulator's ground truth: nominal + the seeded error (for the sim and for reports)."""
    nominal = load_mechanism() if nominal is None else nominal
    return perturbed_model(nominal, int(seed), float(perturbation))


class RobotSim:
    """Joint-space motion of the true robot under a nominal-model controller."""

    def __init__(self, seed=0, perturbation=1.0, max_speed=0.1, encoder_sigma=None, nominal=None):
        self.nominal = load_mechanism() if nominal is None else nominal
        self.a_priori = self.nominal               # the truth is drawn around it
        self.max_speed = float(max_speed)
        self.reseed(seed, perturbation, encoder_sigma)

    def reseed(self, seed, perturbation=1.0, encoder_sigma=None):
        """New ground truth and encoder noise stream; the robot is homed (the joints of the
        a-priori model at its home: the Orthoglide's q = 0, the isotropic point), where every
        plausible truth can stand."""
        self.seed, self.perturbation = int(seed), float(perturbation)
        self.truth = true_model(self.seed, self.perturbation, self.a_priori)
        self.encoder = (EncoderNoiseModel() if encoder_sigma is None
                        else EncoderNoiseModel(encoder_sigma))
        self.rng = np.random.default_rng([self.seed, 1])
        self._X_true = None
        self._move = None
        self.q = self.home_joints()
        self._X_nom = self.nominal.direct(self.q)  # nominal Cartesian point of the joints (camera)
        self.P_cmd = self.nominal.camera_to_base(self._X_nom)
        self.true_position_cam()                   # raises if the new truth cannot be here

    def home_joints(self):
        """The joints at home: the a-priori model's inverse there (the Orthoglide's: 0 to
        within 1e-16 m)."""
        a = self.a_priori
        return a.inverse(a.base_to_camera(a.home_base))

    def set_controller_model(self, model):
        """The model the controller commands with (the model in use, e.g. an identified one):
        Cartesian targets and paths go through it; the truth stays. A move in progress stops
        where it is."""
        self.nominal = model
        self._move, self._X_true = None, None
        self._X_nom = model.direct(self.q)
        self.P_cmd = model.camera_to_base(self._X_nom)

    def drift(self, delta_params):
        """Change the true geometry now by delta_params (n_chains, p), SI (e.g. a leg-length
        change, or one step of a thermal ramp): a calibrated model goes stale, for drift
        monitoring (drift.py) to detect. The joints stay; the board moves with the truth.
        InfeasiblePoseError (truth unchanged) if the new truth cannot stand at the joints."""
        d = np.asarray(delta_params, float)
        if d.shape != np.shape(self.truth.params) or not np.all(np.isfinite(d)):
            raise InvalidInputError(f"delta_params must be finite, shape "
                                    f"{np.shape(self.truth.params)} (chains x parameters)")
        old, old_X = self.truth, self._X_true
        self.truth, self._X_true = old.with_params(old.params + d), None
        try:
            self.true_position_cam()
        except InfeasiblePoseError:
            self.truth, self._X_true = old, old_X
            raise

    def command(self, P_base, t):
        """Start moving to P_base at time t [s]; InfeasiblePoseError or InvalidInputError if
        refused."""
        P = np.asarray(P_base, float).reshape(-1)
        if P.shape != (3,) or not np.all(np.isfinite(P)):
            raise InvalidInputError(f"target {P_base!r} is not a finite 3D point")
        X_nom = self.nominal.base_to_camera(P)
        q1 = self.nominal.inverse(X_nom)           # raises InfeasiblePoseError
        self._check_reachable(P, X_nom, q1)
        self._start(t, P[None], q1, detour=True)

    def command_joints(self, q_points, t, times=None):
        """Follow joint waypoints q_points (K, 3) [m], as a joint trajectory controller does: the
        joints end exactly at the last point, passing the nominal Cartesian point of each; the
        move takes max(the speed profile's duration, times[-1]) s from time t [s]. Refused like
        a Cartesian target if a waypoint or the path is out of the true robot's reach."""
        q = np.asarray(q_points, float)
        if q.size == 0 or q.size % 3 or not np.all(np.isfinite(q)):
            raise InvalidInputError(f"joint targets {q_points!r} are not finite 3-joint points")
        q = q.reshape(-1, 3)
        X_nom = self.nominal.direct(q)              # raises InfeasiblePoseError
        P = self.nominal.camera_to_base(X_nom)
        for k in range(len(q)):
            self._check_reachable(P[k], X_nom[k], q[k])
        T_min = 0.0 if times is None else float(np.asarray(times, float).reshape(-1)[-1])
        self._start(t, P, q[-1], detour=len(q) == 1, min_duration=T_min)

    def _check_reachable(self, P, X_nom, q1):
        cos = self.nominal.leg_cosines(X_nom)
        if not self.nominal.reachable(X_nom):
            raise InfeasiblePoseError(f"target {np.round(P, 6).tolist()} m is outside the "
                                      "joint limits (actuator range, parallelogram angles)")
        if not np.all(cos >= MIN_LEG_COSINE):
            raise InfeasiblePoseError(
                f"target {np.round(P, 6).tolist()} m is within "
                f"{90 - np.degrees(np.arccos(np.nanmin(cos))):.1f} deg of a serial singularity; "
                "choose a point inside the workspace")
        self.truth.direct(q1, X0_cam=X_nom)        # the true robot must reach it too

    def _start(self, t, waypoints, q1, detour, min_duration=0.0):
        """Begin the move along here -> waypoints (base), ending at joints q1."""
        self.advance(t)
        here = self.nominal.camera_to_base(self._X_nom)
        P = waypoints[-1]
        # A straight line (nominal Cartesian space), else through the workspace centre: both
        # must stay reachable by the true robot all along, or the target is refused.
        ways = [np.vstack([here, waypoints])]
        if detour:
            ways.append(np.array([here, self.a_priori.home_base, P]))
        for path in ways:
            if self._path_ok(path):
                break
        else:
            raise InfeasiblePoseError(
                f"no feasible path from {np.round(here, 4).tolist()} to "
                f"{np.round(P, 6).tolist()} m (the true robot would cross a singularity); "
                "choose a target inside the workspace")
        seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
        length = float(seg.sum())
        T = 0.5 * np.pi * length / self.max_speed if self.max_speed > 0 else 0.0
        self._move = (float(t), max(T, float(min_duration)), path,
                      np.concatenate([[0.0], np.cumsum(seg)]), np.asarray(q1, float).copy())
        self.P_cmd = P

    def _path_ok(self, path, step=0.005):
        pts = []
        for a, b in zip(path[:-1], path[1:]):
            n = max(int(np.ceil(np.linalg.norm(b - a) / step)), 1)
            pts.append(a + np.linspace(0, 1, n + 1)[:, None] * (b - a))
        X = self.nominal.base_to_camera(np.concatenate(pts))
        cos = self.nominal.leg_cosines(X)
        if not np.all(cos >= MIN_LEG_COSINE):
            return False
        try:
            q = self.nominal.inverse(X)
            self.truth.direct(q, X0_cam=X)
        except InfeasiblePoseError:
            return False
        return True

    def _path_point(self, path, cum, d):
        i = int(np.clip(np.searchsorted(cum, d, side="right") - 1, 0, len(path) - 2))
        w = 0.0 if cum[i + 1] <= cum[i] else (d - cum[i]) / (cum[i + 1] - cum[i])
        return path[i] + min(max(w, 0.0), 1.0) * (path[i + 1] - path[i])

    def advance(self, t):
        """Joints at time t (cosine profile along the path's length), updating self.q."""
        if self._move is not None:
            t0, T, path, cum, q1 = self._move
            s = 1.0 if T <= 0 else min(max((t - t0) / T, 0.0), 1.0)
            self._X_true = None
            if s >= 1.0:
                self.q = q1.copy()
                self._X_nom = self.nominal.base_to_camera(path[-1])
                self._move = None
            else:
                X = self.nominal.base_to_camera(
                    self._path_point(path, cum, (0.5 - 0.5 * np.cos(np.pi * s)) * cum[-1]))
                self.q = self.nominal.inverse(X)
                self._X_nom = X
        return self.q

    @property
    def moving(self):
        return self._move is not None

    def true_position_cam(self):
        """Where the board really is (camera frame), the true direct model of the joints."""
        if self._X_true is None:
            # the nominal point of the same joints is a few mm away: Newton's best start
            self._X_true = self.truth.direct(self.q, X0_cam=self._X_nom)
        return self._X_true

    def true_position_base(self):
        return self.nominal.camera_to_base(self.true_position_cam())

    def read_encoders(self):
        return self.encoder.sample(self.q, self.rng)


class LegDrift:
    """How far each chain's true leg length L is from the seed's truth: a step (`set_step`: the
    total at once, replacing what the ramp accumulated) plus a ramp (`set_rate`: m/s from when
    it is set, a thermal-expansion-like drift), the total held within +-limit per chain (the
    ramp stops at the bound: `at_bound`)."""

    def __init__(self, limit):
        self.limit = float(limit)
        self.step, self.rate, self.ramp = np.zeros(3), np.zeros(3), np.zeros(3)
        self._t = None

    @property
    def total(self):
        return self.step + self.ramp

    @property
    def at_bound(self):
        """Chains whose ramp is held at the bound (it would go further)."""
        return (np.abs(self.total) >= self.limit) & (np.sign(self.rate) == np.sign(self.total)) \
            & (self.rate != 0)

    def _check(self, name, v):
        v = np.asarray(v, float).reshape(-1)
        if v.shape != (3,) or not np.all(np.isfinite(v)):
            raise InvalidInputError(f"{name} must be 3 finite numbers, not {v.tolist()}")
        return v

    def set_step(self, offsets):
        step = self._check("the leg change", offsets)
        if np.any(np.abs(step) > self.limit):
            raise InvalidInputError(f"the leg change must be within +-{self.limit:g} m, not "
                                    f"{step.tolist()}")
        self.step, self.ramp = step, np.zeros(3)       # the total, at once; the ramp goes on

    def set_rate(self, rate, t):
        """The ramp's rate [m/s] from time t [s] on (what accumulated so far stays)."""
        self.advance(t)
        self.rate = self._check("the drift rate", rate)

    def reset_ramp(self, t):
        """Forget what the ramp accumulated (a new truth); the rate stays."""
        self.ramp, self._t = np.zeros(3), float(t)

    def advance(self, t):
        """The total at time t [s]: the ramp grown by rate * (t - last call), bounded."""
        t = float(t)
        if self._t is not None and t > self._t:
            grown = self.step + self.ramp + self.rate * (t - self._t)
            self.ramp = np.clip(grown, -self.limit, self.limit) - self.step
        self._t = t if self._t is None or t > self._t else self._t
        return self.total
