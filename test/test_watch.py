"""Passive drift monitoring (run_mode watch) without ROS: the still-period sampler (still.py)
and the WatchRun on the simulated cell of test_runs, where a "production program" moves the
robot with joint commands and the run publishes nothing but statuses."""
import numpy as np
import pytest

from orthocal_ros.noise import configurations
from orthocal_ros.calibrator.adaptive import workspace_space
from orthocal_ros.calibrator.monitor import WatchRun, calibration_covariance
from orthocal_ros.calibrator.settings import run_mode_refusal
from orthocal_ros.records import results
from orthocal_ros.calibrator.actions import OK, WARN, Finish, Target, WriteFile
from orthocal_ros.calibrator.planned import CalibrationRun
from orthocal_ros.samples.settings import RunSettings
from orthocal_ros.samples.streams import BOARD_WIDTH, NS, Stream
from orthocal_ros.samples.still import StillSampler, still_samples

from test_runs import Cell

SETTINGS = RunSettings(samples_per_pose=4, settle_time=0.03)
SEED = 3
THRESHOLD = 1e-3
OUTSIDE = np.array([0.11, 0.0, 0.0])       # reachable, 38 mm outside configuration 1's cube


class Program:
    """A production program on the cell: joint moves to base points with the model it was
    given, each followed by a pause; `moving` logs (t_ns, moving) at every step."""

    def __init__(self, cell, model):
        self.cell, self.model = cell, model
        self.moving = []

    def go(self, P, pause_s):
        """Move to P, then stand still for pause_s."""
        q = self.model.inverse(self.model.base_to_camera(np.asarray(P, float)))
        self.cell.robot.command_joints(q[None], self.cell.now)
        while self.cell.robot.moving and self.cell.run.active:
            self._step()
        end = self.cell.t + int(pause_s * NS)
        while self.cell.t < end and self.cell.run.active:
            self._step()
        return self

    def _step(self):
        self.cell.advance(0.01)
        self.moving.append((self.cell.t, self.cell.robot.moving))

    def moved_between(self, t0, t1):
        return any(m for t, m in self.moving if t0 <= t <= t1)


@pytest.fixture(scope="module")
def calibrated():
    """A calibration of the cell's robot: 18 spread poses, planned run."""
    from orthocal_ros.calibrator.qualification import qualification_poses
    run = CalibrationRun("c", SETTINGS, qualification_poses(1, 18), 10.0, move_timeout=2.0,
                         topic_timeout=0.5, bag="bags/c", result_path="results/c.yaml")
    cell = Cell(run, seed=SEED).start().advance(limit_s=60)
    assert run.state == "done", run.reason
    (w,) = cell.of(WriteFile)
    cfg, _ = configurations.context(1, (0, 1, 2))
    model = cfg.model.with_params(results.parameters_array(w.content))
    return model, calibration_covariance(w.content, model)


def watch(calibrated, window=10, limit=0, **kw):
    model, C = calibrated
    opts = dict(move_timeout=2.0, topic_timeout=0.5, bag="bags/w", result_path="results/w.yaml")
    opts.update(kw)
    return WatchRun("w", SETTINGS, 10.0, model, "cal.yaml", C, window, 1e-4,
                                THRESHOLD, limit, **opts)


def cycle(n, seed=7):
    cand, _ = workspace_space(1)
    return cand[np.random.default_rng(seed).choice(len(cand), n, replace=False)]


def test_one_sample_per_still_period_none_while_moving_and_the_same_offline(calibrated):
    model, _ = calibrated
    run = watch(calibrated)
    cell = Cell(run, seed=SEED).start()
    prog = Program(cell, model)
    P = cycle(6)
    prog.cell.advance(0.3)                     # still at home: the first sample
    prog.go(P[0], 0.4)                         # settles, one sample, then stays still long
    prog.go(P[0], 0.6)                         # commanded where it stands: no move, no sample
    prog.go(P[1], 0.4)
    prog.go(P[1] + [0.0002, 0.0, 0.0], 0.4)    # a move below the threshold: no new sample
    prog.go(P[2], 0.06)                        # leaves before its board window is complete
    for k in (3, 4, 5, 0):
        prog.go(P[k], 0.2)
    assert not cell.of(Target) and run.state == "watching"
    s = run.store.samples
    # home (still at the start), P0, P1, then P3, P4, P5, P0 again: one each
    assert len(s) == 7, [model.camera_to_base(x.X_cam) for x in s]
    assert run.sampler.moved_in_window >= 1
    base = model.camera_to_base(np.array([x.X_cam for x in s]))
    home = model.camera_to_base(model.direct(np.zeros(3)))     # q = 0
    expect = np.vstack([home, P[[0, 1, 3, 4, 5, 0]]])
    assert np.max(np.linalg.norm(base - expect, axis=1)) < 5e-3   # where the program stopped
    for x in s:                                # the robot stood still from anchor to window end
        assert not prog.moved_between(x.t_target + 10_000_000, x.t_last)
        assert x.t_settle - x.t_target >= SETTINGS.settle_time * NS and x.n == 4
    # what `orthocal identify --bag` does with the recorded streams
    joints, boards = cell.streams()
    again = still_samples(joints, boards, SETTINGS, THRESHOLD)
    assert [a.as_dict() for a in again] == run.store.as_list()
    st = run.status().values
    assert st["monitor.watching"] is True and st["watch.moved_in_window"] >= 1
    assert st["samples_collected"] == 7 and st["kind"] == "monitor"


