"""The adaptive-vs-fixed-vs-random study (study/adaptive.py), in its quick form."""
import numpy as np
import pytest

from orthocal_ros.study import adaptive


@pytest.fixture(scope="module")
def result():
    return adaptive.run(adaptive.AdaptiveSettings.quick())


def test_every_method_records_every_pose_count(result):
    s = result["settings"]
    for seed, tr in result["traces"].items():
        for m in ("adaptive", "adaptive_accuracy", "random"):
            assert tr[m].n == list(range(7, s.max_poses + 1)), (seed, m)
        assert tr["detmax"].n == list(s.detmax_sizes)
        for t in tr.values():
            assert np.all(np.isfinite(t.true_rms)) and np.all(np.array(t.true_rms) > 0)


def test_accuracy_planner_predicts_better_than_random(result):
    """Choosing by the predicted accuracy must give a lower predicted bound than random poses
    at the same count, and the prediction must not be far below the realized error."""
    for tr in result["traces"].values():
        assert tr["adaptive_accuracy"].pred_bound[-1] < tr["random"].pred_bound[-1]
        assert tr["adaptive_accuracy"].true_rms[-1] < 1.5 * tr["adaptive_accuracy"].pred_bound[-1]


def test_summary_and_markdown(result):
    S = result["summary"]
    for m in adaptive.METHODS:
        assert S[m]["runs"] == len(result["settings"].seeds)
    assert 0.0 <= S["all_steps_coverage_adaptive_accuracy"] <= 1.0
    text = "\n".join(adaptive.markdown(result))
    assert "| adaptive_accuracy |" in text and "stopping rule" in text
