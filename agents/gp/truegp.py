"""TrueGP hyperparameters of a field: the fit (its on-disk cache is agents/plan/kernel_cache.py).

Paper section V: the SE kernel's (sigma_0, l1, l2, omega^2) were "estimated a priori using a
30 x 30 grid on this field and minimizing the negative log marginal likelihood of the values at
those grid locations" (synthetic field: 0.251, 5.04, 5.04, 1e-5). Reading (BRIEF): the values are
noise-free, omega^2 is optimised with the floor 1e-5 (which it hits), and TrueGP then uses the
fitted sigma and lengthscales with the *sensor* noise as the likelihood noise (Algorithm 1: the
noise is known a priori).

The fit is L-BFGS-B on the exact log marginal likelihood (GPML eq. 2.30, gradient eq. 5.9), in
its Kronecker form for grid data (``_KronLML``, milliseconds instead of seconds at 900 points; the
dense ``agents.gp.hyper.log_marginal_likelihood`` gives the same numbers), started from the
lengthscales 0.05, 0.1, 0.2 and 0.4 x the box diagonal (signal std = RMS of the values) and the
best LML wins, so the result is deterministic and does not hinge on one local optimum.

Pure numpy/scipy: no I/O, no clocks, deterministic.
"""
from __future__ import annotations

import math

import numpy as np

from agents.gp.hyper import HyperBounds, minimize_scaled
from agents.gp.kernel import axis_dlogl_sq, axis_factor_sq, sq_diff

__all__ = ["fit_field_hyper", "FIT_VERSION", "INIT_FRACTIONS"]

#: Bump when the fitting procedure changes, so old cache files are not reused.
FIT_VERSION = 1
#: Initial lengthscales of the restarts, as fractions of the box diagonal.
INIT_FRACTIONS = (0.05, 0.1, 0.2, 0.4)
#: Noise-variance floor of the noise-free fit (the paper's omega^2 = 1e-5).
NOISE_VAR_FLOOR = 1e-5


def _box(field):
    b = field.box
    return float(b.lon_min), float(b.lon_max), float(b.lat_min), float(b.lat_max), float(b.diagonal)


class _KronLML:
    """Negative log marginal likelihood and gradient for data on a tensor grid, in
    theta = log(sigma, l_lon, l_lat, omega) (the layout of agents.gp.hyper's objective).

    On the grid points (lon[j], lat[i]) (row-major) the SE kernel is a Kronecker product,
    K = sigma^2 (K_lat (x) K_lon) + omega^2 I. With K_lat = Q1 diag(a) Q1^T, K_lon = Q2 diag(b) Q2^T,
    Y = y as (H, W) and D = sigma^2 a b^T + omega^2 (Saatci 2012, ch. 5):
        log|K| = sum log D,  y^T K^{-1} y = sum((Q1^T Y Q2)^2 / D),  A = Q1 ((Q1^T Y Q2) / D) Q2^T
    is K^{-1} y as (H, W), and for dK = c (P (x) R):  alpha^T dK alpha = c sum(A * (P A R)),
    tr(K^{-1} dK) = c sum(diag(Q1^T P Q1) diag(Q2^T R Q2)^T / D) (GPML eq. 5.9). O(H^3 + W^3)
    per evaluation instead of O((HW)^3)."""

    def __init__(self, lon: np.ndarray, lat: np.ndarray, Y: np.ndarray, kernel: str = "se"):
        self.kernel = kernel
        self.dlon = sq_diff(lon, lon)
        self.dlat = sq_diff(lat, lat)
        self.Y = Y
        self.N = Y.size

    def __call__(self, theta: np.ndarray) -> tuple[float, np.ndarray]:
        s, l_lon, l_lat, w = np.exp(theta)
        s2, w2 = s * s, w * w
        Klon = axis_factor_sq(self.dlon, l_lon, self.kernel)
        Klat = axis_factor_sq(self.dlat, l_lat, self.kernel)
        a, Q1 = np.linalg.eigh(Klat)
        b, Q2 = np.linalg.eigh(Klon)
        a, b = np.maximum(a, 0.0), np.maximum(b, 0.0)  # round-off can make them slightly < 0
        D = s2 * np.outer(a, b) + w2
        Yt = Q1.T @ self.Y @ Q2
        At = Yt / D
        A = Q1 @ At @ Q2.T
        lml = -0.5 * float(np.sum(Yt * At)) - 0.5 * float(np.sum(np.log(D))) - 0.5 * self.N * math.log(2 * math.pi)
        if self.kernel == "se":
            dlon = Klon * self.dlon / l_lon ** 2  # dK_lon / dlog l_lon
            dlat = Klat * self.dlat / l_lat ** 2
        else:
            dlon = axis_dlogl_sq(self.dlon, l_lon, self.kernel)
            dlat = axis_dlogl_sq(self.dlat, l_lat, self.kernel)
        e_lon = np.einsum("ij,ik,kj->j", Q2, dlon, Q2)  # diag(Q2^T dlon Q2)
        e_lat = np.einsum("ij,ik,kj->j", Q1, dlat, Q1)
        g_s = 2 * s2 * (float(np.sum(A * (Klat @ A @ Klon))) - float(np.sum(np.outer(a, b) / D)))
        g_lon = s2 * (float(np.sum(A * (Klat @ A @ dlon))) - float(np.sum(np.outer(a, e_lon) / D)))
        g_lat = s2 * (float(np.sum(A * (dlat @ A @ Klon))) - float(np.sum(np.outer(e_lat, b) / D)))
        g_w = 2 * w2 * (float(np.sum(A * A)) - float(np.sum(1.0 / D)))
        return -lml, -0.5 * np.array([g_s, g_lon, g_lat, g_w])


