"""The planner node's default search through its plan_poses service: the response names the
search, its status and its wall time, and the search honours time_budget. Real rclpy nodes in
this process (own context), one service client."""
import re
import threading
import time

import pytest

pytestmark = pytest.mark.ros

BOUND = re.compile(r"; (?P<crit>C[23]) = (?P<value>[0-9.e+-]+), at most (?P<gap>[0-9.]+) % above "
                   r"the optimum \(certified lower bound (?P<bound>[0-9.e+-]+), (?P<slices>\d+) "
                   r"slices, (?P<time>[0-9.]+) s\)")
SEARCH = re.compile(r"; (?P<search>[^,]+), (?P<time>[0-9.]+) s of a (?P<budget>[0-9.]+) s "
                    r"budget, status (?P<status>\d+): (?P<message>[^)]+)\)$")


@pytest.fixture(scope="module")
def planner():
    rclpy = pytest.importorskip("rclpy")
    from rclpy.executors import SingleThreadedExecutor
    from std_srvs.srv import Trigger
    from orthocal_ros.nodes.planner import Planner
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = Planner(context=ctx, namespace="/plan_node_test")
    client_node = rclpy.create_node("plan_node_test_client", context=ctx)
    client = client_node.create_client(Trigger, "/plan_node_test/plan_poses")
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    spin = threading.Thread(target=ex.spin, daemon=True)
    spin.start()
    assert client.wait_for_service(timeout_sec=30)
    cex = SingleThreadedExecutor(context=ctx)
    cex.add_node(client_node)

    def call(timeout=120):
        t0 = time.perf_counter()
        fut = client.call_async(Trigger.Request())
        cex.spin_until_future_complete(fut, timeout_sec=timeout)
        assert fut.done(), "plan_poses did not answer"
        return fut.result(), time.perf_counter() - t0

    yield node, call
    ex.shutdown()
    cex.shutdown()
    client_node.destroy_node()
    node.destroy_node()
    ctx.try_shutdown()


def test_default_response_names_the_search_and_its_time_within_the_budget(planner):
    from rclpy.parameter import Parameter
    from orthocal_ros.design.result import MESSAGES, TIME_LIMIT
    node, call = planner
    assert node.get_parameter("time_budget").value == 2.0
    assert node.get_parameter("tempering_walks").value == 2
    node.set_parameters([Parameter("num_poses", value=7), Parameter("chains", value=[0])])
    r, wall = call()
    assert r.success, r.message
    m = SEARCH.search(r.message)
    assert m, r.message
    assert m["search"] == "10 DETMAX restarts + polish + 2 tempering walks", r.message
    assert float(m["budget"]) == 2.0 and int(m["status"]) == TIME_LIMIT
    assert m["message"] == MESSAGES[TIME_LIMIT] == "wall-time budget reached"
    # the search ends at the budget (LIMIT_EVERY steps and a final polish past it); the call
    # adds the pose data (configuration 1, 1331 candidates) and the report
    assert 2.0 <= float(m["time"]) < 2.0 + 0.5, r.message
    bound_s = float(BOUND.search(r.message)["time"])     # the certified bound, first call only
    assert wall < 2.0 + 3.0 + bound_s
    # a smaller budget is honoured too
    assert all(x.successful for x in node.set_parameters([Parameter("time_budget", value=0.5)]))
    r, wall = call()
    m = SEARCH.search(r.message)
    assert r.success and m and float(m["budget"]) == 0.5, r.message
    assert float(m["time"]) < 0.5 + 0.5, r.message
    (bad,) = node.set_parameters([Parameter("time_budget", value=0.0)])
    assert not bad.successful and "time_budget must be a positive number" in bad.reason


def test_the_response_and_result_carry_the_certified_bound_and_the_gap(planner):
    """The bound of design/bound.py for the node's candidates; the gap is the set's cost over
    it; a second call reuses it (no solve); certify false says so."""
    import numpy as np
    from rclpy.parameter import Parameter
    from orthocal_ros.design import planning
    from orthocal_ros.design.bound import lower_bound
    node, call = planner
    node.set_parameters([Parameter("num_poses", value=7), Parameter("chains", value=[0]),
                         Parameter("time_budget", value=0.5), Parameter("bound_slices", value=1)])
    r, _ = call()
    b = BOUND.search(r.message)
    assert r.success and b and b["crit"] == "C3", r.message
    p = node._params()
    _, rep, res = planning.plan(p)                    # the same data, the bound remembered
    assert np.isclose(float(b["bound"]), rep["bound"], rtol=1e-5) and int(b["slices"]) == 1
    assert res.bound == rep["bound"] and res.bound_gap == rep["gap_pct"] >= 0
    assert np.isclose(float(b["gap"]), 100 * (float(b["value"]) / float(b["bound"]) - 1),
                      atol=0.06)
    from orthocal_ros.noise.configurations import context, reachable_candidates
    cfg, s = context(1, (0,))
    keep = reachable_candidates(context(1, (0, 1, 2))[0])
    data = planning.pose_data(cfg.model, cfg.candidates_base[keep], cfg.camera_noise,
                              cfg.encoder_noise, (0,), scaling=s)
    assert np.isclose(lower_bound(data, 7, bins=1).C3, rep["bound"], rtol=1e-5)
    node.set_parameters([Parameter("certify", value=False)])
    r, _ = call()
    assert r.success and "certified bound off" in r.message and not BOUND.search(r.message)
    node.set_parameters([Parameter("certify", value=True), Parameter("criterion", value="D")])
    r, _ = call()
    assert r.success and "no certified bound for D (C2 and C3 only)" in r.message, r.message
    (bad,) = node.set_parameters([Parameter("bound_slices", value=-1)])
    assert not bad.successful and "bound_slices" in bad.reason
