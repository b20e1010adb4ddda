"""The squared-exponential kernel, in the forms the GP code needs (paper eq. 1, per-axis l).

    k(a, b) = sigma^2 exp(-1/2 sum_d ((a_d - b_d) / l_d)^2)

It separates over the axes, k(a, b) = sigma^2 k_lon(a, b) k_lat(a, b) with
k_d = exp(-1/2 ((a_d - b_d) / l_d)^2), which the tensor-grid code uses (per-axis factors, Kronecker
products). Every form lives here so the formula is written once; each keeps its own order of
floating-point operations, because missions are reproduced bit for bit.

- ``se_kernel(A, B, h)``: the dense N x M matrix between two point sets;
- ``axis_factor(a, b, l)``: the per-axis factor exp(-1/2 ((a_i - b_j) / l)^2), (N, M);
- ``axis_factor_sq(d2, l)``: the same from squared differences d2;
- ``sq_diff(a, b)``: the per-axis squared differences (a_i - b_j)^2, computed once per fit;
- ``se_from_sq_diff(D0, D1, l0, l1)``: exp(-1/2 (D0 / l0^2 + D1 / l1^2)), the unit-variance kernel
  from precomputed squared differences (the marginal-likelihood fits).
"""
from __future__ import annotations

import numpy as np


def as_points(P, name: str) -> np.ndarray:
    """P as a float64 (N, 2) array of finite points (a single (2,) point becomes (1, 2))."""
    P = np.asarray(P, dtype=np.float64)
    if P.ndim == 1 and P.shape[0] == 2:
        P = P[None, :]
    if P.ndim != 2 or P.shape[1] != 2:
        raise ValueError(f"{name} must have shape (N, 2), got {P.shape}")
    if not np.all(np.isfinite(P)):
        raise ValueError(f"{name} contains non-finite values")
    return P


def se_kernel(A, B, hyper: Hyper) -> np.ndarray:
    """K[i, j] = sigma^2 exp(-1/2 sum_d ((A[i,d] - B[j,d]) / l_d)^2)  (paper eq. 1, per-axis l).

    A: (N, 2), B: (M, 2) -> (N, M) float64. Exact differences (no |a|^2 + |b|^2 - 2ab
    cancellation), built by broadcasting."""
    A = as_points(A, "A")
    B = as_points(B, "B")
    l0, l1 = hyper.lengthscales
    d = np.subtract.outer(A[:, 0] / l0, B[:, 0] / l0)
    np.square(d, out=d)
    e = np.subtract.outer(A[:, 1] / l1, B[:, 1] / l1)
    np.square(e, out=e)
    d += e
    d *= -0.5
    np.exp(d, out=d)
    d *= hyper.signal_std ** 2
    return d


def axis_factor(a, b, lengthscale: float) -> np.ndarray:
    """exp(-1/2 ((a_i - b_j) / l)^2) for 1-D arrays a (N,), b (M,): one axis of the SE kernel."""
    return np.exp(-0.5 * np.square(np.subtract.outer(a, b) / lengthscale))


def axis_factor_sq(d2: np.ndarray, lengthscale: float) -> np.ndarray:
    """exp(-1/2 d2 / l^2) from squared differences d2 (one axis; the Kronecker fit)."""
    return np.exp(-0.5 * d2 / lengthscale ** 2)


def sq_diff(a, b) -> np.ndarray:
    """(a_i - b_j)^2 for 1-D arrays a, b."""
    return np.square(np.subtract.outer(a, b))


def se_from_sq_diff(D0: np.ndarray, D1: np.ndarray, l0: float, l1: float) -> np.ndarray:
    """The unit-variance SE kernel exp(-1/2 (D0 / l0^2 + D1 / l1^2)) from squared differences."""
    E = D0 * (-0.5 / l0 ** 2)
    E += D1 * (-0.5 / l1 ** 2)
    np.exp(E, out=E)
    return E
