"""The live markers without ROS (calibrator/scene.py, calibrator/markers.py, msg_bridge/markers):
what a run's real statuses make of the plan's colours, the error arrows and their scale, the
validation's errors, the drift alarm, and the MarkerArray they become."""
import numpy as np
import pytest

from msg_bridge.errors import InvalidMessageError
from msg_bridge.markers import marker_array_to_msg
from orthocal_ros.calibrator import markers as mk
from orthocal_ros.calibrator import services as cs
from orthocal_ros.calibrator import settings as cst
from orthocal_ros.calibrator.scene import FAILED, PENDING, VISITED, Scene, floats
from orthocal_ros.noise import configurations
from orthocal_ros.parameters import defaults
from orthocal_ros.samples.store import Sample

from test_calibrator_services import identified_result

PLAN = configurations.context(1, (0, 1, 2))[0].candidates_base[[100, 300, 500, 700, 900, 1100]]


def params(tmp_path, **kw):
    p = defaults(cst.PARAMS)
    p.update(data_root=str(tmp_path), bag_dir=str(tmp_path / "bags"),
             output_dir=str(tmp_path / "results"), **kw)
    return p


def sample(model, k, P, offset_cam=(0.0, 0.0, 0.0)):
    """Pose k measured as the model predicts it, the camera off by `offset_cam` [m]."""
    X = model.base_to_camera(P)
    q = model.inverse(X)
    return Sample(k, np.asarray(P, float), 0, 1, 2, 3, 6, X + np.asarray(offset_cam), q)


def visit(run, s):
    """The status of `run` once sample s was taken (what the calibrator publishes then)."""
    run.store.add(s)
    run.last_sample = s
    return run.status().values


def setup(tmp_path, kind="planned", model_file=True, **kw):
    path, truth = identified_result(tmp_path)
    p = params(tmp_path, model_file=str(path) if model_file else "", **kw)
    sv = cs.CalibratorServices(p)
    sv.plan = PLAN
    return sv, p, sv.new_run(p, kind, "r1", "bags/r1", 0.0, None)


def test_window_strings_and_run_info_carry_the_sample_and_the_model(tmp_path):
    sv, p, run = setup(tmp_path)
    s = sample(sv.model, 2, PLAN[2], (1e-4, 0, 0))
    vals = visit(run, s)
    assert np.array_equal(floats(vals["sample.2.X_cam"]), s.X_cam)      # exact (repr)
    assert np.array_equal(floats(vals["sample.2.q"]), s.q)
    assert np.array_equal(floats(vals["sample.2.target_base"]), s.target_base)
    assert np.array_equal(floats(vals["model_params"]), np.ravel(sv.model.params))


def test_plan_colours_follow_the_run_that_visits_it(tmp_path):
    sv, p, run = setup(tmp_path)
    scene = Scene("orthoglide", 1, 500)
    scene.plan_received(PLAN)
    run.start(0.0, 0)
    scene.status_received(run.status().values)
    for k in (0, 1, 3):
        run.k = k
        scene.status_received(visit(run, sample(sv.model, k, PLAN[k])))
    run.skipped, run.k = [2], 4
    scene.status_received(run.status().values)
    want = [VISITED, VISITED, FAILED, VISITED, PENDING, PENDING]
    assert scene.pose_states() == want
    poses = mk.Builder(scene).poses()
    spheres = [m for m in poses if m.ns == "poses"][0]
    assert spheres.colours == tuple(mk.STATE_COLOURS[x] for x in want)
    numbers = [m for m in poses if m.ns == "pose_numbers"]
    assert [m.text for m in numbers] == [str(k) for k in range(6)]
    assert "3 visited, 2 pending, 1 failed" in [m for m in poses if m.kind == "text"][-1].text
    scene.status_received({**run.status().values, "state": "error"})
    assert scene.pose_states()[4] == FAILED          # the pose the run ended on
    scene.plan_received(PLAN[::-1])                  # a new plan: no run has visited it
    assert scene.pose_states() == [PENDING] * 6


