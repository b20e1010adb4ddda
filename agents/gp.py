"""Gaussian-process regression on a fixed prediction grid, updated incrementally.

Model (paper eq. 1, with one lengthscale per axis): a zero-mean GP with the squared-exponential kernel

    k(a, b) = sigma^2 exp(-1/2 sum_d ((a_d - b_d) / l_d)^2)

and Gaussian likelihood noise omega^2 (``noise_std = omega``). For data (X, y), n points, and the
grid D (G points), the posterior (GPML eqs. 2.25-2.26, Alg. 2.1) is

    L L^T = K(X, X) + omega^2 I,   V = L^{-1} K(X, D),   w = L^{-1} y
    mean(D) = V^T w,               var(D) = sigma^2 - sum_rows(V * V).

``GridGP`` keeps L, w, mean and var and grows them by rows, so one new sample costs O(n G)
instead of a refit (block Cholesky append, see ``GridGP.add``); ``set_hyper`` refits from
scratch. Updates are deferred to the next read. V itself is never stored: every product with
K(X, D) goes through agents/crosscov.py, which on a row-major tensor grid (field.grid.Grid) keeps
K(X, D) as per-axis factors (the SE kernel is separable), so a sample needs H + W exps, not H W.
``fit_hyper`` maximises the log marginal likelihood (GPML eq. 2.30, Alg. 2.1; gradient GPML
eq. 5.9) with L-BFGS-B; ``adapt_hyper`` is AdaptGP's schedule (paper Algorithm 1, line 7).

Pure numpy/scipy: no I/O, no clocks, deterministic.
"""
from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy.linalg import blas, lapack, solve_triangular
from scipy.optimize import minimize

from agents.crosscov import TensorCross, make_cross

__all__ = [
    "Hyper", "HyperBounds", "se_kernel", "GridGP", "log_marginal_likelihood", "fit_hyper",
    "adapt_hyper", "hyper_for_step", "HyperMode", "minimize_scaled", "one_blas_thread", "JITTER",
]

#: Relative jitter (times sigma^2). When a new pivot d^2 = k** + omega^2 - l.l of the Cholesky
#: factor falls to JITTER * sigma^2 or below (a duplicate point with tiny noise, or round-off),
#: that point's noise variance is raised just enough to make d^2 = JITTER * sigma^2; for a block
#: (or a refit) JITTER * sigma^2 * 10^k is added to the diagonal, k = 0, 1, ... until the
#: factorisation succeeds. The stored factor is then exactly that of the jittered model.
JITTER = 1e-10
_LOG_2PI = math.log(2.0 * math.pi)
#: fit_hyper's default L-BFGS-B tolerances (see fit_hyper).
FIT_FTOL, FIT_GTOL = 1e-6, 1e-3

_BLAS = []


def one_blas_thread():
    """Context limiting BLAS to one thread. The LML fit works on n x n matrices (n <= ~1500),
    where threads gain little; on a busy 2-core machine OpenBLAS's spinning threads made a
    warm-started fit at n = 350 8x slower (345 ms vs 43 ms). No-op without threadpoolctl."""
    if not _BLAS:
        try:
            from threadpoolctl import ThreadpoolController  # installed with scikit-learn
            _BLAS.append(ThreadpoolController())
        except Exception:  # pragma: no cover
            _BLAS.append(None)
    ctl = _BLAS[0]
    return contextlib.nullcontext() if ctl is None else ctl.limit(limits=1, user_api="blas")


