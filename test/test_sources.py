"""Second-suite detection without ROS (orthocal_ros/calibrator/sources.py, CalibratorServices)."""
import numpy as np

from orthocal_ros.calibrator.services import CalibratorServices, NodeView
from orthocal_ros.calibrator.settings import PARAMS
from orthocal_ros.parameters import defaults
from orthocal_ros.calibrator.actions import ERROR, WARN, Finish, Status
from orthocal_ros.calibrator.sources import Calibrators, SourceTracker, suite_conflicts

JS = "/orthocal/joint_states"


def _feed(tr, seqs, t0=0.0, dt=0.01):
    for i, s in enumerate(seqs):
        tr.add(s, t0 + i * dt)
    return t0 + (len(seqs) - 1) * dt


def test_one_writer_is_one_source():
    tr = SourceTracker()
    now = _feed(tr, range(1, 500))
    assert not tr.interleaved(now) and tr.live_sources(now) == 1


def test_gaps_of_a_lossy_writer_are_one_source():
    tr = SourceTracker()
    rng = np.random.default_rng(0)
    seqs = np.cumsum(rng.integers(1, 5, 400))     # best effort / queue overflow: gaps only
    assert not tr.interleaved(_feed(tr, seqs))


def test_two_writers_interleaving_are_two_sources_whatever_their_counts():
    for a0, b0 in ((5000, 1), (1, 1), (100, 101), (1, 5000)):
        tr = SourceTracker()
        seqs = [x for k in range(50) for x in (a0 + k, b0 + k)]
        now = _feed(tr, seqs)
        assert tr.interleaved(now) and tr.live_sources(now) == 2, (a0, b0)


def test_a_restarted_writer_is_one_source():
    """Old writer killed at seq 300, a new one starts from 1 (even soon after): one source."""
    tr = SourceTracker()
    now = _feed(tr, range(1, 301))
    now = _feed(tr, range(1, 1000), t0=now + 0.5)    # restarted 0.5 s later, counts past 300
    assert not tr.interleaved(now) and tr.live_sources(now) == 1


def test_an_interleaving_expires_once_the_second_writer_is_gone():
    tr = SourceTracker(window_s=3.0)
    now = _feed(tr, [x for k in range(20) for x in (1000 + k, 1 + k)])
    assert tr.interleaved(now)
    now = _feed(tr, range(1020, 1500), t0=now + 0.01)   # 4.8 s of the first writer alone
    assert not tr.interleaved(now)


def test_no_sequence_numbers_judge_nothing():
    tr = SourceTracker()
    assert not tr.interleaved(_feed(tr, [None] * 100))


def test_conflicts_name_topic_and_publishers():
    tr = SourceTracker()
    now = _feed(tr, [x for k in range(10) for x in (50 + k, 1 + k)])
    names = {JS: ["/orthocal/encoder_sim", "/orthocal/encoder_sim"]}
    (why,) = suite_conflicts(now, {JS: tr, "/orthocal/board_pose": SourceTracker()}, names)
    assert why == ("2 publishers on /orthocal/joint_states (/orthocal/encoder_sim, "
                   "/orthocal/encoder_sim): a second suite in this domain?")
    (why,) = suite_conflicts(now, {JS: tr}, {}, follow=True)
    assert why.startswith("2 publishers on /orthocal/joint_states (names not yet discovered)")


def test_plans_from_two_writers_count_only_while_the_graph_has_two():
    plan = "/orthocal/planned_poses"
    two = {plan: ["/orthocal/planner", "/orthocal/planner"]}
    (why,) = suite_conflicts(0.0, {}, two, plan_chains=2, plan_topic=plan)
    assert "2 publishers on /orthocal/planned_poses" in why and "second planner" in why
    # a restarted planner: two writers' plans, but the old one has left the graph
    assert suite_conflicts(0.0, {}, {plan: ["/orthocal/planner"]}, plan_chains=2,
                           plan_topic=plan) == []
    assert suite_conflicts(0.0, {}, two, plan_chains=1, plan_topic=plan) == []


def test_other_calibrators_need_their_status_and_a_second_server():
    c = Calibrators("me")
    c.status("me", 0.0)
    assert c.others(servers=2) == []          # a restarted calibrator: old server entry only
    c.status("calibrator pid 7", 1.0)
    assert c.others(servers=1) == []          # a bag replay republishing a status
    assert c.others(servers=2) == ["calibrator pid 7"]
    (why,) = suite_conflicts(0.0, {}, {}, calibrators=c.others(2))
    assert why.startswith("another calibrator is running in this domain (calibrator pid 7)")
    c.forget_gone(servers=1)
    assert c.others(servers=2) == []


def _services():
    sv = CalibratorServices(defaults(PARAMS))
    sv.plan = np.array([[0.0, 0.0, 0.0]] * 7)
    return sv


