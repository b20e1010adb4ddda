"""Cross-covariances K(X, D) between a GP's samples X and its prediction grid D, kept factored.

``GridGP`` (agents/gp.py) never needs the n x G matrix K(X, D) itself, only two products with it:

    combine(C)    C^T K(X[:n], D), C of shape (n, r)    (r, G)  posterior mean, rank-1 and block appends
    combine_solved(C, L)   L^{-1} C^T K(X[:n], D)       (r, G)  a block append's new rows
    quad(Li)      sum_m ((Li K(X[:n], D))[m, :])^2      (G,)    the variance reduction of a refit

``TensorCross``: on a row-major tensor grid D = {(lon_j, lat_k)} the SE kernel (paper eq. 1) separates,

    k(x_i, (lon_j, lat_k)) = EY[i, k] EX[i, j],
    EX[i, j] = exp(-(x_i,lon - lon_j)^2 / (2 l_lon^2)),  EY[i, k] = sigma^2 exp(-(x_i,lat - lat_k)^2 / (2 l_lat^2)),

so a sample costs H + W exps and 8 (H + W) bytes, and each column of ``combine`` is one small
matrix product on cache-resident factors,

    (C^T K)[r, (k, j)] = sum_i EY[i, k] C[i, r] EX[i, j] = (EY^T diag(C[:, r]) EX)[k, j],

O(n G) flops instead of a memory-bound pass over an n x G matrix (8x faster at n = 350, G = 16900).
On a GP of 600 samples or more both go through the axes' numerical rank instead
(``TensorCross._lowrank_factors``: fixed orthonormal bases of the axes' row spaces, ~21 vectors
each for the paper's field), 10x faster for a 150-row merge at n = 2000, 20x for one sample.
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
from scipy.linalg import blas, qr, solve_triangular

from agents.gp.kernel import axis_factor, cov
from agents.gp.linalg import solve_wide_inplace
from field.grid import tensor_axes

__all__ = ["TensorCross", "DenseCross", "make_cross"]

#: Grid points per block in ``quad``: 1300-2600 were fastest (~54 ms at n = 350, G = 16900, one
#: thread) against 69 ms for one 8450-point block; smaller blocks stay in cache.
_QUAD_BLOCK = 1300
#: Pivots of a per-axis factor's pivoted QR below this fraction of the largest are dropped
#: (``_truncated``): the entries are exact to ~1e-16 relative, so the dropped part is at their
#: rounding level (tests/test_crosscov.py: low-rank and direct sums agree to 1e-13 sigma^2).
_RANK_RTOL = 1e-15
#: Coefficient columns per batched product in ``TensorCross.combine`` (bounds its temporary).
_COMBINE_CHUNK = 16
#: ``TensorCross.combine`` goes through the factors' numerical rank (``_lowrank_coef``) only on a
#: GP holding at least this many samples, and only where it costs fewer multiply-adds. Below it
#: the direct product is used, exactly as before, so missions whose GPs never hold 600 samples
#: (one robot up to budget 600, fleets of 4 up to budget 150: every table of the README) are
#: bit-identical to the direct path; above it (larger fleets, the runner's pooled curves) the
#: low-rank form agrees with the direct one to ~1e-13 relative (tests/test_crosscov.py).
_LOWRANK_MIN_N = 600
#: Eigenvalues of a grid axis's own factor kept in its basis (relative to the largest): the basis
#: then represents the factor row of any point on the axis's span to ~1e-14 (measured 3e-15 to
#: 2e-14 for lengthscales 1 to 30 on the paper's 130-point axes).
_BASIS_RTOL = 1e-15
#: A sample's factor row farther than this (times the row's scale) from its projection on the
#: basis (a point outside the grid's span) switches that GP back to the direct product.
_BASIS_ATOL = 1e-13


def _truncated(E: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """E (n, m) ~= A R with A (n, r) and R (r, m): a column-pivoted QR, E P = Q R, cut where
    |R[k, k]| falls to _RANK_RTOL |R[0, 0]| (rank-revealing, like a truncated SVD, 4x cheaper here)."""
    Q, R, piv = qr(E, mode="economic", pivoting=True, check_finite=False)
    d = np.abs(np.diag(R))
    r = max(1, int(np.count_nonzero(d > _RANK_RTOL * d[0]))) if d.size and d[0] > 0 else 1
    Rr = np.empty((r, E.shape[1]))
    Rr[:, piv] = R[:r]
    return Q[:, :r], Rr


def _axis_basis(axis: np.ndarray, lengthscale: float, kind: str = "se") -> np.ndarray:
    """Orthonormal rows spanning the factor rows exp(-(x - axis_j)^2 / (2 l^2)) of points x on
    the axis's span: the eigenvectors of the axis's own factor with eigenvalues above
    _BASIS_RTOL of the largest, (k, len(axis))."""
    w, V = np.linalg.eigh(axis_factor(axis, axis, lengthscale, kind))
    return np.ascontiguousarray(V[:, w > _BASIS_RTOL * w.max()].T)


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
        # the low-rank form (see _lowrank_factors): bases of the axes' row spaces for the current
        # lengthscales, each sample's coordinates in them (rows < _lr_n), and whether every
        # sample lies in the span (_lr_bad: one does not, use the direct product)
        self._lr_key = None
        self._bx = self._by = None
        self._ax = self._ay = None
        self._lr_n = 0
        self._lr_bad = False
        # whitened coordinates (see whitened): row i of L^{-1} Z, Z[i] = Ay[i] (x) Ax[i], for rows
        # < _wz_n, kept in step with the owning GridGP's Cholesky factor L
        self._wz = None
        self._wz_n = 0

    def grow(self, capacity: int, n: int) -> None:
        ex, ey = np.empty((capacity, self.lon.size)), np.empty((capacity, self.lat.size))
        ex[:n], ey[:n] = self._ex[:n], self._ey[:n]
        self._ex, self._ey = ex, ey
        if self._ax is not None:
            ax, ay = np.empty((capacity, self._ax.shape[1])), np.empty((capacity, self._ay.shape[1]))
            k = min(n, self._lr_n)
            ax[:k], ay[:k] = self._ax[:k], self._ay[:k]
            self._ax, self._ay, self._lr_n = ax, ay, k
        if self._wz is not None:
            wz, k = np.empty((capacity, self._wz.shape[1])), min(n, self._wz_n)
            wz[:k] = self._wz[:k]
            self._wz, self._wz_n = wz, k

    def set(self, lo: int, P: np.ndarray, hyper) -> None:
        """Store the factors of samples P (m, 2) as rows lo..lo+m."""
        l0, l1 = hyper.lengthscales
        hi = lo + P.shape[0]
        kind = getattr(hyper, "kernel", "se")
        self._ex[lo:hi] = axis_factor(P[:, 0], self.lon, l0, kind)
        self._ey[lo:hi] = axis_factor(P[:, 1], self.lat, l1, kind) * hyper.signal_std ** 2
        key = (float(l0), float(l1), float(hyper.signal_std), kind)
        if key != self._lr_key:  # new hyperparameters: new bases, every coordinate is stale
            self._lr_key, self._bx, self._by, self._ax, self._ay = key, None, None, None, None
            self._lr_n, self._lr_bad, self._wz, self._wz_n = 0, False, None, 0
        self._lr_n = min(self._lr_n, lo)  # rows from lo on were rewritten
        self._wz_n = min(self._wz_n, lo)

    def combine(self, C: np.ndarray) -> np.ndarray:
        """C^T K(X[:n], D) for C (n, r): r products EY^T diag(C[:, r]) EX, (r, G), O(n r G).

        On a GP of n >= _LOWRANK_MIN_N samples it goes through the factors' numerical rank
        instead (``_lowrank_factors``, ``_lowrank_coef``) when that is cheaper."""
        n, r = C.shape
        f = self._lowrank_factors(n, r)
        if f is not None:
            return self._expand(self._lowrank_coef(C, *f), *f)
        eyT, ex = self._ey[:n].T, self._ex[:n]
        out = np.empty((r, self.lat.size, self.lon.size))
        for a in range(0, r, _COMBINE_CHUNK):
            b = min(a + _COMBINE_CHUNK, r)
            np.matmul(eyT[None, :, :] * C[:, a:b].T[:, None, :], ex, out=out[a:b])
        return out.reshape(r, self.G)

    def combine_solved(self, C: np.ndarray, L: np.ndarray) -> np.ndarray:
        """L^{-1} C^T K(X[:n], D) for C (n, r) and lower-triangular L (r, r), (r, G): a block
        append's new rows of L^{-1} K (``GridGP._add_block``). On the low-rank path the solve
        is applied to the r x (ky kx) coefficients before they are expanded to the grid
        (O(r^2 ky kx) instead of O(r^2 G)); otherwise it is ``combine`` then the solve."""
        n, r = C.shape
        f = self._lowrank_factors(n, r)
        if f is None:
            V = self.combine(C)
            solve_wide_inplace(L, V)
            return V
        T = self._lowrank_coef(C, *f)
        solve_wide_inplace(L, T)
        return self._expand(T, *f)

    # ------------------------------------------------------------------ whitened low-rank rows
    def _whitened(self, n: int, L: np.ndarray):
        """The low-rank factors if the whitened coordinates of rows < n are ready, building them
        from L (the GP's Cholesky factor of those n samples) if needed; None if the low-rank form
        is not usable (few samples, short lengthscales, a sample off the grid's span).

        With Z[i] = Ay[i] (x) Ax[i], K(X, D) = Z (By (x) Bx) to ~1e-14, so the rows of
        V = L^{-1} K(X, D) that a GP appends (``GridGP._add_one``, ``_add_block``) are
        (L^{-1} Z)(By (x) Bx): kept as the n x ky kx matrix Wz = L^{-1} Z, an append then needs
        l^T Wz (n ky kx) where the direct path needs a second triangular solve (n^2) and an
        O(n G) product."""
        f = self._lowrank_factors(n, 1)
        if f is None:
            return None
        ax, bx, ay, by = f
        k2 = ax.shape[1] * ay.shape[1]
        if self._wz is None or self._wz.shape != (self._ex.shape[0], k2):
            self._wz, self._wz_n = np.empty((self._ex.shape[0], k2)), 0
        if self._wz_n != n:  # (first use past the threshold: once, O(n^2 ky kx))
            Z = (ay[:, :, None] * ax[:, None, :]).reshape(n, k2)
            self._wz[:n] = solve_triangular(L, Z, lower=True, check_finite=False)
            self._wz_n = n
        return f

    def whitened_row(self, n: int, L: np.ndarray, l: np.ndarray, d: float):
        """Row n of V = L^{-1} K(X, D) for a rank-1 append (sample n stored by ``set``, l =
        L11^{-1} k(X[:n], x), d its new pivot): (z_n - l^T Wz) (By (x) Bx) / d, (G,); None if
        the low-rank form is not usable (the caller takes the direct path)."""
        if self._whitened(n, L) is None:
            return None
        f = self._lowrank_factors(n + 1, 1)  # the new sample's coordinates (checked on the span)
        if f is None:
            return None
        ax, bx, ay, by = f
        c = (np.outer(ay[n], ax[n]).reshape(-1) - l @ self._wz[:n]) / d
        self._wz[n] = c
        self._wz_n = n + 1
        return self._expand(c[None, :], *f)[0]

    def whitened_block(self, n: int, L11: np.ndarray, L21: np.ndarray, L22: np.ndarray):
        """Rows n..n+m of V for a block append (samples stored by ``set``; L21, L22 the new
        blocks of the Cholesky factor): L22^{-1} (Z2 - L21 Wz) (By (x) Bx), (m, G); None if the
        low-rank form is not usable."""
        m = L22.shape[0]
        if self._whitened(n, L11) is None:
            return None
        f = self._lowrank_factors(n + m, m)
        if f is None:
            return None
        ax, bx, ay, by = f
        T = (ay[n:n + m, :, None] * ax[n:n + m, None, :]).reshape(m, -1)
        T -= L21 @ self._wz[:n]
        solve_wide_inplace(L22, T)
        self._wz[n:n + m] = T
        self._wz_n = n + m
        return self._expand(T, *f)

    def _lowrank_factors(self, n: int, r: int):
        """(Ax, Bx, Ay, By) with EX[:n] = Ax Bx and EY[:n] = Ay By to ~1e-14 if a product of r
        columns on n samples should go through them, else None.

        Bx (kx, W) is an orthonormal basis of the row space of the lon axis's own factor
        exp(-(lon_j - lon_j')^2 / (2 l_lon^2)), its eigenvectors with eigenvalues above
        _BASIS_RTOL of the largest (kx ~ 21 for the paper's field); the grid is fine against the
        lengthscale, so the factor row of any point between the axis's ends lies in that span
        and Ax = EX Bx^T are its coordinates (likewise By, Ay for lat). The bases depend on the
        hyperparameters only; the coordinates are computed once per sample, each checked
        against _BASIS_ATOL."""
        if n < _LOWRANK_MIN_N or self._lr_bad:
            return None
        if self._bx is None:
            l0, l1, s, kind = self._lr_key
            self._bx, self._by = _axis_basis(self.lon, l0, kind), _axis_basis(self.lat, l1, kind)
            cap = self._ex.shape[0]
            self._ax, self._ay = np.empty((cap, self._bx.shape[0])), np.empty((cap, self._by.shape[0]))
            self._lr_n = 0
        kx, ky, H, W = self._bx.shape[0], self._by.shape[0], self.lat.size, self.lon.size
        if n * r * kx * ky + r * H * kx * (ky + W) >= n * r * self.G:  # multiply-adds: direct is cheaper
            return None
        if self._lr_n < n:
            a, s2 = self._lr_n, self._lr_key[2] ** 2
            ax = self._ex[a:n] @ self._bx.T
            ay = self._ey[a:n] @ self._by.T
            if (np.max(np.abs(self._ex[a:n] - ax @ self._bx)) > _BASIS_ATOL
                    or np.max(np.abs(self._ey[a:n] - ay @ self._by)) > _BASIS_ATOL * s2):
                self._lr_bad = True  # a sample off the grid's span: the direct product from now on
                return None
            self._ax[a:n], self._ay[a:n] = ax, ay
            self._lr_n = n
        return self._ax[:n], self._bx, self._ay[:n], self._by

    @staticmethod
    def _lowrank_coef(C, ax, rx, ay, ry) -> np.ndarray:
        """``combine`` through EX = Ax Rx and EY = Ay Ry (``_lowrank_factors``):

            (C^T K)[c] = EY^T diag(C[:, c]) EX = Ry^T (Ay^T diag(C[:, c]) Ax) Rx,

        T[c] = Ay^T diag(C[:, c]) Ax (ky x kx) for every column c; returns T (r, ky kx), which
        ``_expand`` maps to the grid. Cost O(n r ky kx + r H kx (ky + W)) instead of O(n r G):
        10x less time for a 150-row merge at n = 2000 on the paper's field (ranks ~21), 20x for
        one sample."""
        n, r = C.shape
        kx, ky = ax.shape[1], ay.shape[1]
        if r <= 4:  # one gemm per column, no n x ky kx temporary
            return np.stack([((ay * C[:, c, None]).T @ ax).reshape(ky * kx) for c in range(r)])
        Z = (ay[:, :, None] * ax[:, None, :]).reshape(n, ky * kx)
        return np.ascontiguousarray(C.T @ Z)

    def _expand(self, T, ax, rx, ay, ry) -> np.ndarray:
        """(r, ky kx) coefficients -> (r, G): Ry^T T[c] Rx on the grid."""
        r = T.shape[0]
        out = np.matmul(np.matmul(ry.T, T.reshape(r, ay.shape[1], ax.shape[1])), rx)  # (r, H, W)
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
        self._k[lo:lo + P.shape[0]] = cov(P, self.grid, hyper)

    def combine(self, C: np.ndarray) -> np.ndarray:
        return C.T @ self._k[:C.shape[0]]

    def combine_solved(self, C: np.ndarray, L: np.ndarray) -> np.ndarray:
        V = self.combine(C)
        solve_wide_inplace(L, V)
        return V

    def whitened_row(self, n, L, l, d):
        return None  # (no low-rank form for an arbitrary grid: GridGP takes the direct path)

    def whitened_block(self, n, L11, L21, L22):
        return None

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
