"""Which stream message a run may use: every joint_states / board_pose message decoded once and
either taken or refused with a reason key (refusals.py counts them as
`refused.<topic>.<reason>`). A refused message is neither recorded nor fed, so the bag holds
exactly the messages the samples were made of and `orthocal identify --bag` re-derives them.

Value checks (per message): positions finite; a board pose's quaternion finite, non-zero and
unit (within QUATERNION_TOLERANCE: its position is measured in a frame the pose defines); its
covariance finite, symmetric, positive semi-definite (a variance < 0 is no variance);
joint_states' names one per position, none repeated, every joint the calibrator needs
(permuted names are fine: positions are taken by name). Stamp checks (per writer, StampGuard):
not 0, not more than FUTURE_NS ahead of reception, never before the writer's last taken stamp,
and not jumping forward: its offset to the reception time (stamp - received) no more than
JUMP_NS above the largest offset of the writer's taken messages (the least delayed one: a
message received late, a backlog taken at once or a replay run fast never raise it by a
jump; a clock set forward does).
"""
from dataclasses import dataclass

import numpy as np

from msg_bridge.errors import BridgeError
from msg_bridge.joints import joint_state_from_msg
from msg_bridge.poses import pose_with_covariance_from_msg, position_covariance
from ..errors import OrthocalError
from .settings import frame_refusal

QUATERNION_TOLERANCE = 1e-3      # | |q| - 1 |: float32 round-off is ~1e-7
COVARIANCE_TOLERANCE = 1e-12     # m^2: how negative an eigenvalue may round to
FUTURE_NS = 60_000_000_000       # a stamp this far ahead of its reception is another clock
JUMP_NS = 1_000_000_000          # stamps advancing this much more than reception: a jump
ADOPT_NS = 1_000_000_000         # a jumped-forward clock consistent for this long is adopted
CLOCK_REASONS = ("stamp_backwards", "stamp_jump")   # these end the sample in progress


@dataclass(frozen=True)
class Refusal:
    """Why a message was refused: its counter's reason key and a one-line text."""
    reason: str
    text: str


def _board(msg):
    pose = msg.pose.pose
    p = np.array([pose.position.x, pose.position.y, pose.position.z], float)
    if not np.all(np.isfinite(p)):
        return Refusal("position_nonfinite", f"board position {p.tolist()} is not finite")
    o = pose.orientation
    q = np.array([o.x, o.y, o.z, o.w], float)
    if not np.all(np.isfinite(q)):
        return Refusal("quaternion_nonfinite", f"orientation {q.tolist()} is not finite")
    norm = float(np.linalg.norm(q))
    if norm < 1e-9:
        return Refusal("quaternion_zero", "orientation is the zero quaternion")
    if abs(norm - 1.0) > QUATERNION_TOLERANCE:
        return Refusal("quaternion_not_unit", f"orientation has norm {norm:.6g}, not 1")
    c = np.asarray(msg.pose.covariance, float)
    if c.shape != (36,) or not np.all(np.isfinite(c)):
        return Refusal("covariance_nonfinite", "covariance is not 36 finite values")
    c = c.reshape(6, 6)
    if not np.allclose(c, c.T, rtol=1e-9, atol=1e-15):
        return Refusal("covariance_asymmetric", "covariance is not symmetric")
    low = float(np.linalg.eigvalsh(c[:3, :3]).min())
    if low < -COVARIANCE_TOLERANCE:
        return Refusal("covariance_negative", f"position covariance has eigenvalue {low:.3g} "
                                              "m^2 < 0")
    return None


def _joints(msg, names):
    have = [str(n) for n in msg.name]
    pos = np.asarray(msg.position, float).reshape(-1)
    if len(have) != pos.size:
        return Refusal("names_length", f"{len(have)} names but {pos.size} positions")
    if len(set(have)) != len(have):
        return Refusal("names_duplicate", f"a joint name repeats in {have}")
    missing = [n for n in names if n not in have]
    if missing:
        return Refusal("names_missing", f"lacks joint(s) {missing} (has {have}); check the "
                                        "encoder's joint names")
    if not np.all(np.isfinite(pos[[have.index(n) for n in names]])):
        return Refusal("position_nonfinite", f"positions {pos.tolist()} are not finite")
    return None


