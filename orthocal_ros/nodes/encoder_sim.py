"""encoder_sim: the simulated robot (true geometry hidden) and its encoders; the mechanism
parameter picks which (the Orthoglide by default, a rotary or linear Delta, a file).

Subscribes `target` (PointStamped, base); publishes `joint_states` (x_axis, y_axis, z_axis, m,
with encoder noise) and `sim/true_pose` (PoseStamped, base; ground truth, same stamp) at
`rate_hz`. The motion, truth and refusal rules are in robot.RobotSim.

Subscribes `trajectory_topic` (trajectory_msgs/JointTrajectory, default
joint_trajectory_controller/joint_trajectory) and follows it as joint_trajectory_controller
does (joints.joint_trajectory_from_msg: the same refusals; robot.RobotSim.command_joints). A
`target` stamped like a received trajectory is that trajectory's Cartesian twin (the
calibrator sends both for each pose): the joint command wins, whichever arrives first.

Serves joint_trajectory_controller/follow_joint_trajectory (control_msgs/FollowJointTrajectory)
as the controller does (trajectory_server.py: accept or reject, feedback, result, cancel, goal
and path tolerances); position_limit rejects goals beyond it, tracking_error injects a servo
error that the tolerances see.

Parameters: seed (int, truth + encoder noise), perturbation (scale of the truth's error:
1.0 = 2 mm on L and MB', 1 deg on psi/theta per parameter, 1 sigma), rate_hz (100),
max_speed (m/s, 0.1), encoder_sigma (m, 1e-5), joint_names, trajectory_topic (read only),
model_file (the controller's model for Cartesian targets and paths: a calibration result YAML,
checked when set; empty: the a-priori model; the truth stays), drift_leg_m (each chain's leg
length L changed from the seed's truth by this much [m], at once when set: a drift for the
calibrator's monitor mode to detect; robot.RobotSim.drift), drift_rate_leg_m_s (each chain's
leg length changing at this rate [m/s] from when set, a thermal-expansion-like ramp; setting
drift_leg_m sets the total change at once and the ramp goes on from there; the total stays
within +-5 mm, where the ramp stops; robot.LegDrift). Changing
seed/perturbation re-draws the truth in place (keeping drift_leg_m and the ramp's rate, not
what it accumulated) and homes the robot (benchmarks run many robots on one graph).
"""

import numpy as np
from collections import deque

from geometry_msgs.msg import PointStamped, PoseStamped
from rclpy.node import Node
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from msg_bridge import joints, poses, stamps
from ..errors import BridgeError, OrthocalError
from ..noise.measurement import ENCODER_SIGMA
from ..calibrator.settings import PARAMS as CALIBRATOR_PARAMS
from ..calibrator.settings import TRAJECTORY_TOPIC, frame_name
from ..parameters import check_values, integer, real, reals, text
from ..model.geometry import MECHANISM_PARAM
from ..records.results import model_from_result

from .clock import clock_started, now_s
from .common import NAMESPACE, TOPICS, declare_for_mechanism, merged, run, validating_callback
from ..sim.robot import LegDrift, RobotSim
from .trajectory_server import TrajectoryServer

PARAMS = {
    "mechanism": MECHANISM_PARAM,
    "seed": integer(0, "seed of the true geometry and of the encoder noise", low=0),
    "perturbation": real(1.0, "scale of the true geometry's error (1.0: 2 mm, 1 deg per "
                              "parameter)", low=0),
    "rate_hz": real(100.0, "joint_states / sim/true_pose rate [Hz]", low=0, open_low=True),
    "max_speed": real(0.1, "peak Cartesian speed of a move [m/s]", low=0, open_low=True),
    "encoder_sigma": real(ENCODER_SIGMA, "encoder noise, 1 sigma [m; rad]", low=0),
    "trajectory_topic": CALIBRATOR_PARAMS["trajectory_topic"],
    "base_frame": text("base", "frame of target and sim/true_pose (a cell's prefix as in "
                               "cell1/base: bringup --namespace sets it)", frame_name,
                       read_only=True),
    "joint_names": CALIBRATOR_PARAMS["joint_names"],
    "position_limit": real(0.0, "action goals with a joint position beyond +-this are rejected "
                                "[m; rad] (0: no limit; the robot's reach still applies)",
                           low=0),
    "tracking_error": real(0.0, "the servo's steady error on every joint of an action goal "
                                "[m; rad] (0: it follows exactly), what its tolerances see",
                           low=0),
    "model_file": text("", "the controller's model: a calibration result YAML (orthocal."
                           "calibration/1) of the mechanism; empty: the a-priori model"),
    "drift_leg_m": reals([0.0, 0.0, 0.0], "change of each chain's true leg length from the "
                         "seed's truth [m] (the Orthoglide's L, a Delta's forearm Lb; chains "
                         "in order; applied when set)", 3),
    "drift_rate_leg_m_s": reals([0.0, 0.0, 0.0], "rate of change of each chain's true leg "
                                "length from when set [m/s] (a thermal-expansion-like ramp on "
                                "top of drift_leg_m; held at +-5 mm total)", 3),
}
MAX_DRIFT = 5e-3                 # m: a leg change beyond this is no drift but a different robot


