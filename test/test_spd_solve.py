"""The LM's stacked SPD solve (estimate/spd_solve.py) against LAPACK, on both of its paths."""
import numpy as np
import pytest

from orthocal_ros.estimate.spd_solve import MIN_BATCH, solve_spd


@pytest.mark.parametrize("B", [1, MIN_BATCH - 1, MIN_BATCH, 1000])
@pytest.mark.parametrize("p", [6, 7, 9, 42])
@pytest.mark.parametrize("damped", [False, True])
def test_solve_spd_matches_lapack(B, p, damped):
    rng = np.random.default_rng(B * 100 + p)
    J = rng.standard_normal((B, p + 1, p)) * np.logspace(0, -2, p)   # scaled columns, as eq. 6
    A = np.matmul(J.transpose(0, 2, 1), J)
    mu = rng.uniform(1e-8, 1e-2, B) if damped else None
    if not damped:
        A += 1e-8 * np.eye(p)
    b = rng.standard_normal((B, p))
    h = solve_spd(A, b, mu)
    if damped:
        A = A + mu[:, None, None] * np.eye(p)                      # what was solved
    ref = np.linalg.solve(A, b[..., None])[..., 0]
    assert h.shape == (B, p)
    # backward error: the residual relative to |A| |h| + |b|, a few ulps times p
    res = np.abs(np.einsum("bij,bj->bi", A, h) - b)
    scale = np.einsum("bij,bj->bi", np.abs(A), np.abs(h)) + np.abs(b)
    assert np.max(res / scale) < 1e3 * np.finfo(float).eps
    cond = np.linalg.cond(A)
    assert np.all(np.max(np.abs(h - ref), axis=1)
                  <= 1e3 * np.finfo(float).eps * cond * np.max(np.abs(ref), axis=1))
