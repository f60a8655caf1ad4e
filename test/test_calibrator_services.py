"""The calibrator's service decisions without ROS (calibrator/services.py): one run at a time,
refusals that say what to do, the model in use, validate poses held out of the plan, cancel."""
import numpy as np
import pytest

from orthocal_ros.calibrator import services as cs
from orthocal_ros.calibrator import settings as cst
from orthocal_ros.noise import configurations
from orthocal_ros.records import results
from orthocal_ros.sim.robot import true_model
from orthocal_ros.parameters import defaults
from orthocal_ros.calibrator.actions import Finish
from orthocal_ros.calibrator.qualification import qualification_poses

PLAN = qualification_poses(1, 8)


def params(tmp_path, **kw):
    p = defaults(cst.PARAMS)
    p.update(data_root=str(tmp_path), bag_dir=str(tmp_path / "bags"),
             output_dir=str(tmp_path / "results"), **kw)
    return p


def identified_result(tmp_path, seed=2):
    """A result YAML whose parameters are a seeded truth (as if identified exactly)."""
    truth = true_model(seed)
    res = {"schema": results.SCHEMA, "run": {"name": "cal", "state": "done"},
           "mechanism": "orthoglide", "configuration": 1,
           "identification": {"parameter_order": ["L", "mb_x", "mb_y", "mb_z", "psi", "theta"]},
           "parameters": {c: dict(zip(["L", "mb_x", "mb_y", "mb_z", "psi", "theta"],
                                      map(float, truth.params[j])))
                          for j, c in enumerate(("x_axis", "y_axis", "z_axis"))}}
    path = tmp_path / "cal.yaml"
    results.write_result(path, res)
    return path, truth


def test_one_run_at_a_time_and_refusals_say_what_to_do(tmp_path):
    p = params(tmp_path)
    sv = cs.CalibratorServices(p)
    assert "call plan_poses first" in sv.calibrate_refusal(False, "/orthocal/planned_poses")
    assert sv.calibrate_refusal(True, "x") is None               # follow mode needs no plan
    sv.plan = PLAN
    assert sv.calibrate_refusal(False, "x") is None
    run = sv.new_run(p, "planned", "r", "bags/r", 0.0, None)
    assert sv.active() is run
    why = sv.calibrate_refusal(False, "x")
    assert "run r is in progress" in why and "cancel" in why
    assert not sv.qualify_noise(p, cs.NodeView()).ok
    assert "a run is in progress" in sv.parameter_refusal({"model_file": ""}, p)
    assert sv.parameter_refusal({"move_timeout": 2.0}, {**p, "move_timeout": 2.0}) is None
    assert sv.parameter_refusal({"camera_frame": "/cam"}, {**p, "camera_frame": "/cam"})
    ans = sv.cancel()
    assert ans.ok and ans.run is run and run.state == "cancelled" and "bag bags/r" in ans.message
    assert [a for a in ans.actions if isinstance(a, Finish)]
    assert sv.active() is None and not sv.cancel().ok
    ans = sv.identify()
    assert not ans.ok and "no samples yet" in ans.message


def test_model_file_is_checked_when_set_and_commands_with_its_inverse(tmp_path):
    p = params(tmp_path)
    bad = tmp_path / "bad.yaml"
    bad.write_text("schema: something/else\n")
    why = cst.check_params({**p, "model_file": str(bad)})
    assert why.startswith("model_file:") and "not an orthocal result" in why
    assert "cannot read" in cst.check_params({**p, "model_file": str(tmp_path / "none.yaml")})
    path, truth = identified_result(tmp_path)
    assert cst.check_params({**p, "model_file": str(path)}) is None
    sv = cs.CalibratorServices({**p, "model_file": str(path)})
    P = PLAN[3]
    assert np.allclose(sv.q_cmd_of(P), truth.inverse(truth.base_to_camera(P)), atol=1e-12)
    assert sv.model_label == str(path)
    sv.load_model(p)                                             # back to the a-priori model
    assert np.allclose(sv.q_cmd_of(P), configurations.commanded_joints(1, P), atol=1e-15)


def test_validate_poses_are_held_out_of_the_plan_and_seeded(tmp_path):
    p = params(tmp_path, validate_count=12)
    sv = cs.CalibratorServices(p)
    sv.plan = PLAN
    a, b = sv.validate_poses(p), sv.validate_poses(p)
    assert a.shape == (12, 3) and np.array_equal(a, b)
    assert np.linalg.norm(a[:, None] - PLAN[None], axis=-1).min() >= cst.VALIDATE_MIN_DISTANCE
    assert not np.array_equal(a, sv.validate_poses({**p, "validate_seed": 1}))
    v = sv.new_run(p, "validation", "v", "bags/v", 0.0, None, poses=a)
    assert sv.active() is v and "validation v is in progress" in sv.busy()
    ans = sv.cancel()
    assert ans.ok and ans.run is v and "cancelled validation v" in ans.message


