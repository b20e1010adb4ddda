"""Regular lon/lat grids: the prediction grid D (130 x 130 in the paper) and fine evaluation grids.

Row-major layout: row i is latitude lat[i], column j is longitude lon[j], and
points[i * W + j] = (lon[j], lat[i]); values on the grid reshape to (H, W) with `grid.image(v)`.
"""
from __future__ import annotations

import numpy as np

from field.box import Box


class Grid:
    """A tensor grid lon (W,) x lat (H,). Immutable: the coordinate arrays are read-only."""

    def __init__(self, lon, lat):
        lon = np.array(lon, dtype=np.float64)
        lat = np.array(lat, dtype=np.float64)
        for name, a in (("lon", lon), ("lat", lat)):
            if a.ndim != 1 or a.size < 1:
                raise ValueError(f"grid {name} must be a non-empty 1-D array, got shape {a.shape}")
            if not np.all(np.isfinite(a)):
                raise ValueError(f"grid {name} must be finite")
        lon.flags.writeable = False
        lat.flags.writeable = False
        self.lon = lon
        self.lat = lat
        self._points = None

    @classmethod
    def regular(cls, box: Box, n: int = 130) -> "Grid":
        """n x n grid spanning `box` edge to edge (np.linspace, inclusive of both edges)."""
        n = int(n)
        if n < 2:
            raise ValueError(f"a regular grid needs n >= 2, got {n}")
        return cls(np.linspace(box.lon_min, box.lon_max, n),
                   np.linspace(box.lat_min, box.lat_max, n))

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) = (len(lat), len(lon))."""
        return (self.lat.size, self.lon.size)

    @property
    def size(self) -> int:
        return self.lat.size * self.lon.size

    @property
    def points(self) -> np.ndarray:
        """float[H*W, 2], row-major: points[i*W + j] = (lon[j], lat[i]). Read-only, cached."""
        if self._points is None:
            lon2, lat2 = np.meshgrid(self.lon, self.lat)  # (H, W) each, 'xy' indexing
            pts = np.column_stack((lon2.ravel(), lat2.ravel()))
            pts.flags.writeable = False
            self._points = pts
        return self._points

    @property
    def box(self) -> Box:
        """The smallest box holding the grid (needs at least two distinct values per axis)."""
        return Box(self.lon.min(), self.lon.max(), self.lat.min(), self.lat.max())

    def image(self, values) -> np.ndarray:
        """Values on `points` (H*W,) reshaped to an (H, W) image (row i = lat[i])."""
        v = np.asarray(values)
        if v.size != self.size:
            raise ValueError(f"expected {self.size} grid values, got {v.size}")
        return v.reshape(self.shape)

    def __repr__(self) -> str:
        return (f"Grid(W={self.lon.size}, H={self.lat.size}, "
                f"lon {self.lon[0]:g}..{self.lon[-1]:g}, "
                f"lat {self.lat[0]:g}..{self.lat[-1]:g})")


def tensor_axes(grid: np.ndarray):
    """(lon[W], lat[H]) if grid is the row-major tensor grid points[k*W + j] = (lon[j], lat[k]), else None."""
    G = grid.shape[0]
    W = int(np.argmax(grid[:, 1] != grid[0, 1])) if np.any(grid[:, 1] != grid[0, 1]) else G
    if W == 0 or G % W:
        return None
    H = G // W
    lon, lat = grid[:W, 0].copy(), grid[::W, 1].copy()
    if np.array_equal(grid[:, 0], np.tile(lon, H)) and np.array_equal(grid[:, 1], np.repeat(lat, W)):
        return lon, lat
    return None
