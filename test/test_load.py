"""No silent loss at kHz rates: sequence-gap counting (loss.py), what a run does with a loss,
and a real recording calibrator fed 2 kHz joint_states + 200 Hz board_pose (the 60 s figure:
scripts/bench_calibrator_load.py, docs/benchmarks.md "Speed")."""
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

from orthocal_ros.calibrator.loss import Gap, LossLedger, loss_touches, lost_text
from orthocal_ros.calibrator.actions import ERROR, OK, WARN, Finish, Status
from orthocal_ros.samples.streams import Stream
from orthocal_ros.calibrator.sources import SourceTracker

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))

from test_runs import CORNERS, Cell, live_run  # noqa: E402


# ------------------------------------------------------------------------ sequence numbers
def _feed(tracker, seqs, publishers=1):
    """Messages 1 ms apart (within the tracker's window): the lost count before each."""
    t0 = max((c.last_rx for c in tracker.chains), default=0.0)
    return [tracker.add(s, t0 + 0.001 * (i + 1), publishers) for i, s in enumerate(seqs)]


def test_a_gap_in_the_sequence_numbers_is_counted():
    g = SourceTracker()
    assert _feed(g, [41, 42, 43, 47, 48, 50]) == [0, 0, 0, 3, 0, 1]   # joined at 41: not lost
    assert g.lost == 4 and g.supported


def test_a_restarted_publisher_is_not_a_loss():
    g = SourceTracker()
    assert _feed(g, [5, 6, 7, 1, 2, 4]) == [0, 0, 0, 0, 0, 1]
    assert g.lost == 1


def test_an_rmw_without_sequence_numbers_says_so():
    g = SourceTracker()
    assert _feed(g, [None, 2**64 - 1, 0]) == [0, 0, 0]
    assert not g.supported and g.lost == 0


def test_two_publishers_are_told_apart_by_continuity():
    g = SourceTracker()
    a, b = list(range(900, 1000)), list(range(1, 100))
    seqs = [s for pair in zip(a, b) for s in pair]                   # interleaved, no loss
    assert sum(_feed(g, seqs, publishers=2)) == 0
    g = SourceTracker()
    b_lossy = [s for s in b if not 40 <= s < 45]                      # b loses 5
    seqs = [s for pair in zip(a, b_lossy) for s in pair] + a[len(b_lossy):]
    assert sum(_feed(g, seqs, publishers=2)) == 5 and g.lost == 5
    g = SourceTracker()                                                # a late second joiner
    assert sum(_feed(g, [10, 11, 12], 1) + _feed(g, [5000, 13, 5001, 14], 2)) == 0


def test_loss_windows_and_text():
    gap = Gap("joint_states", 3, 100, 200)           # lost messages stamped in (100, 200)
    assert loss_touches(gap, 150, 300) and loss_touches(gap, 0, 101)
    assert not loss_touches(gap, 200, 300) and not loss_touches(gap, 0, 100)
    assert loss_touches(Gap("board_pose", 1, None, 50), 0, 10)      # no stamp before: open
    assert lost_text({"joint_states": 3, "board_pose": 0}) == "3 joint_states messages lost"
    led = LossLedger(("joint_states", "board_pose"), every_s=1.0)
    assert not led and led.values() == {"messages_lost.joint_states": 0,
                                        "messages_lost.board_pose": 0}
    assert led.add(gap, 0.0) and not led.add(gap, 0.5) and led.add(gap, 1.5)
    assert led and led.counts["joint_states"] == 9
    assert led.in_spans({"a": (150, 160), "b": (300, 400)}) == {"a": 9}


def test_stream_appends_in_and_out_of_order():
    s = Stream(3)
    for k in range(200):                         # grows past its first buffer
        s.append(10 * k, [k, 0, 0])
    s.append(15, [99, 0, 0])                     # out of order: sorted in, stable
    s.append(15, [98, 0, 0])
    assert len(s) == 202 and s.last_stamp() == 1990
    assert np.all(np.diff(s.t) >= 0) and s.v[1:5, 0].tolist() == [1, 99, 98, 2]


