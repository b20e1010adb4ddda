"""Cholesky helpers shared by the grid posterior and the marginal-likelihood fit (GPML Alg. 2.1).

Pure numpy/scipy: no I/O, no clocks, deterministic.
"""
from __future__ import annotations

import numpy as np
from scipy.linalg import blas, lapack, solve_triangular

#: Relative jitter (times sigma^2). When a new pivot d^2 = k** + omega^2 - l.l of the Cholesky
#: factor falls to JITTER * sigma^2 or below (a duplicate point with tiny noise, or round-off),
#: that point's noise variance is raised just enough to make d^2 = JITTER * sigma^2; for a block
#: (or a refit) JITTER * sigma^2 * 10^k is added to the diagonal, k = 0, 1, ... until the
#: factorisation succeeds. The stored factor is then exactly that of the jittered model.
JITTER = 1e-10


def chol_jitter(S: np.ndarray, tiny: float) -> np.ndarray:
    """Lower Cholesky factor of S, adding tiny * 10^k to the diagonal until it exists and every
    pivot^2 exceeds tiny (see JITTER)."""
    jitter = 0.0
    for _ in range(12):
        Sj = S if jitter == 0.0 else S + jitter * np.eye(S.shape[0])
        c, info = lapack.dpotrf(Sj, lower=1, clean=1, overwrite_a=0)
        if info == 0 and np.min(np.diag(c)) ** 2 > tiny:
            return np.ascontiguousarray(c)
        jitter = tiny if jitter == 0.0 else jitter * 10.0
    raise np.linalg.LinAlgError("Cholesky failed even with jitter (non-finite kernel matrix?)")


def tri_inverse(L: np.ndarray) -> np.ndarray:
    Li, info = lapack.dtrtri(L, lower=1)
    if info != 0:
        raise np.linalg.LinAlgError(f"triangular inverse failed (info={info})")
    return np.tril(Li)


def solve_wide_inplace(L: np.ndarray, B: np.ndarray) -> None:
    """B <- L^{-1} B for lower-triangular L (m, m) and a wide C-contiguous B (m, G), in place.

    With many rows it multiplies by the explicit triangular inverse (dtrtri + dtrmm): this
    OpenBLAS's dtrmm is ~3x faster than its dtrsm at m=350, G=16900, and the pivots are bounded
    below by the noise (and JITTER), so L is well enough conditioned for it."""
    m = L.shape[0]
    if m == 0:
        return
    if m <= 8:
        B[...] = solve_triangular(L, B, lower=True, check_finite=False)
        return
    Li = tri_inverse(L)
    # B (m, G) C-order is B.T (G, m) F-order: B.T <- B.T Li^T, i.e. B <- Li B.
    out = blas.dtrmm(1.0, Li, B.T, side=1, lower=1, trans_a=1, overwrite_b=1)
    if not np.shares_memory(out, B):
        B[...] = out.T

