"""The live markers over DDS: a suite (bringup, one process per node) plans, calibrates and
validates; the visualizer's latched topics then carry the expected markers, `markers` false
clears them, and every topic and frame the RViz config and the Foxglove layout name exists in
the running graph (frames: the calibrator's /tf_static)."""
import pytest

from viewer_configs import foxglove_names, rviz_names

pytestmark = pytest.mark.ros

NS = "/orthocal"
POSES = 9


@pytest.fixture(scope="module")
def suite(tmp_path_factory):
    from visualization_msgs.msg import MarkerArray
    from tf2_msgs.msg import TFMessage
    from msg_bridge.qos import tf_static_qos, to_rclpy_qos
    from orthocal_ros.calibrator.markers import TOPICS as MARKER_TOPICS
    from orthocal_ros.demo import Client, Suite, suite_params
    from orthocal_ros.nodes.common import TOPICS
    d = tmp_path_factory.mktemp("markers")
    s = Suite(suite_params(poses=POSES, restarts=1, bag_dir=d / "bags", output_dir=d / "results",
                           fast=True, planner={"tempering_walks": 0}))
    client = Client("markers_probe")
    got = {"tf": [], "target_seen": 0}

    def keep(topic, msg):
        got[topic] = msg
        if topic == "markers/target":
            got["target_seen"] = max(got["target_seen"], len(msg.markers) - 1)

    for t in MARKER_TOPICS:
        client.node.create_subscription(MarkerArray, t, lambda m, t=t: keep(t, m), TOPICS[t][1])
    client.node.create_subscription(TFMessage, "/tf_static", lambda m: got["tf"].append(m),
                                    to_rclpy_qos([tf_static_qos()]))
    try:
        client.wait_for(lambda: all(t in got for t in MARKER_TOPICS), 60, "the marker topics")
        yield client, got
    finally:
        client.close()
        s.stop()


@pytest.fixture(scope="module")
def runs(suite):
    client, got = suite
    res = client.call("plan_poses", timeout=120)
    assert res.success, res.message
    cal = client.calibrate_until_done(timeout=240)
    assert cal.values["state"] == "done", cal
    val = client.run_until_end("validate", timeout=240)
    assert val.values["state"] == "validated", val
    client.spin_for(1.0)                        # the visualizer's last arrays
    return client, got, cal, val


def _ns(msg, ns, kind=None):
    return [m for m in msg.markers if m.ns == ns and (kind is None or m.type == kind)]


def test_markers_after_a_calibration_and_a_validation(runs):
    from visualization_msgs.msg import Marker
    from orthocal_ros.calibrator import markers as mk
    client, got, cal, val = runs
    for t in mk.TOPICS:
        arr = got[t].markers
        assert arr[0].action == Marker.DELETEALL
        assert {m.header.frame_id for m in arr} == {"base"}, t
    assert len(_ns(got["markers/workspace"], "workspace")[0].points) > 100
    (spheres,) = _ns(got["markers/poses"], "poses")
    n = int(cal.values["samples_collected"])
    green = [c for c in spheres.colors if (c.r, c.g, c.b) == pytest.approx(
        mk.STATE_COLOURS["visited"][:3], abs=1e-6)]
    assert len(spheres.points) == POSES and len(green) == n >= POSES - 1
    assert got["target_seen"] == 2                 # the sphere and its label, while moving
    assert len(got["markers/target"].markers) == 1            # ended: only the DELETEALL
    arrows = _ns(got["markers/samples"], "samples_error", Marker.ARROW)
    assert len(arrows) == n and all(len(a.points) == 2 for a in arrows)
    (caption,) = _ns(got["markers/samples"], "samples_caption")
    assert f"run {cal.values['run']} (done)" in caption.text and "arrows x" in caption.text
    m = int(val.values["validate.n_poses"])
    assert len(_ns(got["markers/validation"], "validation_error", Marker.ARROW)) == m
    (caption,) = _ns(got["markers/validation"], "validation_caption")
    rms = float(val.values["validate.rms_m"])
    assert f"error RMS {rms * 1e3:.3f} mm" in caption.text
    assert len(got["markers/drift"].markers) == 1             # no monitor run: nothing


def test_markers_parameter_clears_them(runs):
    from orthocal_ros.calibrator.markers import TOPICS as MARKER_TOPICS
    client, got, _, _ = runs
    assert all(r.successful for r in client.set_params("visualizer", {"markers": False}))
    client.wait_for(lambda: all(len(got[t].markers) == 1 for t in MARKER_TOPICS), 20,
                    "every marker topic cleared")
    assert all(r.successful for r in client.set_params("visualizer", {"markers": True}))
    client.wait_for(lambda: len(got["markers/samples"].markers) > 1, 20, "the markers again")
    (r,) = client.set_params("visualizer", {"workspace_points": 0})
    assert not r.successful and "workspace_points" in r.reason


def test_viewer_configs_name_the_live_graph(runs):
    client, got, _, _ = runs
    live = dict(client.node.get_topic_names_and_types())
    rviz_topics, rviz_frames = rviz_names()
    fox_topics, fox_frames = foxglove_names()
    for topic in list(rviz_topics) + list(fox_topics):
        assert topic in live, f"{topic} is named by a viewer config but not in the graph"
    for topic, cls in rviz_topics.items():
        assert live[topic] == ["visualization_msgs/msg/MarkerArray" if cls.endswith("MarkerArray")
                               else f"geometry_msgs/msg/{cls.rsplit('/', 1)[1]}"], topic
    frames = {f for m in got["tf"] for t in m.transforms
              for f in (t.header.frame_id, t.child_frame_id)}
    assert ("base", "camera") in {(t.header.frame_id, t.child_frame_id)
                                  for m in got["tf"] for t in m.transforms}
    assert rviz_frames | fox_frames <= frames
