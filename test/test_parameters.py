"""Node parameters declared once (parameters.Spec): config/orthocal.yaml against every node's
declared defaults, the builders' checks, and rejection by set_parameters on real nodes."""
import math
from dataclasses import fields

import pytest
import yaml

from orthocal_ros import parameters as P
from orthocal_ros.paths import SOURCE_ROOT
from orthocal_ros.samples.settings import RunSettings


def _node_modules():
    pytest.importorskip("rclpy")
    from orthocal_ros.nodes import (board_detector, calibrator, camera_sim, encoder_sim, planner,
                                    visualizer)
    return {"calibrator": calibrator, "camera_sim": camera_sim, "encoder_sim": encoder_sim,
            "planner": planner, "board_detector": board_detector, "visualizer": visualizer}


def test_config_file_holds_every_nodes_declared_defaults():
    with open(SOURCE_ROOT / "config" / "orthocal.yaml") as f:
        cfg = yaml.safe_load(f)
    mods = _node_modules()
    assert set(cfg) == {f"/orthocal/{n}" for n in mods}
    from orthocal_ros.nodes.common import FOLLOW_MECHANISM
    for name, mod in mods.items():
        values = cfg[f"/orthocal/{name}"]["ros__parameters"]
        # a default that follows the mechanism is the mechanism's: the file leaves it out
        assert set(values) == set(mod.PARAMS) - set(FOLLOW_MECHANISM), name
        for k, spec in mod.PARAMS.items():
            if k in FOLLOW_MECHANISM:
                continue
            assert values[k] == spec.default and type(values[k]) is type(spec.default), (name, k)


def test_calibrator_settings_come_from_run_settings():
    from orthocal_ros.calibrator import settings as cal
    assert cal.SETTING_NAMES == tuple(f.name for f in fields(RunSettings))
    p = P.defaults(cal.PARAMS)
    assert cal.settings_from(p) == RunSettings()
    assert cal.check_params(p) is None
    assert cal.check_params({**p, "chains": [0, 0]}).startswith("chains must be distinct")


def test_builders_check_and_bound():
    s = P.real(1.0, "x", low=0, open_low=True)
    assert s.bounds == (0.0, math.inf)
    assert s.reason("t", 0.0) == "t must be a positive number, not 0.0"
    assert s.reason("t", float("nan")) and s.reason("t", True) and s.reason("t", 1e-9) is None
    assert P.real(0.0, "x", low=0).reason("t", -1.0) == "t must be a number >= 0, not -1.0"
    n = P.integer(8, "x", low=3)
    assert n.bounds == (3, P.INT64_MAX) and n.reason("n", 2) == "n must be an integer >= 3, not 2"
    assert n.reason("n", 3.0) and n.reason("n", 3) is None
    c = P.choice(1, "x", (1, 2))
    assert c.bounds == (1, 2) and c.reason("c", 3) == "c must be 1 or 2, not 3"
    assert P.choice("C3", "x", ("C1", "C2", "C3")).reason("k", "C9") == \
        "k must be one of C1, C2, C3, not 'C9'"
    assert P.chain_list([0, 1], "x").reason("ch", [0, 5]).startswith("ch must be distinct")
    assert P.reals([0.0] * 5, "x", 5).reason("d", [0.0] * 4)
    assert P.text("", "x", P.non_empty).reason("dir", "") == "dir must be a folder path"
    assert P.check_values({"a": s, "b": n}, {"a": 2.0, "b": 1}) == \
        "b must be an integer >= 3, not 1"


def test_run_settings_round_trip_through_strings_by_field_types():
    s = RunSettings(configuration=2, chains=[2, 0], samples_per_pose=3, settle_time=0.1,
                    settle_tolerance=1e-5)
    back = RunSettings.from_strings({**s.to_strings(), "other": "x"})
    assert back == s and back.chains == (2, 0) and isinstance(back.settle_time, float)


@pytest.fixture(scope="module")
def nodes():
    rclpy = pytest.importorskip("rclpy")
    mods = _node_modules()
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    made = {"calibrator": mods["calibrator"].Calibrator(context=ctx, namespace="/param_test"),
            "planner": mods["planner"].Planner(context=ctx, namespace="/param_test"),
            "camera_sim": mods["camera_sim"].CameraSimNode(context=ctx, namespace="/param_test"),
            "encoder_sim": mods["encoder_sim"].EncoderSim(context=ctx, namespace="/param_test")}
    yield made, mods
    for n in made.values():
        getattr(n, "close", lambda: None)()
        n.destroy_node()
    ctx.try_shutdown()


@pytest.mark.ros
@pytest.mark.parametrize("node,name,value", [
    ("calibrator", "move_timeout", 0.0), ("calibrator", "tick_hz", 0.0),
    ("calibrator", "run_name", "a/b"), ("calibrator", "bag_dir", ""),
    ("encoder_sim", "max_speed", 0.0), ("camera_sim", "fx", 0.0),
    ("planner", "criterion", "C9"), ("planner", "chains", [0, 5]),
])
def test_set_parameters_rejects_with_the_checks_reason(nodes, node, name, value):
    from rclpy.parameter import Parameter
    made, mods = nodes
    (r,) = made[node].set_parameters([Parameter(name, value=value)])
    assert not r.successful
    assert r.reason == mods[node].PARAMS[name].reason(name, value)
    assert made[node].get_parameter(name).value == mods[node].PARAMS[name].default


