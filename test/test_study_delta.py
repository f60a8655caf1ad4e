"""`orthocal study --mechanism delta`: the paper's study on the rotary Delta, and what stays the
Orthoglide's."""
import json

import numpy as np
import pytest

from orthocal_ros.model import load_mechanism
from orthocal_ros.study import cli
from orthocal_ros.study.flatness import plane_points, workspace_plane
from orthocal_ros.study.paper import (SECTION5_POSES, StudySettings, joint_unit, minimal_poses,
                                     table1)


def test_minimal_sets_are_one_pose_more_than_a_chains_parameters():
    ortho, delta = load_mechanism("orthoglide"), load_mechanism("delta")
    assert minimal_poses(ortho) == 7            # the paper's seven (sec. 4.1)
    assert minimal_poses(delta) == 9            # 8 parameters a chain (model/delta.py)
    assert SECTION5_POSES >= minimal_poses(delta)
    assert joint_unit(ortho) == "mm" and joint_unit(delta) == "mrad"


def test_the_orthoglides_plane_is_unchanged_and_the_deltas_lies_in_its_box():
    assert np.array_equal(workspace_plane(load_mechanism("orthoglide")), plane_points())
    delta = load_mechanism("delta")
    pts = workspace_plane(delta)
    low, high = delta.workspace_box
    assert len(pts) == 144 and np.all((pts >= low) & (pts <= high))
    assert np.allclose(pts.mean(0), 0.0, atol=5e-3)         # the box's centre
    assert np.all(np.isfinite(delta.inverse(delta.base_to_camera(pts))))


def test_the_vision_comparison_is_refused_for_another_mechanism(capsys):
    with pytest.raises(SystemExit):
        cli.main(["--mechanism", "delta", "--vision-seeds", "2"])
    assert "Orthoglide" in capsys.readouterr().err
    assert cli.default_out("orthoglide") == "study_out"
    assert cli.default_out("delta") == "study_out_delta"


@pytest.mark.slow
def test_quick_delta_study_writes_its_report(tmp_path, capsys):
    assert cli.main(["--quick", "--mechanism", "delta", "--n-seeds", "2",
                     "--out", str(tmp_path)]) == 0
    study = json.loads((tmp_path / "study.json").read_text())
    assert study["settings"]["mechanism"] == "delta"
    for name in ("1", "2"):
        c = study["configurations"][name]
        assert c["chain"] == "arm_1" and c["n_poses"] == 9 and c["unit"] == "mrad"
        for crit in ("C2", "C3"):
            assert np.array(c[crit]["poses_base_mm"]).shape == (9, 3)
            assert len(c[crit]["seeds"]) == 2
        p = c["seed_stats"]["C3-C2"]
        assert p["n"] == 2 and p["rel_low"] <= p["rel_mean"] <= p["rel_high"]
    f = study["flatness"]
    assert f["n_poses"] == 18 and f["chains"] == ["arm_1", "arm_2", "arm_3"]
    assert f["apriori_mm"] > f["optimized_mm"] > 0
    report = (tmp_path / "report.md").read_text()
    assert "mechanism delta" in report and "paper C2 / C3 / E" not in report
    assert "| arm_2 |" in report and "optimizer seeds" in report
    for png in study["figures"].values():
        assert (tmp_path / png).stat().st_size > 10_000
    assert "over 2 optimizer seeds" in capsys.readouterr().out


# The claim of docs/results.md's Delta study, on optimizer seeds its runs did not include
# (101-104; Monte Carlo noise seed 201): on the prototype-style cube (configuration 1), arm_1's
# 9-pose sets optimized with C3 have on average a lower E than those optimized with C2.
# Measured per seed (E(C3 set) / E(C2 set) - 1, full optimizer settings, 1000 simulations):
# seeds 1-8 (`orthocal study --mechanism delta --n-seeds 8`) -10.6 % (95 % t -17.0 .. -4.1 %),
# seeds 9-16 (`scripts/study_seeds.py --config 1 --seed 9`) -1.4 % (-4.3 .. +1.6 %); all 16:
# -6.0 % (-10.0 .. -2.0 %), C3 lower in 13, per-seed range -19.4 .. +3.7 %.
# Asserted: the mean over the 4 seeds is below +3 % (C3's sets not worse than C2's). False-failure
# probability (scripts/study_seeds.failure_probability): 0.02 % by resampling the 16 measured
# differences in fours, 0.4 % resampling only seeds 9-16 (the less favourable batch), 0.9 % by
# the normal approximation (pessimistic here: no measured seed exceeds +3.7 %).
DELTA_CLAIM_MAX_REL = 0.03


@pytest.mark.slow
def test_delta_claim_c3_sets_lower_E_than_c2_sets_in_configuration_1():
    """8 full-size optimizations: 417 s measured on 2 cores shared with other work (load ~10)."""
    st = StudySettings(mechanism="delta", chain=0, n_seeds=4, seed=101)
    rec = table1(st, progress=False, names=("1",))["1"]
    assert rec["chain"] == "arm_1" and rec["n_poses"] == 9
    p = rec["seed_stats"]["C3-C2"]
    assert p["n"] == 4 and rec["C2"]["n_converged"] > 990
    assert p["rel_mean"] < DELTA_CLAIM_MAX_REL, [t["rel"] for t in p["per_seed"]]
