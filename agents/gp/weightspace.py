"""A large GP's grid posterior in weight space: O(n) memory, no n x n matrix.

``GridGP`` (agents/gp/posterior.py) keeps the Cholesky factor of K(X, X) + omega^2 I (8 n^2 bytes:
0.55 GB at n = 8,320, a 64-robot mission at budget 130). On a row-major tensor grid with the SE
kernel (paper eq. 1) the kernel matrix of any n samples has a numerical rank of at most
r = k_lat k_lon, the product of the axes' ranks at rounding level (~21 each for the paper's field),
so once n is large ``GridGP`` hands its posterior to this module, which holds it as r x r
sufficient statistics.

Features (a Nystrom basis on the grid's own axes; Williams & Seeger 2001). For one axis u (its W
grid coordinates) and lengthscale l, K_u = [k_1(u_j, u_j')] = V Lambda V^T; keep the k eigenpairs
with lambda > _RANK_RTOL lambda_max. The feature map of a coordinate a is

    phi(a) = Lambda_k^{-1/2} V_k^T k_1(u, a),      so  phi(a)^T phi(b) = k_1(a, u) K_u^+ k_1(u, b),

the Nystrom approximation of k_1(a, b); at a grid node phi(u_j) = Lambda_k^{1/2} V_k[j]. The grid
is fine against the lengthscale, so for every coordinate within the axis's span
|k_1(a, b) - phi(a)^T phi(b)| <= ~1e-14 (measured 3e-15 at the paper's l = 5 on its 130-point axes,
5e-13 at l = 1; ``span_residual`` checks each sample: 1 - |phi(a)|^2 is the approximation's error
at (a, a), its largest). The 2-D SE kernel separates, k(x, x') = sigma^2 k_lon k_lat, so

    z(x) = sigma phi_lat(x_lat) (x) phi_lon(x_lon)   (r = k_lat k_lon),   k(x, x') = z(x)^T z(x').

Posterior (the weight-space view, GPML section 2.1.2, eqs. 2.11-2.12 with Sigma_p = I; for
inducing features this is the "subset of regressors" form, GPML eq. 8.14). With Z the n x r
feature rows of the samples,

    A = Z^T Z + omega^2 I_r,   b = Z^T y,   c = A^{-1} b,
    mean(x*) = z*^T c,         var(x*) = omega^2 z*^T A^{-1} z*.

By the Woodbury identity (GPML eq. A.9), (Z Z^T + omega^2 I_n)^{-1} = omega^-2 (I - Z A^{-1} Z^T),
these are the function-space posterior (GPML eqs. 2.25-2.26, the exact path's) of the kernel
Z Z^T, which equals K(X, X) to ~1e-14: the two paths agree to the rounding of their own
arithmetic (measured: mean and std on the grid within 3e-13 sigma, std within 7e-12 relative,
at n = 520 to 4,160, benchmarks/bench_weightspace.py; tests/test_weightspace.py asserts 1e-10).
The log marginal likelihood (GPML eq. 2.30) follows from Woodbury and Sylvester's determinant
identity |Z Z^T + omega^2 I_n| = omega^{2 (n - r)} |A|:

    log p(y) = -1/2 (y^T y - b^T c) / omega^2 - 1/2 log|A| - (n - r)/2 log omega^2 - n/2 log 2 pi.

On the grid (lat_k, lon_j) the features are sigma Gy[k] (x) Gx[j] with Gx = V_k Lambda_k^{1/2}, so

    mean[k, j] = sigma (Gy C Gx^T)[k, j],   C = c as a k_lat x k_lon matrix,
    var[k, j]  = omega^2 sigma^2 sum T[(c, a), (d, b)] Gy[k, c] Gx[j, a] Gy[k, d] Gx[j, b],  T = A^{-1},

O(H k_lat r^2 + H W k_lon^2), a few ms, never an r x G matrix.

State: A, T and the Cholesky factor of A (r x r each), b, c (r), y^T y, and the grid's mean and
variance: O(r^2 + G), independent of n (the samples themselves, n x 2, stay with ``GridGP``).
Updates: a block of m samples (a surfacing's merge) adds its Z_m^T Z_m to A and Z_m^T y_m to b and
solves again from A (O(m r^2 + r^3), no drift: the posterior is a function of the summed
statistics); one sample (a robot's own step) is the rank-1 (Sherman-Morrison) update
    u = T z,  s = 1 + z^T u,  c += u (y - z^T c) / s,  T -= u u^T / s,
    mean += (y - z^T c_old) / s  (G u),   var -= omega^2 (G u)^2 / s      (G u: u expanded to the grid),
O(r^2 + H k W), with a solve from A every _RESOLVE_EVERY such steps to bound its rounding drift.

Pure numpy/scipy: no I/O, no clocks, deterministic.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.linalg import lapack

from agents.gp.kernel import axis_factor

__all__ = ["WeightSpace", "axis_features", "WEIGHT_MIN_N", "MAX_RANK", "usable"]

_LOG_2PI = math.log(2.0 * math.pi)

#: ``GridGP`` moves to the weight space once it holds this many samples (and the grid, kernel and
#: ranks allow it). Below it the exact path runs as it always did, bit for bit: every mission of
#: the tables and studies holds at most 520 samples per GP (4 robots x 130 steps; one robot x 350),
#: and this is twice that. The weight space is cheaper from there on (benchmarks/bench_weightspace.py,
#: one thread, 130 x 130 grid, n = 1,040: a 150-row merge 26 against 55 ms, a 630-row merge 31
#: against 316 ms, a refit 59 against 128 ms; n = 2,048: 15 / 138, 21 / 812, 46 / 792 ms) and its
#: state stays ~5 MB where the exact path's grows as 8 n^2 (8 MB at n = 1,024, 0.55 GB at 8,320).
WEIGHT_MIN_N = 1024
#: The weight space is used only while r = k_lat k_lon stays at or below this (8 MB per r x r
#: matrix): the paper's field at l = 5 has r = 441, AdaptGP's schedule stays below it; lengthscales
#: under ~D / 9 on a 130-point axis (or a Matern kernel, whose spectrum decays slowly) exceed it,
#: and such a GP stays on the exact path.
MAX_RANK = 1024
#: Eigenvalues of an axis's own kernel matrix kept (relative to the largest): the Nystrom kernel
#: is then exact to ~1e-14 on the axis's span (see the module docstring).
_RANK_RTOL = 1e-15
#: A sample with 1 - |phi(a)|^2 above this on either axis lies outside the grid's span (the
#: features would extrapolate): the GP goes back to the exact path.
_SPAN_ATOL = 1e-11
#: Rank-1 updates between two solves from A (their rounding drifts by ~1e-16 cond(A) each).
_RESOLVE_EVERY = 32
#: Grid rows per block of the variance's contraction (``WeightSpace.quad``).
_QUAD_ROWS = 32
#: Sample rows per chunk when forming Z^T Z (bounds the n x r temporary: 4 MB at r = 1024).
_CHUNK = 512


class AxisFeatures:
    """The Nystrom features of one grid axis for one lengthscale (see the module docstring)."""

    def __init__(self, axis: np.ndarray, lengthscale: float, kind: str = "se"):
        self.axis, self.lengthscale, self.kind = axis, float(lengthscale), kind
        w, V = np.linalg.eigh(axis_factor(axis, axis, self.lengthscale, kind))
        keep = w > _RANK_RTOL * w.max()
        lam, Vk = w[keep], V[:, keep]
        self.P = np.ascontiguousarray(Vk / np.sqrt(lam))  # (W, k): phi(a) = k_1(a, u) P
        self.G = np.ascontiguousarray(Vk * np.sqrt(lam))  # (W, k): phi(u_j) = G[j]
        self.k = int(lam.size)

    def of(self, a: np.ndarray) -> np.ndarray:
        """phi(a) for coordinates a (m,), (m, k)."""
        return axis_factor(a, self.axis, self.lengthscale, self.kind) @ self.P


def axis_features(lon, lat, hyper) -> tuple[AxisFeatures, AxisFeatures]:
    kind = getattr(hyper, "kernel", "se")
    return AxisFeatures(lon, hyper.lengthscales[0], kind), AxisFeatures(lat, hyper.lengthscales[1], kind)


def usable(lon, lat, hyper) -> tuple[AxisFeatures, AxisFeatures] | None:
    """The axes' features if the weight space suits this kernel on this grid (r <= MAX_RANK), else None."""
    if getattr(hyper, "kernel", "se") != "se":
        return None  # product Matern: slowly decaying spectra, ranks near the axis sizes
    fx, fy = axis_features(lon, lat, hyper)
    return (fx, fy) if fx.k * fy.k <= MAX_RANK else None


