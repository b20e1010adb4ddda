"""Kernel hyperparameters (SE or product Matern), their maximum-likelihood fit and AdaptGP's schedule.

``Hyper`` holds (sigma, (l_lon, l_lat), omega); ``fit_hyper`` maximises the log marginal likelihood
(GPML eq. 2.30, Alg. 2.1; gradient GPML eq. 5.9) with L-BFGS-B; ``adapt_hyper`` is AdaptGP's
schedule (paper Algorithm 1, line 7). Which one a robot uses per step is agents/robot.py's.

Pure numpy/scipy: no I/O, no clocks, deterministic.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import lapack

from agents.gp.kernel import KERNELS, axis_dlogl_sq, axis_factor_sq, se_from_sq_diff, sq_diff
from agents.gp.linalg import JITTER, chol_jitter
from field.validation import as_points

__all__ = ["Hyper", "HyperBounds", "log_marginal_likelihood", "fit_hyper", "adapt_hyper", "minimize_scaled"]

_LOG_2PI = math.log(2.0 * math.pi)
#: fit_hyper's default L-BFGS-B tolerances (see fit_hyper).
FIT_FTOL, FIT_GTOL = 1e-6, 1e-3
#: fit_hyper fits at most this many samples: beyond it, an even subsample of them (``fit_subset``).
#: Each evaluation of the marginal likelihood factors an n x n matrix (O(n^3), ~7 of them held:
#: 3.9 GB at n = 8,320); 2,048 samples pin down three hyperparameters (sigma and the two
#: lengthscales; the noise is known) to well within the run-to-run spread of the fits, in ~0.2 s
#: per evaluation. Every mission of the tables fits at most 520 samples: unchanged.
FIT_MAX_N = 2048

@dataclass(frozen=True)
class Hyper:
    """Kernel hyperparameters: signal std sigma, per-axis lengthscales (l_lon, l_lat), noise std
    omega, and the kernel ("se", the paper's; "matern32", "matern52": product Matern,
    agents/gp/kernel.py)."""

    signal_std: float
    lengthscales: tuple[float, float]
    noise_std: float
    kernel: str = "se"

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
        if self.kernel not in KERNELS:
            raise ValueError(f"Hyper: kernel must be one of {KERNELS}, got {self.kernel!r}")

    def to_dict(self) -> dict:
        d = {"signal_std": self.signal_std, "lengthscales": list(self.lengthscales), "noise_std": self.noise_std}
        if self.kernel != "se":  # SE records stay what they always were
            d["kernel"] = self.kernel
        return d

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
        return cls(d["signal_std"], tuple(ls), d["noise_std"], d.get("kernel", "se"))

    def replace(self, **kw) -> "Hyper":
        d = {"signal_std": self.signal_std, "lengthscales": self.lengthscales, "noise_std": self.noise_std,
             "kernel": self.kernel}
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



# ---------------------------------------------------------------------------------------- LML fit
class _LML:
    """Negative log marginal likelihood and its gradient in theta = log(sigma, l0, l1[, omega]).

    GPML eq. 2.30: log p = -1/2 y^T a - sum log diag L - n/2 log 2 pi, a = K^{-1} y;
    GPML eq. 5.9:  d log p / d theta_j = 1/2 tr((a a^T - K^{-1}) dK/dtheta_j), with
    dK/dlog sigma = 2 Kf, dK/dlog l_d = Kf * (x_d - x'_d)^2 / l_d^2, dK/dlog omega = 2 omega^2 I.
    The pairwise squared differences are computed once per fit."""

    def __init__(self, X: np.ndarray, y: np.ndarray, noise_std: float | None, kernel: str = "se"):
        self.kernel = kernel
        self.y = y
        self.n = y.shape[0]
        self.D0 = sq_diff(X[:, 0], X[:, 0])
        self.D1 = sq_diff(X[:, 1], X[:, 1])
        self.fixed_noise = noise_std

    def unpack(self, theta: np.ndarray) -> tuple[float, float, float, float]:
        s, l0, l1 = np.exp(theta[:3])
        w = self.fixed_noise if self.fixed_noise is not None else float(np.exp(theta[3]))
        return float(s), float(l0), float(l1), float(w)

    def __call__(self, theta: np.ndarray) -> tuple[float, np.ndarray]:
        s, l0, l1, w = self.unpack(theta)
        n = self.n
        if self.kernel == "se":
            Kf = se_from_sq_diff(self.D0, self.D1, l0, l1)
        else:  # product Matern: the two axes' factors, and their log-lengthscale derivatives below
            F0, F1 = axis_factor_sq(self.D0, l0, self.kernel), axis_factor_sq(self.D1, l1, self.kernel)
            Kf = F0 * F1
        Kf *= s * s
        K = Kf.copy()
        K[np.diag_indices(n)] += w * w
        L = chol_jitter(K, JITTER * s * s)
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
        if self.kernel == "se":
            KD0 = Kf * self.D0
            KD1 = Kf * self.D1
            c0, c1 = 1.0 / l0 ** 2, 1.0 / l1 ** 2
        else:  # dK/dlog l_d = sigma^2 (d F_d / dlog l_d) F_other
            KD0 = axis_dlogl_sq(self.D0, l0, self.kernel) * F1 * (s * s)
            KD1 = axis_dlogl_sq(self.D1, l1, self.kernel) * F0 * (s * s)
            c0 = c1 = 1.0
        g = [float(a @ Kf @ a) - float(np.vdot(Kinv, Kf)),
             0.5 * (float(a @ KD0 @ a) - float(np.vdot(Kinv, KD0))) * c0,
             0.5 * (float(a @ KD1 @ a) - float(np.vdot(Kinv, KD1))) * c1]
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
    ftol, gtol: L-BFGS-B's options (scipy's defaults). Returns (theta, unscaled value,
    converged, L-BFGS-B's message)."""
    v0, g0 = f(th0)
    c = max(1.0, float(np.linalg.norm(g0)))
    memo = {th0.tobytes(): (v0, g0)}

    def scaled(th):
        v, g = memo.pop(th.tobytes(), None) or f(th)
        return v / c, g / c

    from scipy.optimize import minimize  # local: 0.4-0.67 s of CPU a robot process never needs (it never fits)

    res = minimize(scaled, th0, jac=True, method="L-BFGS-B", bounds=logb,
                   options={"ftol": ftol, "gtol": gtol})
    return res.x, float(res.fun) * c, bool(res.success), str(res.message)


def _check_data(X, y) -> tuple[np.ndarray, np.ndarray]:
    X = as_points(X, "X")
    y = np.atleast_1d(np.asarray(y, dtype=np.float64))
    if y.shape != (X.shape[0],):
        raise ValueError(f"y must have shape ({X.shape[0]},), got {y.shape}")
    if not np.all(np.isfinite(y)):
        raise ValueError("y contains non-finite values")
    return X, y


def fit_subset(n: int, max_n: int = FIT_MAX_N) -> np.ndarray | None:
    """Indices of the samples a fit of n samples uses: None (all of them) up to max_n, else
    floor(i n / max_n) for i < max_n, an even stride through the rows in their given order (the
    final fit's rows are sorted by robot and sequence, so every robot's path is thinned alike)."""
    if n <= max_n:
        return None
    return (np.arange(max_n, dtype=np.int64) * n) // max_n


def log_marginal_likelihood(X, y, hyper: Hyper, eval_gradient: bool = False):
    """log p(y | X, hyper) (GPML eq. 2.30); with eval_gradient also its gradient with respect to
    (log signal_std, log l0, log l1, log noise_std) (GPML eq. 5.9)."""
    X, y = _check_data(X, y)
    if X.shape[0] == 0:
        return (0.0, np.zeros(4)) if eval_gradient else 0.0
    f = _LML(X, y, None, hyper.kernel)
    neg, g = f(np.log([hyper.signal_std, *hyper.lengthscales, hyper.noise_std]))
    return (-neg, -g) if eval_gradient else -neg


def fit_hyper(X, y, init: Hyper, noise_std: float | None = None, bounds: HyperBounds | None = None,
              restarts: int = 0, rng: np.random.Generator | None = None,
              diagonal: float | None = None, return_lml: bool = False,
              ftol: float = FIT_FTOL, gtol: float = FIT_GTOL, return_status: bool = False,
              max_n: int = FIT_MAX_N):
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
    (BLAS threads: agents/__init__.py asks for one per process; on a loaded 2-core machine
    OpenBLAS's spinning threads made a warm-started fit at n = 350 8x slower.)
    More than max_n (FIT_MAX_N) samples: the fit uses the even subsample ``fit_subset`` (a documented
    choice: the O(n^3) likelihood on 2,048 samples instead of, say, 8,320; the bounds' default
    diagonal still comes from every sample), and the LML returned is the subsample's.
    Returns the fitted Hyper (and its LML if return_lml; and, if return_status, whether the
    winning start's L-BFGS-B run converged and its message). With no data, returns ``init``.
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
        return _fit_result(h0, 0.0, (True, "no data"), return_lml, return_status)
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
    sub = fit_subset(X.shape[0], max_n)
    if sub is not None:
        X, y = X[sub], y[sub]
    starts = [np.clip(np.log(x0), logb[:, 0], logb[:, 1])]
    if restarts:
        rng = np.random.default_rng(0) if rng is None else rng
        starts += [rng.uniform(logb[:, 0], logb[:, 1]) for _ in range(int(restarts))]
    f = _LML(X, y, noise_std, init.kernel)
    best = None
    for th0 in starts:
        th, val, ok, msg = minimize_scaled(f, th0, logb, ftol=ftol, gtol=gtol)
        if np.isfinite(val) and (best is None or val < best[0]):
            best = (val, th, (ok, msg))
    if best is None:
        raise np.linalg.LinAlgError("fit_hyper: the marginal likelihood was not finite at any start")
    s, l0, l1, w = f.unpack(best[1])
    return _fit_result(Hyper(s, (l0, l1), w, init.kernel), -best[0], best[2], return_lml, return_status)


def _fit_result(h: Hyper, lml: float, status: tuple[bool, str], return_lml: bool, return_status: bool):
    out = (h,) + ((lml,) if return_lml else ()) + ((status,) if return_status else ())
    return out if len(out) > 1 else h


# ---------------------------------------------------------------------------------------- schedules
def adapt_hyper(t: int, l0, noise_std: float, sigma0: float = 1.0, kernel: str = "se") -> Hyper:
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
    return Hyper(float(sigma0) * lt, (l0s[0] / lt, l0s[1] / lt), noise_std, kernel)