def test_a_start_is_refused_with_the_reasons():
    sv = _services()
    why = sv.calibrate_refusal(False, "/orthocal/planned_poses",
                               reasons=["2 publishers on X (a, b)"])
    assert why == "refused: 2 publishers on X (a, b)"
    ans = sv.qualify_noise(defaults(PARAMS), NodeView(lambda: ["another calibrator"]))
    assert ans.run is None and ans.message == "refused: another calibrator"
    assert sv.calibrate_refusal(False, "/orthocal/planned_poses", reasons=[]) is None


def test_idle_warns_once_and_clears_once():
    sv = _services()
    assert sv.sources_changed([]) == (None, [])
    r, (st,) = sv.sources_changed(["2 publishers on X"])
    assert r is None and isinstance(st, Status) and st.level == WARN
    assert st.values["state"] == "idle" and "2 publishers on X" in st.text
    assert sv.sources_changed(["2 publishers on X"]) == (None, [])
    r, (st,) = sv.sources_changed([])
    assert st.level == 0 and st.values == {"state": "idle", "reason": ""}
    assert sv.sources_changed([]) == (None, [])


def test_an_active_run_ends_with_error_and_its_final_status_stays(tmp_path):
    p = dict(defaults(PARAMS), data_root=str(tmp_path), bag_dir=str(tmp_path / "b"),
             output_dir=str(tmp_path / "r"))
    sv = _services()
    run = sv.new_run(p, "planned", "r1", tmp_path / "b" / "r1", 0.0, None)
    run.start(0.0, 1)
    r, actions = sv.sources_changed(["2 publishers on /orthocal/joint_states (a, b)"])
    assert r is run and not run.active
    (fin,) = [a for a in actions if isinstance(a, Finish)]
    assert fin.state == "error" and fin.status.level == ERROR
    assert fin.status.values["reason"] == "stopped: 2 publishers on /orthocal/joint_states (a, b)"
    # idle afterwards with the second suite still there: the error stays the latched status
    assert sv.sources_changed(["2 publishers on /orthocal/joint_states (a, b)"]) == (None, [])
    assert sv.sources_changed([]) == (None, [])


def test_an_active_qualification_ends_with_error(tmp_path):
    p = dict(defaults(PARAMS), data_root=str(tmp_path), output_dir=str(tmp_path / "r"))
    sv = _services()
    qu = sv.qualify_noise(p, NodeView()).run              # started
    r, actions = sv.sources_changed(["another calibrator is running"])
    assert r is qu and not qu.active and qu.state == "error" and qu.level == ERROR
    assert actions[-1].values["reason"] == "stopped: another calibrator is running"
    assert not qu.path.exists()


# ---------------------------------------------------------------- several cells on one network
STREAMS = ("joint_states", "board_pose")


def _cell(ns, second_writer=None, follow=False):
    """cell `ns`'s Sources after 2 s of its own writers (and a second one on `second_writer`
    of its topics, interleaving); (sources, topic_of, the graph's names, now)."""
    from orthocal_ros.calibrator.sources import Sources
    src = Sources(f"calibrator of {ns}", STREAMS)
    now = 0.0
    for k in range(200):
        now = k * 0.01
        for n in src.consumed(follow):
            src.message(n, 1 + k, now, publishers=1)
            if n == second_writer:
                src.message(n, 5000 + k, now, publishers=2)
    src.calibrators.status(src.calibrators.own, now)

    def topic_of(n):
        return f"{ns}/{n}"
    names = {f"/{c}/{n}": [f"/{c}/writer"] for c in ("cell1", "cell2")
             for n in src.consumed(follow)}          # both cells' topics are in the graph
    if second_writer:
        names[topic_of(second_writer)].append(f"{ns}/intruder")
    return src, topic_of, names, now


def test_a_namespaced_neighbour_is_never_a_second_suite():
    """cell1 and cell2 in one domain: every topic and service name apart; the graph holds
    the other's publishers of the same short names, its calibrate server and its status
    (on its own topic: cell1's calibrator never hears it)."""
    for follow in (False, True):
        src, topic_of, names, now = _cell("/cell1", follow=follow)
        assert src.conflicts(now, topic_of, names, servers=1, follow=follow) == []


def test_a_second_writer_on_the_cells_own_topics_is_still_flagged():
    for follow in (False, True):
        for topic in _cell("/cell1", follow=follow)[0].consumed(follow):
            src, topic_of, names, now = _cell("/cell1", topic, follow)
            (why,) = src.conflicts(now, topic_of, names, servers=1, follow=follow)
            assert why.startswith(f"2 publishers on /cell1/{topic} (/cell1/writer, "
                                  "/cell1/intruder)"), why
            assert why.endswith("a second planner in this domain?" if topic == "planned_poses"
                                else "a bag replay and a live source, or a second replay?"
                                if follow else "a second suite in this domain?"), why
