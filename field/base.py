"""The `Field` base class: a scalar field f over a lon/lat box and what the paper measures about it.

A subclass implements `_values(pts)` (vectorised over an (N, 2) array); everything else is derived
here and cached on the instance:

- `grid(n)`, `truth(n)`: the prediction grid D (n x n over the box, 130 x 130 in the paper, so
  |D| = 16900) and f on it, used by the RMSE metric and the GP-UCB beta_t.
- `f_max`, `argmax` (x*), `f_min`, `range`: from a fine evaluation (FINE_N x FINE_N grid, 520 x 520
  by default, i.e. 0.05 deg on the paper's box), the best cell then refined by a bounded local
  Nelder-Mead search (scipy.optimize.minimize) within one fine cell of it. Nelder-Mead, not a
  gradient method, because interpolated fields are only piecewise smooth. `range = f_max - f_min`
  normalises the paper's regret and RMSE metrics (section V).
- `hotspots(k)`: the k most prominent local maxima (topographic prominence, see `_prominences`),
  the global maximum first, each position refined like x*.
- `digest()`: a short sha256 of the name and f on the 130 x 130 grid, so processes can check that
  they see the same field.
"""
from __future__ import annotations

import hashlib
from abc import ABC, abstractmethod

import numpy as np

from field import cache
from field.box import Box
from field.validation import as_points
from field.grid import Grid

_EIGHT = np.ones((3, 3), dtype=bool)  # 8-connectivity, matching the 3x3 local-maximum test


