"""study.vision_compare: the quick comparison runs end to end and returns the three E values."""
import numpy as np


def test_quick_comparison_returns_three_E_values():
    from orthocal_ros.study import vision_compare
    r = vision_compare.run(quick=True, seed=1)
    assert set(r["E"]) == {"C3_qualified", "C3_assumed", "C2"}
    for k, e in r["E"].items():
        assert np.isfinite(e) and 0 < e < 0.05, (k, e)
        s = r["sets"][k]
        assert len(s["indices"]) == 7 and s["n_converged"] >= s["n_runs"] - 1
    q = r["qualified_model"]["axes"]
    assert q["z"]["slope"] > q["x"]["slope"]           # depth grows faster than lateral
    lines = vision_compare.markdown(r)
    assert lines[0].startswith("## ") and any("C3, qualified model" in x for x in lines)


def test_qualified_model_by_simulation_depth_worse_than_lateral():
    from orthocal_ros.study.vision_compare import qualified_model
    from orthocal_ros.configurations import configuration_1
    qual = qualified_model(n_poses=4, samples=6, seed=3)
    X = configuration_1().candidates_cam[:50]
    s = qual.model.sigma(X)
    assert np.all(s[:, 2] > s[:, :2].max(axis=1))
    assert qual.anisotropy["z_over_xy_mean"] > 2
