"""Stacked solves of the damped normal equations (eq. 5), (A + mu I) h = b, for many problems.

np.linalg.solve calls LAPACK once per p x p matrix (pivoted LU, ~0.5 us each for p = 6); on
the Monte Carlo's batches of hundreds of problems that was a quarter of the LM's time. A + mu I
is symmetric positive definite (mu > 0), so Gaussian elimination needs no pivoting (Golub &
Van Loan, Matrix Computations, 4th ed., sec. 4.2: it is then as stable as Cholesky); done with
the batch on the last axis each step is one contiguous array operation over all problems,
2.7x faster at 1000 problems. Small batches keep LAPACK, which has the lower fixed cost.
"""
import numpy as np

# from this many problems on the eliminated form is faster (scripts/bench_mc_speed.py machine)
MIN_BATCH = 200


def solve_spd(A, b, mu=None):
    """h (B, p) with (A[k] + mu[k] I) h[k] = b[k], A (B, p, p) symmetric positive
    semi-definite, mu (B,) > 0 (None: 0, A definite), b (B, p)."""
    B, p = b.shape
    if B < MIN_BATCH:
        if mu is not None:
            A = A + mu[:, None, None] * np.eye(p)
        return np.linalg.solve(A, b[..., None])[..., 0]
    M = np.empty((p, p + 1, B))                      # [A + mu I | b], problems last
    M[:, :p] = A.transpose(1, 2, 0)
    if mu is not None:
        M[range(p), range(p)] += mu
    M[:, p] = b.T
    for k in range(p - 1):                           # forward elimination, no pivoting
        f = M[k + 1:, k] / M[k, k]
        M[k + 1:, k + 1:] -= f[:, None] * M[k, None, k + 1:]
    h = np.empty((p, B))
    for k in range(p - 1, -1, -1):                   # back substitution
        h[k] = (M[k, p] - np.einsum("jb,jb->b", M[k, k + 1:p], h[k + 1:])) / M[k, k]
    return h.T
