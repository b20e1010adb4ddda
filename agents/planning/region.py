"""The part of the domain a robot may move in: the whole box, or one Voronoi cell of it.

A Voronoi cell (paper section III-B, definition before eq. 2) of generator ``g_o`` among
``g_0..g_{k-1}`` is the set of points nearer to ``g_o`` than to any other generator; here it is
intersected with the environment box. Ties go to the lowest generator index, exactly as
``np.argmin`` breaks them, so the cells of one generator set partition the box and
``Region(box, g, i).contains(grid)`` equals ``voronoi_labels(grid, g) == i``
(``agents/planning/partition.py`` uses the same :func:`nearest_generator`).

The cell is also the convex polygon ``{x in box : A x <= b}`` with one half-plane per other
generator, ``2 (g_j - g_o) . x <= |g_j|^2 - |g_o|^2`` (the perpendicular bisector); optional extra
half-planes (used for boustrophedon strips, ``agents/planning/bst.py``) are intersected as well.
"""

from __future__ import annotations

import numpy as np

from field.validation import as_points

__all__ = ["Region", "nearest_generator", "nearest_generator_tensor"]

#: Resolution of the fallback sample used to find an anchor when no grid is given.
_ANCHOR_SAMPLES = 65


def nearest_generator(pts: np.ndarray, generators: np.ndarray) -> np.ndarray:
    """Index of the nearest generator for each point (squared Euclidean; ties to the lowest index).

    The one definition of the Voronoi assignment shared by :class:`Region` and
    ``agents.planning.partition.voronoi_labels`` so that the two never disagree on a boundary point.
    """
    if len(generators) < 2 or len(pts) == 0:
        dx = pts[:, 0:1] - generators[:, 0]  # per axis: avoids a slow reduction over a length-2 axis
        dy = pts[:, 1:2] - generators[:, 1]
        return np.argmin(dx * dx + dy * dy, axis=1)
    # A running minimum over the generators, one pass over the points each: the same distances
    # (dx * dx + dy * dy, elementwise, in the same float64 operations) and the same ties (a later
    # generator wins only if strictly nearer, as argmin's first occurrence), so the same labels as
    # the argmin over the (points x generators) matrix, bit for bit (tests/test_partition.py), without
    # building that matrix: 2.2x faster at 16 generators on the 130 x 130 grid, 4.3x at 32, where
    # Lloyd's loop (partition.generators, up to 50 calls per repartition) dominated a fleet's
    # surfacings (docs/notes/fleet-speed-and-scale.md).
    x, y = pts[:, 0], pts[:, 1]
    dx = x - generators[0, 0]
    dy = y - generators[0, 1]
    best = dx * dx + dy * dy
    lab = np.zeros(len(pts), dtype=np.intp)
    closer = np.empty(len(pts), dtype=bool)
    for j in range(1, len(generators)):
        np.subtract(x, generators[j, 0], out=dx)
        np.multiply(dx, dx, out=dx)
        np.subtract(y, generators[j, 1], out=dy)
        np.multiply(dy, dy, out=dy)
        np.add(dx, dy, out=dx)
        np.less(dx, best, out=closer)
        np.copyto(best, dx, where=closer)
        lab[closer] = j
    return lab


def nearest_generator_tensor(lon: np.ndarray, lat: np.ndarray, generators: np.ndarray) -> np.ndarray:
    """``nearest_generator`` on the row-major tensor grid {(lon[j], lat[k])}, point k W + j.

    The same distances bit for bit ((x - g_x)^2 + (y - g_y)^2 in float64, x and y the grid's own
    coordinates) and the same ties, but each generator's squared offsets are computed per axis
    (W + H values instead of G) and broadcast: 1.4x faster at 16 generators on the 130 x 130
    grid, where Lloyd's loop calls this up to 50 times per repartition."""
    dx2 = np.square(lon[None, :] - generators[:, 0:1])  # (k, W)
    dy2 = np.square(lat[None, :] - generators[:, 1:2])  # (k, H)
    best = dx2[0][None, :] + dy2[0][:, None]
    lab = np.zeros(best.shape, dtype=np.intp)
    cand = np.empty_like(best)
    closer = np.empty(best.shape, dtype=bool)
    for j in range(1, len(generators)):
        np.add(dx2[j][None, :], dy2[j][:, None], out=cand)
        np.less(cand, best, out=closer)
        np.copyto(best, cand, where=closer)
        np.copyto(lab, j, where=closer)
    return lab.reshape(-1)


