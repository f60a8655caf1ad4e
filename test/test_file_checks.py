"""Every file a parameter names is checked as a whole before it is used (ROS-free): each
field of a calibration result (model_file, next_pose_from) and of a noise model
(noise_model_file) broken in turn, for each mechanism, through every reader: one line that
names what is wrong, never another exception; the same model for a file that only orders
its fields differently; a file changed on disk after it was set refuses the next start."""
import numpy as np
import pytest

from broken_files import (MECHANISMS, NOISE_CASES, RESULT_CASES, SAME_MODEL, noise_doc,
                          params_of, result_doc, write_case)
from orthocal_ros.calibrator import adaptive
from orthocal_ros.calibrator import services as cs
from orthocal_ros.calibrator import settings as cst
from orthocal_ros.errors import InvalidInputError
from orthocal_ros.model.perturbation import perturbed_model
from orthocal_ros.model.plausible import MAX_HOME_OFFSET, home_offset
from orthocal_ros.noise import configurations
from orthocal_ros.noise.qualify import load_noise_model
from orthocal_ros.nodes.planner import PARAMS as PLANNER_PARAMS
from orthocal_ros.nodes.planner import check_plan_params
from orthocal_ros.parameters import defaults
from orthocal_ros.records import results


@pytest.fixture(scope="module", params=MECHANISMS)
def good(request):
    return request.param, *result_doc(request.param)


def _one_line(text):
    assert text and "\n" not in text and "Traceback" not in text, text
    return text


def _calibrator(tmp_path, mechanism, **kw):
    return {**defaults(cst.PARAMS), "mechanism": mechanism, "data_root": str(tmp_path),
            "bag_dir": "bags", "output_dir": "results", **kw}


def _planner(tmp_path, mechanism, **kw):
    return {**defaults(PLANNER_PARAMS), "mechanism": mechanism, "data_root": str(tmp_path),
            "tempering_walks": 0, **kw}


def test_the_good_file_is_the_identified_model_in_every_reader(good, tmp_path):
    mechanism, doc, truth = good
    path = write_case(tmp_path / "good.yaml", doc, lambda d: d)
    model, _ = results.checked_model(path, mechanism)
    np.testing.assert_allclose(model.params, truth.params, atol=1e-8)
    assert cst.check_params(_calibrator(tmp_path, mechanism, model_file="good.yaml")) is None
    assert check_plan_params(_planner(tmp_path, mechanism, next_pose_from="good.yaml")) is None
    X, q, est, n, P = adaptive.samples_of(path, 1, mechanism)
    assert len(X) == len(q) == len(P) == 20 and np.allclose(est.params, model.params)


@pytest.mark.parametrize("case", RESULT_CASES, ids=[c[0] for c in RESULT_CASES])
def test_a_broken_result_is_refused_with_one_line_by_every_reader(good, case, tmp_path):
    mechanism, doc, _ = good
    name, edit, says = case
    path = write_case(tmp_path / f"{name}.yaml", doc, edit)
    with pytest.raises(InvalidInputError) as err:
        results.checked_model(path, mechanism)
    assert says in _one_line(str(err.value)) and str(path) in str(err.value)
    why = cst.check_params(_calibrator(tmp_path, mechanism, model_file=path.name))
    assert _one_line(why).startswith("model_file: ") and says in why
    why = check_plan_params(_planner(tmp_path, mechanism, next_pose_from=path.name))
    assert _one_line(why).startswith("next_pose_from: ") and says in why
    with pytest.raises(InvalidInputError):
        adaptive.next_pose_query(path, 1, mechanism=mechanism)


@pytest.mark.parametrize("case", SAME_MODEL, ids=[c[0] for c in SAME_MODEL])
def test_a_file_ordered_otherwise_is_the_same_model(good, case, tmp_path):
    """Values are read by name: another order of parameter_order, of a chain's keys or of the
    chains changes nothing (a permutation of the names maps one to one)."""
    mechanism, doc, truth = good
    path = write_case(tmp_path / "other_order.yaml", doc, case[1])
    model, _ = results.checked_model(path, mechanism)
    np.testing.assert_array_equal(model.params, params_of(doc))