def span_residual(F: np.ndarray) -> np.ndarray:
    """1 - |phi(a)|^2 per row of features F (m, k): the Nystrom error of k_1(a, a) = 1."""
    return np.abs(1.0 - np.einsum("ij,ij->i", F, F))


class WeightSpace:
    """The grid posterior of an SE GP through r = k_lat k_lon features (module docstring)."""

    def __init__(self, lon: np.ndarray, lat: np.ndarray, hyper, feats=None):
        self.lon, self.lat, self.hyper = lon, lat, hyper
        self.fx, self.fy = feats if feats is not None else axis_features(lon, lat, hyper)
        self.kx, self.ky = self.fx.k, self.fy.k
        self.r = self.kx * self.ky
        self.s, self.w2 = float(hyper.signal_std), float(hyper.noise_std) ** 2
        self.G = lon.size * lat.size
        self.n = 0
        self.A = np.eye(self.r) * self.w2
        self.b = np.zeros(self.r)
        self.yy = 0.0
        self._since_solve = 0
        self._solve()

    @property
    def nbytes(self) -> int:
        """Bytes of the state (A, T, the factor, the grid vectors, the features' bases)."""
        return int(3 * self.A.nbytes + 2 * self.b.nbytes + 2 * 8 * self.G
                   + self.fx.P.nbytes * 2 + self.fy.P.nbytes * 2)

    # ------------------------------------------------------------------ features
    def features(self, X: np.ndarray) -> np.ndarray | None:
        """Z (m, r) = sigma phi_lat (x) phi_lon per sample; None if a sample is off the grid's span."""
        Fx, Fy = self.fx.of(X[:, 0]), self.fy.of(X[:, 1])
        if X.shape[0] and max(span_residual(Fx).max(), span_residual(Fy).max()) > _SPAN_ATOL:
            return None
        Fy *= self.s
        return (Fy[:, :, None] * Fx[:, None, :]).reshape(X.shape[0], self.r)

    def expand(self, U: np.ndarray) -> np.ndarray:
        """Coefficient rows U (m, r) -> their grid functions (m, G): sigma Gy U Gx^T."""
        m = U.shape[0]
        out = np.matmul(np.matmul(self.fy.G, U.reshape(m, self.ky, self.kx)), self.fx.G.T)
        out *= self.s
        return out.reshape(m, self.G)

    def quad(self, T: np.ndarray) -> np.ndarray:
        """sigma^2 sum T[(c, a), (d, b)] Gy[k, c] Gx[j, a] Gy[k, d] Gx[j, b] on the grid, (G,),
        _QUAD_ROWS lat rows k at a time (the temporary [k, a, d, b] stays ~2 MB)."""
        ky, kx, gy, gx = self.ky, self.kx, self.fy.G, self.fx.G
        T4 = np.ascontiguousarray(T).reshape(ky, kx, ky, kx)
        q = np.empty((gy.shape[0], gx.shape[0]))
        for k0 in range(0, gy.shape[0], _QUAD_ROWS):
            g = gy[k0:k0 + _QUAD_ROWS]
            M = np.tensordot(g, T4, axes=([1], [0]))  # [k, a, d, b]
            S = np.einsum("kadb,kd->kab", M, g)
            q[k0:k0 + _QUAD_ROWS] = np.einsum("kaj,ja->kj", S @ gx.T, gx)
        q *= self.s * self.s
        return q.reshape(self.G)

    # ------------------------------------------------------------------ updates
    def add(self, X: np.ndarray, y: np.ndarray) -> bool:
        """Fold samples in (one: rank-1; several: a block and a solve from A). False (nothing
        changed) if a sample is off the grid's span."""
        m = X.shape[0]
        if m == 0:
            return True
        if m == 1 and self.n and self._since_solve < _RESOLVE_EVERY:
            z = self.features(X)
            if z is None:
                return False
            self._add_one(z[0], float(y[0]))
            return True
        parts = []
        for a in range(0, m, _CHUNK):
            Z = self.features(X[a:a + _CHUNK])
            if Z is None:
                return False
            parts.append((Z, y[a:a + _CHUNK]))
        for Z, yc in parts:
            self.A += Z.T @ Z
            self.b += Z.T @ yc
        self.yy += float(y @ y)
        self.n += m
        self._solve()
        return True

    def _add_one(self, z: np.ndarray, y: float) -> None:
        """Sherman-Morrison on T = A^{-1} and the grid posterior (module docstring)."""
        self.A += np.outer(z, z)
        self.b += z * y
        self.yy += y * y
        self.n += 1
        u = self.T @ z
        s = 1.0 + float(z @ u)
        e = (y - float(z @ self.c)) / s
        self.c += u * e
        self.T -= np.outer(u / s, u)
        v = self.expand(u[None, :])[0]
        self.mean += e * v
        self.var -= (self.w2 / s) * v * v
        self._since_solve += 1

    def _solve(self) -> None:
        """T = A^{-1}, c = A^{-1} b, and the grid's mean and variance, from A and b."""
        R, info = lapack.dpotrf(self.A, lower=1, clean=1)
        if info != 0:  # A >= omega^2 I: cannot happen for finite data
            raise np.linalg.LinAlgError(f"weight space: Cholesky of A failed (info={info})")
        c, _ = lapack.dpotrs(R, self.b, lower=1)
        Ti, info = lapack.dpotri(R, lower=1)
        if info != 0:
            raise np.linalg.LinAlgError(f"weight space: dpotri failed (info={info})")
        T = Ti + np.tril(Ti, -1).T  # dpotri fills the lower triangle
        self.R, self.c, self.T = R, c, T
        self.mean = self.expand(c[None, :])[0]
        self.var = self.w2 * self.quad(T)
        self._since_solve = 0

    # ------------------------------------------------------------------ queries
    def predict(self, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mean and variance of f at points P (m, 2); points off the grid's span are extrapolated
        by the features (their accuracy falls with the distance)."""
        Fx, Fy = self.fx.of(P[:, 0]), self.fy.of(P[:, 1]) * self.s
        Z = (Fy[:, :, None] * Fx[:, None, :]).reshape(P.shape[0], self.r)
        return Z @ self.c, self.w2 * np.einsum("ij,ij->i", Z @ self.T, Z)

    def log_marginal_likelihood(self) -> float:
        """GPML eq. 2.30 through Woodbury and Sylvester's identity (module docstring)."""
        if self.n == 0:
            return 0.0
        R = self.R
        if self._since_solve:  # rank-1 steps since the last solve left R behind A
            R, _ = lapack.dpotrf(self.A, lower=1, clean=1)
        logdet = 2.0 * float(np.sum(np.log(np.diag(R))))
        quad = (self.yy - float(self.b @ self.c)) / self.w2
        return -0.5 * quad - 0.5 * logdet - 0.5 * (self.n - self.r) * math.log(self.w2) - 0.5 * self.n * _LOG_2PI