def test_target_shown_only_while_a_run_moves(tmp_path):
    sv, p, run = setup(tmp_path)
    scene = Scene("orthoglide", 1, 500)
    scene.target_received(PLAN[1])
    run.start(0.0, 0)
    run.k = 1
    scene.status_received(run.status().values)
    (sphere, label) = mk.Builder(scene).target()
    assert sphere.points == (tuple(PLAN[1]),) and label.text == "target 1 (r1)"
    scene.status_received({**run.status().values, "state": "done"})
    assert mk.Builder(scene).target() == []


def test_sample_arrows_are_the_error_times_the_stated_scale(tmp_path):
    sv, p, run = setup(tmp_path)
    scene = Scene("orthoglide", 1, 500)
    offsets = {0: (1e-4, 0, 0), 1: (0, -2e-4, 0), 3: (0, 0, 5e-5)}
    for k, off in offsets.items():
        scene.status_received(visit(run, sample(sv.model, k, PLAN[k], off)))
    R = sv.model.R_bc
    for scale in (100.0, 0.0):
        out = mk.Builder(scene, scale).samples()
        arrows = {m.id - 1: m for m in out if m.kind == "arrow"}
        assert sorted(arrows) == [0, 1, 3]
        k = mk.arrow_scale([R @ o for o in offsets.values()], scene.size, scale)
        for i, off in offsets.items():
            a, b = (np.array(v) for v in arrows[i].points)
            assert b - a == pytest.approx(k * (R @ np.array(off)), abs=1e-9)
            assert np.linalg.norm(a - PLAN[i]) < 1e-6          # starts at the prediction
        caption = [m for m in out if m.ns == "samples_caption"][0].text
        assert f"(arrows x{k:g})" in caption and "max 0.200 mm" in caption
    assert k == 100.0          # auto: 0.1 * 0.346 m / 0.2 mm = 173 -> the 1-2-5 step 100
    longest = max(np.linalg.norm(np.subtract(*m.points)) for m in out if m.kind == "arrow")
    assert 0.04 * scene.size <= longest <= mk.ARROW_SHARE * scene.size


def test_arrow_scale_steps_and_degenerate_cases():
    assert mk.arrow_scale([[3e-3, 0, 0]], 1.0) == 20.0       # 0.1 / 3 mm = 33 -> 20
    assert mk.arrow_scale([[1e-6, 0, 0]], 1.0) == 1e5
    assert mk.arrow_scale([], 1.0) == 1.0 and mk.arrow_scale([[0, 0, 0]], 1.0) == 1.0
    assert mk.arrow_scale([[1e-3, 0, 0]], 1.0, 7.0) == 7.0


def test_without_the_model_in_use_no_prediction_is_drawn(tmp_path):
    sv, p, run = setup(tmp_path)
    scene = Scene("orthoglide", 1, 500)
    vals = visit(run, sample(sv.model, 0, PLAN[0]))
    del vals["model_params"]                       # a calibrator that does not say it
    scene.status_received(vals)
    (caption,) = mk.Builder(scene).samples()
    assert "no prediction" in caption.text and "1 samples" in caption.text


def test_validation_errors_are_the_positioning_errors(tmp_path):
    from orthocal_ros.estimate.validation import report_from_samples
    sv, p, _ = setup(tmp_path)
    poses = PLAN[:4]
    val = sv.new_run(p, "validation", "v1", "bags/v1", 0.0, None, poses)
    scene = Scene("orthoglide", 1, 500)
    ss = [sample(sv.model, k, P, (2e-5 * k, 1e-5, 0)) for k, P in enumerate(poses)]
    for s in ss:
        scene.status_received(visit(val, s))
    rep = report_from_samples(ss, sv.model)
    got = scene.validation_errors()
    assert [k for k, _, _ in got] == [0, 1, 2, 3]
    assert np.array([m - P for _, P, m in got]) == pytest.approx(np.array(rep["errors_m"]))
    assert scene.run is None                      # a validation is not the calibration run
    out = mk.Builder(scene).validation()
    caption = [m for m in out if m.ns == "validation_caption"][0].text
    assert f"error RMS {rep['rms_m'] * 1e3:.3f} mm" in caption and "validation v1" in caption


