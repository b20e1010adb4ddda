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

Cross-machine note: the bumps are elementwise formulas, so their values agree to rounding of exp.
The GP draw also passes through LAPACK (eigh) and BLAS (matmul), whose last bits can differ
between BLAS builds; on one software stack the field is bit-identical run after run, across
machines it agrees to rounding (tests/test_random_fields.py pins reference values to 1e-9).
"""
from __future__ import annotations

import functools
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


@functools.lru_cache(maxsize=16)
def _axis_factor(lo: float, hi: float, n: int, lengthscale: float) -> np.ndarray:
    """A = Q diag(sqrt(max(lambda, 0))) with A A^T = K, K_ij = exp(-(x_i - x_j)^2 / (2 l^2)) on
    x = linspace(lo, hi, n). The eigendecomposition, not Cholesky: on a grid much finer than l the
    SE Gram matrix is numerically singular (eigenvalues down to 1e-17), and Cholesky would need a
    jitter that adds white noise, i.e. spurious little maxima, to the draw. Read-only, cached."""
    x = np.linspace(lo, hi, n)
    d = (x[:, None] - x[None, :]) / lengthscale
    lam, Q = np.linalg.eigh(np.exp(-0.5 * d * d))
    A = Q * np.sqrt(np.clip(lam, 0.0, None))
    A.flags.writeable = False
    return A


class GPField(_NormalisedField):
    r"""A draw from a zero-mean GP with the SE kernel k(x, x') = exp(-|x - x'|^2 / (2 l^2)) on the
    box (BRIEF; the paper's field model, section III), normalised to [0, 1].

    Drawn on a tensor grid lon (W,) x lat (H,), spacing h = min(0.25, l / 8) deg edge to edge,
    through the kernel's per-axis Kronecker factors: on a tensor grid K = K_lat (x) K_lon, so with
    A_lat A_lat^T = K_lat and A_lon A_lon^T = K_lon (`_axis_factor`),

        g = (A_lat (x) A_lon) z,   z ~ N(0, I_{HW}),   i.e. G = A_lat Z A_lon^T   (H x W),

    has covariance K exactly, for O(H^3 + W^3) work instead of O((HW)^3) (Saatci 2012, ch. 5).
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
        h = min(0.25, lengthscale / 8.0)
        nw = int(math.ceil(box.width / h - 1e-9)) + 1
        nh = int(math.ceil(box.height / h - 1e-9)) + 1
        self.node_grid = Grid(np.linspace(box.lon_min, box.lon_max, nw),
                              np.linspace(box.lat_min, box.lat_max, nh))
        A_lon = _axis_factor(box.lon_min, box.lon_max, nw, lengthscale)
        A_lat = _axis_factor(box.lat_min, box.lat_max, nh, lengthscale)
        # the acceptance check runs on every `step`-th node, spacing ~l/10 (the field hardly
        # changes within it; checking on all nodes would cost 4 to 9 times more per draw)
        step = max(1, int(lengthscale / 10.0 / h + 1e-9))
        rng = np.random.default_rng(seed)
        for draw in range(1, MAX_DRAWS + 1):
            G = A_lat @ rng.standard_normal((nh, nw)) @ A_lon.T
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