# ---------------------------------------------------------------------------------------- Hyper
@dataclass(frozen=True)
class Hyper:
    """SE-kernel hyperparameters: signal std sigma, per-axis lengthscales (l_lon, l_lat), noise std omega."""

    signal_std: float
    lengthscales: tuple[float, float]
    noise_std: float

    def __post_init__(self) -> None:
        try:
            s = float(self.signal_std)
            ls = tuple(float(v) for v in self.lengthscales)
            w = float(self.noise_std)
        except (TypeError, ValueError):
            raise ValueError(f"Hyper: values must be numbers, got {self!r}") from None
        if len(ls) != 2:
            raise ValueError(f"Hyper: need 2 lengthscales, got {len(ls)}")
        for name, v in (("signal_std", s), ("lengthscale", ls[0]), ("lengthscale", ls[1]), ("noise_std", w)):
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"Hyper: {name} must be positive and finite, got {v}")
        object.__setattr__(self, "signal_std", s)
        object.__setattr__(self, "lengthscales", ls)
        object.__setattr__(self, "noise_std", w)

    def to_dict(self) -> dict:
        return {"signal_std": self.signal_std, "lengthscales": list(self.lengthscales),
                "noise_std": self.noise_std}

    @classmethod
    def from_dict(cls, d: dict) -> "Hyper":
        if not isinstance(d, dict):
            raise ValueError(f"Hyper.from_dict: expected a dict, got {type(d).__name__}")
        missing = {"signal_std", "lengthscales", "noise_std"} - set(d)
        if missing:
            raise ValueError(f"Hyper.from_dict: missing keys {sorted(missing)}")
        ls = d["lengthscales"]
        if not isinstance(ls, (list, tuple)):
            raise ValueError("Hyper.from_dict: lengthscales must be a list of 2 numbers")
        return cls(d["signal_std"], tuple(ls), d["noise_std"])

    def replace(self, **kw) -> "Hyper":
        d = {"signal_std": self.signal_std, "lengthscales": self.lengthscales, "noise_std": self.noise_std}
        d.update(kw)
        return Hyper(**d)


@dataclass(frozen=True)
class HyperBounds:
    """Box bounds for ``fit_hyper`` (in natural units; the search runs in log space).

    Defaults: signal std in [1e-4, 1e4] (any field scale we expect, far from both);
    lengthscales in [1e-2, 10 x diagonal] (below 1e-2 nothing is learnable from unit steps, above
    10 diagonals the kernel is flat over the domain anyway); noise std in [sqrt(1e-5), 1e4]
    (sqrt(1e-5): the paper's and scikit-learn's noise-variance floor of 1e-5).
    """

    signal_std: tuple[float, float] = (1e-4, 1e4)
    lengthscale: tuple[float, float] = (1e-2, 1e3)
    noise_std: tuple[float, float] = (math.sqrt(1e-5), 1e4)

    def __post_init__(self) -> None:
        for name in ("signal_std", "lengthscale", "noise_std"):
            lo, hi = (float(v) for v in getattr(self, name))
            if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 < lo <= hi):
                raise ValueError(f"HyperBounds: {name} must be 0 < lo <= hi finite, got {(lo, hi)}")
            object.__setattr__(self, name, (lo, hi))

    @classmethod
    def default(cls, diagonal: float) -> "HyperBounds":
        """Default bounds for a domain (or data extent) of the given diagonal."""
        diagonal = float(diagonal)
        if not (math.isfinite(diagonal) and diagonal > 0):
            raise ValueError(f"HyperBounds.default: diagonal must be positive, got {diagonal}")
        return cls(lengthscale=(1e-2, max(10.0 * diagonal, 1e-2)))


# ---------------------------------------------------------------------------------------- kernel
def _as_points(P, name: str) -> np.ndarray:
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
    A = _as_points(A, "A")
    B = _as_points(B, "B")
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


def _chol_jitter(S: np.ndarray, tiny: float) -> np.ndarray:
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


def _tri_inverse(L: np.ndarray) -> np.ndarray:
    Li, info = lapack.dtrtri(L, lower=1)
    if info != 0:
        raise np.linalg.LinAlgError(f"triangular inverse failed (info={info})")
    return np.tril(Li)