def test_joint_names_and_frames_are_checked():
    p = defaults(cst.PARAMS)
    assert cst.check_params({**p, "joint_names": ["a", "a", "b"]}).startswith("joint_names")
    assert cst.check_params({**p, "joint_names": ["a", "b"]}).startswith("joint_names")
    assert cst.check_params({**p, "base_frame": ""}).startswith("base_frame")
    assert cst.check_params({**p, "camera_frame": "camera_optical_frame"}) is None
    assert cst.PARAMS["trajectory_topic"].read_only


@pytest.mark.parametrize("name", ["run 1", "-rf", ".hidden", "a/b", "..", "x\ny", "é", "a" * 101])
def test_run_name_outside_the_safe_set_is_refused(name):
    from orthocal_ros.calibrator.settings import PARAMS, check_params
    from orthocal_ros.parameters import defaults
    why = check_params({**defaults(PARAMS), "run_name": name})
    assert why and why.startswith("run_name must be letters, digits")


def test_safe_run_names_are_accepted():
    from orthocal_ros.calibrator.settings import PARAMS, check_params
    from orthocal_ros.parameters import defaults
    for name in ("", "live", "cell_3.run-2", "2026-12-15_run"):
        assert check_params({**defaults(PARAMS), "run_name": name}) is None


def test_a_refused_start_leaves_no_journal(tmp_path):
    """An output_dir that cannot be made (here: a file) refuses the run before its bag is
    opened, so no orphan journal is left in bag_dir."""
    from orthocal_ros.calibrator.services import CalibratorServices
    from orthocal_ros.calibrator.settings import PARAMS
    blocker = tmp_path / "results"
    blocker.write_text("not a folder")
    p = {**defaults(PARAMS), "data_root": str(tmp_path), "bag_dir": "bags",
         "output_dir": "results"}
    sv = CalibratorServices(p)
    with pytest.raises(OSError):
        sv.prepare(p, False, "run")
    assert not any((tmp_path / "bags").glob("*"))


# ------------------------------------------------------------------------------ data root
PATH_PARAMS = ("bag_dir", "output_dir", "noise_model_file", "model_file")


def _outside_values(tmp_path):
    """Paths outside the data root tmp_path/root: existing and missing, absolute, with '..',
    and through symlinks inside the root that point outside."""
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "exists.yaml").write_text("schema: orthocal.calibration/1\n")
    root = tmp_path / "root"
    root.mkdir()
    (root / "to_outside").symlink_to(outside)
    (root / "dangling").symlink_to(tmp_path / "nowhere")
    return root, [str(outside / "exists.yaml"), str(outside / "missing.yaml"), str(outside),
                  "/etc/hostname", "/no/such/dir/x.yaml", "../outside/exists.yaml",
                  "../outside/missing.yaml", "../../../etc/passwd", "sub/../../outside",
                  "to_outside/exists.yaml", "to_outside/missing.yaml", "dangling/x",
                  str(root / "to_outside" / "exists.yaml")]


@pytest.mark.parametrize("name", PATH_PARAMS)
def test_a_path_outside_the_data_root_gets_one_answer_whatever_exists(tmp_path, name):
    root, values = _outside_values(tmp_path)
    p = {**defaults(cst.PARAMS), "data_root": str(root)}
    answers = {cst.check_params({**p, name: v}) for v in values}
    assert answers == {f"{name} must be inside the data root (data_root)"}


def test_paths_inside_the_data_root_resolve_relative_to_it(tmp_path):
    root = tmp_path / "root"
    (root / "data").mkdir(parents=True)
    p = {**defaults(cst.PARAMS), "data_root": str(root), "bag_dir": "data/bags",
         "output_dir": str(root / "data" / "results")}
    assert cst.check_params(p) is None
    paths = cst.resolve_paths(p)
    assert paths["bag_dir"] == root / "data" / "bags"
    assert paths["noise_model_file"] == root / "data" / "results" / "noise_model.yaml"
    assert paths["model_file"] is None
    sv = cs.CalibratorServices(p)
    name, bag, _ = sv.prepare(p, False, "run")
    assert bag == root / "data" / "bags" / "run" and (root / "data" / "results").is_dir()
    # inside the root a missing model file may say so (that reveals nothing outside)
    why = cst.check_params({**p, "model_file": "results/none.yaml"})
    assert why.startswith("model_file: cannot read the result")
    # the default root is the working directory
    default = cst.resolve_paths({**p, "data_root": "", "bag_dir": "b", "output_dir": "r"})
    assert default["bag_dir"].parent == cst.files.data_root("").real
    assert cst.check_params({**p, "data_root": str(tmp_path / "none")}).startswith(
        "data_root must be an existing folder")
    assert cst.PARAMS["data_root"].read_only