@pytest.mark.ros
@pytest.mark.parametrize("node,name,value", [
    ("calibrator", "move_timeout", -1.0), ("calibrator", "qualify_count", 2),
    ("calibrator", "configuration", 4), ("planner", "num_poses", 3),
    ("encoder_sim", "seed", -1), ("camera_sim", "width", 0),
])
def test_bounds_are_in_the_descriptor_and_enforced_by_ros(nodes, node, name, value):
    """Below the descriptor's range ROS rejects before any callback (its own reason); the
    spec's check rejects the same value too."""
    from rclpy.parameter import Parameter
    made, mods = nodes
    spec = mods[node].PARAMS[name]
    d = made[node].describe_parameter(name)
    rng = d.floating_point_range or d.integer_range
    assert (rng[0].from_value, rng[0].to_value) == spec.bounds
    assert d.description == spec.description and not d.read_only
    (r,) = made[node].set_parameters([Parameter(name, value=value)])
    assert not r.successful and f"Parameter {name} out of range" in r.reason
    assert spec.reason(name, value)


@pytest.mark.ros
def test_tick_hz_takes_effect(nodes):
    from rclpy.parameter import Parameter
    cal = nodes[0]["calibrator"]
    assert cal.timer.timer_period_ns == 20_000_000
    (r,) = cal.set_parameters([Parameter("tick_hz", value=10.0)])
    assert r.successful and cal.timer.timer_period_ns == 100_000_000


@pytest.mark.ros
@pytest.mark.fault
def test_file_paths_outside_the_data_root_are_refused_alike_on_the_real_nodes(nodes, tmp_path,
                                                                             fault):
    """set_parameters on a calibrator and a planner whose data_root is tmp_path/root: every
    path outside gets the same answer whether it exists or not; qualify_noise does not
    overwrite a file orthocal did not write (refused when set, and at its start when the
    file appeared later)."""
    from rclpy.parameter import Parameter
    from std_srvs.srv import Trigger
    made, mods = nodes
    ctx = made["calibrator"].context
    root = tmp_path / "root"
    root.mkdir()
    (tmp_path / "secret.yaml").write_text("orthocal_noise_model:\n")
    (root / "escape").symlink_to(tmp_path)
    over = [Parameter("data_root", value=str(root))]
    cal = mods["calibrator"].Calibrator(context=ctx, namespace="/root_test",
                                        parameter_overrides=over)
    pla = mods["planner"].Planner(context=ctx, namespace="/root_test", parameter_overrides=over)
    try:
        outside = [str(tmp_path / "secret.yaml"), str(tmp_path / "missing.yaml"), "/etc/passwd",
                   "/no/such/file", "../secret.yaml", "../missing.yaml", "escape/secret.yaml",
                   "escape/missing.yaml"]
        for node, names in ((cal, ("bag_dir", "output_dir", "noise_model_file", "model_file")),
                            (pla, ("noise_model_file", "next_pose_from"))):
            for name in names:
                answers = {(r.successful, r.reason) for v in outside
                           for r in node.set_parameters([Parameter(name, value=v)])}
                fault(f"{node.get_name()} `{name}` set to 8 paths outside the data root",
                      "existing, missing, absolute, `..`, through a symlink",
                      f"{len(answers)} distinct answer(s): refused alike",
                      wrong_as_good=any(ok for ok, _ in answers))
                assert answers == {(False, f"{name} must be inside the data root (data_root)")}
        (r,) = cal.set_parameters([Parameter("data_root", value=str(tmp_path))])
        assert not r.successful and cal.get_parameter("data_root").value == str(root)
        # no overwriting of a file orthocal did not write
        notes = root / "notes.yaml"
        notes.write_text("my notes\n")
        (r,) = cal.set_parameters([Parameter("noise_model_file", value="notes.yaml")])
        assert not r.successful and f"{notes} exists and is not an orthocal file" in r.reason
        (r,) = cal.set_parameters([Parameter("noise_model_file", value="later.yaml")])
        assert r.successful
        (root / "later.yaml").write_text("written by someone else\n")
        resp = cal._serve(cal.sv.qualify_noise(cal.p, cal._view()), Trigger.Response())
        assert not resp.success and "later.yaml exists and is not an orthocal file" in resp.message
        fault("qualify_noise onto a file orthocal did not write", "a foreign file at "
              "noise_model_file (when set, and appearing after)", "refused both times; the file "
              "unchanged", lost=int((root / "later.yaml").read_text() != "written by someone "
                                    "else\n" or notes.read_text() != "my notes\n"))
        assert (root / "later.yaml").read_text() == "written by someone else\n"
        assert notes.read_text() == "my notes\n"
    finally:
        cal.close()
        cal.destroy_node()
        pla.destroy_node()