def _solve_wide_inplace(L: np.ndarray, B: np.ndarray) -> None:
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
    Li = _tri_inverse(L)
    # B (m, G) C-order is B.T (G, m) F-order: B.T <- B.T Li^T, i.e. B <- Li B.
    out = blas.dtrmm(1.0, Li, B.T, side=1, lower=1, trans_a=1, overwrite_b=1)
    if not np.shares_memory(out, B):
        B[...] = out.T


# ---------------------------------------------------------------------------------------- GridGP
class GridGP:
    """Zero-mean GP posterior kept on a fixed grid, updated in O(n G) per new sample.

    State (n samples, G grid points): L (Cholesky of K + omega^2 I, n x n), w = L^{-1} y, the
    posterior mean and var on the grid, and the cross-covariances K(X, grid) in factored form
    (agents/crosscov.py: per-axis factors on a tensor grid, so n (H + W) numbers instead of n G).
    Buffers are preallocated for ``capacity`` samples and doubled when full.

    Updates are lazy: ``add`` stores the samples and ``set_hyper`` marks the factors stale; the
    work happens at the next read (mean, std, var, predict, log_marginal_likelihood): pending
    samples are folded in as one rank-1 or block update, or, after set_hyper (or into an empty
    GP), everything is refit. So ``add`` then ``set_hyper`` (an OptGP or AdaptGP step) costs one
    refit, and several ``add`` calls cost one block update.
    """

    def __init__(self, hyper: Hyper, grid_points, capacity: int = 256):
        if not isinstance(hyper, Hyper):
            raise ValueError(f"GridGP: hyper must be a Hyper, got {type(hyper).__name__}")
        grid = _as_points(grid_points, "grid_points")
        if grid.shape[0] == 0:
            raise ValueError("GridGP: grid_points is empty")
        if int(capacity) < 1:
            raise ValueError(f"GridGP: capacity must be >= 1, got {capacity}")
        self._grid = grid.copy()
        self._grid.flags.writeable = False
        self._hyper = hyper
        self._cap = int(capacity)
        self._n = 0  # samples stored
        self._nf = 0  # samples folded into L, w, the cross-covariances, mean, var
        self._X = np.empty((self._cap, 2))
        self._y = np.empty(self._cap)
        self._L = np.zeros((self._cap, self._cap))
        self._w = np.empty(self._cap)
        self._cross = make_cross(self._grid, self._cap)
        self._stale = False
        self._reset_posterior()

    # ------------------------------------------------------------------ public read-only state
    @property
    def hyper(self) -> Hyper:
        return self._hyper

    @property
    def grid_points(self) -> np.ndarray:
        return self._grid

    @property
    def tensor_grid(self) -> bool:
        """True if the grid is a row-major tensor grid (factored cross-covariances)."""
        return isinstance(self._cross, TensorCross)

    @property
    def n(self) -> int:
        return self._n

    @property
    def capacity(self) -> int:
        return self._cap

    @property
    def X(self) -> np.ndarray:
        return self._X[: self._n].copy()

    @property
    def y(self) -> np.ndarray:
        return self._y[: self._n].copy()

    @property
    def mean(self) -> np.ndarray:
        self._ensure()
        return self._mean.copy()

    @property
    def var(self) -> np.ndarray:
        self._ensure()
        return np.maximum(self._var, 0.0)

    @property
    def std(self) -> np.ndarray:
        self._ensure()
        return np.sqrt(np.maximum(self._var, 0.0))

    # ------------------------------------------------------------------ updates
    def _reset_posterior(self) -> None:
        G = self._grid.shape[0]
        self._mean = np.zeros(G)
        self._var = np.full(G, self._hyper.signal_std ** 2)

    def _grow(self, need: int) -> None:
        cap = self._cap
        while cap < need:
            cap *= 2
        if cap == self._cap:
            return
        n, nf = self._n, self._nf
        X, y, L, w = np.empty((cap, 2)), np.empty(cap), np.zeros((cap, cap)), np.empty(cap)
        X[:n], y[:n] = self._X[:n], self._y[:n]
        if not self._stale:
            L[:nf, :nf], w[:nf] = self._L[:nf, :nf], self._w[:nf]
        self._cross.grow(cap, nf)
        self._X, self._y, self._L, self._w, self._cap = X, y, L, w, cap

    def add(self, X, y) -> None:
        """Append samples (X (m, 2), y (m,)); the factors are updated at the next read.

        The pending rows are folded in as one update: m = 1 is the rank-1 Cholesky append,
            l = L^{-1} k(X, x), d = sqrt(k(x, x) + omega^2 - l.l), c = L^{-T} l = K^{-1} k(X, x),
            v = (k(x, grid) - K(grid, X) c) / d, w_new = (y - l.w) / d, mean += v w_new, var -= v^2
        (v is the new row of L^{-1} K(X, grid); K(grid, X) c is one product on the factored
        cross-covariances); m > 1 (peers' samples at a surfacing) is the block append
            L21 = (L11^{-1} K12)^T, L22 = chol(K22 + omega^2 I - L21 L21^T), C = L11^{-T} L21^T,
            V2 = L22^{-1} (K(X2, grid) - C^T K(X1, grid)), w2 = L22^{-1} (y2 - L21 w1),
            mean += V2^T w2, var -= sum(V2^2, axis 0).
        Cost O((n + m) m G + n^2 m). Deferring the work means add-then-set_hyper (AdaptGP and
        OptGP steps) pays for one refit only."""
        Xn = _as_points(X, "X")
        yn = np.atleast_1d(np.asarray(y, dtype=np.float64))
        if yn.ndim != 1 or yn.shape[0] != Xn.shape[0]:
            raise ValueError(f"y must have shape ({Xn.shape[0]},), got {np.shape(y)}")
        if not np.all(np.isfinite(yn)):
            raise ValueError("y contains non-finite values")
        m = Xn.shape[0]
        if m == 0:
            return
        n = self._n
        self._grow(n + m)
        self._X[n:n + m], self._y[n:n + m] = Xn, yn
        self._n = n + m

    def _update(self) -> None:
        """Fold the pending rows _nf.._n into L, w, the cross-covariances, mean, var."""
        nf, m = self._nf, self._n - self._nf
        if nf == 0 and m:
            self._fit_all()
        elif m == 1:
            self._add_one(self._X[nf:nf + 1], float(self._y[nf]))
        elif m > 1:
            self._add_block(self._X[nf:nf + m], self._y[nf:nf + m])
        self._nf = self._n

    def _fit_all(self) -> None:
        """Posterior from scratch on all n samples (GPML Alg. 2.1 on the grid):
        L = chol(K + omega^2 I), w = L^{-1} y, mean = K(grid, X) L^{-T} w,
        var = sigma^2 - sum((L^{-1} K(X, grid))^2, axis 0)."""
        h, n = self._hyper, self._n
        X = self._X[:n]
        self._cross.set(0, X, h)
        S = se_kernel(X, X, h)
        S[np.diag_indices(n)] += h.noise_std ** 2
        L = _chol_jitter(S, JITTER * h.signal_std ** 2)
        w = solve_triangular(L, self._y[:n], lower=True, check_finite=False)
        alpha = solve_triangular(L, w, lower=True, trans="T", check_finite=False)
        self._L[:n, :n], self._w[:n] = L, w
        self._mean = self._cross.combine(alpha[:, None])[0]
        self._var = h.signal_std ** 2 - self._cross.quad(_tri_inverse(L))

    def _add_one(self, x: np.ndarray, y: float) -> None:
        h, n = self._hyper, self._nf
        s2, tiny = h.signal_std ** 2, JITTER * h.signal_std ** 2
        L = self._L[:n, :n]
        k = se_kernel(self._X[:n], x, h)[:, 0]
        l = solve_triangular(L, k, lower=True, check_finite=False)
        d2 = s2 + h.noise_std ** 2 - float(l @ l)
        d = math.sqrt(d2 if d2 > tiny else tiny)  # jitter, see JITTER
        coef = np.empty((n + 1, 1))  # d v = K(grid, X[:n+1]) [-c; 1]
        coef[:n, 0] = -solve_triangular(L, l, lower=True, trans="T", check_finite=False)
        coef[n, 0] = 1.0
        self._cross.set(n, x, h)
        v = self._cross.combine(coef)[0]
        v /= d
        w = (y - float(l @ self._w[:n])) / d
        self._L[n, :n], self._L[n, n], self._w[n] = l, d, w
        self._mean += w * v
        self._var -= v * v

    def _add_block(self, Xn: np.ndarray, yn: np.ndarray) -> None:
        h, n, m = self._hyper, self._nf, Xn.shape[0]
        L11 = self._L[:n, :n]
        S = se_kernel(Xn, Xn, h)
        S[np.diag_indices(m)] += h.noise_std ** 2
        L21 = solve_triangular(L11, se_kernel(self._X[:n], Xn, h), lower=True, check_finite=False).T
        S -= L21 @ L21.T
        r = yn - L21 @ self._w[:n]
        coef = np.empty((n + m, m))  # V2 before L22^{-1}: K(grid, X[:n+m]) [-C; I]
        coef[:n] = -solve_triangular(L11, L21.T, lower=True, trans="T", check_finite=False)
        coef[n:] = np.eye(m)
        self._cross.set(n, Xn, h)
        V2 = self._cross.combine(coef)
        L22 = _chol_jitter(S, JITTER * h.signal_std ** 2)
        _solve_wide_inplace(L22, V2)
        w2 = solve_triangular(L22, r, lower=True, check_finite=False)
        self._L[n:n + m, :n] = L21
        self._L[n:n + m, n:n + m] = L22
        self._w[n:n + m] = w2
        self._mean += w2 @ V2
        self._var -= np.einsum("ij,ij->j", V2, V2)

    def set_hyper(self, hyper: Hyper) -> None:
        """Change the hyperparameters; the posterior is refit from scratch on the stored data
        (lazily, at the next read: one Cholesky of K + omega^2 I and the grid posterior)."""
        if not isinstance(hyper, Hyper):
            raise ValueError(f"set_hyper: expected a Hyper, got {type(hyper).__name__}")
        if hyper == self._hyper:
            return
        self._hyper = hyper
        self._stale = True

    def refit(self) -> None:
        """Rebuild L, w, the cross-covariances, mean and var from the stored data (what set_hyper defers)."""
        self._nf = 0
        self._stale = False
        self._reset_posterior()
        self._update()

    def _ensure(self) -> None:
        if self._stale:
            self.refit()
        elif self._nf < self._n:
            self._update()

    # ------------------------------------------------------------------ queries
    def predict(self, pts) -> tuple[np.ndarray, np.ndarray]:
        """Posterior mean and std (of the latent f) at arbitrary points (P, 2), via L:
        a = L^{-1} K(X, P), mu = a^T w, var = sigma^2 - sum(a^2)."""
        P = _as_points(pts, "pts")
        self._ensure()
        h, n = self._hyper, self._n
        if n == 0:
            return np.zeros(P.shape[0]), np.full(P.shape[0], h.signal_std)
        A = solve_triangular(self._L[:n, :n], se_kernel(self._X[:n], P, h), lower=True, check_finite=False)
        mu = A.T @ self._w[:n]
        var = h.signal_std ** 2 - np.einsum("ij,ij->j", A, A)
        return mu, np.sqrt(np.maximum(var, 0.0))

    def log_marginal_likelihood(self) -> float:
        """log p(y | X) = -1/2 w.w - sum log diag L - n/2 log 2 pi  (GPML eq. 2.30, Alg. 2.1)."""
        self._ensure()
        n = self._n
        if n == 0:
            return 0.0
        w = self._w[:n]
        return float(-0.5 * w @ w - np.sum(np.log(np.diag(self._L[:n, :n]))) - 0.5 * n * _LOG_2PI)


