"""Numba kernels of the stated uncertainty's Monte Carlo (uncertainty.py). Same rules as
_kernels.py: flat C-contiguous float64 arrays, no RNG, no BLAS, parallel only over the outer loop
with each iteration writing its own slot; the numpy twin of every kernel is in the tests
(test_uncertainty.py)."""

from __future__ import annotations

import numpy as np
from numba import njit, prange

CHUNK = 8   # points per parallel iteration: the draws are read row by row, CHUNK points at a time


@njit(cache=True, parallel=True)
def point_moments(pos, est, shift, mean, sq, r2):
    """Per point n of a block: the deviations d = pos[m, n] - est[n] + shift[m] of the M draws.

    pos (M, B, 3) positions; est (B, 3) the estimates; shift (M, 3) a position noise per draw
    (zeros when the noise is in the readings). Out: mean (B, 3) of d; sq (B, 3) the sum of squares
    of d about its mean (accumulated about the first draw's d, so that it does not cancel); r2
    (B, M) |d|^2. The outer loop runs over chunks of CHUNK points; every point is summed over the
    draws in draw order by one thread, so the result does not depend on the thread count."""
    M = pos.shape[0]
    B = pos.shape[1]
    n_chunks = (B + CHUNK - 1) // CHUNK
    for c in prange(n_chunks):
        lo = c * CHUNK
        hi = min(B, lo + CHUNK)
        a = np.empty((CHUNK, 3))
        s = np.zeros((CHUNK, 3))
        q = np.zeros((CHUNK, 3))
        for n in range(lo, hi):
            for k in range(3):
                a[n - lo, k] = pos[0, n, k] - est[n, k] + shift[0, k]
        for m in range(M):
            for n in range(lo, hi):
                i = n - lo
                d0 = pos[m, n, 0] - est[n, 0] + shift[m, 0]
                d1 = pos[m, n, 1] - est[n, 1] + shift[m, 1]
                d2 = pos[m, n, 2] - est[n, 2] + shift[m, 2]
                r2[n, m] = d0 * d0 + d1 * d1 + d2 * d2
                c0 = d0 - a[i, 0]
                c1 = d1 - a[i, 1]
                c2 = d2 - a[i, 2]
                s[i, 0] += c0
                s[i, 1] += c1
                s[i, 2] += c2
                q[i, 0] += c0 * c0
                q[i, 1] += c1 * c1
                q[i, 2] += c2 * c2
        for n in range(lo, hi):
            i = n - lo
            for k in range(3):
                mean[n, k] = a[i, k] + s[i, k] / M
                sq[n, k] = q[i, k] - s[i, k] * s[i, k] / M
