"""Positioning accuracy on held-out poses: the noise-corrected RMS covers the true one."""
import numpy as np
import pytest

from orthocal_ros.noise.configurations import context, reachable_candidates
from orthocal_ros.errors import InvalidInputError
from orthocal_ros.sim.camera import CameraSim
from orthocal_ros.sim.robot import true_model
from orthocal_ros.estimate.validation import held_out_poses, positioning_report


def test_held_out_poses_avoid_the_plan_and_are_seeded():
    cfg, _ = context(1, (0, 1, 2))
    plan = cfg.candidates_base[::97]
    a = held_out_poses(cfg.candidates_base, 12, seed=3, exclude_base=plan, min_distance=0.03)
    b = held_out_poses(cfg.candidates_base, 12, seed=3, exclude_base=plan, min_distance=0.03)
    np.testing.assert_array_equal(a, b)
    d = np.linalg.norm(a[:, None] - plan[None], axis=-1).min(1)
    assert np.all(d >= 0.03)
    with pytest.raises(InvalidInputError, match="held-out"):
        held_out_poses(cfg.candidates_base, 12, seed=3, exclude_base=plan, min_distance=1.0)


def _measure(model_in_use, truth, cfg, P, n_avg, rng_seed):
    """Command P with model_in_use, measure the true board n_avg times, average."""
    cam = CameraSim(cfg.camera_noise, seed=rng_seed)
    X_cmd = model_in_use.base_to_camera(P)
    q = model_in_use.inverse(X_cmd)
    X_true = truth.direct(q, X0_cam=X_cmd)
    meas = np.array([[cam.measure(truth.camera_to_base(x))[0] for x in X_true]
                     for _ in range(n_avg)])
    var = meas.var(0, ddof=1) / n_avg
    return X_true, meas.mean(0), var


@pytest.mark.parametrize("scale, min_cover", [(1.0, 0.9), (0.02, 0.75), (0.0, 0.9)])
def test_corrected_rms_covers_the_true_error_across_seeds(scale, min_cover):
    """Model in use = truth + scale * (nominal - truth): mm errors (1.0), errors at the camera's
    noise floor (0.02: ~0.1 mm true vs 0.14 mm of averaged camera noise) and none (0.0). The
    95 % interval of the noise-corrected RMS held the true RMS in 100 %, 87 % and 100 % of 100
    seeds; asserted over 40 fixed seeds with margin (the interval is approximate near the floor,
    where 10 positions per pose estimate the camera variance poorly)."""
    cfg, _ = context(1, (0, 1, 2))
    keep = cfg.candidates_base[reachable_candidates(cfg)]
    covered, raw = 0, []
    for seed in range(40):
        truth = true_model(seed)
        model = truth.with_params(truth.params + scale * (cfg.model.params - truth.params))
        P = held_out_poses(keep, 15, seed=seed)
        X_true, X_meas, var = _measure(model, truth, cfg, P, 10, seed)
        rep = positioning_report(P, X_meas, model, var)
        true_rms = np.sqrt(np.mean(np.sum((model.camera_to_base(X_true) - P) ** 2, 1)))
        lo, hi = rep["rms_corrected_95_m"]
        covered += lo - 1e-12 <= true_rms <= hi + 1e-12
        raw.append(rep["rms_m"])
    assert covered >= min_cover * 40
    if scale == 1.0:
        assert np.median(raw) > 1e-3                 # the uncalibrated robot: mm errors


def test_report_shapes_and_errors():
    cfg, _ = context(1, (0, 1, 2))
    P = np.zeros((4, 3))
    X = cfg.model.base_to_camera(P + [1e-3, 0, 0])
    rep = positioning_report(P, X, cfg.model)
    assert rep["rms_m"] == pytest.approx(1e-3) and rep["max_m"] == pytest.approx(1e-3)
    np.testing.assert_allclose(rep["mean_m"], [1e-3, 0, 0], atol=1e-15)
    assert "rms_corrected_m" not in rep
    with pytest.raises(InvalidInputError):
        positioning_report(P, X[:3], cfg.model)


def test_model_from_result_loads_the_identified_model_and_refuses_bad_files(tmp_path):
    import yaml
    from orthocal_ros.records import results
    from orthocal_ros.samples.settings import RunSettings
    from orthocal_ros.samples.store import Sample, SampleStore
    cfg, s = context(1, (0, 1, 2))
    truth = true_model(5)
    P = held_out_poses(cfg.candidates_base, 20, seed=1)
    X = truth.base_to_camera(P)
    q = truth.inverse(X)
    store = SampleStore()
    for k in range(len(P)):
        store.add(Sample(k, P[k], 0, 0, 0, 0, 1, X[k], q[k]))
    settings = RunSettings()
    ident = results.identify_samples(store, settings)
    path = results.write_result(tmp_path / "r.yaml",
                                results.build_result(ident, store, settings, P))
    model = results.model_from_result(path, cfg.model)
    np.testing.assert_allclose(model.params, truth.params, atol=1e-9)
    bad = tmp_path / "bad.yaml"
    for text, why in (("[1, 2]", "not an orthocal result"), ("schema: other", "not an orthocal"),
                      (f"schema: {results.SCHEMA}\nparameters: {{}}", "run.state is missing")):
        bad.write_text(text)
        with pytest.raises(InvalidInputError, match=why):
            results.model_from_result(bad, cfg.model)
    with pytest.raises(InvalidInputError, match="cannot read"):
        results.model_from_result(tmp_path / "missing.yaml", cfg.model)
    doc = yaml.safe_load(path.read_text())
    doc["parameters"]["x_axis"]["L"] = float("nan")
    bad.write_text(yaml.safe_dump(doc))
    with pytest.raises(InvalidInputError, match="not a finite number"):
        results.model_from_result(bad, cfg.model)