# ---------------------------------------------------------------------------------------- LML fit
class _LML:
    """Negative log marginal likelihood and its gradient in theta = log(sigma, l0, l1[, omega]).

    GPML eq. 2.30: log p = -1/2 y^T a - sum log diag L - n/2 log 2 pi, a = K^{-1} y;
    GPML eq. 5.9:  d log p / d theta_j = 1/2 tr((a a^T - K^{-1}) dK/dtheta_j), with
    dK/dlog sigma = 2 Kf, dK/dlog l_d = Kf * (x_d - x'_d)^2 / l_d^2, dK/dlog omega = 2 omega^2 I.
    The pairwise squared differences are computed once per fit."""

    def __init__(self, X: np.ndarray, y: np.ndarray, noise_std: float | None):
        self.y = y
        self.n = y.shape[0]
        self.D0 = np.square(np.subtract.outer(X[:, 0], X[:, 0]))
        self.D1 = np.square(np.subtract.outer(X[:, 1], X[:, 1]))
        self.fixed_noise = noise_std

    def unpack(self, theta: np.ndarray) -> tuple[float, float, float, float]:
        s, l0, l1 = np.exp(theta[:3])
        w = self.fixed_noise if self.fixed_noise is not None else float(np.exp(theta[3]))
        return float(s), float(l0), float(l1), float(w)

    def __call__(self, theta: np.ndarray) -> tuple[float, np.ndarray]:
        s, l0, l1, w = self.unpack(theta)
        n = self.n
        E = self.D0 * (-0.5 / l0 ** 2)
        E += self.D1 * (-0.5 / l1 ** 2)
        np.exp(E, out=E)
        Kf = E
        Kf *= s * s
        K = Kf.copy()
        K[np.diag_indices(n)] += w * w
        L = _chol_jitter(K, JITTER * s * s)
        a, _ = lapack.dpotrs(L, self.y, lower=1)
        # K^{-1}: dpotri fills the lower triangle (the upper one is zero: dpotrf's clean=1).
        # For symmetric M, tr(K^{-1} M) = 2 <tril(K^{-1}), M> - <diag K^{-1}, diag M>.
        Kinv, info = lapack.dpotri(L, lower=1)
        if info != 0:
            raise np.linalg.LinAlgError(f"dpotri failed (info={info})")
        dKinv = np.diag(Kinv).copy()
        Kinv *= 2.0
        Kinv[np.diag_indices(n)] = dKinv
        lml = -0.5 * float(self.y @ a) - float(np.sum(np.log(np.diag(L)))) - 0.5 * n * _LOG_2PI
        # 1/2 tr((a a^T - K^{-1}) dK) = 1/2 (a^T dK a - tr(K^{-1} dK)), dK = Kf * M, M in {2, D0/l0^2, D1/l1^2}
        KD0 = Kf * self.D0
        KD1 = Kf * self.D1
        g = [float(a @ Kf @ a) - float(np.vdot(Kinv, Kf)),
             0.5 * (float(a @ KD0 @ a) - float(np.vdot(Kinv, KD0))) / l0 ** 2,
             0.5 * (float(a @ KD1 @ a) - float(np.vdot(Kinv, KD1))) / l1 ** 2]
        if self.fixed_noise is None:
            g.append((float(a @ a) - float(np.sum(dKinv))) * w * w)
        return -lml, -np.asarray(g)