def test_a_symlink_changed_after_the_parameter_was_set_is_refused_at_the_start(tmp_path):
    root, _ = _outside_values(tmp_path)
    (root / "bags").mkdir()
    p = {**defaults(cst.PARAMS), "data_root": str(root), "bag_dir": "bags/link"}
    sv = cs.CalibratorServices(p)
    assert cst.check_params(p) is None
    (root / "bags" / "link").symlink_to(tmp_path / "outside")
    sv.plan = PLAN
    with pytest.raises(cst.OrthocalError, match="bag_dir must be inside the data root"):
        sv.prepare(p, False, "run")
    assert list((tmp_path / "outside").iterdir()) == [tmp_path / "outside" / "exists.yaml"]


def test_noise_model_file_never_names_a_file_orthocal_did_not_write(tmp_path):
    p = params(tmp_path)
    foreign = tmp_path / "notes.yaml"
    foreign.write_text("my: notes\n")
    why = cst.check_params({**p, "noise_model_file": "notes.yaml"})
    assert why == (f"noise_model_file: {foreign} exists and is not an orthocal file of this "
                   "kind (orthocal_noise_model expected); orthocal does not overwrite files it "
                   "did not write: choose another path or move that file")
    # a calibration result is not a noise model either; a folder neither
    path, _ = identified_result(tmp_path)
    assert "not an orthocal file" in cst.check_params({**p, "noise_model_file": str(path)})
    assert "is a folder" in cst.check_params({**p, "noise_model_file": str(tmp_path)})
    # an orthocal noise model may be replaced; a new file is fine
    from orthocal_ros.noise.qualify import QualifiedNoiseModel, save_noise_model
    old = save_noise_model(tmp_path / "old.yaml", QualifiedNoiseModel((1e-5,) * 3, (1e-5,) * 3))
    assert cst.check_params({**p, "noise_model_file": str(old)}) is None
    assert cst.check_params({**p, "noise_model_file": "new.yaml"}) is None
    # the default (output_dir/noise_model.yaml) is checked when output_dir changes
    (tmp_path / "elsewhere").mkdir()
    (tmp_path / "elsewhere" / "noise_model.yaml").write_text("x: 1\n")
    q = {**p, "output_dir": "elsewhere"}
    assert "not an orthocal file" in cst.check_params(q, {"output_dir"})
    assert cst.check_params(q, {"tick_hz"}) is None        # other changes are not blocked by it
    # a foreign file that appears after the parameter was set: qualify_noise refuses to start
    p = {**p, "noise_model_file": "later.yaml"}
    sv = cs.CalibratorServices(p)
    (tmp_path / "later.yaml").write_text("mine\n")
    ans = sv.qualify_noise(p, cs.NodeView())
    assert ans.run is None and "later.yaml exists and is not an orthocal file" in ans.message
    assert (tmp_path / "later.yaml").read_text() == "mine\n"


def test_result_files_are_written_atomically_and_only_over_orthocal_files(tmp_path, monkeypatch):
    from orthocal_ros import files
    path, _ = identified_result(tmp_path)
    res = results.load_result(path)
    results.write_result(path, res)                       # an orthocal result: replaced
    foreign = tmp_path / "foreign.yaml"
    foreign.write_text("schema: someone.else/1\n")
    with pytest.raises(files.FileRefusedError, match="foreign.yaml exists and is not"):
        results.write_result(foreign, res)
    assert foreign.read_text() == "schema: someone.else/1\n"
    # a full disk during the write: the old file stays whole, no temporary is left
    before = path.read_text()

    def full(fd):
        raise OSError(28, "No space left on device")
    monkeypatch.setattr(files.os, "fsync", full)
    with pytest.raises(OSError, match="No space left"):
        results.write_result(path, {**res, "residual_rms_m": 1.0})
    assert path.read_text() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cal.yaml", "foreign.yaml"]


