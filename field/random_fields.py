"""Random field families, for results on fields nobody tuned for: `gp:SEED` and `bumps:SEED`.

Both live on the paper's box (lon -155.5..-129.5, lat 9..35), are normalised to [0, 1] over it
(f = (g - g_min) / (g_max - g_min), extrema found as for every `Field`: 520 x 520 grid plus a
local Nelder-Mead refinement), and are continuous functions of (lon, lat), because robots measure
off any grid. A seed fixes the field: all randomness comes from `numpy.random.default_rng(SEED)`
(PCG64 and its normal sampler give the same numbers on every platform).

Every field of a family has at least four hotspots. The paper's fleet metrics time the detection
of four maxima (section V), so a draw is accepted only if, on its check grid, its fourth most
prominent maximum (the global one counts as the first) has a prominence of at least
`MIN_PROMINENCE` = 0.1 of its range, twice the paper's sensor noise std (5% of the range). A
rejected draw is followed by the next draw of the *same* generator, so `gp:7` is the first
accepted draw of seed 7: a family is its generator conditioned on four prominent hotspots.
Prominence is the `Field.hotspots` definition (topographic prominence, key col by a level sweep).

Across machines (docs/fields.md, "Reproducible across machines"): a gp draw uses no BLAS or
LAPACK and no transcendental function of numpy's (GPField), so it is bit-identical under every
OpenBLAS kernel, numpy SIMD level and libm code path tested; the bumps go through numpy's exp,
whose last bit differs between its AVX-512 and AVX2 code paths, so they agree to ~1e-15 of the
range across processors (tests/test_random_fields.py pins both, tools/blas_kernels.py varies
the kernels).
"""
from __future__ import annotations

import functools
import itertools
import math

import numpy as np
from scipy import ndimage
from scipy.interpolate import RectBivariateSpline

from field.base import Field
from field.box import PAPER_BOX, Box
from field.errors import FieldSpecError
from field.grid import Grid

#: the paper's fitted SE lengthscale on its synthetic field is 5.04 deg (section V)
DEFAULT_LENGTHSCALE = 5.0
#: allowed lengthscales (deg). Below 1 the 130 x 130 RMSE grid (0.2 deg) under-resolves the field;
#: above 8 fewer than 1 draw in 25 has four hotspots of prominence >= 0.1 on this box.
LENGTHSCALE_RANGE = (1.0, 8.0)
#: default and allowed numbers of bumps
DEFAULT_K = 4
K_RANGE = (4, 12)
#: the fourth hotspot's prominence must be at least this fraction of the field's range
MIN_PROMINENCE = 0.1
#: give up (FieldSpecError) after this many rejected draws of one seed
MAX_DRAWS = 1000