class Field(ABC):
    """A scalar field on `box`; subclasses implement `_values`.

    Attributes: `name` (str, identifies the field in digests and plots), `box` (Box).
    """

    #: side of the fine evaluation grid used for f_max, f_min, argmax and hotspots
    FINE_N = 520
    #: number of evenly spaced levels of the prominence sweep before bisection refines it
    PROMINENCE_LEVELS = 32

    def __init__(self, name: str, box: Box):
        if not isinstance(box, Box):
            raise ValueError(f"box must be a field.box.Box, got {type(box).__name__}")
        self.name = str(name)
        self.box = box
        self._grids: dict[int, Grid] = {}
        self._truths: dict[int, np.ndarray] = {}
        self._hotspots: dict[int, np.ndarray] = {}
        self._fine_cache = None
        self._max_cache = None
        self._min_cache = None
        self._stats_done = False

    # ----- what a subclass provides ---------------------------------------------------------
    @abstractmethod
    def _values(self, pts: np.ndarray) -> np.ndarray:
        """f at float64 points (N, 2) -> float64 (N,). Called with validated input only."""

    # ----- values --------------------------------------------------------------------------
    def values(self, pts) -> np.ndarray:
        """f at each point: pts (N, 2) as (lon, lat) (or one (2,) point) -> float64 (N,)."""
        p = as_points(pts, "field points")
        if p.shape[0] == 0:
            return np.empty(0)
        return np.asarray(self._values(p), dtype=np.float64).reshape(p.shape[0])

    def grid(self, n: int = 130) -> Grid:
        """The n x n prediction grid over the box (cached per n)."""
        n = int(n)
        if n not in self._grids:
            self._grids[n] = Grid.regular(self.box, n)
        return self._grids[n]

    def truth(self, n: int = 130) -> np.ndarray:
        """f on `grid(n).points`, float64 (n*n,), read-only (cached per n)."""
        n = int(n)
        if n not in self._truths:
            v = self.values(self.grid(n).points)
            v.flags.writeable = False
            self._truths[n] = v
        return self._truths[n]

    # ----- extrema -------------------------------------------------------------------------
    def _fine(self) -> tuple[Grid, np.ndarray]:
        """(fine grid, f on it as an (H, W) image)."""
        if self._fine_cache is None:
            g = Grid.regular(self.box, self.FINE_N)
            self._fine_cache = (g, g.image(self.values(g.points)))
        return self._fine_cache

    def _refine(self, x0: np.ndarray, sign: float) -> tuple[np.ndarray, float]:
        """Maximise sign * f near x0: bounded Nelder-Mead within one fine cell of x0 and the box.

        Returns (x, f(x)); falls back to x0 if the search did not improve on it.
        """
        h = np.array([self.box.width, self.box.height]) / (self.FINE_N - 1)
        lo = np.maximum(x0 - h, [self.box.lon_min, self.box.lat_min])
        hi = np.minimum(x0 + h, [self.box.lon_max, self.box.lat_max])
        f0 = float(self._values(x0[None, :])[0])

        def neg(x):
            return -sign * float(self._values(np.clip(x, lo, hi)[None, :])[0])

        step = np.where(x0 + h / 2 <= hi, h / 2, -h / 2)  # start the simplex inside the bounds
        simplex = np.array([x0, x0 + [step[0], 0.0], x0 + [0.0, step[1]]])
        from scipy import optimize  # local: 0.6 s of CPU; robot processes never refine a maximum

        res = optimize.minimize(neg, x0, method="Nelder-Mead", bounds=list(zip(lo, hi)),
                                options={"initial_simplex": simplex, "xatol": 1e-9,
                                         "fatol": 1e-15, "maxiter": 400})
        x = np.clip(res.x, lo, hi)
        fx = float(self._values(x[None, :])[0])
        if sign * fx >= sign * f0:
            return x, fx
        return x0.copy(), f0

    def _extremum(self, sign: float) -> tuple[np.ndarray, float]:
        g, img = self._fine()
        i = int(np.argmax(sign * img.ravel()))
        return self._refine(g.points[i].copy(), sign)

    def _stats(self) -> None:
        """Fill the extrema and the 4 hotspots, from the on-disk cache when it has them (keyed
        by digest, so any change to the field misses it; see field/cache.py)."""
        if self._stats_done:
            return
        self._stats_done = True
        name = f"field-{self.digest()}-{self.FINE_N}.json"
        d = cache.read(name)
        try:
            mx = (np.array(d["argmax"], dtype=float), float(d["f_max"]))
            mn = (np.array(d["argmin"], dtype=float), float(d["f_min"]))
            hs = np.array(d["hotspots4"], dtype=float).reshape(-1, 2)
        except (TypeError, KeyError, ValueError):
            mx = self._max_cache or self._extremum(+1.0)
            mn = self._min_cache or self._extremum(-1.0)
            hs = None
        self._max_cache = self._max_cache or mx
        self._min_cache = self._min_cache or mn
        if hs is None:
            hs = self.hotspots(4)
            cache.write(name, {"argmax": self._max_cache[0].tolist(), "f_max": self._max_cache[1],
                               "argmin": self._min_cache[0].tolist(), "f_min": self._min_cache[1],
                               "hotspots4": hs.tolist()})
        hs.flags.writeable = False
        self._hotspots[4] = hs

    @property
    def argmax(self) -> np.ndarray:
        """x*, the location of the global maximum (float[2], (lon, lat))."""
        self._stats()
        return self._max_cache[0].copy()

    @property
    def f_max(self) -> float:
        """f(x*), the global maximum over the box."""
        self._stats()
        return self._max_cache[1]

    @property
    def argmin(self) -> np.ndarray:
        self._stats()
        return self._min_cache[0].copy()

    @property
    def f_min(self) -> float:
        """The global minimum over the box."""
        self._stats()
        return self._min_cache[1]

    @property
    def range(self) -> float:
        """f_max - f_min: the paper's normaliser for regret and RMSE."""
        return self.f_max - self.f_min

    # ----- hotspots ------------------------------------------------------------------------
    def hotspots(self, k: int = 4) -> np.ndarray:
        """The k most prominent local maxima, float[k, 2] (lon, lat), the global maximum first.

        Candidates are the local maxima of the fine grid (cells equal to the maximum of their 3x3
        neighbourhood, one per flat plateau). The prominence of a peak p of height h_p is
        h_p - c_p, where the key col c_p is the highest level v such that the connected component
        (8-connected) of {f >= v} holding p also holds a higher peak; the global maximum's
        prominence is f_max - f_min. Ties in height are broken by grid order. The others follow the
        global maximum in decreasing prominence; peaks of zero prominence (shoulders) are not
        hotspots, so a field with fewer than k peaks returns fewer rows. Positions are refined like
        x*. Cached per k.
        """
        k = int(k)
        if k < 1:
            raise ValueError(f"k must be >= 1, got {k}")
        if k == 4:
            self._stats()  # the cached set, when there is one
        if k not in self._hotspots:
            g, img = self._fine()
            cand, prom = self._prominences(img, k)
            keep = prom > 0
            keep[0] = True
            cand, prom = cand[keep], prom[keep]
            # global first (rank 0), the rest by prominence, then height order (stable sort)
            order = np.concatenate(([0], 1 + np.argsort(-prom[1:], kind="stable")))[:k]
            pts = [self.argmax]
            for c in cand[order[1:]]:
                pts.append(self._refine(g.points[c].copy(), +1.0)[0])
            out = np.array(pts).reshape(-1, 2)
            out.flags.writeable = False
            self._hotspots[k] = out
        return self._hotspots[k].copy()

    def _prominences(self, img: np.ndarray, k: int,
                     exact: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Local-maximum candidates (flat indices, sorted by height, highest first) and prominences.

        Algorithm: a sweep over PROMINENCE_LEVELS even levels brackets every candidate's key col
        (one `ndimage.label` per level, all candidates at once); then bisection narrows the
        brackets of the candidates that could rank among the k - 1 most prominent non-global peaks
        until they are within 1e-6 of the range, or (unless `exact`) until a bracket overlaps no
        other contender's, when its rank is settled (the order of the top k is then the same as
        with full bisection; only the prominence values of settled peaks stay as brackets'
        midpoints). Dominance at level v: p's component of {f >= v}
        holds a candidate of better rank (higher, or equal and earlier), which is equivalent to
        holding a higher cell because the maximum of every component is a candidate.
        """
        from scipy import ndimage  # local: 0.18-0.34 s of CPU, for uncached extrema only

        flat = img.ravel()
        is_max = img >= ndimage.maximum_filter(img, size=3, mode="nearest")
        plateaus, n_plat = ndimage.label(is_max, structure=_EIGHT)
        # one representative (first in grid order) per plateau
        lab = plateaus.ravel()
        idx = np.flatnonzero(lab)
        _, first = np.unique(lab[idx], return_index=True)
        cand = idx[first]
        cand = cand[np.lexsort((cand, -flat[cand]))]  # highest first, ties by grid order
        heights = flat[cand]
        n = cand.size
        rank = np.arange(n)
        lo_v, hi_v = float(flat.min()), float(flat.max())
        spread = hi_v - lo_v
        prom = np.zeros(n)
        prom[0] = spread
        if n == 1 or spread <= 0:
            return cand, prom

        def dominated(level: float, which: np.ndarray) -> np.ndarray:
            comp, ncomp = ndimage.label(img >= level, structure=_EIGHT)
            cl = comp.ravel()[cand]
            best = np.full(ncomp + 1, n)
            above = cl > 0
            np.minimum.at(best, cl[above], rank[above])
            return above[which] & (best[cl[which]] < rank[which])

        levels = np.linspace(lo_v, hi_v, self.PROMINENCE_LEVELS + 1)
        dom = np.array([dominated(v, rank) for v in levels])  # (L+1, n)
        # key col bracket [col_lo, col_hi]: dominated at col_lo, not above col_hi (<= height)
        usable = dom & (levels[:, None] <= heights[None, :])
        j = np.where(usable.any(axis=0), usable.shape[0] - 1 - np.argmax(usable[::-1], axis=0), 0)
        col_lo = levels[j]
        col_hi = np.minimum(levels[np.minimum(j + 1, levels.size - 1)], heights)
        col_lo[0] = col_hi[0] = lo_v
        tol = 1e-6 * spread
        m = k - 1
        while m > 0:
            p_lo = heights - col_hi  # prominence bounds
            p_hi = heights - col_lo
            others = rank[1:]
            if others.size <= m:
                contenders = others
            else:
                cut = np.sort(p_lo[1:])[-m]  # the m-th best guaranteed prominence
                contenders = others[p_hi[1:] >= cut]
            if not exact:
                # a bracket apart from every other contender's has a settled rank: a contender
                # whose rank is open overlaps another contender (non-contenders lie below the cut)
                lo_c, hi_c = p_lo[contenders], p_hi[contenders]
                overlap = (lo_c[:, None] <= hi_c[None, :]) & (lo_c[None, :] <= hi_c[:, None])
                np.fill_diagonal(overlap, False)
                contenders = contenders[overlap.any(axis=1)]
            contenders = contenders[(col_hi[contenders] - col_lo[contenders]) > tol]
            if contenders.size == 0:
                break
            for c in contenders:
                mid = 0.5 * (col_lo[c] + col_hi[c])
                if dominated(mid, np.array([c]))[0]:
                    col_lo[c] = mid
                else:
                    col_hi[c] = mid
        prom[1:] = heights[1:] - 0.5 * (col_lo[1:] + col_hi[1:])
        return cand, prom

    # ----- identity ------------------------------------------------------------------------
    def digest(self) -> str:
        """16 hex digits of sha256(name, f on the 130 x 130 grid as little-endian float64)."""
        h = hashlib.sha256(self.name.encode("utf-8"))
        h.update(np.ascontiguousarray(self.truth(130), dtype="<f8").tobytes())
        return h.hexdigest()[:16]

    def __repr__(self) -> str:
        b = self.box
        return (f"{type(self).__name__}(name={self.name!r}, box=[{b.lon_min:g}, {b.lon_max:g}] x "
                f"[{b.lat_min:g}, {b.lat_max:g}])")
