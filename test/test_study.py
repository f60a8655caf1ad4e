"""The study through the command a user runs, and the paper's claims on the reproduced numbers."""
import json

import numpy as np
import pytest

from orthocal_ros.study import cli
from orthocal_ros.study.flatness import plane_points, plane_rms
from orthocal_ros.study.paper import StudySettings, equally_spaced_pool, table1


@pytest.mark.slow
def test_quick_study_writes_report_json_and_figures(tmp_path, capsys):
    assert cli.main(["--quick", "--out", str(tmp_path)]) == 0
    study = json.loads((tmp_path / "study.json").read_text())
    for name in ("1", "2"):
        for crit in ("C2", "C3"):
            r = study["configurations"][name][crit]
            for key in ("C1", "C2", "C3", "E", "mean_camera_distance_mm", "poses_base_mm"):
                assert key in r
            assert np.array(r["poses_base_mm"]).shape == (7, 3)
            assert r["E"] > 0 and np.isfinite(r["C3"])
    f = study["flatness"]
    assert f["apriori_mm"] > f["optimized_mm"] > 0
    assert set(f["table2_C3_mm"]) == {"x_axis", "y_axis", "z_axis"}
    for png in study["figures"].values():
        assert (tmp_path / png).stat().st_size > 10_000
    report = (tmp_path / "report.md").read_text()
    assert "Table 1" in report and "Table 2" in report and "Flatness" in report
    assert "report.md" in capsys.readouterr().out
    page = (tmp_path / "report.html").read_text()            # the same, figures embedded
    assert page.count('src="data:image/png;base64,') == len(study["figures"])
    assert "<td>C3</td>" in page and "<script" not in page


def test_plane_rms_is_zero_on_a_plane_and_the_rms_distance_off_it():
    pts = plane_points()
    assert plane_rms(pts) < 1e-15
    rng = np.random.default_rng(0)
    n = np.array([0.3, -0.2, 1.0]) / np.linalg.norm([0.3, -0.2, 1.0])
    off = rng.choice([-1.0, 1.0], len(pts)) * 1e-4
    assert plane_rms(pts + off[:, None] * n) == pytest.approx(1e-4, rel=0.05)


def test_equally_spaced_pool_is_maximin_spread():
    grid = np.stack(np.meshgrid(*[np.linspace(0, 1, 11)] * 3, indexing="ij"), -1).reshape(-1, 3)
    pool = equally_spaced_pool(grid, 50)
    d = np.linalg.norm(pool[:, None] - pool[None], axis=-1) + np.eye(50) * 9
    assert len(np.unique(pool, axis=0)) == 50 and d.min() >= 0.2


@pytest.mark.slow
def test_paper_claims_table1():
    """Sec. 4.2-4.3 claims with the full candidate grids and 1000 simulations per set."""
    res = table1(StudySettings(restarts=20, n_sim=1000), progress=False)
    one, two = res["1"], res["2"]
    # configuration 1: the same set, or E within 15 %
    e1 = abs(one["C3"]["E"] - one["C2"]["E"]) / max(one["C2"]["E"], one["C3"]["E"])
    assert one["same_sets"] or e1 < 0.15, (one["C2"]["E"], one["C3"]["E"])
    # configuration 2: C3 at least 15 % lower, E at least 25 % lower, closer to the camera
    assert two["C3_reduction"] >= 0.15
    assert two["E_reduction"] >= 0.25
    assert two["C3"]["mean_camera_distance_mm"] < two["C2"]["mean_camera_distance_mm"]


# The claim of docs/results.md's vision section, on campaigns its 20 did not include
# (seeds 100-104): C3 with the qualified camera model picks 7-pose sets whose E is on average
# lower than the best C2 set's (measured over campaigns 0-19: -11.3 %, 95 % t interval
# -15.8 .. -6.7 %, lower in 19 of 20).
# Asserted: the mean relative difference over these 5 campaigns is below +3 %. False-failure
# probability, by resampling the 20 measured campaigns' relative differences in fives: 0.4 %.
VISION_CLAIM_MAX_REL = 0.03


@pytest.mark.slow
def test_vision_claim_c3_lowers_E_against_c2(tmp_path):
    assert cli.main(["--quick", "--out", str(tmp_path), "--vision-seeds", "5",
                     "--vision-first-seed", "100", "--vision-variants", "C2", "C3_rep"]) == 0
    study = json.loads((tmp_path / "study.json").read_text())
    v = study["vision"]
    assert [r["seed"] for r in v["seeds"]] == [100, 101, 102, 103, 104]
    p = v["paired"]["C3_rep-C2"]
    assert p["n"] == 5 and len(p["per_seed"]) == 5
    assert p["rel_mean"] < VISION_CLAIM_MAX_REL, p
    report = (tmp_path / "report.md").read_text()
    assert "over independent campaigns" in report and "| C3_rep-C2 |" in report
    assert (tmp_path / "vision_sigma.png").stat().st_size > 10_000
