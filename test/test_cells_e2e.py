"""Two cells on one network: two `orthocal bringup --namespace` suites in one domain at once.

/cell1 (one process per node) and /cell2 (--single-process) each plan and calibrate to done at
the same time; neither takes the other for a second suite; both run bags re-identify offline
to their live results (and cell1's validation bag to its live report); both cells' base ->
camera transforms are on /tf_static (frames cell1/base, cell2/base...), cell2's markers in
cell2/base. Then a real second writer on /cell1/joint_states is flagged by cell1's
calibrator, and by cell1's alone.
"""
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))   # bench_bringup
pytestmark = [pytest.mark.ros, pytest.mark.slow]

CELLS = {"/cell1": ["--nodes", "encoder_sim,camera_sim,planner,calibrator"],
         "/cell2": ["--single-process"]}
CONFLICT = ("publishers on", "another calibrator", "second suite", "second planner")


def _params(d):
    from orthocal_ros.demo import suite_params
    p = suite_params(configuration=1, poses=7, restarts=2, bag_dir=str(d / "bags"),
                     output_dir=str(d / "results"), fast=True,
                     planner={"tempering_walks": 0, "time_budget": 1.0})
    path = d / "params.yaml"
    path.write_text(yaml.safe_dump(p))
    return path


def _bringup(d, ns, flags):
    d.mkdir()
    cmd = [sys.executable, "-m", "orthocal_ros.nodes.bringup", "--params", str(_params(d)),
           "--namespace", ns, *flags]
    return subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=open(d / "stderr.log", "w"),
                            start_new_session=True)


class Cell:
    """A client of one cell (demo.Client in its namespace) and every status it published."""

    def __init__(self, ns):
        from diagnostic_msgs.msg import DiagnosticStatus

        from msg_bridge.diagnostics import diagnostic_status_from_msg
        from orthocal_ros.demo import Client
        from orthocal_ros.nodes.common import TOPICS
        self.ns, self.statuses = ns, []
        self.client = Client(f"cells_client_{ns.strip('/')}", namespace=ns)
        self.client.node.create_subscription(
            DiagnosticStatus, "calibration_status",
            lambda m: self.statuses.append(diagnostic_status_from_msg(m)),
            TOPICS["calibration_status"][1])

    def conflicts(self):
        return [s.values.get("reason", "") for s in self.statuses
                if any(c in s.values.get("reason", "") for c in CONFLICT)]


def _spin_all(cells, other, pred, timeout, what):
    end = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > end:
            raise TimeoutError(f"no {what} within {timeout:g} s")
        for c in cells:
            c.client.spin_for(0.05)
        if other is not None:
            other()


def _start(cell):
    """plan_poses, then calibrate once the plan reached the calibrator; the run's name."""
    c = cell.client
    r = c.call("plan_poses", timeout=180)
    assert r.success, (cell.ns, r.message)
    end = time.monotonic() + 30
    while True:
        r = c.call("calibrate")
        if r.success or "no planned poses" not in r.message or time.monotonic() > end:
            break
        c.spin_for(0.2)
    assert r.success, (cell.ns, r.message)
    return r.message.split()[2].rstrip(":")