def decode(name, msg, joint_names):
    """(stamp_ns, value, Refusal or None) of a joint_states / board_pose message: joints (3,)
    in `joint_names` order, or (position (3,), its (3, 3) covariance block)."""
    why = _board(msg) if name == "board_pose" else _joints(msg, tuple(joint_names))
    if why is not None:
        return None, None, why
    try:
        if name == "board_pose":
            s = pose_with_covariance_from_msg(msg, frame_id=None)
            return s.stamp_ns, (s.position, position_covariance(s.covariance)), None
        s = joint_state_from_msg(msg, tuple(joint_names))
        return s.stamp_ns, s.positions, None
    except (OrthocalError, BridgeError) as err:     # what the checks above do not name
        return None, None, Refusal("malformed", str(err))


class StampGuard:
    """Per writer (a stream topic: rclpy does not give the publisher's id) the last taken
    stamp and its reception time; `check` refuses a stamp that cannot follow it."""

    def __init__(self):
        self.last = {}         # topic -> (last taken stamp, largest stamp - received) [ns]
        self.ahead = {}        # topic -> (first, latest) (stamp, received) of a jumped clock

    def check(self, topic, stamp, received_ns):
        """None (taken: the writer's reference moves to it) or the Refusal."""
        stamp, rx = int(stamp), int(received_ns)
        if stamp <= 0:
            return Refusal("stamp_zero", f"header stamp is {stamp} ns (not set by the driver?)")
        if stamp > rx + FUTURE_NS:
            return Refusal("stamp_future", f"header stamp is {(stamp - rx) / 1e9:.1f} s ahead "
                                           "of its reception")
        last = self.last.get(topic)
        if last is not None and stamp < last[0]:
            return Refusal("stamp_backwards", f"stamp {(last[0] - stamp) / 1e9:.3f} s before "
                                              "the writer's previous one (its clock jumped back)")
        if last is not None and (stamp - rx) - last[1] > JUMP_NS:
            return self._jumped(topic, stamp, rx, last)
        self.last[topic] = (stamp, stamp - rx if last is None else max(last[1], stamp - rx))
        self.ahead.pop(topic, None)
        return None

    def _jumped(self, topic, stamp, rx, last):
        """A forward jump: refused, unless the jumped clock has run consistently for ADOPT_NS
        (then it is the writer's clock from now on)."""
        first, prev = self.ahead.get(topic, ((stamp, rx), (stamp, rx)))
        if abs((stamp - prev[0]) - (rx - prev[1])) > JUMP_NS or stamp < prev[0]:
            first = (stamp, rx)                          # not the same jumped clock: restart
        if rx - first[1] >= ADOPT_NS:
            self.last[topic] = (stamp, stamp - rx)
            self.ahead.pop(topic, None)
            return None
        self.ahead[topic] = (first, (stamp, rx))
        ahead = (stamp - rx) - last[1]
        return Refusal("stamp_jump", f"stamp {ahead / 1e9:.3f} s further ahead of its reception "
                                     "than the writer's ever were (its clock jumped forward)")


def refusal(m, p, run=None):
    """Why the stream message m (readings.Message) is refused, or None: its decoding's
    Refusal, a board pose in another frame than camera_frame (p), or, for the active `run`,
    its writer's stamps (the run's refusals.stamps guard)."""
    if m.error is not None:
        return m.error if isinstance(m.error, Refusal) else Refusal("malformed", str(m.error))
    why = m.name == "board_pose" and frame_refusal(m.name, m.frame_id, "camera_frame", p)
    if why:
        return Refusal("frame", why)
    return None if run is None else run.refusals.stamps.check(m.name, m.stamp, m.t_ns)
