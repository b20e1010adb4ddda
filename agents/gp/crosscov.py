"""Cross-covariances K(X, D) between a GP's samples X and its prediction grid D, kept factored.

``GridGP`` (agents/gp.py) never needs the n x G matrix K(X, D) itself, only two products with it:

    combine(C)    C^T K(X[:n], D), C of shape (n, r)    (r, G)  posterior mean, rank-1 and block appends
    quad(Li)      sum_m ((Li K(X[:n], D))[m, :])^2      (G,)    the variance reduction of a refit

``TensorCross``: on a row-major tensor grid D = {(lon_j, lat_k)} the SE kernel (paper eq. 1) separates,

    k(x_i, (lon_j, lat_k)) = EY[i, k] EX[i, j],
    EX[i, j] = exp(-(x_i,lon - lon_j)^2 / (2 l_lon^2)),  EY[i, k] = sigma^2 exp(-(x_i,lat - lat_k)^2 / (2 l_lat^2)),

so a sample costs H + W exps and 8 (H + W) bytes, and each column of ``combine`` is one small
matrix product on cache-resident factors,

    (C^T K)[r, (k, j)] = sum_i EY[i, k] C[i, r] EX[i, j] = (EY^T diag(C[:, r]) EX)[k, j],

O(n G) flops instead of a memory-bound pass over an n x G matrix (8x faster at n = 350, G = 16900).
``DenseCross``: any other grid; stores the rows of K(X, D) and ``combine`` is C^T K.

``quad`` is the O(n^2 G) part of a refit. On a tensor grid the per-axis factors have a small
numerical rank (a Gaussian of lengthscale l sampled over an axis of length D: ~21 at D / l = 5,
the paper's field), and ``quad`` goes through that rank instead (``TensorCross._quad_lowrank``:
18 ms instead of 77 ms at n = 350 for the paper's lengthscale); for short lengthscales it works
through the grid in blocks of ~1300 points, where the block of K and its product with Li stay in
cache. Pure numpy/scipy, deterministic.
"""
from __future__ import annotations

import numpy as np
from scipy.linalg import blas, qr

from agents.gp.kernel import axis_factor

__all__ = ["TensorCross", "DenseCross", "tensor_axes", "make_cross"]

#: Grid points per block in ``quad``: 1300-2600 were fastest (~54 ms at n = 350, G = 16900, one
#: thread) against 69 ms for one 8450-point block; smaller blocks stay in cache.
_QUAD_BLOCK = 1300
#: Pivots of a per-axis factor's pivoted QR below this fraction of the largest are dropped
#: (``_truncated``): the entries are exact to ~1e-16 relative, so the dropped part is at their
#: rounding level (tests/test_crosscov.py: low-rank and direct sums agree to 1e-13 sigma^2).
_RANK_RTOL = 1e-15
#: Coefficient columns per batched product in ``TensorCross.combine`` (bounds its temporary).
_COMBINE_CHUNK = 16


def tensor_axes(grid: np.ndarray):
    """(lon[W], lat[H]) if grid is the row-major tensor grid points[k*W + j] = (lon[j], lat[k]), else None."""
    G = grid.shape[0]
    W = int(np.argmax(grid[:, 1] != grid[0, 1])) if np.any(grid[:, 1] != grid[0, 1]) else G
    if W == 0 or G % W:
        return None
    H = G // W
    lon, lat = grid[:W, 0].copy(), grid[::W, 1].copy()
    if np.array_equal(grid[:, 0], np.tile(lon, H)) and np.array_equal(grid[:, 1], np.repeat(lat, W)):
        return lon, lat
    return None