def test_drift_alarm_colours(tmp_path):
    sv, p, run = setup(tmp_path)
    scene = Scene("orthoglide", 1, 500)     # MonitorRun.status's keys before its first window
    base = {**run.status().values, "kind": "monitor", "monitor.window": "10",
            "monitor.observations": "4", "monitor.windows": "0", "monitor.drifting": "false"}
    scene.status_received(base)
    (label, lamp) = mk.Builder(scene).drift()
    assert label.colour == mk.WAIT_COLOUR and "4 observations, no window of 10" in label.text
    scene.status_received({**base, "monitor.statistic": "3.0", "monitor.threshold": "20.0",
                           "monitor.windows": "1"})
    (label, lamp) = mk.Builder(scene).drift()
    assert label.colour == lamp.colour == mk.OK_COLOUR and "3 <= threshold 20" in label.text
    scene.status_received({**base, "monitor.drifting": "true", "monitor.statistic": "40.0",
                           "monitor.threshold": "20.0", "monitor.suspects": "x_axis.L,y_axis.L",
                           "monitor.first_alarm_observation": "12"})
    (label, lamp) = mk.Builder(scene).drift()
    assert lamp.colour == mk.ALARM_COLOUR and "x_axis.L, y_axis.L" in label.text
    assert "observation 12" in label.text
    scene.status_received({**run.status().values, "run": "r2"})
    assert mk.Builder(scene).drift() == []        # no monitor run: no alarm shown


def test_workspace_is_decimated_reachable_candidates():
    cfg, _ = configurations.context(2, (0, 1, 2))
    reach = cfg.candidates_base[configurations.reachable_candidates(cfg)]
    scene = Scene("orthoglide", 2, 300)
    (ws,) = mk.Builder(scene).workspace()
    assert 150 < len(ws.points) <= 300
    assert {tuple(p) for p in ws.points} <= {tuple(p) for p in reach}
    delta = Scene("delta", 1, 10 ** 6)
    assert len(delta.workspace) == len(configurations.reachable_candidates(
        configurations.context(1, (0, 1, 2), "delta")[0]))


def test_marker_array_message(tmp_path):
    from visualization_msgs.msg import Marker
    sv, p, run = setup(tmp_path)
    scene = Scene("orthoglide", 1, 50)
    scene.plan_received(PLAN)
    scene.status_received(visit(run, sample(sv.model, 0, PLAN[0], (1e-4, 0, 0))))
    built = mk.Builder(scene).build()
    assert set(built) == set(mk.TOPICS)
    for topic, markers in built.items():
        msg = marker_array_to_msg(markers, 0, "base")
        assert msg.markers[0].action == Marker.DELETEALL
        assert len(msg.markers) == len(markers) + 1
        assert {m.header.frame_id for m in msg.markers} == {"base"}
        assert len({(m.ns, m.id) for m in msg.markers[1:]}) == len(markers)   # none replaced
    msg = marker_array_to_msg(built["markers/poses"])
    spheres = msg.markers[1]
    assert spheres.type == Marker.SPHERE_LIST and len(spheres.points) == len(spheres.colors) == 6
    arrow = [m for m in marker_array_to_msg(built["markers/samples"]).markers
             if m.type == Marker.ARROW and m.action == Marker.ADD][0]
    assert len(arrow.points) == 2 and arrow.scale.x > 0
    with pytest.raises(InvalidMessageError):
        marker_array_to_msg([mk.Marker("x", 0, "cube", ((0, 0, 0),), (1, 1, 1))])
    with pytest.raises(InvalidMessageError):
        marker_array_to_msg([mk.Marker("x", 0, "points", ((0, 0, float("nan")),), (1, 1, 1))])


def test_viewer_configs_name_the_interface_and_every_marker_topic():
    from orthocal_ros.nodes.common import NAMESPACE, TOPICS
    from viewer_configs import foxglove_names, rviz_names
    table = {f"/{NAMESPACE}/{t}" for t in TOPICS}
    for topics, frames in (rviz_names(), foxglove_names()):
        assert set(topics) <= table, set(topics) - table
        assert {f"/{NAMESPACE}/{t}" for t in mk.TOPICS} <= set(topics)
        assert frames == {"base", "camera"}
    fox = foxglove_names()[0]
    for t in ("joint_states", "calibration_status"):
        assert f"/{NAMESPACE}/{t}" in fox