@pytest.mark.fault
def test_two_namespaced_cells_calibrate_at_once_and_keep_apart(tmp_path, fault):
    import rclpy
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState
    from tf2_msgs.msg import TFMessage
    from visualization_msgs.msg import MarkerArray

    from bench_bringup import stop_bringup
    from msg_bridge.joints import joint_state_to_msg
    from orthocal_ros.records.offline import identify_bag, validate_bag
    from orthocal_ros.records.results import load_result, parameters_array

    procs = {ns: _bringup(tmp_path / ns.strip("/"), ns, f) for ns, f in CELLS.items()}
    cells = []
    try:
        cells = [Cell(ns) for ns in CELLS]
        tf = {}
        listener = cells[0].client.node
        listener.create_subscription(
            TFMessage, "/tf_static",
            lambda m: tf.update({(t.header.frame_id, t.child_frame_id): t
                                 for t in m.transforms}),
            QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL))
        marker_frames = set()                # cell2's visualizer (cell1 runs none)
        cells[1].client.node.create_subscription(
            MarkerArray, "markers/poses",
            lambda m: marker_frames.update(x.header.frame_id for x in m.markers),
            QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL))
        _spin_all(cells, None, lambda: all(c.statuses for c in cells), 120,
                  "idle status from both cells")
        runs = {c.ns: _start(c) for c in cells}

        def ended(c):
            return [s for s in c.statuses if s.values.get("run") == runs[c.ns]
                    and s.values.get("state") in ("done", "error", "cancelled")]
        _spin_all(cells, None, lambda: all(ended(c) for c in cells), 600, "both runs' end")
        finals = {c.ns: ended(c)[-1] for c in cells}
        _spin_all(cells, None, lambda: {("cell1/base", "cell1/camera"),
                                        ("cell2/base", "cell2/camera")} <= set(tf), 30,
                  "both cells' base -> camera on /tf_static")
        fault("two suites under /cell1 and /cell2 in one domain, calibrating at once",
              "`orthocal bringup --namespace cell1` and `--namespace cell2`",
              ", ".join(f"{ns}: {s.values['state']}" for ns, s in finals.items())
              + f"; tf_static frames {sorted(tf)}",
              wrong_as_good=any(c.conflicts() for c in cells))
        for c in cells:
            v = finals[c.ns].values
            assert v["state"] == "done", (c.ns, v)
            assert not c.conflicts(), (c.ns, c.conflicts())
            prefix = c.ns.strip("/")
            assert (v["base_frame"], v["camera_frame"]) == (f"{prefix}/base",
                                                           f"{prefix}/camera"), v
            # offline, from the bag alone: the same parameters as the live run's
            bag = Path(v["bag"])
            assert bag.is_relative_to(tmp_path / prefix), bag
            offline = identify_bag(bag)
            live = load_result(v["result"])
            assert np.max(np.abs(parameters_array(offline) - parameters_array(live))) <= 1e-9
            from msg_bridge.bag import BagReader
            with BagReader(bag) as r:
                assert f"{c.ns}/calibration_status" in r.topics and "/tf_static" in r.topics
                assert not [t for t in r.topics if t.startswith("/orthocal/")], sorted(r.topics)
        _spin_all(cells, None, lambda: marker_frames, 30, "cell2's pose markers")
        assert marker_frames == {"cell2/base"}, marker_frames
        for ns in CELLS:
            t = tf[(f"{ns.strip('/')}/base", f"{ns.strip('/')}/camera")]
            assert np.isfinite(t.transform.translation.z)

        # a validation run in cell1: its bag, too, is read back offline in /cell1
        st = cells[0].client.run_until_end("validate", timeout=300)
        assert st.values["state"] == "validated", st.values
        offline, live = validate_bag(st.values["bag"]), load_result(st.values["result"])
        assert max(abs(offline["report"][k] - live["report"][k])
                   for k in ("rms_m", "max_m")) <= 1e-12

        # a real second writer on cell1's joint_states: cell1's calibrator says so, cell2's not
        rogue = rclpy.create_node("rogue_joint_states")
        pub = rogue.create_publisher(JointState, "/cell1/joint_states", 100)
        seen = {c.ns: len(c.statuses) for c in cells}

        def publish():
            pub.publish(joint_state_to_msg(time.time_ns(), [0.0, 0.0, 0.0],
                                           ["x_axis", "y_axis", "z_axis"]))

        def flagged():
            return [s for s in cells[0].statuses[seen["/cell1"]:]
                    if "publishers on /cell1/joint_states" in s.values.get("reason", "")]
        try:
            _spin_all(cells, publish, flagged, 60, "cell1's warning of a second writer")
        finally:
            rogue.destroy_node()
        assert "a second suite in this domain?" in flagged()[0].values["reason"]
        assert not [s for s in cells[1].statuses[seen["/cell2"]:]
                    if any(x in s.values.get("reason", "") for x in CONFLICT)]
        print("two cells:", {ns: (s.values["state"], s.values.get("samples_collected"))
                             for ns, s in finals.items()}, "tf:", sorted(tf))
    finally:
        for c in cells:
            c.client.close()
        for p in procs.values():
            stop_bringup(p)