class Region:
    """The box, optionally cut to the Voronoi cell of ``generators[owner]`` and to extra half-planes.

    Parameters
    ----------
    box : field.box.Box (anything with ``lon_min, lon_max, lat_min, lat_max``, ``contains``, ``clip``)
    generators : float[k, 2] or None — Voronoi generators; None means no Voronoi cut.
    owner : int — index of this region's generator.
    grid_points : float[G, 2] or None — points used to find :attr:`anchor` (the prediction grid).
    halfplanes : (A float[m, 2], b float[m]) or None — extra constraints ``A x <= b``.
    """

    def __init__(self, box, generators=None, owner: int = 0, *, grid_points=None, halfplanes=None):
        self.box = box
        if generators is None:
            if owner != 0:
                raise ValueError("owner must be 0 when no generators are given")
            self.generators = None
        else:
            self.generators = np.array(as_points(generators, "generators", nonempty=True))  # a copy
        if isinstance(owner, bool) or not isinstance(owner, (int, np.integer)):
            raise ValueError(f"owner must be an integer, got {owner!r}")
        k = 1 if self.generators is None else len(self.generators)
        if not 0 <= int(owner) < k:
            raise ValueError(f"owner {owner} out of range for {k} generator(s)")
        self.owner = int(owner)
        if halfplanes is None:
            self._A = self._b = None
        else:
            A, b = (np.array(x, dtype=float) for x in halfplanes)
            if A.ndim != 2 or A.shape[1] != 2 or b.shape != (A.shape[0],):
                raise ValueError("halfplanes must be (A float[m, 2], b float[m])")
            if not (np.all(np.isfinite(A)) and np.all(np.isfinite(b))):
                raise ValueError("halfplanes must be finite")
            self._A, self._b = A, b
        self._grid_points = None if grid_points is None else as_points(grid_points, "grid_points")
        self._anchor = None

    @classmethod
    def whole(cls, box) -> "Region":
        """The whole box (no partition)."""
        return cls(box)

    def contains(self, pts) -> np.ndarray:
        """bool[N]: inside the box, in the owner's Voronoi cell (if any) and in the extra half-planes."""
        p = as_points(pts)
        inside = np.asarray(self.box.contains(p), dtype=bool)
        if self.generators is not None and len(self.generators) > 1:
            inside &= nearest_generator(p, self.generators) == self.owner
        if self._A is not None:
            inside &= np.all(p @ self._A.T <= self._b, axis=1)
        return inside

    def contains_xy(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """:meth:`contains` for points given as two coordinate arrays (the MCTS rollouts' form).

        The same comparisons and the same squared distances as :meth:`contains`, so the two agree
        bit for bit, boundary points included (tests/test_mcts.py checks it)."""
        bx = self.box
        inside = (x >= bx.lon_min) & (x <= bx.lon_max) & (y >= bx.lat_min) & (y <= bx.lat_max)
        g = self.generators
        if g is not None and len(g) > 1:
            dx = x[:, None] - g[:, 0]
            dy = y[:, None] - g[:, 1]
            inside &= np.argmin(dx * dx + dy * dy, axis=1) == self.owner
        if self._A is not None:
            inside &= np.all(np.column_stack((x, y)) @ self._A.T <= self._b, axis=1)
        return inside

    def kernel_form(self):
        """``(box float[4] = lon_min, lon_max, lat_min, lat_max, gx, gy, owner)`` for the compiled
        planner's region test (agents/planning/mcts_kernel.py); gx, gy are empty without a Voronoi
        cut. None with extra half-planes (the kernel does not repeat their matrix product)."""
        if self._A is not None:
            return None
        bx = self.box
        box = np.array([bx.lon_min, bx.lon_max, bx.lat_min, bx.lat_max], dtype=np.float64)
        g = self.generators if self.generators is not None and len(self.generators) > 1 else np.zeros((0, 2))
        return box, np.ascontiguousarray(g[:, 0]), np.ascontiguousarray(g[:, 1]), self.owner

    def grid_mask(self, grid_points) -> np.ndarray:
        """bool[G]: which grid points belong to the region."""
        return self.contains(grid_points)

    # ------------------------------------------------------------------ polygon view
    def halfplanes(self) -> tuple[np.ndarray, np.ndarray]:
        """All constraints as ``(A, b)`` with the region = ``{x : A x <= b}`` (box, bisectors, extras).

        A generator coinciding with the owner and of lower index takes the whole cell (argmin ties),
        which is expressed by the infeasible row ``0 . x <= -1``.
        """
        bx = self.box
        A = [[-1.0, 0.0], [1.0, 0.0], [0.0, -1.0], [0.0, 1.0]]
        b = [-bx.lon_min, bx.lon_max, -bx.lat_min, bx.lat_max]
        if self.generators is not None:
            go = self.generators[self.owner]
            for j, gj in enumerate(self.generators):
                if j == self.owner:
                    continue
                a = 2.0 * (gj - go)
                if not np.any(a):
                    if j < self.owner:
                        A.append([0.0, 0.0])
                        b.append(-1.0)
                    continue
                A.append(a.tolist())
                b.append(float(gj @ gj - go @ go))
        A = np.array(A, dtype=float)
        b = np.array(b, dtype=float)
        if self._A is not None:
            A = np.vstack([A, self._A])
            b = np.concatenate([b, self._b])
        return A, b

    def vertices(self) -> np.ndarray:
        """float[V, 2]: the convex polygon's corners, counter-clockwise (empty (0, 2) if the region is empty)."""
        A, b = self.halfplanes()
        m = len(A)
        i, j = np.triu_indices(m, k=1)
        det = A[i, 0] * A[j, 1] - A[i, 1] * A[j, 0]
        ok = np.abs(det) > 1e-12 * (np.linalg.norm(A[i], axis=1) * np.linalg.norm(A[j], axis=1) + 1e-300)
        i, j, det = i[ok], j[ok], det[ok]
        x = (b[i] * A[j, 1] - b[j] * A[i, 1]) / det
        y = (A[i, 0] * b[j] - A[j, 0] * b[i]) / det
        P = np.column_stack([x, y])
        scale = 1.0 + np.abs(b).max()
        feas = np.all(P @ A.T <= b + 1e-9 * scale, axis=1)
        P = P[feas]
        if len(P) == 0:
            return np.zeros((0, 2))
        P = np.unique(np.round(P, 9), axis=0)
        c = P.mean(axis=0)
        order = np.argsort(np.arctan2(P[:, 1] - c[1], P[:, 0] - c[0]), kind="stable")
        return P[order]

    # ------------------------------------------------------------------ where to head when outside
    @property
    def anchor(self) -> np.ndarray:
        """float[2]: a point of the region to head for when the robot is outside it.

        The owner's generator if it lies in the region (always true for a Voronoi cell of a generator
        inside the box, barring ties); otherwise the region's grid point nearest to it (``grid_points``
        if given, else a regular 65 x 65 sample of the box); the box centre for a region without
        generators; if no sample point lies in the region, the generator clipped to the box.
        """
        if self._anchor is None:
            bx = self.box
            if self.generators is None:
                target = np.array([(bx.lon_min + bx.lon_max) / 2, (bx.lat_min + bx.lat_max) / 2])
            else:
                target = self.generators[self.owner].copy()
            if self.contains(target[None, :])[0]:
                self._anchor = target
            else:
                pts = self._grid_points
                if pts is None:
                    lo = np.linspace(bx.lon_min, bx.lon_max, _ANCHOR_SAMPLES)
                    la = np.linspace(bx.lat_min, bx.lat_max, _ANCHOR_SAMPLES)
                    pts = np.stack(np.meshgrid(lo, la), axis=-1).reshape(-1, 2)
                inside = pts[self.contains(pts)]
                if len(inside):
                    self._anchor = inside[np.argmin(((inside - target) ** 2).sum(axis=1))].copy()
                else:
                    self._anchor = np.asarray(self.box.clip(target[None, :]), dtype=float).reshape(2)
        return self._anchor.copy()

    def __repr__(self) -> str:
        k = 0 if self.generators is None else len(self.generators)
        return f"Region(box={self.box!r}, generators={k}, owner={self.owner})"
