"""The paper's configuration-2 claim through the ROS pipeline (short version of
scripts/bench_ros_c2_vs_c3.py): do C3-planned calibrations end with a lower parameter error E
than C2-planned ones? The pipeline part (plan with each criterion, calibrate seeded robots,
score against the truth) must work; the claim itself is reported as xfail when the means
disagree with it: the 8-seed benchmark found no significant difference in this setup
(C2 8.4 +- 2.9 mm, C3 8.6 +- 1.7 mm), so a 2-seed test cannot assert it either way."""
import math
import sys
from pathlib import Path

import pytest

pytestmark = [pytest.mark.ros, pytest.mark.slow]
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))


def test_c2_vs_c3_in_configuration_2_through_ros(tmp_path):
    from bench_ros_c2_vs_c3 import run_bench
    rep = run_bench(seeds=[1, 2], poses=18, restarts=3, speed=2.0, workdir=tmp_path,
                    perturbation=0.25, log=lambda *a: None)
    s = rep["summary"]
    assert s["C2"]["n"] == 2 and s["C3"]["n"] == 2, rep["runs"]
    for c in ("C2", "C3"):
        for r in rep["runs"][c]:
            assert math.isfinite(r["E_mm"]) and r["E_mm"] < 50, r
    if not s["C3"]["mean_E_mm"] < s["C2"]["mean_E_mm"]:
        pytest.xfail(f"C3 not better than C2 on these seeds: {s}")
