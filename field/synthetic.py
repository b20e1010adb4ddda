"""The paper's synthetic 4-maxima field (section V, Fig. "four maxima"), reconstructed.

The paper gives no formula, only its properties: the box lon -155.5..-129.5, lat 9..35; four
maxima, three of them local; the global maximum 1 at (-135.6, 29); minimum 0; a local maximum near
the single-robot start (-149, 16) that can trap a robot; and the SE-kernel hyperparameters fitted
on a noise-free 30 x 30 grid: signal std 0.251, lengthscales 5.04, 5.04. This module's field has
all of them (tests/test_field.py checks each).
"""
from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

import field.base as base
from field import cache
from field.base import Field
from field.box import PAPER_BOX, Box

#: (lon, lat) centres, heights and widths (deg) of the four isotropic Gaussian bumps
BUMP_CENTRES = np.array([
    (-135.6, 29.0),   # global maximum (top right), as in the paper
    (-147.5, 17.0),   # trap: 2.1 deg from the single-robot start (-149, 16)
    (-150.0, 30.0),   # top left
    (-135.0, 13.5),   # bottom right
])
BUMP_HEIGHTS = np.array([1.0, 0.8, 0.7, 0.6])
BUMP_WIDTH = 3.65


class SyntheticField(Field):
    r"""Four isotropic Gaussian bumps, normalised to [0, 1] over the box.

        g(x) = sum_{b=1..4} a_b exp(-|x - c_b|^2 / (2 s^2)),   s = 3.65 deg,
        f(x) = (g(x) - g_min) / (g_max - g_min),

    with g_min, g_max the minimum and maximum of g over the box (fine grid plus local refinement,
    see `Field`), so f_max = 1 and f_min = 0 exactly. Centres c_b and heights a_b:

        (-135.6, 29.0)  1.0   global maximum
        (-147.5, 17.0)  0.8   local, near the single-robot start (-149, 16)
        (-150.0, 30.0)  0.7   local, top left
        (-135.0, 13.5)  0.6   local, bottom right

    The bumps are 13 to 17 deg apart (3.6 to 4.6 widths): their tails move the global maximum
    by 0.004 deg, to (-135.604, 28.999), and each bump is one hotspot, with prominences 1 (global),
    0.57, 0.41 and 0.32 (the cols between bumps lie at 0.2 to 0.3).

    The width was chosen for the paper's fitted hyperparameters: scikit-learn's
    GaussianProcessRegressor with ConstantKernel * RBF([l1, l2]) + WhiteKernel (noise bounds
    (1e-5, 1)), normalize_y=False, on the noise-free 30 x 30 grid, gives signal std 0.252 and
    lengthscales 5.04, 5.05 with noise at its bound 1e-5 (paper: 0.251, 5.04, 5.04, 1e-5). The
    fitted lengthscale scales with s (about 1.38 s), the signal std with the heights.
    """

    def __init__(self, box: Box = PAPER_BOX):
        super().__init__("synthetic", box)
        self._scale = (0.0, 1.0)
        raw = _raw_extrema_cached(box)
        if raw is not None:  # the same numbers, read back (every process of a mission builds this field)
            x_max, g_max, x_min, g_min = raw
            self._scale = (g_min, g_max - g_min)
        else:
            # extrema of the raw sum g, found while _scale is the identity
            x_max, g_max = self._extremum(+1.0)
            x_min, g_min = self._extremum(-1.0)
            self._scale = (g_min, g_max - g_min)
            # the fine image was of g: rescale it to f rather than recompute; nothing else of g stays
            # ((g - g_min) / span is what _values gives once scaled: the same bits either way)
            grid, img = self._fine_cache
            self._fine_cache = (grid, (img - g_min) / (g_max - g_min))
            _raw_extrema_store(box, x_max, g_max, x_min, g_min)
        self._max_cache = (x_max, 1.0)
        self._min_cache = (x_min, 0.0)
        self._truths.clear()

    def _values(self, pts: np.ndarray) -> np.ndarray:
        # elementwise only (no BLAS, no reductions), so a point's value is bitwise the same
        # whether it is evaluated alone or in a batch: live runs and replays agree exactly
        g = np.zeros(pts.shape[0])
        for (cx, cy), a in zip(BUMP_CENTRES, BUMP_HEIGHTS):  # 4 bumps, vectorised over points
            dx = pts[:, 0] - cx
            dy = pts[:, 1] - cy
            g += a * np.exp((dx * dx + dy * dy) * (-0.5 / BUMP_WIDTH ** 2))
        lo, span = self._scale
        return (g - lo) / span


def _raw_key(box: Box) -> str:
    """The cache entry of the raw sum's extrema over `box`: keyed by this module's and field/base.py's
    source (the bumps and the search that finds the extrema) and the box."""
    h = hashlib.sha256()
    for f in (Path(__file__), Path(base.__file__)):
        h.update(f.read_bytes())
    h.update(repr((box.lon_min, box.lon_max, box.lat_min, box.lat_max, Field.FINE_N)).encode())
    return f"synthetic-raw-{h.hexdigest()[:24]}.json"


def _raw_extrema_cached(box: Box):
    """(x_max, g_max, x_min, g_min) from field/cache.py, or None. The fine 520 x 520 evaluation and the
    two Nelder-Mead refinements (with scipy.optimize's import, about 0.3 s of CPU) are then skipped
    in every process but the first that builds the field; JSON floats read back bit for bit."""
    try:
        d = cache.read(_raw_key(box))
        if d is None:
            return None
        x_max, x_min = np.array(d["x_max"], dtype=float), np.array(d["x_min"], dtype=float)
        g_max, g_min = float(d["g_max"]), float(d["g_min"])
        if x_max.shape != (2,) or x_min.shape != (2,) or not g_max > g_min:
            return None
        return x_max, g_max, x_min, g_min
    except (OSError, TypeError, KeyError, ValueError):
        return None


def _raw_extrema_store(box: Box, x_max, g_max, x_min, g_min) -> None:
    try:
        cache.write(_raw_key(box), {"x_max": [float(v) for v in x_max], "g_max": float(g_max),
                                    "x_min": [float(v) for v in x_min], "g_min": float(g_min)})
    except OSError:
        pass