class _NormalisedField(Field):
    """A raw field g (`_raw`) rescaled to f = (g - g_min) / (g_max - g_min) over the box."""

    def _raw(self, pts: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def _normalise(self) -> None:
        """Find g's extrema (Field._extremum with the identity scale), then fix the scale; the
        fine image of g is rescaled rather than recomputed (as field/synthetic.py does)."""
        self._scale = (0.0, 1.0)
        x_max, g_max = self._extremum(+1.0)
        x_min, g_min = self._extremum(-1.0)
        if not g_max > g_min:
            raise FieldSpecError(f"{self.name}: the field is constant over the box")
        self._scale = (g_min, g_max - g_min)
        grid, img = self._fine_cache
        self._fine_cache = (grid, (img - g_min) / (g_max - g_min))
        self._max_cache = (x_max, 1.0)
        self._min_cache = (x_min, 0.0)
        self._truths.clear()

    def _values(self, pts: np.ndarray) -> np.ndarray:
        lo, span = self._scale
        return (self._raw(pts) - lo) / span

    def _fourth_prominence(self, img: np.ndarray) -> float:
        """Prominence of the 4th most prominent maximum of `img` (global first), over its range."""
        spread = float(img.max() - img.min())
        if spread <= 0:
            return 0.0
        # cheap pre-test: fewer than four local maxima (3 x 3, counted with plateaus) cannot pass
        if np.count_nonzero(img >= ndimage.maximum_filter(img, size=3, mode="nearest")) < 4:
            return 0.0
        _, prom = self._prominences(img, 4, exact=True)  # compared with a threshold: exact
        rest = np.sort(prom[1:])[::-1]
        return float(rest[2]) / spread if rest.size >= 3 else 0.0


#: the embedding's period exceeds the box by this many lengthscales on each axis, so that the
#: periodic kernel's wrapped-around terms are below exp(-WRAP^2 / 2) = 2.6e-18 of k(0)
WRAP = 9.0


def _exp_neg(a: float) -> float:
    """exp(-a) for 0 <= a <= 1 by its Taylor series (Horner, 30 terms; truncation < 1e-32): only
    IEEE additions and multiplications in a fixed order, so the same bits on every machine (libm's
    and numpy's exp differ in the last bit between their FMA, AVX2 and AVX-512 code paths)."""
    if not 0.0 <= a <= 1.0:
        raise ValueError(f"_exp_neg needs 0 <= a <= 1, got {a!r}")
    s = 1.0
    for k in range(30, 0, -1):
        s = 1.0 - a * s / k
    return s


def _smooth_len(m: int) -> int:
    """The smallest 2^a 3^b 5^c >= m: a length pocketfft transforms by radix passes alone."""
    best, p5 = 2 * m, 1
    while p5 < best:
        p35 = p5
        while p35 < best:
            q = p35
            while q < m:
                q *= 2
            best = min(best, q)
            p35 *= 3
        p5 *= 5
    return best


@functools.lru_cache(maxsize=16)
def _axis_spectrum(n: int, h: float, lengthscale: float) -> np.ndarray:
    r"""s_j = sqrt(lambda_j / M), j = 0..M-1, for one axis of the circulant embedding (GPField).

    The n nodes x_i = i h sit on a circle of M >= n - 1 + WRAP l / h points (M 5-smooth), period
    P = M h. On it, the periodised kernel k_P(d) = sum_q k(d + q P) is a circulant covariance
    whose eigenvalues are, by Poisson summation, the SE kernel's spectral density
    S(w) = sqrt(2 pi) l exp(-w^2 l^2 / 2) at w = 2 pi j / P, aliased:

        lambda_j = (1/h) sum_q S(2 pi (j + q M) / P) = (sqrt(2 pi) l / h) exp(-a jj^2),
        a = 2 (pi l / P)^2,   jj = min(j, M - j),

    the aliases q != 0 being below exp(-(pi l / h)^2 / 2) < 1e-130 (l / h >= 8). Between two
    nodes (|d| <= (n - 1) h), k_P(d) - k(d) < 2 exp(-WRAP^2 / 2) = 5e-18: the draw's covariance
    is the SE kernel's to rounding. exp(-a jj^2) by the recurrence e_{j+1} = e_j r_j,
    r_{j+1} = r_j exp(-2 a), from `_exp_neg`; values below 1e-250 are set to 0 (no subnormals,
    whose handling depends on processor flags). Read-only, cached."""
    m = _smooth_len(n - 1 + int(math.ceil(WRAP * lengthscale / h)))
    a = 2.0 * (math.pi * lengthscale / (m * h)) ** 2
    e = np.zeros(m // 2 + 1)
    ej, rj, r2 = 1.0, _exp_neg(a), _exp_neg(2.0 * a)
    for j in range(m // 2 + 1):
        if ej < 1e-250:
            break
        e[j] = ej
        ej, rj = ej * rj, rj * r2
    half = np.sqrt(e * (math.sqrt(2.0 * math.pi) * lengthscale / h / m))
    s = np.concatenate([half, half[1:(m + 1) // 2][::-1]])  # s_j = s_{M-j}
    s.flags.writeable = False
    return s


def gp_node_draws(seed: int, lengthscale: float = DEFAULT_LENGTHSCALE, box: Box = PAPER_BOX):
    """(node grid, acceptance-check stride, endless iterator of the seed's draws at the nodes):
    the unconditioned draws of `gp:SEED` in order (GPField keeps the first with four hotspots;
    tools/prominence_margins.py reads every one). Spacing h = min(0.25, l / 8) deg edge to edge;
    the acceptance check runs on every `step`-th node, spacing ~l/10 (the field hardly changes
    within it; checking on all nodes would cost 4 to 9 times more per draw)."""
    h = min(0.25, lengthscale / 8.0)
    nw = int(math.ceil(box.width / h - 1e-9)) + 1
    nh = int(math.ceil(box.height / h - 1e-9)) + 1
    grid = Grid(np.linspace(box.lon_min, box.lon_max, nw), np.linspace(box.lat_min, box.lat_max, nh))
    s_lon = _axis_spectrum(nw, box.width / (nw - 1), lengthscale)
    s_lat = _axis_spectrum(nh, box.height / (nh - 1), lengthscale)
    step = max(1, int(lengthscale / 10.0 / h + 1e-9))

    def draws():
        root = s_lat[:, None] * s_lon[None, :]  # sqrt(Lambda / (M_lat M_lon))
        rng = np.random.default_rng(seed)
        while True:
            z = rng.standard_normal((2,) + root.shape)
            yield np.fft.fft2(root * (z[0] + 1j * z[1]))[:nh, :nw].real.copy()

    return grid, step, draws()


class GPField(_NormalisedField):
    r"""A draw from a zero-mean GP with the SE kernel k(x, x') = exp(-|x - x'|^2 / (2 l^2)) on the
    box (BRIEF; the paper's field model, section III), normalised to [0, 1].

    Drawn on a tensor grid lon (W,) x lat (H,), spacing h = min(0.25, l / 8) deg edge to edge,
    by circulant embedding (Dietrich & Newsam 1997; Wood & Chan 1994): the grid is the corner of
    an M_lat x M_lon torus on which the periodised SE kernel is a block-circulant covariance
    C = F^* diag(Lambda) F / (M_lat M_lon), F the 2-D DFT, with the analytic eigenvalues
    Lambda = lambda_lat (x) lambda_lon (`_axis_spectrum`: the kernel's spectral density, all
    positive). With z1, z2 ~ N(0, I) independent,

        G = Re F (sqrt(Lambda / (M_lat M_lon)) * (z1 + i z2))   (then its H x W corner)

    has covariance exactly C (Re y of a circular complex Gaussian y with E[y y^*] = 2 C), i.e.
    the SE kernel's to 1e-13 between any two nodes. Work: one FFT of M_lat x M_lon (288 x 288
    at l = 5), O(M^2 log M).

    Why this construction: its only floating-point operations are PCG64's normals (numpy's
    ziggurat; its rare wedge and tail steps call libm's exp and log1p), IEEE multiplications and
    additions in a fixed order, and numpy's pocketfft (compiled once, no run-time dispatch by
    processor, no BLAS). A factorisation of the SE Gram matrix (eigh or
    Cholesky, through LAPACK/BLAS) is not reproducible across BLAS kernels: the Gram matrix is
    numerically singular (eigenvalues down to 1e-17), its small eigenvectors are not unique and
    the square root is not Lipschitz near 0, so draws differed by ~1e-8 (~sqrt(eps)) between
    OpenBLAS kernels. The draw here is bit-identical under every kernel, numpy SIMD level and
    libm code path tested (docs/fields.md, "Reproducible across machines").
    Between grid nodes g is the bicubic interpolating spline through G
    (scipy.interpolate.RectBivariateSpline, s = 0: C^2, exact at the nodes). Its error falls as
    h^4: a spline through every other node (2h) misses the left-out nodes by < 1e-3 of the range
    at l = 1 and < 1e-4 at l = 5 (tests/test_random_fields.py), so at h the error is ~16 times
    smaller. Points outside the box are answered at the nearest box point.
    `draws` says how many draws of the seed's generator were made until one had four hotspots.
    """

    def __init__(self, seed: int, lengthscale: float = DEFAULT_LENGTHSCALE, box: Box = PAPER_BOX):
        seed, lengthscale = int(seed), float(lengthscale)
        super().__init__(f"gp:{seed},lengthscale={lengthscale:g}", box)
        self.seed, self.lengthscale = seed, lengthscale
        self.node_grid, step, draws = gp_node_draws(seed, lengthscale, box)
        for draw, G in enumerate(itertools.islice(draws, MAX_DRAWS), start=1):
            if self._fourth_prominence(G[::step, ::step]) >= MIN_PROMINENCE:
                break
        else:
            raise FieldSpecError(f"{self.name}: none of {MAX_DRAWS} draws has four maxima of "
                                 f"prominence >= {MIN_PROMINENCE:g} of the range")
        self.draws = draw
        G.flags.writeable = False
        self.nodes = G  # g at node_grid (row i = lat[i]); before normalisation
        self._spline = RectBivariateSpline(self.node_grid.lat, self.node_grid.lon, G, kx=3, ky=3,
                                           s=0)
        self._normalise()

    def _fine(self) -> tuple[Grid, np.ndarray]:
        """Field._fine through the spline's tensor-grid evaluation (bispev): bitwise the values
        that `values` gives at the grid's points, ~20x faster than point by point."""
        if self._fine_cache is None:
            g = Grid.regular(self.box, self.FINE_N)
            lo, span = self._scale
            self._fine_cache = (g, (self._spline(g.lat, g.lon, grid=True) - lo) / span)
        return self._fine_cache

    def _raw(self, pts: np.ndarray) -> np.ndarray:
        p = self.box.clip(pts)
        # ev evaluates point by point (FITPACK bispeu): a value is the same alone or in a batch
        return self._spline.ev(p[:, 1], p[:, 0])


class BumpsField(_NormalisedField):
    r"""K >= 4 isotropic Gaussian bumps with random centres, heights and widths, normalised to
    [0, 1]: the synthetic field's form (field/synthetic.py) with its parameters drawn,

        g(x) = sum_b a_b exp(-|x - c_b|^2 / (2 s_b^2)),
        a_b ~ U(0.4, 1),   s_b ~ U(0.6, 1) s_K,   s_K = 3.65 sqrt(4 / K) deg,
        c_b uniform in the box shrunk by 1 deg, at least 2.5 s_K from every earlier centre.

    s_K is the synthetic field's width for K = 4 (lengthscale ~5 once fitted) and shrinks with K
    so that K bumps fit the box at the same density. Two equal Gaussians 2.5 widths apart are
    two maxima (one merges at <= 2 widths); the acceptance check (module docstring) covers the
    rest, e.g. a low bump on a high one's flank. Centres: each is the first of a batch of 256
    uniform candidates that keeps the distance; a batch with none restarts the whole draw.
    """

    #: candidate centres drawn at once per bump
    _BATCH = 256
    #: side of the grid the acceptance check runs on (0.2 deg on the paper's box)
    _CHECK_N = 131

    def __init__(self, seed: int, k: int = DEFAULT_K, box: Box = PAPER_BOX):
        seed, k = int(seed), int(k)
        super().__init__(f"bumps:{seed},k={k}", box)
        self.seed, self.k = seed, k
        s_k = 3.65 * math.sqrt(4.0 / k)
        lo = np.array([box.lon_min, box.lat_min]) + 1.0
        hi = np.array([box.lon_max, box.lat_max]) - 1.0
        check = Grid.regular(box, self._CHECK_N)
        rng = np.random.default_rng(seed)
        for draw in range(1, MAX_DRAWS + 1):
            heights = rng.uniform(0.4, 1.0, k)
            widths = s_k * rng.uniform(0.6, 1.0, k)
            centres = np.empty((k, 2))
            n = 0
            while n < k:
                cand = rng.uniform(lo, hi, size=(self._BATCH, 2))
                d2 = ((cand[:, None, :] - centres[None, :n, :]) ** 2).sum(axis=2)
                ok = np.flatnonzero((d2 >= (2.5 * s_k) ** 2).all(axis=1))
                if ok.size == 0:
                    break
                centres[n] = cand[ok[0]]
                n += 1
            if n < k:
                continue
            self.centres, self.heights, self.widths = centres, heights, widths
            if self._fourth_prominence(check.image(self._raw(check.points))) >= MIN_PROMINENCE:
                break
        else:
            raise FieldSpecError(f"{self.name}: none of {MAX_DRAWS} draws has four maxima of "
                                 f"prominence >= {MIN_PROMINENCE:g} of the range")
        self.draws = draw
        for a in (self.centres, self.heights, self.widths):
            a.flags.writeable = False
        self._normalise()

    def _raw(self, pts: np.ndarray) -> np.ndarray:
        # elementwise over points, one bump at a time (as field/synthetic.py): a point's value is
        # bitwise the same alone or in a batch
        g = np.zeros(pts.shape[0])
        for (cx, cy), a, s in zip(self.centres, self.heights, self.widths):
            dx = pts[:, 0] - cx
            dy = pts[:, 1] - cy
            g += a * np.exp((dx * dx + dy * dy) * (-0.5 / (s * s)))
        return g