# --------------------------------------------------------------------- a run that lost some
def _lose(cell, gap):
    cell.carry_out(cell.run.messages_lost(gap, cell.now))


def test_a_loss_outside_every_sample_window_ends_done_at_warn_with_the_count():
    cell = Cell(live_run(CORNERS)).start()
    cell.advance(0.05)
    t = cell.t
    _lose(cell, Gap("joint_states", 7, t - 30_000_000, t - 20_000_000))   # before any window
    st = cell.of(Status)[-1]
    assert st.level == WARN and st.values["messages_lost.joint_states"] == 7
    assert "7 joint_states messages lost" in st.text
    cell.advance()
    fin = cell.of(Finish)[0].status
    assert fin.values["state"] == "done" and fin.level == WARN
    assert fin.values["messages_lost.joint_states"] == 7 and "7 joint_states" in fin.text


def test_a_loss_inside_a_sample_window_fails_the_run_and_names_the_sample():
    cell = Cell(live_run(CORNERS)).start()
    cell.advance(until=lambda c: len(c.run.store) == 3)
    s = cell.run.store.samples[1]
    _lose(cell, Gap("board_pose", 2, s.t_first, s.t_last))
    cell.advance()
    fin = cell.of(Finish)[0].status
    assert fin.values["state"] == "error" and fin.level == ERROR
    assert "samples 1 " in fin.values["reason"] and "2 board_pose messages lost" in fin.text
    assert fin.values["messages_lost.board_pose"] == 2


def test_a_run_without_loss_stays_ok_and_says_zero():
    cell = Cell(live_run(CORNERS)).start().advance()
    fin = cell.of(Finish)[0].status
    assert fin.level == OK and fin.values["messages_lost.joint_states"] == 0
    assert fin.values["messages_lost.board_pose"] == 0


# ------------------------------------------------------------- a real recording calibrator
@pytest.mark.ros
@pytest.mark.fault
def test_2khz_into_a_recording_calibrator_loses_nothing(fault):
    """5 s of 2 kHz + 200 Hz: the bag holds every message sent, the status counts 0 lost.
    Any loss must be the reported one; a loss on a machine other jobs saturate (the suite
    shares 2 cores; at a load average of 10-13 about one 5 s run in two lost some) gets up to
    two more tries, one of which must be clean."""
    import bench_calibrator_load as bench
    tries = []
    for _ in range(3):
        with tempfile.TemporaryDirectory() as d:
            r = bench.run(seconds=5.0, log=str(Path(d) / "calibrator.log"))
        tries.append(r)
        for topic, x in r["topics"].items():
            assert x["sent"] > 0 and x["duplicates"] == 0, (topic, x)
            assert x["missing"] == x["reported_lost"], (topic, x)        # never silent
            assert x["recorded"] + x["missing"] == x["sent"], (topic, x)
        if all(x["missing"] == 0 for x in r["topics"].values()):
            break
    summary = [({t: x["missing"] for t, x in r["topics"].items()}, r["load_average"],
                r["calibrator"]["cpu_percent"]) for r in tries]
    fault("2 kHz joint_states + 200 Hz board_pose for 5 s", "load on a recording calibrator",
          f"{len(tries)} tries; missing per try {[m for m, _, _ in summary]}, each reported "
          "on the status", lost=sum(x["missing"] - x["reported_lost"] for t in tries
                                    for x in t["topics"].values()))
    assert all(x["missing"] == 0 and x["recorded"] == x["sent"]
               for x in r["topics"].values()), summary
    assert r["topics"]["joint_states"]["sent"] == 10000
    assert r["topics"]["board_pose"]["sent"] == 1000
    assert "messages lost" not in r["final"]["message"]
    assert r["final"]["state"] == "cancelled"


