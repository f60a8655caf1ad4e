"""The fast next-best path (online.accuracy_additions, batched block products in column-scaled
parameters) against the brute force (parameter_covariance of collected + each candidate) on
every mechanism: the same choice, and the same costs to 1e-9 on the Orthoglide; on the Delta
and the hexapod (Gram blocks of condition ~1e7) a rank-one update's rounding reaches ~1e-8
relative, before and after this change, so 1e-6 there. Speed: scripts/bench_hexapod.py."""
import numpy as np
import pytest

from orthocal_ros.estimate import online
from orthocal_ros.model.perturbation import perturbed_model
from orthocal_ros.noise import configurations
from orthocal_ros.noise.measurement import averaged


@pytest.mark.parametrize("mechanism", ["orthoglide", "delta", "hexapod"])
def test_accuracy_next_best_equals_brute_force(mechanism):
    """60 candidates, p + 3 collected, a perturbed estimate, averaged camera noise."""
    c = 6 if mechanism == "hexapod" else 3
    cfg, s = configurations.context(1, tuple(range(c)), mechanism)
    cam, enc = averaged(cfg.camera_noise, cfg.encoder_noise, 10)
    est = perturbed_model(cfg.model, 4)
    rng = np.random.default_rng(7)
    cand = cfg.candidates_base[rng.choice(len(cfg.candidates_base), 60, replace=False)]
    p = cfg.model.params.shape[1]
    collected = rng.choice(len(cand), p + 3, replace=False)
    Xc = est.base_to_camera(cand[collected])
    W = cfg.candidates_cam[rng.choice(len(cfg.candidates_cam), 50, replace=False)]
    nb = online.next_best(est, cand, Xc, cam, enc, s, criterion=online.ACCURACY,
                          exclude=collected, workspace_cam=W)
    M, _ = online.workspace_metric(est, W)

    def rms(m):
        C = online.parameter_covariance(est, np.vstack([Xc, est.base_to_camera(cand[m:m + 1])]),
                                        cam, enc)
        return np.sqrt(np.trace(M @ C))

    bf = np.array([rms(m) for m in range(len(cand))])
    bf[collected] = np.inf
    fin = np.isfinite(bf)
    assert fin.sum() == len(cand) - len(collected)
    rtol = 1e-9 if mechanism == "orthoglide" else 1e-6
    np.testing.assert_allclose(nb.costs[fin], bf[fin], rtol=rtol)
    assert nb.index == int(np.argmin(bf))
