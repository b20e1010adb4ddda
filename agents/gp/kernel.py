"""The GP's kernels, in the forms the GP code needs (paper eq. 1, per-axis l).

The squared-exponential kernel of the paper, and product Matern kernels (nu = 3/2, 5/2) for
fields rougher than SE assumes (real chlorophyll):

    SE:           k(a, b) = sigma^2 exp(-1/2 sum_d ((a_d - b_d) / l_d)^2)
    product Matern: k(a, b) = sigma^2 prod_d m_nu(|a_d - b_d| / l_d),
        m_3/2(r) = (1 + sqrt(3) r) exp(-sqrt(3) r),
        m_5/2(r) = (1 + sqrt(5) r + 5 r^2 / 3) exp(-sqrt(5) r)   (GPML eq. 4.17, one dimension).

Each separates over the axes, k(a, b) = sigma^2 k_lon(a, b) k_lat(a, b), which the tensor-grid
code uses (per-axis factors, Kronecker products); for SE the product is the usual 2-D kernel, for
Matern it is NOT scikit-learn's 2-D Matern (a function of the Euclidean distance, not separable):
ours is the product of 1-D Matern factors (tests/test_gp.py checks each factor against
scikit-learn's Matern in one dimension). ``Hyper.kernel`` says which ("se", "matern32",
"matern52"). Every form lives here so the formula is written once; each keeps its own order of
floating-point operations, because missions are reproduced bit for bit (the SE forms are the
ones they always were).

- ``se_kernel(A, B, h)``: the dense N x M matrix between two point sets;
- ``axis_factor(a, b, l)``: the per-axis factor exp(-1/2 ((a_i - b_j) / l)^2), (N, M);
- ``axis_factor_sq(d2, l)``: the same from squared differences d2;
- ``sq_diff(a, b)``: the per-axis squared differences (a_i - b_j)^2, computed once per fit;
- ``se_from_sq_diff(D0, D1, l0, l1)``: exp(-1/2 (D0 / l0^2 + D1 / l1^2)), the unit-variance kernel
  from precomputed squared differences (the marginal-likelihood fits).
"""
from __future__ import annotations

import math

import numpy as np

from field.validation import as_points

#: kernel names (``Hyper.kernel``, ``--kernel``)
KERNELS = ("se", "matern32", "matern52")
_SQRT3, _SQRT5 = math.sqrt(3.0), math.sqrt(5.0)


def matern_of_r(r: np.ndarray, kind: str) -> np.ndarray:
    """The 1-D Matern correlation m_nu(r) at scaled distances r = |a - b| / l >= 0."""
    if kind == "matern32":
        s = _SQRT3 * r
        return (1.0 + s) * np.exp(-s)
    if kind == "matern52":
        s = _SQRT5 * r
        return (1.0 + s + s * s / 3.0) * np.exp(-s)
    raise ValueError(f"kernel must be one of {KERNELS}, got {kind!r}")


def _dlogl_of_r(r: np.ndarray, kind: str) -> np.ndarray:
    """d m(r) / d log l = -r m'(r): SE r^2 exp(-r^2 / 2), Matern 3/2 3 r^2 exp(-sqrt3 r),
    Matern 5/2 (5/3) r^2 (1 + sqrt5 r) exp(-sqrt5 r)."""
    if kind == "se":
        return r * r * np.exp(-0.5 * r * r)
    if kind == "matern32":
        return 3.0 * r * r * np.exp(-_SQRT3 * r)
    if kind == "matern52":
        s = _SQRT5 * r
        return (s * s / 3.0) * (1.0 + s) * np.exp(-s)
    raise ValueError(f"kernel must be one of {KERNELS}, got {kind!r}")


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


def cov(A, B, hyper) -> np.ndarray:
    """K[i, j] = k(A[i], B[j]) under ``hyper.kernel`` (SE: ``se_kernel``, bit for bit as ever;
    product Matern: sigma^2 times the two axes' factors)."""
    kind = getattr(hyper, "kernel", "se")
    if kind == "se":
        return se_kernel(A, B, hyper)
    A = as_points(A, "A")
    B = as_points(B, "B")
    l0, l1 = hyper.lengthscales
    K = axis_factor(A[:, 0], B[:, 0], l0, kind)
    K *= axis_factor(A[:, 1], B[:, 1], l1, kind)
    K *= hyper.signal_std ** 2
    return K


def axis_factor(a, b, lengthscale: float, kind: str = "se") -> np.ndarray:
    """One axis's factor for 1-D arrays a (N,), b (M,): SE exp(-1/2 ((a_i - b_j) / l)^2), or
    the Matern m_nu(|a_i - b_j| / l)."""
    if kind == "se":
        return np.exp(-0.5 * np.square(np.subtract.outer(a, b) / lengthscale))
    return matern_of_r(np.abs(np.subtract.outer(a, b)) / lengthscale, kind)


def axis_factor_sq(d2: np.ndarray, lengthscale: float, kind: str = "se") -> np.ndarray:
    """One axis's factor from squared differences d2 (the Kronecker fit): SE exp(-1/2 d2 / l^2)."""
    if kind == "se":
        return np.exp(-0.5 * d2 / lengthscale ** 2)
    return matern_of_r(np.sqrt(d2) / lengthscale, kind)


def axis_dlogl_sq(d2: np.ndarray, lengthscale: float, kind: str = "se") -> np.ndarray:
    """d (axis factor) / d log l from squared differences d2 (the marginal-likelihood gradients)."""
    return _dlogl_of_r(np.sqrt(d2) / lengthscale, kind)


def sq_diff(a, b) -> np.ndarray:
    """(a_i - b_j)^2 for 1-D arrays a, b."""
    return np.square(np.subtract.outer(a, b))


def se_from_sq_diff(D0: np.ndarray, D1: np.ndarray, l0: float, l1: float) -> np.ndarray:
    """The unit-variance SE kernel exp(-1/2 (D0 / l0^2 + D1 / l1^2)) from squared differences."""
    E = D0 * (-0.5 / l0 ** 2)
    E += D1 * (-0.5 / l1 ** 2)
    np.exp(E, out=E)
    return E
