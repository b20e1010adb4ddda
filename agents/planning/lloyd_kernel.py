"""One iteration of Lloyd's algorithm on the tensor grid, compiled with numba: the cells' labels
and weighted sums in one pass over the grid (agents/planning/partition.py ``generators``).

The numpy path is the reference and this kernel repeats its arithmetic exactly, so the
generators are bit-identical (tests/test_partition.py compares the two on many generator sets,
ties and empty or weightless cells included):

* distances as ``nearest_generator_tensor``: per axis (lon_j - g_x)^2 and (lat_r - g_y)^2 in
  float64 (``d * d`` is ``np.square``), their sum per grid point, the nearest generator with
  ties to the lowest index (a later one wins only if strictly nearer);
* sums as ``np.bincount(labels, weights)``: each grid point's weight added to its cell's sum in
  grid order (numpy's bincount adds sequentially in index order), no fastmath.

What it gains: the numpy iteration makes some 3 k + 6 passes over 16,900-value arrays (labels by
a running minimum, then three weighted bincounts); this makes one, with nothing allocated but
the labels. Cached on disk (numba ``cache=True``) like the MCTS search.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["cell_sums"]


@njit(cache=True)
def cell_sums(lon, lat, g, wc, wx, wy):
    """Labels (H W,) of the grid points {(lon[j], lat[r])}, point r W + j, by nearest generator
    of g (k, 2), and per cell the sums of wc, wx and wy (k,) over its points."""
    k, W, H = g.shape[0], lon.shape[0], lat.shape[0]
    dx2 = np.empty((k, W))
    dy2 = np.empty((k, H))
    for i in range(k):
        for j in range(W):
            d = lon[j] - g[i, 0]
            dx2[i, j] = d * d
        for r in range(H):
            d = lat[r] - g[i, 1]
            dy2[i, r] = d * d
    lab = np.empty(H * W, dtype=np.intp)
    sw = np.zeros(k)
    sx = np.zeros(k)
    sy = np.zeros(k)
    p = 0
    for r in range(H):
        for j in range(W):
            best = dx2[0, j] + dy2[0, r]
            c = 0
            for i in range(1, k):
                d = dx2[i, j] + dy2[i, r]
                if d < best:
                    best = d
                    c = i
            lab[p] = c
            sw[c] += wc[p]
            sx[c] += wx[p]
            sy[c] += wy[p]
            p += 1
    return lab, sw, sx, sy