# ------------------------------------------------------- every run mode: one factory, one root
def _monitorable_result(root):
    """A result YAML (inside `root`) a monitor can take as the model in use: the seeded truth's
    parameters, the plan's poses as its samples (what calibration_covariance reads)."""
    path, truth = identified_result(root)
    res = results.load_result(path)
    res.update(configuration=1, settings={"samples_per_pose": 6}, pose_set={"samples": [
        {"X_cam": truth.base_to_camera(P).tolist()} for P in qualification_poses(1, 12)]})
    results.write_result(path, res)
    return path


@pytest.mark.parametrize("mode", ["planned", "adaptive", "monitor", "watch", "validation"])
def test_every_run_mode_writes_its_result_inside_the_data_root(tmp_path, monkeypatch, mode):
    """With a data_root other than the working directory, relative output_dir and model_file
    resolve inside the data root for every run mode (adaptive, monitor and watch results were
    written at output_dir relative to the working directory)."""
    root, elsewhere = tmp_path / "root", tmp_path / "elsewhere"
    root.mkdir(), elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    _monitorable_result(root)
    p = {**defaults(cst.PARAMS), "data_root": str(root), "bag_dir": "bags",
         "output_dir": "results", "model_file": "cal.yaml",
         "run_mode": "planned" if mode == "validation" else mode}
    assert cst.check_params(p) is None
    sv = cs.CalibratorServices(p)
    sv.plan = PLAN
    name, bag, poses = sv.prepare(p, mode == "validation", "run")
    run = sv.new_run(p, mode, name, bag, 0.0, None, poses)
    assert run.result_path == root.resolve() / "results" / f"{name}.yaml"
    assert sv.active() is run and str(run.bag).startswith(str(root.resolve()))


def test_a_validation_bag_records_what_the_validation_uses_stamped_at_its_start(tmp_path):
    """A validation bag's planned_poses are the held-out poses it visits, recorded when it
    starts (before: the calibration's plan as it arrived, tens of seconds earlier, so the
    bag's time range began long before its data). A calibration run still records its plan
    as it came."""
    from orthocal_ros.calibrator.actions import Record, RecordPlan, Then
    p = params(tmp_path)
    sv = cs.CalibratorServices(p)
    t_plan = 1_000_000_000                          # the plan arrived long before
    sv.plan_received(p, p["base_frame"], PLAN, b"plan", t_plan)
    t_start, stamp = 60_000_000_000, 59_000_000_000
    view = cs.NodeView(clock=lambda: (100.0, stamp))
    opened = []
    ans = sv.validate(p, cs.NodeView(clock=lambda: (100.0, stamp), open_bag=lambda path, name: (
        opened.append(path) or [("tf_static", b"tf", t_start)])))
    assert ans.ok and opened and ans.run is sv.val
    plans = [a for a in ans.actions if isinstance(a, (Record, RecordPlan))
             and getattr(a, "name", "planned_poses") == "planned_poses"]
    assert len(plans) == 1 and isinstance(plans[0], RecordPlan), plans
    assert np.array_equal(plans[0].poses, sv.val.planned) and plans[0].stamp_ns == stamp
    assert all(a.t_ns >= t_start for a in ans.actions if isinstance(a, Record))
    assert ans.actions.index(plans[0]) == 0 and isinstance(ans.actions[-1], Then)
    sv.cancel()
    ans = sv.calibrate(p, view)
    assert ans.ok and ans.actions[0] == Record("planned_poses", b"plan", t_plan)


@pytest.mark.parametrize("kind", ["planned", "qualification"])
def test_a_board_pose_in_another_frame_goes_to_the_active_run_and_is_logged(tmp_path, kind):
    """A calibration run keeps the refusal for its timeout's reason; a qualification (and no
    run at all) only logs it; neither feeds the reading nor records it."""
    from orthocal_ros.calibrator.actions import Log, Record, Then
    from orthocal_ros.calibrator.readings import Message
    p = params(tmp_path)
    sv = cs.CalibratorServices(p)
    sv.plan = PLAN
    run = sv.new_run(p, kind, "r", "bags/r", 0.0, None)
    m = Message("board_pose", 1, "cam", 1, (np.zeros(3), np.eye(3) * 1e-8), None, b"", 1)
    r, actions = sv.stream(p, m, 0, 0.0)
    assert r is run and not [a for a in actions if isinstance(a, (Record, Then))]
    logs = [a for a in actions if isinstance(a, Log)]
    assert len(logs) == 1 and logs[0].severity == "error" and logs[0].throttle_s == 1.0
    assert "frame 'cam'" in logs[0].text and "camera_frame" in logs[0].text
    if kind == "planned":
        assert logs[0].text.startswith("refusing a board_pose message") and "board_pose" in (
            run.refusals.latest)
    else:
        assert logs[0].text.startswith("ignoring a board_pose message")
