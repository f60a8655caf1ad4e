"""`orthocal study --mechanism hexapod` (study/hexapod.py): the three-point pose against scipy,
the points measurement's noise, the study's report through the command, and docs/results.md's
claims on optimizer seeds its run did not use."""
import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from orthocal_ros.noise import configurations
from orthocal_ros.study import cli
from orthocal_ros.study import hexapod as hx
from orthocal_ros.study.paper import StudySettings


@pytest.fixture(scope="module")
def cfg():
    return configurations.configuration("1", mechanism="hexapod")


def test_points_to_pose_is_kabsch_as_scipy_computes_it(cfg):
    """Exact points give the pose back (1e-12); noisy ones the rotation scipy's align_vectors
    finds pose by pose, and the centroid's position."""
    rng = np.random.default_rng(0)
    X = cfg.candidates_cam[rng.choice(len(cfg.candidates_cam), 50, replace=False)]
    P = hx.board_points(X)
    assert P.shape == (50, 3, 3)
    np.testing.assert_allclose(hx.points_to_pose(P), X, atol=1e-12)
    Pn = P + rng.standard_normal(P.shape) * 2e-3
    Xn = hx.points_to_pose(Pn)
    b = hx.BOARD_POINTS - hx.BOARD_POINTS.mean(0)
    for i in range(50):
        R, _ = Rotation.align_vectors(Pn[i] - Pn[i].mean(0), b)
        np.testing.assert_allclose(Xn[i, 3:], R.as_rotvec(), atol=1e-10)
        np.testing.assert_allclose(Xn[i, :3] + R.apply(hx.BOARD_POINTS.mean(0)), Pn[i].mean(0),
                                   atol=1e-12)


def test_each_measurement_has_its_noise(cfg):
    """The pose measurement's spread is the pose model's (position and left rotation, 10 %);
    the points measurement's position at the board's centroid has the camera's position
    sigma / sqrt(3) there (the centroid of three independent points, 10 %)."""
    rng = np.random.default_rng(1)
    X = cfg.candidates_cam[rng.choice(len(cfg.candidates_cam), 4, replace=False)]
    n = 4000
    Y = hx.measured_poses(X, cfg.camera_noise, "pose", n, rng)
    for i in range(4):
        dth = (Rotation.from_rotvec(Y[:, i, 3:]) * Rotation.from_rotvec(X[i, 3:]).inv()
               ).as_rotvec()
        np.testing.assert_allclose(dth.std(0), cfg.camera_noise.rotation.sigma(X[i]), rtol=0.1)
        np.testing.assert_allclose(Y[:, i, :3].std(0), cfg.camera_noise.position.sigma(X[i, :3]),
                                   rtol=0.1)
    Z = hx.measured_poses(X, cfg.camera_noise, "points", n, rng)
    for i in range(4):
        R = Rotation.from_rotvec(Z[:, i, 3:])
        centroid = Z[:, i, :3] + R.apply(hx.BOARD_POINTS.mean(0))
        sig = np.sqrt(np.mean(cfg.camera_noise.position.sigma(hx.board_points(X[i])) ** 2, 0))
        np.testing.assert_allclose(centroid.std(0), sig / np.sqrt(3), rtol=0.1)


@pytest.mark.slow
def test_quick_hexapod_study_writes_its_report(tmp_path, capsys):
    assert cli.main(["--quick", "--mechanism", "hexapod", "--n-seeds", "2",
                     "--out", str(tmp_path)]) == 0
    doc = json.loads((tmp_path / "study.json").read_text())
    assert doc["settings"]["mechanism"] == "hexapod"
    for name in ("1", "2"):
        c = doc["configurations"][name]
        assert c["chain"] == "leg_1" and c["n_poses"] == 8
        for crit in ("C2", "C3"):
            assert len(c["sets"][crit]) == 2
            for s in c["sets"][crit]:
                assert len(s["indices"]) == 8 and s["pose"]["n_converged"] > 150
        p = c["C3-C2_pose"]
        assert p["n"] == 2 and p["rel_low"] <= p["rel_mean"] <= p["rel_high"]
    report = (tmp_path / "report.md").read_text()
    assert "Hexapod study" in report and "E(points)/E(pose) - 1" in report
    assert "E(C3)/E(C2) - 1" in capsys.readouterr().out


# docs/results.md's hexapod claims, on optimizer seeds its runs did not include (101-104, Monte
# Carlo noise seed 201; the --quick search, 1000 simulations per set, as the documented runs):
# (a) measuring three board points instead of the board's pose raises E by far more than half
#     on every set (measured over seeds 1-16: +82 .. +105 % per configuration and criterion,
#     t intervals a few % wide);
# (b) C3's 6-D sets have a lower E than C2's under the pose measurement.
POINTS_OVER_POSE_MIN_REL = 0.5
C3_OVER_C2_MAX_REL = {"1": 0.03, "2": -0.05}


@pytest.mark.slow
@pytest.mark.parametrize("name", ["1", "2"])
def test_hexapod_claims_on_fresh_optimizer_seeds(name):
    """4 quick-search seeds per criterion: this file's three slow tests took 346 s together on
    2 cores shared with other work (load ~14)."""
    st = StudySettings.quick(mechanism="hexapod", n_seeds=4, seed=101, n_sim=1000)
    r = hx.configuration_study(name, st, progress=False)
    for c in ("C2", "C3"):
        p = r[f"points-pose_{c}"]
        assert p["n"] == 4 and p["rel_low"] > POINTS_OVER_POSE_MIN_REL, p
    p = r["C3-C2_pose"]
    assert p["rel_mean"] < C3_OVER_C2_MAX_REL[name], [t["rel"] for t in p["per_seed"]]