def _truncated(E: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """E (n, m) ~= A R with A (n, r) and R (r, m): a column-pivoted QR, E P = Q R, cut where
    |R[k, k]| falls to _RANK_RTOL |R[0, 0]| (rank-revealing, like a truncated SVD, 4x cheaper here)."""
    Q, R, piv = qr(E, mode="economic", pivoting=True, check_finite=False)
    d = np.abs(np.diag(R))
    r = max(1, int(np.count_nonzero(d > _RANK_RTOL * d[0]))) if d.size and d[0] > 0 else 1
    Rr = np.empty((r, E.shape[1]))
    Rr[:, piv] = R[:r]
    return Q[:, :r], Rr


def _trmm_sq_colsum(Li: np.ndarray, B: np.ndarray) -> np.ndarray:
    """sum over rows of (Li B)^2 for lower-triangular Li (n, n) and C-contiguous B (n, g), B overwritten."""
    # B (n, g) C-order is B.T (g, n) F-order: B.T <- B.T Li^T, i.e. B <- Li B
    P = blas.dtrmm(1.0, Li, B.T, side=1, lower=1, trans_a=1, overwrite_b=1)
    return np.einsum("gi,gi->g", P, P)


class TensorCross:
    """EX (n, W) and EY (n, H) of the samples, for a tensor grid with axes lon (W,), lat (H,)."""

    def __init__(self, lon: np.ndarray, lat: np.ndarray, capacity: int):
        self.lon, self.lat = lon, lat
        self.G = lon.size * lat.size
        self._ex = np.empty((capacity, lon.size))
        self._ey = np.empty((capacity, lat.size))

    def grow(self, capacity: int, n: int) -> None:
        ex, ey = np.empty((capacity, self.lon.size)), np.empty((capacity, self.lat.size))
        ex[:n], ey[:n] = self._ex[:n], self._ey[:n]
        self._ex, self._ey = ex, ey

    def set(self, lo: int, P: np.ndarray, hyper) -> None:
        """Store the factors of samples P (m, 2) as rows lo..lo+m."""
        l0, l1 = hyper.lengthscales
        hi = lo + P.shape[0]
        self._ex[lo:hi] = axis_factor(P[:, 0], self.lon, l0)
        self._ey[lo:hi] = axis_factor(P[:, 1], self.lat, l1) * hyper.signal_std ** 2

    def combine(self, C: np.ndarray) -> np.ndarray:
        """C^T K(X[:n], D) for C (n, r): r products EY^T diag(C[:, r]) EX, (r, G)."""
        n, r = C.shape
        eyT, ex = self._ey[:n].T, self._ex[:n]
        out = np.empty((r, self.lat.size, self.lon.size))
        for a in range(0, r, _COMBINE_CHUNK):
            b = min(a + _COMBINE_CHUNK, r)
            np.matmul(eyT[None, :, :] * C[:, a:b].T[:, None, :], ex, out=out[a:b])
        return out.reshape(r, self.G)

    def quad(self, Li: np.ndarray) -> np.ndarray:
        """sum_m ((Li K(X[:n], D))[m])^2 over the grid, (G,), n = Li's size.

        Uses the low-rank form (``_quad_lowrank``) when the factors' numerical ranks make it
        cheaper, else the direct blocked product (``_quad_direct``)."""
        n = Li.shape[0]
        ax, rx = _truncated(self._ex[:n])
        ay, ry = _truncated(self._ey[:n])
        r, H = ax.shape[1] * ay.shape[1], self.lat.size
        if n * n * r / 2 + r * r * (n + H) < n * n * self.G / 2:  # multiply-adds: low rank < direct
            return self._quad_lowrank(Li, ax, rx, ay, ry)
        return self._quad_direct(Li)

    def _quad_lowrank(self, Li, ax, rx, ay, ry) -> np.ndarray:
        """The same sum through EX = Ax Rx and EY = Ay Ry (rank-revealing QRs, ``_truncated``).

        Row i of K(X, D) is EY[i] (x) EX[i] = (Ay[i] (x) Ax[i]) (Ry (x) Rx), so with
        Z[i, (c, a)] = Ay[i, c] Ax[i, a] (n x r, r = ry rx) and T = (Li Z)^T (Li Z) (r x r):
            q[k, j] = sum_{c,a,d,b} T[(c, a), (d, b)] Ry[c, k] Rx[a, j] Ry[d, k] Rx[b, j].
        Cost O(n^2 r + n r^2 + H r^2 + H W rx^2) instead of O(n^2 G)."""
        n = Li.shape[0]
        kx, ky = ax.shape[1], ay.shape[1]
        Z = (ay[:, :, None] * ax[:, None, :]).reshape(n, ky * kx)
        LZ = blas.dtrmm(1.0, Li, Z, lower=1)  # Li Z
        T = (LZ.T @ LZ).reshape(ky, kx, ky, kx)  # [c, a, d, b]
        M = np.tensordot(ry, T, axes=([0], [0]))  # [k, a, d, b] = sum_c Ry[c, k] T[c, a, d, b]
        S = np.einsum("kadb,dk->kab", M, ry)  # S_k[a, b] = sum_{c,d} Ry[c,k] Ry[d,k] T[c,a,d,b]
        q = np.einsum("kaj,aj->kj", S @ rx, rx)  # q[k, j] = sum_{a,b} Rx[a,j] S_k[a,b] Rx[b,j]
        return q.reshape(self.G)

    def _quad_direct(self, Li: np.ndarray) -> np.ndarray:
        n, W = Li.shape[0], self.lon.size
        ey, ex = self._ey[:n], self._ex[:n]
        out = np.empty(self.G)
        rows = max(1, _QUAD_BLOCK // W)  # lat rows per block
        buf = np.empty((n, rows, W))  # reused: fresh blocks cost page faults
        for k0 in range(0, self.lat.size, rows):
            k1 = min(k0 + rows, self.lat.size)
            B = buf[:, :k1 - k0]
            np.multiply(ey[:, k0:k1, None], ex[:, None, :], out=B)
            B = B.reshape(n, (k1 - k0) * W) if k1 - k0 == rows else np.ascontiguousarray(B).reshape(n, -1)
            out[k0 * W:k1 * W] = _trmm_sq_colsum(Li, B)
        return out


class DenseCross:
    """The rows of K(X, D) themselves (n, G), for a grid that is not a tensor grid."""

    def __init__(self, grid: np.ndarray, capacity: int):
        self.grid = grid
        self.G = grid.shape[0]
        self._k = np.empty((capacity, self.G))

    def grow(self, capacity: int, n: int) -> None:
        k = np.empty((capacity, self.G))
        k[:n] = self._k[:n]
        self._k = k

    def set(self, lo: int, P: np.ndarray, hyper) -> None:
        from agents.gp.kernel import se_kernel

        self._k[lo:lo + P.shape[0]] = se_kernel(P, self.grid, hyper)

    def combine(self, C: np.ndarray) -> np.ndarray:
        return C.T @ self._k[:C.shape[0]]

    def quad(self, Li: np.ndarray) -> np.ndarray:
        n = Li.shape[0]
        out = np.empty(self.G)
        for g0 in range(0, self.G, _QUAD_BLOCK):
            g1 = min(g0 + _QUAD_BLOCK, self.G)
            out[g0:g1] = _trmm_sq_colsum(Li, np.array(self._k[:n, g0:g1]))
        return out


def make_cross(grid: np.ndarray, capacity: int):
    """TensorCross for a row-major tensor grid, else DenseCross."""
    axes = tensor_axes(grid)
    return DenseCross(grid, capacity) if axes is None else TensorCross(*axes, capacity)