@pytest.mark.ros
@pytest.mark.fault
def test_a_stalled_calibrator_reports_exactly_what_it_lost(fault):
    """SIGSTOP the calibrator 3 s in a 2 kHz stream: the publisher's history (2000) overflows,
    so messages are sent and never processed; the status counts every one of them."""
    import bench_calibrator_load as bench
    with tempfile.TemporaryDirectory() as d:
        r = bench.run(seconds=6.0, stop_at=1.0, stop_for=3.0,
                      log=str(Path(d) / "calibrator.log"))
    js = r["topics"]["joint_states"]
    fault("calibrator stalled 3 s (SIGSTOP) in a 2 kHz stream", "publisher history overflows",
          f"{js['missing']} joint_states lost, {js['reported_lost']} reported (WARN, and in the "
          "final text)", lost=abs(js["missing"] - js["reported_lost"]))
    assert js["missing"] > 0 and js["missing"] == js["reported_lost"], js
    assert js["recorded"] + js["missing"] == js["sent"]
    assert js["reported_lost_while_running"] > 0
    assert r["while_running"]["level"] == WARN
    assert "joint_states" in r["while_running"]["message"] and "lost" in r["while_running"][
        "message"]
    assert f"{js['missing']} joint_states" in r["final"]["message"]


def test_settle_scan_equals_settle_stamp_as_a_stream_grows():
    """The live run's incremental settle test gives settle_stamp's answer at every step,
    also when readings arrive out of order (offline == live)."""
    from orthocal_ros.samples.settle import SettleScan, settle_stamp
    rng = np.random.default_rng(4)
    for trial in range(30):
        s, q_cmd, tol, settle = Stream(3), np.zeros(3), 1e-3, 40
        scan = SettleScan(100, q_cmd, settle, tol)
        t = 0
        for step in range(60):
            for _ in range(rng.integers(1, 8)):
                t += int(rng.integers(1, 15))
                stamp = t - int(rng.integers(0, 60)) if rng.random() < 0.05 else t
                bad = rng.random() < (0.3 if trial % 2 else 0.05)
                s.append(stamp, rng.normal(0, 1e-2 if bad else 1e-5, 3))
            want = settle_stamp(s.t, s.v, 100, q_cmd, settle, tol)
            assert scan(s) == want, (trial, step)


def test_loss_ledger_stays_bounded_over_a_million_gaps():
    """Issue 22: one entry per gap grew without bound on an overloaded machine; merged past
    max_gaps, every count kept and every window a gap touched still touched."""
    led = LossLedger(("joint_states", "board_pose"), max_gaps=512)
    kept = []
    for k in range(1_000_000):
        t = 1_000 * k                                    # one gap per microsecond of stamps
        topic = "board_pose" if k % 10 == 3 else "joint_states"
        led.add(Gap(topic, 2, t, t + 500), now=k * 1e-6)
        if k % 100_000 == 7:
            kept.append(t + 250)
        assert len(led.gaps) <= 512
    total = 2 * 1_000_000
    assert sum(led.counts.values()) == total and sum(g.count for g in led.gaps) == total
    assert all(led.in_spans({"w": (t, t + 1)}) for t in kept)        # no loss hidden
    assert led.in_spans({"x": (10**12, 10**12 + 5)}) == {}           # after every gap: none


def test_loss_ledger_merge_keeps_isolated_gaps_exact():
    gaps = [Gap("joint_states", 1, 10 * k, 10 * k + 1) for k in range(6)] + \
        [Gap("board_pose", 5, 10**9, 10**9 + 1)]
    led = LossLedger(("joint_states", "board_pose"), max_gaps=4)
    for g in gaps:
        led.add(g, 0.0)
    assert len(led.gaps) <= 4 and Gap("board_pose", 5, 10**9, 10**9 + 1) in led.gaps
    assert led.in_spans({"a": (10**8, 10**8 + 10)}) == {}             # between: not touched