def _grid_data(field, n: int):
    lon_min, lon_max, lat_min, lat_max, diag = _box(field)
    lon, lat = np.linspace(lon_min, lon_max, n), np.linspace(lat_min, lat_max, n)
    X = np.column_stack([np.tile(lon, n), np.repeat(lat, n)])
    y = np.asarray(field.values(X), dtype=np.float64).reshape(-1)
    if y.shape != (n * n,) or not np.all(np.isfinite(y)):
        raise ValueError("true_hyper: field.values returned non-finite or mis-shaped values")
    return lon, lat, X, y, diag


def fit_field_hyper(field, n: int = 30, kernel: str = "se") -> tuple[float, tuple[float, float], float, float]:
    """Fit (signal_std, lengthscales, noise_std, lml) of the kernel (SE, or product Matern: it
    factorises over the axes as SE does, so the Kronecker form holds) to the field's noise-free
    values on an n x n grid spanning its box edge to edge, by L-BFGS-B on the exact log
    marginal likelihood (``_KronLML``) from the starts ``INIT_FRACTIONS``. No caching."""
    n = int(n)
    if n < 2:
        raise ValueError(f"true_hyper: n must be >= 2, got {n}")
    lon, lat, X, y, diag = _grid_data(field, n)
    rms = float(np.sqrt(np.mean(y * y)))
    if rms == 0.0:
        raise ValueError("true_hyper: the field is identically zero on the fit grid")
    b = HyperBounds(lengthscale=(1e-2, 10.0 * diag), noise_std=(math.sqrt(NOISE_VAR_FLOOR), 1e4))
    logb = np.log(np.array([b.signal_std, b.lengthscale, b.lengthscale, b.noise_std]))
    f = _KronLML(lon, lat, y.reshape(n, n), kernel)
    best = None
    for frac in INIT_FRACTIONS:
        th0 = np.clip(np.log([rms, frac * diag, frac * diag, max(1e-2 * rms, math.sqrt(NOISE_VAR_FLOOR))]),
                      logb[:, 0], logb[:, 1])
        th, val, _, _ = minimize_scaled(f, th0, logb)
        if np.isfinite(val) and (best is None or val < best[1]):
            best = (th, val)
    if best is None:
        raise ValueError("true_hyper: the marginal likelihood was not finite at any start")
    s, l_lon, l_lat, w = (float(v) for v in np.exp(best[0]))
    return s, (l_lon, l_lat), w, -float(best[1])
