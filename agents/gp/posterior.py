"""Gaussian-process regression on a fixed prediction grid, updated incrementally.

Model (paper eq. 1, with one lengthscale per axis): a zero-mean GP with the squared-exponential kernel

    k(a, b) = sigma^2 exp(-1/2 sum_d ((a_d - b_d) / l_d)^2)

and Gaussian likelihood noise omega^2 (``noise_std = omega``). For data (X, y), n points, and the
grid D (G points), the posterior (GPML eqs. 2.25-2.26, Alg. 2.1) is

    L L^T = K(X, X) + omega^2 I,   V = L^{-1} K(X, D),   w = L^{-1} y
    mean(D) = V^T w,               var(D) = sigma^2 - sum_rows(V * V).

``GridGP`` keeps L, w, mean and var and grows them by rows, so one new sample costs O(n G)
instead of a refit (block Cholesky append, see ``GridGP.add``); ``set_hyper`` refits from
scratch. Updates are deferred to the next read. Once it holds WEIGHT_MIN_N samples (1,024) on a
tensor grid with the SE kernel, the posterior moves to weight space (agents/gp/weightspace.py:
the same posterior through the kernel's r ~ 441 features, O(r^2) state, no n x n matrix), and L
is freed; below that threshold nothing changes, bit for bit. V itself is never stored: every product with
K(X, D) goes through agents/gp/crosscov.py, which on a row-major tensor grid (field.grid.Grid) keeps
K(X, D) as per-axis factors (the SE kernel is separable), so a sample needs H + W exps, not H W.
The hyperparameters and their fits are in agents/gp/hyper.py, the kernel in agents/gp/kernel.py.

Pure numpy/scipy: no I/O, no clocks, deterministic.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.linalg import solve_triangular

from agents.gp import weightspace
from agents.gp.crosscov import TensorCross, make_cross
from agents.gp.hyper import Hyper
from agents.gp.kernel import cov
from field.validation import as_points
from agents.gp.linalg import JITTER, chol_jitter, tri_inverse

__all__ = ["GridGP"]

_LOG_2PI = math.log(2.0 * math.pi)


class GridGP:
    """Zero-mean GP posterior kept on a fixed grid, updated in O(n G) per new sample.

    State (n samples, G grid points): L (Cholesky of K + omega^2 I, n x n), w = L^{-1} y, the
    posterior mean and var on the grid, and the cross-covariances K(X, grid) in factored form
    (agents/gp/crosscov.py: per-axis factors on a tensor grid, so n (H + W) numbers instead of n G).
    Buffers are preallocated for ``capacity`` samples and doubled when full.

    Updates are lazy: ``add`` stores the samples and ``set_hyper`` marks the factors stale; the
    work happens at the next read (mean, std, var, predict, log_marginal_likelihood): pending
    samples are folded in as one rank-1 or block update, or, after set_hyper (or into an empty
    GP), everything is refit. So ``add`` then ``set_hyper`` (an OptGP or AdaptGP step) costs one
    refit, and several ``add`` calls cost one block update.

    Large GPs (``weightspace.WEIGHT_MIN_N`` samples or more, tensor grid, SE kernel with
    r = k_lat k_lon <= ``weightspace.MAX_RANK``): the posterior is held by a ``WeightSpace``
    (``self._ws``) and L, w and the cross-covariance factors are dropped, so the state is O(n)
    (the samples) + O(r^2) instead of 8 n^2 bytes. Should a later hyperparameter (rank too high)
    or a sample (off the grid's span) not suit it, the GP goes back to the exact path, refit on
    every sample. The factor buffers are preallocated for min(capacity, WEIGHT_MIN_N) samples on
    a tensor grid (they grow by doubling if the exact path needs more).
    """

    def __init__(self, hyper: Hyper, grid_points, capacity: int = 256, weight_min_n: float | None = None):
        """weight_min_n: samples from which the weight space is used (default
        ``weightspace.WEIGHT_MIN_N``; math.inf keeps the exact path, as benchmarks and tests do)."""
        if not isinstance(hyper, Hyper):
            raise ValueError(f"GridGP: hyper must be a Hyper, got {type(hyper).__name__}")
        grid = as_points(grid_points, "grid_points")
        if grid.shape[0] == 0:
            raise ValueError("GridGP: grid_points is empty")
        if int(capacity) < 1:
            raise ValueError(f"GridGP: capacity must be >= 1, got {capacity}")
        self._grid = grid.copy()
        self._grid.flags.writeable = False
        self._hyper = hyper
        self._cap = int(capacity)
        self._n = 0  # samples stored
        self._nf = 0  # samples folded into L, w, the cross-covariances, mean, var (or the weight space)
        self._X = np.empty((self._cap, 2))
        self._y = np.empty(self._cap)
        self._cross = make_cross(self._grid, self._cap)
        self._axes = (self._cross.lon, self._cross.lat) if isinstance(self._cross, TensorCross) else None
        # the factor's buffers: on a tensor grid only up to the weight space's threshold
        self._wmin = weightspace.WEIGHT_MIN_N if weight_min_n is None else weight_min_n
        self._lcap = self._cap if self._axes is None or self._cap <= self._wmin else max(1, int(self._wmin))
        if self._lcap != self._cap:
            self._cross = make_cross(self._grid, self._lcap)
        self._L = np.zeros((self._lcap, self._lcap))
        self._w = np.empty(self._lcap)
        self._ws = None  # the WeightSpace, once the GP holds its posterior there
        self._ws_refused = None  # the hyperparameters the weight space did not suit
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
        n = self._n
        X, y = np.empty((cap, 2)), np.empty(cap)
        X[:n], y[:n] = self._X[:n], self._y[:n]
        self._X, self._y, self._cap = X, y, cap
        if self._axes is None or (self._ws is None and cap <= self._wmin):
            self._grow_factor(cap)  # as the samples' (beyond the threshold: when the exact path needs it)

    def _grow_factor(self, need: int) -> None:
        """Room for ``need`` rows in L, w and the cross-covariance factors (the exact path)."""
        cap = self._lcap
        while cap < need:
            cap *= 2
        if cap == self._lcap:
            return
        nf = 0 if self._ws is not None else self._nf
        L, w = np.zeros((cap, cap)), np.empty(cap)
        if not self._stale:
            L[:nf, :nf], w[:nf] = self._L[:nf, :nf], self._w[:nf]
        self._cross.grow(cap, nf)
        self._L, self._w, self._lcap = L, w, cap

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
        Xn = as_points(X, "X")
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
        """Fold the pending rows _nf.._n into L, w, the cross-covariances, mean, var (or into the
        weight space, ``_fold_weight``)."""
        if self._n > self._nf and self._fold_weight():
            self._nf = self._n
            return
        self._grow_factor(self._n)
        nf, m = self._nf, self._n - self._nf
        if nf == 0 and m:
            self._fit_all()
        elif m == 1:
            self._add_one(self._X[nf:nf + 1], float(self._y[nf]))
        elif m > 1:
            self._add_block(self._X[nf:nf + m], self._y[nf:nf + m])
        self._nf = self._n

    def _fold_weight(self) -> bool:
        """Fold the pending rows into the weight space if this GP belongs there (n >= WEIGHT_MIN_N,
        a tensor grid, a kernel of rank <= MAX_RANK, every sample on the grid's span); False: the
        exact path does it (if the GP was in the weight space, it leaves it: _nf = 0, a full refit)."""
        nf, n = self._nf, self._n
        if self._ws is not None:
            if self._ws.add(self._X[nf:n], self._y[nf:n]):
                self._mean, self._var = self._ws.mean, self._ws.var
                return True
            self._leave_weight(off_span=True)
            return False
        if self._axes is None or n < self._wmin or self._ws_refused == self._hyper:
            return False
        feats = weightspace.usable(*self._axes, self._hyper)
        ws = None if feats is None else weightspace.WeightSpace(*self._axes, self._hyper, feats)
        if ws is None or not ws.add(self._X[:n], self._y[:n]):
            self._ws_refused = self._hyper  # (off the span: any hyperparameters, see _leave_weight)
            return False
        self._ws = ws
        self._mean, self._var = ws.mean, ws.var
        # the exact path's buffers are not needed any more (they come back if it is)
        self._L, self._w, self._lcap = np.zeros((1, 1)), np.empty(1), 1
        self._cross = make_cross(self._grid, 1)
        return True

    def _leave_weight(self, off_span: bool) -> None:
        """Back to the exact path: everything is refit there at the next fold."""
        self._ws = None
        self._nf = 0
        self._reset_posterior()
        if off_span:  # the sample stays: no hyperparameters can bring the GP back
            self._axes = None

    @property
    def weight_space(self) -> bool:
        """True while the posterior is held in weight space (agents/gp/weightspace.py)."""
        self._ensure()
        return self._ws is not None

    @property
    def state_bytes(self) -> int:
        """Bytes this GP holds: the samples, and L, w and the cross-covariance factors (exact
        path, as allocated) or the weight space's state."""
        b = self._X.nbytes + self._y.nbytes + self._mean.nbytes + self._var.nbytes
        if self._ws is not None:
            return b + self._ws.nbytes
        c = self._cross
        cross = sum(getattr(c, a).nbytes for a in ("_ex", "_ey", "_k", "_ax", "_ay", "_wz")
                    if getattr(c, a, None) is not None)
        return b + self._L.nbytes + self._w.nbytes + cross

    def _fit_all(self) -> None:
        """Posterior from scratch on all n samples (GPML Alg. 2.1 on the grid):
        L = chol(K + omega^2 I), w = L^{-1} y, mean = K(grid, X) L^{-T} w,
        var = sigma^2 - sum((L^{-1} K(X, grid))^2, axis 0)."""
        h, n = self._hyper, self._n
        X = self._X[:n]
        self._cross.set(0, X, h)
        S = cov(X, X, h)
        S[np.diag_indices(n)] += h.noise_std ** 2
        L = chol_jitter(S, JITTER * h.signal_std ** 2)
        w = solve_triangular(L, self._y[:n], lower=True, check_finite=False)
        alpha = solve_triangular(L, w, lower=True, trans="T", check_finite=False)
        self._L[:n, :n], self._w[:n] = L, w
        self._mean = self._cross.combine(alpha[:, None])[0]
        self._var = h.signal_std ** 2 - self._cross.quad(tri_inverse(L))

    def _add_one(self, x: np.ndarray, y: float) -> None:
        h, n = self._hyper, self._nf
        s2, tiny = h.signal_std ** 2, JITTER * h.signal_std ** 2
        L = self._L[:n, :n]
        k = cov(self._X[:n], x, h)[:, 0]
        l = solve_triangular(L, k, lower=True, check_finite=False)
        d2 = s2 + h.noise_std ** 2 - float(l @ l)
        d = math.sqrt(d2 if d2 > tiny else tiny)  # jitter, see JITTER
        self._cross.set(n, x, h)
        v = self._cross.whitened_row(n, L, l, d)  # a large GP on a tensor grid: low rank
        if v is None:
            coef = np.empty((n + 1, 1))  # d v = K(grid, X[:n+1]) [-c; 1]
            coef[:n, 0] = -solve_triangular(L, l, lower=True, trans="T", check_finite=False)
            coef[n, 0] = 1.0
            v = self._cross.combine(coef)[0]
            v /= d
        w = (y - float(l @ self._w[:n])) / d
        self._L[n, :n], self._L[n, n], self._w[n] = l, d, w
        self._mean += w * v
        self._var -= v * v

    def _add_block(self, Xn: np.ndarray, yn: np.ndarray) -> None:
        h, n, m = self._hyper, self._nf, Xn.shape[0]
        L11 = self._L[:n, :n]
        S = cov(Xn, Xn, h)
        S[np.diag_indices(m)] += h.noise_std ** 2
        L21 = solve_triangular(L11, cov(self._X[:n], Xn, h), lower=True, check_finite=False).T
        S -= L21 @ L21.T
        r = yn - L21 @ self._w[:n]
        self._cross.set(n, Xn, h)
        L22 = chol_jitter(S, JITTER * h.signal_std ** 2)
        V2 = self._cross.whitened_block(n, L11, L21, L22)  # a large GP on a tensor grid: low rank
        if V2 is None:
            coef = np.empty((n + m, m))  # V2 before L22^{-1}: K(grid, X[:n+m]) [-C; I]
            coef[:n] = -solve_triangular(L11, L21.T, lower=True, trans="T", check_finite=False)
            coef[n:] = np.eye(m)
            V2 = self._cross.combine_solved(coef, L22)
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
        """Rebuild L, w, the cross-covariances, mean and var from the stored data (what set_hyper
        defers); or the weight space, for a large GP."""
        self._ws = None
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
        a = L^{-1} K(X, P), mu = a^T w, var = sigma^2 - sum(a^2) (in weight space: z^T c and
        omega^2 z^T A^{-1} z, agents/gp/weightspace.py)."""
        P = as_points(pts, "pts")
        self._ensure()
        h, n = self._hyper, self._n
        if n == 0:
            return np.zeros(P.shape[0]), np.full(P.shape[0], h.signal_std)
        if self._ws is not None:
            mu, var = self._ws.predict(P)
            return mu, np.sqrt(np.maximum(var, 0.0))
        A = solve_triangular(self._L[:n, :n], cov(self._X[:n], P, h), lower=True, check_finite=False)
        mu = A.T @ self._w[:n]
        var = h.signal_std ** 2 - np.einsum("ij,ij->j", A, A)
        return mu, np.sqrt(np.maximum(var, 0.0))

    def log_marginal_likelihood(self) -> float:
        """log p(y | X) = -1/2 w.w - sum log diag L - n/2 log 2 pi  (GPML eq. 2.30, Alg. 2.1);
        in weight space through Woodbury and Sylvester's identity (agents/gp/weightspace.py)."""
        self._ensure()
        n = self._n
        if n == 0:
            return 0.0
        if self._ws is not None:
            return self._ws.log_marginal_likelihood()
        w = self._w[:n]
        return float(-0.5 * w @ w - np.sum(np.log(np.diag(self._L[:n, :n]))) - 0.5 * n * _LOG_2PI)