def minimize_scaled(f, th0: np.ndarray, logb: np.ndarray, ftol: float = 2.220446049250313e-09,
                    gtol: float = 1e-5) -> tuple[np.ndarray, float]:
    """L-BFGS-B on f (returning value, gradient) within the box logb, with f scaled by
    c = max(1, |grad f(th0)|). Why: when every variable has two bounds, L-BFGS-B's first step is
    the full gradient step (no 1/|g| normalisation), and the LML's gradient in log parameters is
    O(n): unscaled, one step from a too-smooth start lands in the flat white-noise corner
    (lengthscale at its floor) and stays there. Scaled, the first step is at most 1 in log space.
    ftol, gtol: L-BFGS-B's options (scipy's defaults). Returns (theta, unscaled value)."""
    v0, g0 = f(th0)
    c = max(1.0, float(np.linalg.norm(g0)))
    memo = {th0.tobytes(): (v0, g0)}

    def scaled(th):
        v, g = memo.pop(th.tobytes(), None) or f(th)
        return v / c, g / c

    res = minimize(scaled, th0, jac=True, method="L-BFGS-B", bounds=logb,
                   options={"ftol": ftol, "gtol": gtol})
    return res.x, float(res.fun) * c


def _check_data(X, y) -> tuple[np.ndarray, np.ndarray]:
    X = _as_points(X, "X")
    y = np.atleast_1d(np.asarray(y, dtype=np.float64))
    if y.shape != (X.shape[0],):
        raise ValueError(f"y must have shape ({X.shape[0]},), got {y.shape}")
    if not np.all(np.isfinite(y)):
        raise ValueError("y contains non-finite values")
    return X, y