@pytest.mark.parametrize("state", ["cancelled", "partial"])
def test_a_cancelled_or_partial_run_is_no_model_but_its_samples_go_on(good, state, tmp_path):
    mechanism, doc, _ = good
    write_case(tmp_path / "c.yaml", doc, lambda d: {**d, "run": {**d["run"],
                                                                   "state": state}})
    why = cst.check_params(_calibrator(tmp_path, mechanism, model_file="c.yaml"))
    assert f"run.state is '{state}', not done" in _one_line(why)
    assert check_plan_params(_planner(tmp_path, mechanism, next_pose_from="c.yaml")) is None


def test_home_offset_bound_holds_every_seeded_truth_at_perturbation_3():
    """The bound of the direct-model check at home is no calibrated robot's: seeded truths
    three times as far off as the simulator's default all pass it."""
    for mechanism in MECHANISMS + ("linear_delta",):
        nominal = configurations.nominal(mechanism)
        worst = max(home_offset(perturbed_model(nominal, s, 3.0), nominal) for s in range(20))
        assert worst < MAX_HOME_OFFSET / 1.5, (mechanism, worst)


# ------------------------------------------------------------------------- noise models
@pytest.mark.parametrize("case", NOISE_CASES, ids=[c[0] for c in NOISE_CASES])
def test_a_broken_noise_model_is_refused_with_one_line(case, tmp_path):
    name, edit, says = case
    path = write_case(tmp_path / f"{name}.yaml", noise_doc(tmp_path), edit)
    with pytest.raises(InvalidInputError) as err:
        load_noise_model(path)
    assert says in _one_line(str(err.value))
    why = check_plan_params(_planner(tmp_path, "orthoglide", noise_model_file=path.name))
    assert _one_line(why).startswith("noise_model_file does not load") and says in why


def test_the_good_and_older_noise_models_load(tmp_path):
    doc = noise_doc(tmp_path)
    m = load_noise_model(write_case(tmp_path / "n.yaml", doc, lambda d: d))
    assert m.valid_distance == (0.3, 1.0) and m.systematic.ratio == (0.3, 0.3, 0.3)
    v1 = {"orthocal_noise_model": {k: v for k, v in doc["orthocal_noise_model"].items()
                                   if k not in ("systematic", "random_bound")}}
    v1["orthocal_noise_model"]["format_version"] = 1
    m1 = load_noise_model(write_case(tmp_path / "v1.yaml", v1, lambda d: d))
    assert (m1.intercepts, m1.slopes, m1.systematic) == (m.intercepts, m.slopes, None)
    assert check_plan_params(_planner(tmp_path, "orthoglide", noise_model_file="v1.yaml")) \
        is None


# ------------------------------------------------------- the calibrator's model in use
def test_a_model_file_changed_on_disk_refuses_the_next_start(tmp_path):
    doc, _ = result_doc("orthoglide")
    path = write_case(tmp_path / "cal.yaml", doc, lambda d: d)
    p = _calibrator(tmp_path, "orthoglide", model_file="cal.yaml")
    sv = cs.CalibratorServices(p)
    sv.plan = configurations.context(1, (0, 1, 2))[0].candidates_base[:8]
    for name in ("state_error", "length_negative", "not_yaml"):
        write_case(path, doc, RESULT_CASES_BY_ID[name])
        ans = sv.calibrate(p, cs.NodeView())
        assert not ans.ok and "refused: cannot start" in ans.message and "cal.yaml" in ans.message
        assert not sv.qualify_noise(p, cs.NodeView()).ok
        # the file broke between the check at set time and the change: the model stays
        assert [a.text for a in sv.apply(p, {"model_file"})] == [sv.model_why]
        assert "the model in use stays" in _one_line(sv.model_why)
        assert sv.model_label == "cal.yaml"          # as set
    write_case(path, doc, dict(SAME_MODEL)["order_reversed"])     # set again: taken
    assert sv.apply(p, {"model_file"}) == [] and sv.model_why is None
    write_case(path, doc, _nudged)                   # a good file, but not the one checked
    ans = sv.calibrate(p, cs.NodeView())
    assert not ans.ok and "changed on disk since it was set" in ans.message


def _nudged(doc):
    for vals in (doc["parameters"], doc["identification"]["parameters"]):
        vals[next(iter(vals))]["psi"] += 1e-4
    return doc


RESULT_CASES_BY_ID = {c[0]: c[1] for c in RESULT_CASES}
