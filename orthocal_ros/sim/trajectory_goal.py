"""A FollowJointTrajectory goal judged as joint_trajectory_controller judges it, without ROS.

From ros2_controllers' joint_trajectory_controller (branch jazzy, commit ed360c9,
src/joint_trajectory_controller.cpp, update() and goal_received_callback()): a goal whose
trajectory validate_trajectory_msg refuses is REJECTED (no result, no words: the reason is
only logged); while moving, a joint outside its path (state) tolerance aborts the goal with
PATH_TOLERANCE_VIOLATED, "Aborted due to path tolerance violation", and the joints hold; past
the last point, every joint within its goal tolerance succeeds, "Goal successfully reached!";
one outside it once goal_time_tolerance has passed aborts with GOAL_TOLERANCE_VIOLATED,
"Aborted due to goal_time_tolerance exceeding by <t> seconds" (goal_time_tolerance 0: it waits
on). A tolerance 0 is unspecified (the server's default, here none), -1 erased
(control_msgs/JointTolerance). The simulated servo follows exactly; its only tracking error is
the one encoder_sim's tracking_error injects, so the path error is that error while moving.
"""
import numpy as np

from ..errors import InvalidInputError

SUCCESSFUL, INVALID_GOAL, INVALID_JOINTS = 0, -1, -2          # FollowJointTrajectory.Result
PATH_TOLERANCE_VIOLATED, GOAL_TOLERANCE_VIOLATED = -4, -5
SUCCESS_TEXT = "Goal successfully reached!"                   # the controller's own words
PATH_TEXT = "Aborted due to path tolerance violation"


def joint_tolerances(names, given):
    """Per-joint position tolerance (0: unchecked) from (name, position) pairs of a goal's
    JointTolerance list; a name not among the controller's joints is refused."""
    tol = np.zeros(len(names))
    for name, position in given:
        if name not in names:
            raise InvalidInputError(f"tolerance for joint '{name}', which the controller does "
                                    f"not have (joints {list(names)})")
        if not np.isfinite(position):
            raise InvalidInputError(f"tolerance for joint '{name}' is not finite: {position}")
        tol[list(names).index(name)] = max(float(position), 0.0)   # -1 erased: unchecked
    return tol


def limit_refusal(names, positions, limit):
    """Why a trajectory leaves the joints' range |q| <= limit (limit 0: no range), or None."""
    if limit <= 0:
        return None
    q = np.asarray(positions, float).reshape(-1, len(names))
    bad = np.argwhere(np.abs(q) > limit)
    if not len(bad):
        return None
    k, j = bad[0]
    return (f"point {k}: joint {names[j]} at {q[k, j]:.9g} is outside its limit "
            f"+-{limit:.9g}")


def _violations(names, error, tol):
    """'joint: error e > tolerance t' for each checked joint outside its tolerance."""
    return [f"{n}: position error {abs(e):.3g} > tolerance {t:.3g}"
            for n, e, t in zip(names, error, tol) if t > 0 and abs(e) > t]


class GoalJudge:
    """One accepted goal: `judge(now, moving, error)` returns None while it runs, else the
    (error_code, error_string) it ends with."""

    def __init__(self, names, path_tol, goal_tol, goal_time_tol, t_end):
        self.names = list(names)
        self.path_tol, self.goal_tol = np.asarray(path_tol, float), np.asarray(goal_tol, float)
        self.goal_time_tol, self.t_end = float(goal_time_tol), float(t_end)

    def judge(self, now, moving, error):
        """`error`: desired minus actual joints now; `moving`: before the last point."""
        error = np.asarray(error, float)
        if moving:
            bad = _violations(self.names, error, self.path_tol)
            return (PATH_TOLERANCE_VIOLATED, f"{PATH_TEXT} ({'; '.join(bad)})") if bad else None
        bad = _violations(self.names, error, self.goal_tol)
        if not bad:
            return SUCCESSFUL, SUCCESS_TEXT
        late = now - self.t_end
        if self.goal_time_tol != 0 and late > self.goal_time_tol:
            return (GOAL_TOLERANCE_VIOLATED, f"Aborted due to goal_time_tolerance exceeding by "
                                             f"{late:.6f} seconds ({'; '.join(bad)})")
        return None
