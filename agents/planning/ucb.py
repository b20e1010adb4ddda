"""GP-UCB exploration weights and the UCB map the planners read.

Paper section V: the reward of a position x at mission step t is
    u_t(x) = mu_t(x) + beta_t^(1/2) sigma_t(x),   beta_t = 2 sqrt(t) log(|D| pi^2 / (6 delta)),
|D| the number of grid points (130 x 130 = 16900) and delta = 0.1 (the square-root growth the
paper takes from Tolpin & Shimony 2012). Srinivas et al. (2010, Thm. 1) give the alternative
beta_t = 2 log(|D| t^2 pi^2 / (6 delta)). t counts mission steps (1-based) and is clipped to >= 1.

``UCBMap`` holds u on the grid and evaluates it anywhere by bilinear interpolation.
Pure numpy.
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["beta_t", "srinivas_beta_t", "UCBMap"]


def _check(n_grid, delta) -> None:
    if not (int(n_grid) >= 1):
        raise ValueError(f"n_grid must be >= 1, got {n_grid}")
    if not (0.0 < float(delta) < 1.0):
        raise ValueError(f"delta must be in (0, 1), got {delta}")


def beta_t(t: float, n_grid: int = 16900, delta: float = 0.1) -> float:
    """beta_t = 2 sqrt(t) log(|D| pi^2 / (6 delta)) (paper section V); t clipped to >= 1."""
    _check(n_grid, delta)
    t = max(float(t), 1.0)
    return 2.0 * math.sqrt(t) * math.log(int(n_grid) * math.pi ** 2 / (6.0 * float(delta)))


def srinivas_beta_t(t: float, n_grid: int = 16900, delta: float = 0.1) -> float:
    """beta_t = 2 log(|D| t^2 pi^2 / (6 delta)) (Srinivas et al. 2010, Theorem 1); t clipped to >= 1."""
    _check(n_grid, delta)
    t = max(float(t), 1.0)
    return 2.0 * math.log(int(n_grid) * t * t * math.pi ** 2 / (6.0 * float(delta)))


def _axis(v, name: str) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    if v.ndim != 1 or v.size < 2 or not np.all(np.isfinite(v)) or not np.all(np.diff(v) > 0):
        raise ValueError(f"grid.{name} must be a strictly increasing finite 1-D array of >= 2 values")
    return v


#: Checked axes and lookup constants of recent grids, keyed by the axes' bytes: a robot builds a map
#: on the same grid every step, and checking its axes (diff, isclose) was a third of the build.
_AXES: dict[tuple[bytes, bytes], tuple] = {}
_AXES_MAX = 16


def _is_uniform(a: np.ndarray) -> bool:
    d = np.diff(a)
    return bool(np.allclose(d, d[0], rtol=1e-9, atol=0.0))


def _grid_axes(grid) -> tuple:
    """(lon, lat, uniform flags, lo, hi, scale, kmax) of a grid, checked once and cached read-only."""
    lon = np.asarray(grid.lon, dtype=np.float64)
    lat = np.asarray(grid.lat, dtype=np.float64)
    key = (lon.tobytes(), lat.tobytes())
    hit = _AXES.get(key)
    if hit is None:
        lon, lat = _axis(lon, "lon").copy(), _axis(lat, "lat").copy()
        H, W = lat.size, lon.size
        uniform = [_is_uniform(lon), _is_uniform(lat)]
        lo = np.array([lon[0], lat[0]])
        hi = np.array([lon[-1], lat[-1]])
        scale = np.array([(W - 1) / (lon[-1] - lon[0]), (H - 1) / (lat[-1] - lat[0])])
        kmax = np.array([W - 2, H - 2])
        for a in (lon, lat, lo, hi, scale, kmax):
            a.flags.writeable = False
        if len(_AXES) >= _AXES_MAX:
            _AXES.clear()
        _AXES[key] = hit = (lon, lat, uniform, lo, hi, scale, kmax)
    return hit


class UCBMap:
    """u = mu + sqrt(beta) std on a (H, W) grid, looked up anywhere by bilinear interpolation.

    grid: any object with ``lon`` (W,) and ``lat`` (H,) increasing axes whose points are row-major
    (``points[i*W + j] = (lon[j], lat[i])``, as field.grid.Grid). mu, std: (G,) = (H*W,).
    Points outside the grid are clamped to its edge (the value at the nearest edge point)."""

    def __init__(self, grid, mu, std, beta: float):
        self.lon, self.lat, uniform, lo, hi, scale, kmax = _grid_axes(grid)
        H, W = self.lat.size, self.lon.size
        mu = np.asarray(mu, dtype=np.float64).reshape(-1)
        std = np.asarray(std, dtype=np.float64).reshape(-1)
        if mu.size != H * W or std.size != H * W:
            raise ValueError(f"UCBMap: mu and std must have {H * W} values (H={H}, W={W}), "
                             f"got {mu.size} and {std.size}")
        beta = float(beta)
        if not (math.isfinite(beta) and beta >= 0.0):
            raise ValueError(f"UCBMap: beta must be finite and >= 0, got {beta}")
        u = mu + math.sqrt(beta) * std
        # a NaN or inf in mu or std reaches u (inf - inf and 0 inf are NaN): one check for both
        if np.any(std < 0) or not np.isfinite(u).all():
            raise ValueError("UCBMap: mu and std must be finite and std >= 0")
        self.beta = beta
        self._u = u.reshape(H, W)
        self._u.flags.writeable = False
        # uniform axes (the usual linspace grid) take an O(1) index; others use searchsorted
        self._uniform = uniform
        # per-axis constants of the uniform lookup in __call__, as (lon, lat) pairs: both axes in one op
        self._lo, self._hi, self._scale, self._kmax = lo, hi, scale, kmax

    @property
    def values(self) -> np.ndarray:
        """u on the grid points, (G,) row-major (read-only)."""
        return self._u.reshape(-1)

    @property
    def grid_values(self) -> np.ndarray:
        """u as (H, W) (read-only)."""
        return self._u

    def argmax_point(self) -> np.ndarray:
        """The grid point (lon, lat) where u is largest (first one on ties)."""
        k = int(np.argmax(self._u))
        i, j = divmod(k, self.lon.size)
        return np.array([self.lon[j], self.lat[i]])

    def kernel_lut(self):
        """``(u (G,), lut float[9])`` for the compiled planner's lookup (agents/planning/mcts_kernel.py),
        lut = (lon0, lat0, lon1, lat1, scale_lon, scale_lat, W - 2, H - 2, W); None unless both axes
        are uniform (the kernel repeats only the uniform branch of :meth:`__call__`)."""
        if not all(self._uniform):
            return None
        lut = np.array([*self._lo, *self._hi, *self._scale, *self._kmax, self.lon.size], dtype=np.float64)
        return self._u.reshape(-1), lut

    @staticmethod
    def _searched_cell(x: np.ndarray, axis: np.ndarray):
        """Cell index k in [0, N-2] and fraction t in [0, 1] of x (clamped) along a non-uniform axis."""
        x = np.clip(x, axis[0], axis[-1])
        k = np.clip(np.searchsorted(axis, x, side="right") - 1, 0, axis.size - 2)
        return k, (x - axis[k]) / (axis[k + 1] - axis[k])

    def __call__(self, pts) -> np.ndarray:
        """u at points (..., 2) -> (...), bilinear in each grid cell, exact at grid nodes."""
        P = np.asarray(pts, dtype=np.float64)
        if P.shape[-1:] != (2,):
            raise ValueError(f"UCBMap: points must have shape (..., 2), got {P.shape}")
        if not np.isfinite(P).all():
            raise ValueError("UCBMap: points must be finite")
        # cell index and fraction on a uniform axis, both axes in one op (the MCTS hot path):
        # f = (clamped x - axis[0]) (N - 1) / (axis[-1] - axis[0]), k = min(floor f, N - 2)
        f = np.minimum(np.maximum(P, self._lo), self._hi)
        f -= self._lo
        f *= self._scale
        k = np.minimum(f.astype(np.intp), self._kmax)
        t = f - k
        j, i, tx, ty = k[..., 0], k[..., 1], t[..., 0], t[..., 1]
        if not self._uniform[0]:
            j, tx = self._searched_cell(P[..., 0], self.lon)
        if not self._uniform[1]:
            i, ty = self._searched_cell(P[..., 1], self.lat)
        # flat indices of the cell's four corners: fewer gathers than 2-D fancy indexing
        W = self.lon.size
        u = self._u.reshape(-1)
        k = i * W + j
        u00, u01, u10, u11 = u[k], u[k + 1], u[k + W], u[k + W + 1]
        top = u00 + tx * (u01 - u00)
        bot = u10 + tx * (u11 - u10)
        return top + ty * (bot - top)
