"""Voronoi cells of the fleet's generators as polygons clipped to the field's box.

The planner only needs cell *labels* on the grid (agents/planning/partition.py); a viewer needs
each cell's outline. A Voronoi cell is the intersection of the box with the half-planes that are
closer to its generator than to each other generator, so every cell is a convex polygon: start
from the box and clip it by one half-plane per other generator (Sutherland-Hodgman). With the
few generators of a fleet (N <= a few dozen) this is N^2 tiny clips, no scipy.spatial needed, and
exact where a Delaunay-based construction needs far-away points for unbounded cells.
"""

from __future__ import annotations

import numpy as np


def _clip(poly: list[tuple[float, float]], normal, offset: float) -> list[tuple[float, float]]:
    """The part of convex polygon ``poly`` where ``normal . p <= offset``."""
    out: list[tuple[float, float]] = []
    n = len(poly)
    for i in range(n):
        p, q = poly[i], poly[(i + 1) % n]
        dp = normal[0] * p[0] + normal[1] * p[1] - offset
        dq = normal[0] * q[0] + normal[1] * q[1] - offset
        if dp <= 0:
            out.append(p)
        if (dp < 0 < dq) or (dq < 0 < dp):
            s = dp / (dp - dq)
            out.append((p[0] + s * (q[0] - p[0]), p[1] + s * (q[1] - p[1])))
    return out


def voronoi_polygons(generators, box) -> list[list[tuple[float, float]]]:
    """One polygon (counter-clockwise list of (lon, lat) vertices) per generator, in input order.

    ``box`` has ``lon_min``, ``lon_max``, ``lat_min``, ``lat_max`` (a field.box.Box or any object
    or dict with those). Coincident generators give the first one the shared cell and the others
    an empty list; a generator outside the box may have an empty cell too.
    """
    g = np.asarray(generators, dtype=float).reshape(-1, 2)
    get = (lambda k: box[k]) if isinstance(box, dict) else (lambda k: getattr(box, k))
    x0, x1, y0, y1 = (float(get(k)) for k in ("lon_min", "lon_max", "lat_min", "lat_max"))
    rect = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
    cells = []
    for k in range(len(g)):
        poly = rect
        for j in range(len(g)):
            if j == k or not poly:
                continue
            d = g[j] - g[k]
            if not d.any():  # coincident: the lower index keeps the cell
                poly = [] if j < k else poly
                continue
            mid = 0.5 * (g[j] + g[k])
            poly = _clip(poly, d, float(d @ mid))
        cells.append([(float(x), float(y)) for x, y in poly])
    return cells
