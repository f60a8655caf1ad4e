"""The FollowJointTrajectory rules without ROS: the calibrator's goal gate (calibrator/motion.py)
in a run on simulated time (test_runs.Cell), and encoder_sim's goal judge
(sim/trajectory_goal.py, joint_trajectory_controller's rules)."""
import numpy as np
import pytest

from orthocal_ros.calibrator.actions import Status, Target
from orthocal_ros.calibrator.motion import ABORTED, CANCELED, SUCCEEDED, GoalGate
from orthocal_ros.errors import InvalidInputError
from orthocal_ros.sim import trajectory_goal as tg

from test_runs import CORNERS, Cell, live_run

ACTION = "/orthocal/joint_trajectory_controller/follow_joint_trajectory"
NAMES = ("x_axis", "y_axis", "z_axis")


@pytest.mark.parametrize("steps, reached, words", [
    ([("response", True), ("result", SUCCEEDED, 0, "Goal successfully reached!")], True, None),
    ([("response", True)], False, None),                     # accepted, no result yet
    ([], False, None),                                       # sent, no answer yet
    ([("response", False)], False, f"goal rejected by {ACTION}: (a rejection carries no "
                                   "reason, and the controller logged none)"),
    ([("response", False, "Empty trajectory received.")], False,
     f"goal rejected by {ACTION}: Empty trajectory received."),
    ([("response", True), ("result", ABORTED, -5, "Aborted due to goal_time_tolerance")],
     False, f"goal aborted by {ACTION}: GOAL_TOLERANCE_VIOLATED: Aborted due to goal_time"),
    ([("response", True), ("result", ABORTED, -4, "Aborted due to path tolerance violation")],
     False, "PATH_TOLERANCE_VIOLATED: Aborted due to path tolerance violation"),
    ([("response", True), ("result", ABORTED, 0, "Current goal preempted")],
     False, "goal aborted by"),                              # aborted with code 0: not reached
    ([("response", True), ("result", SUCCEEDED, -1, "")], False, "INVALID_GOAL: (no error_"),
    ([("response", True), ("result", CANCELED, 0, "")], False, "goal canceled by"),
    ([("unsent", "the action server is gone")], False, "goal not sent to"),
])
def test_gate_verdicts(steps, reached, words):
    gate = GoalGate(ACTION)
    gate.sent(7)
    for name, *args in steps:
        getattr(gate, name)(7, *args)
    ok, why = gate.verdict(7)
    assert ok == reached
    assert (why is None) if words is None else (words in why), why


def test_gate_without_a_goal_for_the_pose_fails_it():
    assert GoalGate(ACTION).verdict(3) == (False, f"no goal was sent to {ACTION} for this pose")


class ControllerCell(Cell):
    """A Cell whose controller answers each target's goal: `outcome(k)` gives (status, code,
    text) for target k, or None (no answer: the goal runs on)."""

    def __init__(self, run, outcome, delay_s=0.0):
        super().__init__(run)
        self.gate, self.outcome, self.delay_s = GoalGate(ACTION), outcome, delay_s
        self.gate.attach(run)
        self.waiting = []            # (answer time ns, stamp, k)

    def carry_out(self, actions):
        for a in actions:
            if isinstance(a, Target):
                self.gate.sent(a.stamp_ns)
                self.gate.response(a.stamp_ns, True)
                self.waiting.append((self.t + int(self.delay_s * 1e9), a.stamp_ns,
                                     self.n_targets))
            super().carry_out([a])
        for w in [w for w in self.waiting if w[0] <= self.t]:
            self.waiting.remove(w)
            answer = self.outcome(w[2])
            if answer is not None:
                self.gate.result(w[1], *answer)


