"""Refusals without ROS: the stamp guard's rules, the re-derivation check, bounded streams
(the same classes through the real nodes: test_refusals_ros.py)."""
import sys
from pathlib import Path

import numpy as np
import pytest

from orthocal_ros.calibrator.intake import ADOPT_NS, JUMP_NS, StampGuard
from orthocal_ros.calibrator.rederive import prove_sample, rederive_refusal
from orthocal_ros.samples.streams import Stream

sys.path.insert(0, str(Path(__file__).resolve().parent))

from test_runs import CORNERS, Cell, live_run  # noqa: E402
from test_watch import calibrated  # noqa: E402,F401  (the fixture)

S = 10**9


def _feed(guard, stamps, dt=10**7, t0=100 * S):
    """Messages received dt apart, stamped `stamps` (ns): the reason of each (None: taken)."""
    out = []
    for i, st in enumerate(stamps):
        r = guard.check("joint_states", st, t0 + i * dt)
        out.append(None if r is None else r.reason)
    return out


def test_an_honest_clock_is_taken_even_when_received_late_or_replayed_fast():
    g = StampGuard()
    base = 100 * S
    assert _feed(g, [base + i * 10**7 for i in range(50)]) == [None] * 50
    g = StampGuard()                           # a 2x replay, and a backlog received at once
    assert _feed(g, [base + i * 2 * 10**7 for i in range(50)]) == [None] * 50
    g = StampGuard()
    assert _feed(g, [base + i * 10**7 for i in range(50)], dt=0) == [None] * 50


def test_a_message_received_late_is_no_reason_to_refuse_the_next():
    """Found by bench_memory at load 17: a reliable repair delivers one message 2 s late, the
    next on time; the step between them is no clock jump."""
    g = StampGuard()
    base, dt = 100 * S, 10**7
    rx = [base + i * dt for i in range(10)] + [base + 10 * dt + 2 * S, base + 11 * dt]
    stamps = [base + i * dt for i in range(12)]
    assert [None if g.check("j", t, r) is None else "refused"
            for t, r in zip(stamps, rx)] == [None] * 12


@pytest.mark.parametrize("stamp,reason", [(0, "stamp_zero"), (-5, "stamp_zero"),
                                          (100 * S + 3600 * S, "stamp_future")])
def test_stamps_of_zero_or_far_ahead_are_refused_and_change_nothing(stamp, reason):
    g = StampGuard()
    base = 100 * S
    got = _feed(g, [base, stamp, base + 2 * 10**7])
    assert got == [None, reason, None]


def test_a_clock_that_jumps_back_is_refused_until_it_passes_its_last_stamp():
    g = StampGuard()
    base = 100 * S
    stamps = [base + i * 10**7 for i in range(10)]
    back = [s - 10 * S + 10 * 10**7 for s in stamps]               # 10 s back
    again = [base + 20 * 10**7 + i * 10**7 for i in range(5)]      # consistent once more
    assert _feed(g, stamps + back + again) == [None] * 10 + ["stamp_backwards"] * 10 + [None] * 5


def test_a_forward_glitch_is_refused_and_a_lasting_jump_is_adopted():
    g = StampGuard()
    base, dt = 100 * S, 10**7
    before = [base + i * dt for i in range(10)]
    glitch = [base + (10 + i) * dt + 10 * S for i in range(5)]
    after = [base + (15 + i) * dt for i in range(5)]
    assert _feed(g, before + glitch + after, dt) == [None] * 10 + ["stamp_jump"] * 5 + [None] * 5
    g = StampGuard()
    n = int(ADOPT_NS // dt) + 3
    jumped = [base + (10 + i) * dt + 10 * S for i in range(n)]
    got = _feed(g, before + jumped, dt)
    assert got[10] == "stamp_jump" and got[-1] is None and JUMP_NS < 10 * S
    assert got.count("stamp_jump") == int(ADOPT_NS // dt)


def test_a_sample_the_offline_rule_would_not_give_fails_the_run():
    cell = Cell(live_run(CORNERS)).start().advance()
    run = cell.run
    assert run.state == "done" and rederive_refusal(run) is None and not run.unproven
    s = run.store.samples[-1]
    t_ns, k, P = run.targets[-1]
    fake = type(s)(**{**s.__dict__, "X_cam": s.X_cam + 1e-6})
    run.q_cmd = np.asarray(run.q_cmd_of(P), float)
    prove_sample(run, fake, t_ns, P)
    why = rederive_refusal(run)
    assert why.startswith(f"the bag cannot re-derive this result: pose {k}'s sample: X_cam"), why


def test_a_pose_left_undecided_fails_the_check():
    cell = Cell(live_run(CORNERS)).start().advance()
    run = cell.run
    run.targets.insert(2, (run.targets[2][0] - 1, 99, CORNERS[0]))
    assert "pose 99 was left undecided" in rederive_refusal(run)


def test_a_run_keeps_one_pose_of_readings_not_the_whole_run():
    """Memory bounded by count: after every pose, only the readings since its target remain
    (the cell's 8 poses of 100 Hz joints, a board every 3rd reading)."""
    cell = Cell(live_run(CORNERS)).start().advance()
    run = cell.run
    assert run.state == "done"
    total = len(cell.joints_log)
    assert run.joints.dropped > 0 and len(run.joints) + run.joints.dropped == total
    last_target = run.targets[-1][0]
    assert run.joints.t[0] >= last_target and len(run.joints) < total / 4
    assert len(run.boards) + run.boards.dropped == len(cell.boards_log)


def test_drop_before_keeps_order_and_gives_memory_back():
    st = Stream(3)
    for i in range(10_000):
        st.append(i, [i, 0, 0])
    assert st.drop_before(9_990) == 9_990
    assert len(st) == 10 and st.t.tolist() == list(range(9_990, 10_000))
    assert st.v[:, 0].tolist() == list(range(9_990, 10_000)) and len(st._tb) < 100
    st.append(10_000, [1, 2, 3])
    assert st.t[-1] == 10_000 and st.drop_before(0) == 0


def test_a_watch_session_keeps_a_bounded_count_of_readings(calibrated):  # noqa: F811
    """A long still period (the anchor kept by value) and moves: the streams hold the
    pending window's readings at most, and the samples equal the offline rule's on all."""
    from orthocal_ros.samples.still import still_samples
    from test_watch import SEED, SETTINGS, THRESHOLD, Program, cycle, watch
    model, _ = calibrated
    run = watch(calibrated)
    cell = Cell(run, seed=SEED).start()
    prog = Program(cell, model)
    sizes = []
    for k, P in enumerate(cycle(6)):
        prog.go(P, 2.0 if k == 2 else 0.3)
        sizes.append(len(run.joints))
    assert len(run.store) >= 5
    assert max(sizes) < 50 and len(cell.joints_log) > 400, (sizes, len(cell.joints_log))
    joints, boards = cell.streams()
    assert [a.as_dict() for a in still_samples(joints, boards, SETTINGS, THRESHOLD)
            ] == run.store.as_list()
