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
the labels. And it scans the k generators only where a grid row may change cells.

Runs along a row. On grid row r (latitude y) the squared distance to generator i at longitude x
is R_i(x) = (x - g_ix)^2 + (y - g_iy)^2, so against the nearest one c,

    R_i(x) - R_c(x) = A_i - 2 x s_i,   A_i = (g_ix^2 + dy2_i) - (g_cx^2 + dy2_c),   s_i = g_ix - g_cx,

a line in x. After a scan at a point has found c, c stays the nearest by at least tau (in squared
distance) for every x in (lo, hi), lo the largest and hi the smallest of (A_i - tau) / (2 s_i)
over the generators with s_i < 0 and s_i > 0 (one with s_i = 0 and A_i < tau, a near tie that
never resolves along the row, leaves no interval: every point is scanned). The points of the row
inside it take c without a scan; the first one outside is scanned and starts the next run. tau =
1e-11 M, M the largest squared coordinate of the grid and the generators, is some 300 times the
rounding of the squared distances and of the interval's own arithmetic (both below ~3e-14 M), so
the scan would have found c there too, float for float, ties included (a tie is never inside an
interval). A row is scanned once per cell it crosses, plus the rare point within tau of an edge.
Each run's sums are added in a register, in grid order: the same additions in the same order.

Cached on disk (numba ``cache=True``) like the MCTS search.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["cell_sums"]

#: the runs' margin tau in squared distance, relative to the largest squared coordinate (see above)
TAU_REL = 1e-11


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
    m = 1.0
    for j in range(W):
        m = max(m, lon[j] * lon[j])
    for r in range(H):
        m = max(m, lat[r] * lat[r])
    gx2 = np.empty(k)
    for i in range(k):
        m = max(m, g[i, 0] * g[i, 0], g[i, 1] * g[i, 1])
        gx2[i] = g[i, 0] * g[i, 0]
    tau = TAU_REL * m
    lab = np.empty(H * W, dtype=np.intp)
    sw = np.zeros(k)
    sx = np.zeros(k)
    sy = np.zeros(k)
    for r in range(H):
        p = r * W
        j = 0
        while j < W:
            # a scan: the nearest generator of point (r, j)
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
            j += 1
            # the interval (lo, hi) of longitudes where c stays nearest by tau (module docstring)
            lo, hi = -np.inf, np.inf
            ok = True
            qc = gx2[c] + dy2[c, r]
            for i in range(k):
                if i == c:
                    continue
                s = g[i, 0] - g[c, 0]
                a = (gx2[i] + dy2[i, r]) - qc
                if s > 0.0:
                    hi = min(hi, (a - tau) / (2.0 * s))
                elif s < 0.0:
                    lo = max(lo, (a - tau) / (2.0 * s))
                elif a < tau:
                    ok = False
                    break
            if ok:
                a0, a1, a2 = sw[c], sx[c], sy[c]
                while j < W and lo < lon[j] < hi:
                    lab[p] = c
                    a0 += wc[p]
                    a1 += wx[p]
                    a2 += wy[p]
                    p += 1
                    j += 1
                sw[c], sx[c], sy[c] = a0, a1, a2
    return lab, sw, sx, sy