class EncoderSim(Node):
    def __init__(self, **kw):
        super().__init__("encoder_sim", namespace=kw.pop("namespace", NAMESPACE), **kw)
        p, a_priori = declare_for_mechanism(self, PARAMS)
        why = self._check(p)
        if why:
            raise ValueError(why)
        self.robot = RobotSim(p["seed"], p["perturbation"], p["max_speed"], p["encoder_sigma"],
                              a_priori)
        why = self._check_model(p["model_file"])
        if why:
            raise ValueError(why)
        self._set_model(*self._checked)
        self.legs = LegDrift(MAX_DRIFT)          # drift_leg_m + the ramp: the truth's change
        self.leg_drift = np.zeros(3)             # what the truth holds of it
        self.legs.set_step(p["drift_leg_m"])
        self.legs.set_rate(p["drift_rate_leg_m_s"], now_s(self))
        self._ramp_on_first_tick = not clock_started(self)   # sim time, no /clock yet: t = 0
        self._drift()
        self._said_bound = False
        self.joint_stamps = deque(maxlen=16)     # stamps of the latest joint trajectories
        self.base_frame = p["base_frame"]
        self.pub_joints = self.create_publisher(JointState, "joint_states",
                                                TOPICS["joint_states"][1])
        self.pub_true = self.create_publisher(PoseStamped, "sim/true_pose",
                                              TOPICS["sim/true_pose"][1])
        self.create_subscription(PointStamped, "target", self._on_target, TOPICS["target"][1])
        self.create_subscription(JointTrajectory, p["trajectory_topic"], self._on_trajectory,
                                 TOPICS[TRAJECTORY_TOPIC][1])
        self.action = TrajectoryServer(self, self.robot, lambda n: self.get_parameter(n).value)
        self.timer = self.create_timer(1.0 / p["rate_hz"], self._tick)
        validating_callback(self, self._validate)
        self.add_post_set_parameters_callback(self._apply)
        self.get_logger().info(
            f"simulated {p['mechanism']}: seed {p['seed']}, perturbation x{p['perturbation']:g}, "
            f"{p['rate_hz']:g} Hz, max speed {p['max_speed']:g} m/s")

    @staticmethod
    def _check(p):
        why = check_values(PARAMS, p)
        if why is None and max(abs(v) for v in p["drift_leg_m"]) > MAX_DRIFT:
            why = f"drift_leg_m must be within +-{MAX_DRIFT:g} m, not {list(p['drift_leg_m'])}"
        return why

    def _validate(self, new):
        p = merged(self, PARAMS, new)
        why = self._check(p)
        if why is None and "model_file" in new:
            why = self._check_model(p["model_file"])
        return why

    def _check_model(self, path):
        """None, keeping (path, model) for _apply, or why model_file cannot be the controller's
        model: its file checked whole (results.checked_model), then its direct model at the
        robot's joints now (set_controller_model starts from there)."""
        try:
            model = (model_from_result(path, self.robot.a_priori,
                                       self.get_parameter("mechanism").value)
                     if path else self.robot.a_priori)
            model.direct(self.robot.q)
        except (OrthocalError, ValueError) as err:
            return f"model_file: {' '.join(str(err).split())}"
        self._checked = (path, model)
        return None

    def _apply(self, params):
        names = {p.name for p in params}
        p = merged(self, PARAMS, {})
        if names & {"seed", "perturbation", "encoder_sigma"}:
            try:
                self.robot.reseed(p["seed"], p["perturbation"], p["encoder_sigma"])
                self.leg_drift[:] = 0.0
                self.legs.reset_ramp(now_s(self))
            except OrthocalError as err:
                self.get_logger().error(f"new truth cannot stand at the current joints: {err}")
        if "drift_leg_m" in names:
            self.legs.set_step(p["drift_leg_m"])
        if "drift_rate_leg_m_s" in names:
            self.legs.set_rate(p["drift_rate_leg_m_s"], now_s(self))
            self._said_bound = False
            self.get_logger().warning(f"true leg lengths now changing at "
                                      f"{list(p['drift_rate_leg_m_s'])} m/s (drift_rate_leg_m_s)")
        if names & {"seed", "perturbation", "encoder_sigma", "drift_leg_m"}:
            self._drift(say=True)
        if "model_file" in names:
            self._set_model(*self._checked)
        if "max_speed" in names:
            self.robot.max_speed = float(p["max_speed"])
        if "rate_hz" in names:
            self.timer.cancel()
            self.destroy_timer(self.timer)
            self.timer = self.create_timer(1.0 / p["rate_hz"], self._tick)

    def _drift(self, say=False):
        """Change the truth's leg lengths so that they are legs.total [m] from the seed's; if
        the truth cannot stand at the joints with them, it stays (and so does legs.total)."""
        offsets = self.legs.total
        d = np.zeros(np.shape(self.robot.truth.params))
        names = self.robot.truth.param_names
        d[:, names.index("L" if "L" in names else "Lb")] = offsets - self.leg_drift
        if not np.any(d):
            return
        try:
            self.robot.drift(d)
        except OrthocalError as err:
            self.legs.step, self.legs.ramp = self.leg_drift - self.legs.ramp, self.legs.ramp
            self.get_logger().error(f"leg change {offsets.tolist()} not applied (the truth stays "
                                    f"{self.leg_drift.tolist()} m from the seed's): {err}",
                                    throttle_duration_sec=1.0)
            return
        self.leg_drift = offsets.copy()
        if say:
            self.get_logger().warning(f"true leg lengths now {self.leg_drift.tolist()} m from "
                                      "the seed's truth (drift_leg_m)")

    def _set_model(self, path, model):
        """The controller's model: `model` (of `path`, checked when it was set), or, if the
        robot moved since to joints where its direct model fails, the previous one stays."""
        old = self.robot.nominal
        try:
            self.robot.set_controller_model(model)
        except (OrthocalError, ValueError) as err:
            self.robot.set_controller_model(old)
            self.get_logger().error(f"controller model {path} not taken, the previous one "
                                    f"stays: {' '.join(str(err).split())}")
            return
        if path:
            self.get_logger().info(f"controller model: {path}")

    def _on_trajectory(self, msg):
        try:
            g = joints.joint_trajectory_from_msg(msg, tuple(self.get_parameter(
                "joint_names").value))
            self.robot.command_joints(g.positions, now_s(self), g.times)
        except (OrthocalError, BridgeError) as err:
            self.get_logger().error(f"joint trajectory refused, the robot stays where it is: "
                                    f"{err}")
            return
        self.joint_stamps.append(g.stamp_ns)

    def _on_target(self, msg):
        t = stamps.stamp_ns(msg)
        if t and t in self.joint_stamps:
            return                       # the Cartesian twin of a joint command already taken
        try:
            P = poses.point_stamped_from_msg(msg, frame_id=self.base_frame).point
            self.robot.command(P, now_s(self))
        except (OrthocalError, BridgeError) as err:
            self.get_logger().error(f"target refused, the robot stays where it is: {err}")
            return
        self.get_logger().debug(f"moving to {np.round(P, 4).tolist()} m")

    def _tick(self):
        now = now_s(self)
        if self._ramp_on_first_tick:         # the ramp starts at the first /clock, not at 0
            self._ramp_on_first_tick = False
            self.legs.reset_ramp(now)
        if np.any(self.legs.rate):
            self.legs.advance(now)
            self._drift()
            if np.any(self.legs.at_bound) and not self._said_bound:
                self._said_bound = True
                self.get_logger().warning(f"leg drift ramp held at {self.legs.total.tolist()} m "
                                          f"(+-{MAX_DRIFT:g} m from the seed's truth)")
        self.robot.advance(now)
        self.action.tick(now)
        t = self.get_clock().now().nanoseconds
        try:
            X = self.robot.true_position_base()
            self.pub_true.publish(poses.pose_stamped_to_msg(t, X, frame_id=self.base_frame))
        except (OrthocalError, BridgeError) as err:
            # should not happen: paths are checked beforehand
            self.get_logger().error(f"simulation: {err}", throttle_duration_sec=1.0)
        self.pub_joints.publish(joints.joint_state_to_msg(t, self.robot.read_encoders(),
                                                           self.robot.truth.chain_names))


def main(argv=None):
    return run(EncoderSim, argv)


if __name__ == "__main__":
    raise SystemExit(main())