def test_the_sampler_decides_only_what_later_messages_cannot_change(calibrated):
    """Fed in random chunks with the camera lagging the encoders, the sampler gives the
    samples of one pass over the whole recording, bit for bit."""
    model, _ = calibrated
    cell = Cell(watch(calibrated), seed=SEED).start()
    prog = Program(cell, model)
    for k, P in enumerate(cycle(8, seed=2)):
        prog.go(P, 0.2 if k % 3 else 0.06)
    whole = still_samples(*cell.streams(), SETTINGS, THRESHOLD)
    assert len(whole) >= 5
    rng = np.random.default_rng(0)
    sampler, joints, boards = StillSampler(SETTINGS, THRESHOLD), Stream(3), Stream(BOARD_WIDTH)
    J, B = cell.joints_log, cell.boards_log
    got, bi = [], 0
    while len(joints) < len(J):
        for t, v in J[len(joints):len(joints) + int(rng.integers(0, 15))]:
            joints.append(t, v)
        newest = (joints.last_stamp() or 0) - int(rng.integers(0, 400_000_000))  # camera lags
        while bi < len(B) and B[bi][0] <= newest:
            boards.append(*B[bi])
            bi += 1
        got += sampler.update(joints, boards)
    for t, v in J[len(joints):]:
        joints.append(t, v)
    for t, v in B[bi:]:
        boards.append(t, v)
    got += sampler.update(joints, boards)
    assert [a.as_dict() for a in got] == [a.as_dict() for a in whole]


def test_watch_detects_a_drift_skips_outside_poses_and_publishes_nothing(calibrated):
    model, _ = calibrated
    run = watch(calibrated)
    cell = Cell(run, seed=SEED).start()
    prog = Program(cell, model)
    poses = list(cycle(11)) + [OUTSIDE]
    k = 0
    while len(run.monitor.history) < 2:
        prog.go(poses[k % len(poses)], 0.2)
        k += 1
    assert not run.monitor.drifting
    d = np.zeros((3, 6))
    d[1, 0] = 0.4e-3
    cell.robot.drift(d)
    at = run.monitored
    cyc = model.base_to_camera(np.array(poses[:-1]))
    predicted = run.predicted_delay(d, 0.99, cycle_cam=cyc) + (-at) % run.monitor.window
    assert predicted <= 30
    while run.first_alarm is None and run.monitored - at <= predicted + 10:
        prog.go(poses[k % len(poses)], 0.2)
        k += 1
    assert run.first_alarm is not None and run.first_alarm - at <= predicted
    st = run.status()
    assert st.level == WARN and st.values["monitor.suspects"].split(",")[0].startswith("y_axis")
    assert "recalibrate" in st.values["monitor.recommendation"]
    n_out = st.values["watch.unmonitored_outside_workspace"]
    assert n_out >= 1 and "outside the workspace" in st.text
    assert run.monitored + n_out == len(run.store)
    cell.carry_out(run.cancel())
    assert not cell.of(Target)
    (w,) = cell.of(WriteFile)
    rep = w.content
    assert rep["drifting"] and len(rep["samples"]) == len(run.store)
    assert rep["watch"]["unmonitored"]["outside_workspace"] == [
        int(i) for i in st.values["watch.unmonitored"].split(",")]


def test_watch_without_drift_ends_at_its_sample_limit_with_no_alarm(calibrated):
    model, _ = calibrated
    run = watch(calibrated, limit=30)
    cell = Cell(run, seed=SEED).start()
    prog = Program(cell, model)
    poses = cycle(11)
    k = 0
    while run.active and k < 200:
        prog.go(poses[k % len(poses)], 0.2)
        k += 1
    assert run.state == "done" and len(run.store) == 30 and len(run.monitor.history) == 3
    fin = cell.of(Finish)[0].status
    assert fin.level == OK and not run.monitor.drifting and not run.identifies
    joints, boards = cell.streams()
    assert len(still_samples(joints, boards, SETTINGS, THRESHOLD)) >= 30