def test_an_aborted_goal_skips_its_pose_at_once_with_the_words_and_the_run_goes_on():
    words = "Aborted due to path tolerance violation (x_axis: position error 0.001 > 0.0005)"
    cell = ControllerCell(live_run(CORNERS, move_timeout=30.0),
                          lambda k: (ABORTED, -4, words) if k == 2 else (SUCCEEDED, 0, "ok"))
    cell.start().advance()
    run = cell.run
    assert run.state == "done" and run.skipped == [2] and len(run.store) == 7
    (warn,) = [a for a in cell.actions if getattr(a, "severity", "") == "warn"]
    assert f"pose 2 skipped: goal aborted by {ACTION}: PATH_TOLERANCE_VIOLATED: {words}" \
        == warn.text
    t2, t3 = run.targets[2][0], run.targets[3][0]
    assert t3 - t2 < 0.1e9                   # at once, not after move_timeout 30 s
    # every status says the interface, and the latest goal's end with its target's stamp
    statuses = [a.values for a in cell.of(Status)]
    assert all(v["command_interface"] == "action" for v in statuses)
    after = [v for v in statuses if v.get("goal.stamp_ns") == str(t2)]
    assert after and after[0]["goal.outcome"] == f"aborted PATH_TOLERANCE_VIOLATED: {words}"
    assert statuses[-1]["goal.outcome"] == "succeeded SUCCESSFUL: ok"


def test_a_pose_waits_for_its_result():
    late = ControllerCell(live_run(CORNERS), lambda k: (SUCCEEDED, 0, "ok"), delay_s=0.5)
    late.start().advance()
    assert late.run.state == "done" and late.run.skipped == []
    gaps = np.diff([t for t, _, _ in late.run.targets])
    assert np.all(gaps >= 0.5e9)             # each pose counted only once its result came
    for (t_ns, _, _), s in zip(late.run.targets, late.run.store.samples):
        assert t_ns < s.t_settle             # from the stamps after its target, as always


def test_a_goal_never_answered_is_skipped_after_move_timeout():
    cell = ControllerCell(live_run(CORNERS, move_timeout=0.8),
                          lambda k: None if k == 1 else (SUCCEEDED, 0, "ok"))
    cell.start().advance()
    assert cell.run.state == "done" and cell.run.skipped == [1]
    assert "move_timeout 0.8 s" in cell.run.reason


def test_judge_path_then_goal_tolerance():
    j = tg.GoalJudge(NAMES, [5e-4, 0, 0], [1e-4, 1e-4, 0], 0.5, t_end=10.0)
    assert j.judge(9.0, True, [4e-4, 1.0, 1.0]) is None            # within path tolerance
    code, text = j.judge(9.0, True, [-6e-4, 0, 0])
    assert code == tg.PATH_TOLERANCE_VIOLATED and text.startswith(tg.PATH_TEXT)
    assert "x_axis: position error 0.0006 > tolerance 0.0005" in text
    assert j.judge(10.1, False, [0, 5e-5, 9.0]) == (tg.SUCCESSFUL, tg.SUCCESS_TEXT)
    assert j.judge(10.4, False, [0, 2e-4, 0]) is None              # within goal_time_tolerance
    code, text = j.judge(10.6, False, [0, 2e-4, 0])
    assert code == tg.GOAL_TOLERANCE_VIOLATED
    assert "Aborted due to goal_time_tolerance exceeding by 0.6" in text and "y_axis" in text


def test_judge_goal_time_tolerance_zero_waits_on():
    j = tg.GoalJudge(NAMES, [0, 0, 0], [1e-4] * 3, 0.0, t_end=0.0)
    assert j.judge(1e6, False, [1.0, 0, 0]) is None


@pytest.mark.parametrize("given, why", [
    ([("w_axis", 0.1)], "joint 'w_axis', which the controller does not have"),
    ([("x_axis", float("nan"))], "not finite"),
])
def test_tolerance_refusals(given, why):
    with pytest.raises(InvalidInputError, match=why):
        tg.joint_tolerances(NAMES, given)


def test_tolerances_unspecified_and_erased_are_unchecked():
    np.testing.assert_array_equal(
        tg.joint_tolerances(NAMES, [("x_axis", -1.0), ("z_axis", 2e-3)]), [0, 0, 2e-3])


@pytest.mark.parametrize("limit, q, why", [
    (0.0, [[5.0, 5.0, 5.0]], None),
    (0.1, [[0.05, -0.09, 0.0]], None),
    (0.1, [[0.0, 0.0, 0.0], [0.0, -0.2, 0.0]], "point 1: joint y_axis at -0.2 is outside"),
])
def test_limit_refusal(limit, q, why):
    got = tg.limit_refusal(NAMES, q, limit)
    assert got == why if why is None else why in got