def log_marginal_likelihood(X, y, hyper: Hyper, eval_gradient: bool = False):
    """log p(y | X, hyper) (GPML eq. 2.30); with eval_gradient also its gradient with respect to
    (log signal_std, log l0, log l1, log noise_std) (GPML eq. 5.9)."""
    X, y = _check_data(X, y)
    if X.shape[0] == 0:
        return (0.0, np.zeros(4)) if eval_gradient else 0.0
    f = _LML(X, y, None)
    neg, g = f(np.log([hyper.signal_std, *hyper.lengthscales, hyper.noise_std]))
    return (-neg, -g) if eval_gradient else -neg


def fit_hyper(X, y, init: Hyper, noise_std: float | None = None, bounds: HyperBounds | None = None,
              restarts: int = 0, rng: np.random.Generator | None = None,
              diagonal: float | None = None, return_lml: bool = False,
              ftol: float = FIT_FTOL, gtol: float = FIT_GTOL):
    """Maximise the log marginal likelihood over (log sigma, log l0, log l1[, log omega]) with
    L-BFGS-B and the analytic gradient, warm-started from ``init`` (clipped into the bounds).

    noise_std: if given, omega is fixed to it (the sensor noise is known a priori, paper Alg. 1);
    if None, omega is optimised too (lower bound sqrt(1e-5)).
    bounds: default ``HyperBounds.default(diagonal)``, diagonal = the domain's diagonal if given,
    else the data's bounding-box diagonal (or, for a single point, the larger init lengthscale).
    restarts: extra starts drawn log-uniformly inside the bounds from ``rng``
    (default np.random.default_rng(0), so the result is deterministic). Best LML wins.
    ftol, gtol: L-BFGS-B's stopping rules on the scaled objective (``minimize_scaled``). The
    defaults stop once a step gains < 1e-6 of |LML| (~5e-4 nats at n = 350), which moves the
    hyperparameters by ~1e-4 relative and halves the evaluations of a warm-started OptGP step;
    scipy's own (2.2e-9, 1e-5) give a tighter fit.
    BLAS runs single-threaded inside (``one_blas_thread``).
    Returns the fitted Hyper (and its LML if return_lml). With no data, returns ``init``.
    """
    if not isinstance(init, Hyper):
        raise ValueError(f"fit_hyper: init must be a Hyper, got {type(init).__name__}")
    X, y = _check_data(X, y)
    if noise_std is not None:
        noise_std = float(noise_std)
        if not (math.isfinite(noise_std) and noise_std > 0):
            raise ValueError(f"fit_hyper: noise_std must be positive and finite, got {noise_std}")
    if int(restarts) < 0:
        raise ValueError(f"fit_hyper: restarts must be >= 0, got {restarts}")
    if X.shape[0] == 0:
        h0 = init if noise_std is None else init.replace(noise_std=noise_std)
        return (h0, 0.0) if return_lml else h0
    if bounds is None:
        if diagonal is None:
            diagonal = float(np.hypot(*np.ptp(X, axis=0)))
            if diagonal <= 0.0:
                diagonal = max(init.lengthscales)
        bounds = HyperBounds.default(diagonal)
    b = [bounds.signal_std, bounds.lengthscale, bounds.lengthscale]
    x0 = [init.signal_std, *init.lengthscales]
    if noise_std is None:
        b.append(bounds.noise_std)
        x0.append(init.noise_std)
    logb = np.log(np.asarray(b))
    starts = [np.clip(np.log(x0), logb[:, 0], logb[:, 1])]
    if restarts:
        rng = np.random.default_rng(0) if rng is None else rng
        starts += [rng.uniform(logb[:, 0], logb[:, 1]) for _ in range(int(restarts))]
    f = _LML(X, y, noise_std)
    best = None
    with one_blas_thread():
        for th0 in starts:
            th, val = minimize_scaled(f, th0, logb, ftol=ftol, gtol=gtol)
            if np.isfinite(val) and (best is None or val < best[0]):
                best = (val, th)
    if best is None:
        raise np.linalg.LinAlgError("fit_hyper: the marginal likelihood was not finite at any start")
    s, l0, l1, w = f.unpack(best[1])
    h = Hyper(s, (l0, l1), w)
    return (h, -best[0]) if return_lml else h