def test_watch_refusals():
    p = {"run_mode": "watch", "follow_targets": False, "chains": [0, 1, 2]}
    assert "model_file" in run_mode_refusal(p, "")
    assert run_mode_refusal(p, "r.yaml") is None
    with pytest.raises(Exception, match="move_threshold"):
        StillSampler(SETTINGS, 0.0)


def test_leg_drift_ramp_grows_from_when_set_and_stops_at_the_bound():
    from orthocal_ros.sim.robot import LegDrift
    legs = LegDrift(5e-3)
    legs.set_step([0.0, 1e-3, 0.0])
    legs.set_rate([0.0, 1e-3, -2e-3], 10.0)
    np.testing.assert_allclose(legs.advance(10.0), [0.0, 1e-3, 0.0])
    np.testing.assert_allclose(legs.advance(11.5), [0.0, 2.5e-3, -3e-3], atol=1e-15)
    np.testing.assert_allclose(legs.advance(13.0), [0.0, 4e-3, -5e-3], atol=1e-15)
    assert legs.at_bound.tolist() == [False, False, True]
    np.testing.assert_allclose(legs.advance(20.0), [0.0, 5e-3, -5e-3], atol=1e-15)
    legs.set_rate([0.0, -1e-3, 0.0], 20.0)             # back from the bound at once
    np.testing.assert_allclose(legs.advance(21.0), [0.0, 4e-3, -5e-3], atol=1e-15)
    assert not legs.at_bound.any()
    legs.set_step([0.0, 0.0, 0.0])                     # the total, at once; the ramp goes on
    np.testing.assert_allclose(legs.advance(22.0), [0.0, -1e-3, 0.0], atol=1e-15)
    with pytest.raises(Exception, match="within"):
        legs.set_step([0.0, 6e-3, 0.0])
    with pytest.raises(Exception, match="finite"):
        legs.set_rate([0.0, float("nan"), 0.0], 23.0)


def test_samples_the_model_cannot_judge_are_counted_by_reason(calibrated):
    model, _ = calibrated
    run = watch(calibrated)
    cand, _ = workspace_space(1)
    inside = model.base_to_camera(cand[0])
    assert run._unmonitorable(inside) is None
    assert run._unmonitorable(model.base_to_camera(OUTSIDE)) == "outside_workspace"
    p = np.array(model.params)
    p[:, 0] *= 0.3                         # legs too short to reach the workspace
    run.model = model.with_params(p)
    assert run._unmonitorable(inside) == "no_inverse"


@pytest.mark.parametrize("topic,reason", [("joint_states", "stamp_backwards"),
                                          ("joint_states", "stamp_jump"),
                                          ("board_pose", "stamp_backwards"),
                                          ("board_pose", "stamp_jump")])
def test_a_clock_jump_ends_the_pending_still_window_live_and_offline(calibrated, topic, reason):
    """Issue 22: a writer's clock jump ended a planned run's sample in progress but not a watch
    session's pending window; now it cuts it (the still period anchors anew after the jump),
    the cut is on the status, and the offline rule given the cuts gives the live samples."""
    from orthocal_ros.calibrator.intake import Refusal
    model, _ = calibrated
    run = watch(calibrated)
    cell = Cell(run, seed=SEED).start()
    prog = Program(cell, model)
    P = cycle(3)
    prog.go(P[0], 0.3)                          # a first sample, then a move
    prog.go(P[1], 0.05)                         # settled, its board window pending
    assert run.sampler.pending and len(run.store) == 1
    t_jump = run.joints.last_stamp()
    acts = run.refuse(topic, Refusal(reason, "the writer's clock jumped"))
    assert any("pending sample window dropped" in getattr(a, "text", "") for a in acts), acts
    assert run.refuse(topic, Refusal(reason, "still jumped")) is not None   # one cut a jump
    assert run.sampler.cuts == [t_jump]
    prog.go(P[1], 0.4)                          # still standing: a new period, a new sample
    prog.go(P[2], 0.3)
    s = run.store.samples
    assert len(s) == 3 and s[1].t_target > t_jump, [x.t_target for x in s]
    st = run.status().values
    assert st["watch.clock_cuts"] == str(t_jump) and st["watch.cut_in_window"] == 1
    joints, boards = cell.streams()
    again = still_samples(joints, boards, SETTINGS, THRESHOLD,
                          [int(c) for c in st["watch.clock_cuts"].split(",")])
    assert [a.as_dict() for a in again] == run.store.as_list()
    uncut = still_samples(joints, boards, SETTINGS, THRESHOLD)
    assert uncut[1].t_target < t_jump           # without the cut: the window across the jump