# ---------------------------------------------------------------------------------------- schedules
def adapt_hyper(t: int, l0, noise_std: float, sigma0: float = 1.0) -> Hyper:
    """AdaptGP schedule (paper Alg. 1, line 7): sigma_t = sigma0 log t, l_t = l0 / log t.

    t is the mission step (1-based); t_eff = max(t, 2) is used because log 1 = 0 would give a
    zero-variance prior and an infinite lengthscale (at t = 2: sigma = 0.69 sigma0, l = 1.44 l0).
    l0: a scalar (both axes; the paper uses the domain diagonal) or a pair (l_lon, l_lat)."""
    if not math.isfinite(float(t)):
        raise ValueError(f"adapt_hyper: t must be finite, got {t}")
    lt = math.log(max(float(t), 2.0))
    l0s = (float(l0), float(l0)) if np.ndim(l0) == 0 else tuple(float(v) for v in l0)
    if len(l0s) != 2:
        raise ValueError(f"adapt_hyper: l0 must be a scalar or a pair, got {l0!r}")
    return Hyper(float(sigma0) * lt, (l0s[0] / lt, l0s[1] / lt), noise_std)


HyperMode = Literal["true", "adapt", "opt"]


def hyper_for_step(mode: HyperMode, t: int, gp: GridGP, true_h: Hyper, l0, noise_std: float,
                   sigma0: float = 1.0, diagonal: float | None = None) -> Hyper:
    """The hyperparameters to use after the t-th sample, per mode:
    'true' -> true_h; 'adapt' -> adapt_hyper(t, l0, noise_std, sigma0);
    'opt'  -> fit_hyper(gp.X, gp.y) warm-started from gp.hyper with the noise fixed
    (gp.hyper itself while fewer than 2 samples). Call gp.set_hyper(result) afterwards."""
    if mode == "true":
        return true_h
    if mode == "adapt":
        return adapt_hyper(t, l0, noise_std, sigma0)
    if mode == "opt":
        if gp.n < 2:
            return gp.hyper
        return fit_hyper(gp.X, gp.y, init=gp.hyper, noise_std=noise_std, diagonal=diagonal)
    raise ValueError(f"unknown GP mode {mode!r} (expected 'true', 'adapt' or 'opt')")
