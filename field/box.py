"""The lon/lat rectangle a field lives on.

Coordinates are (lon, lat) in degrees and treated as plane coordinates, as the paper does: distances
are Euclidean in degrees and the domain's diagonal normalises the distance metric (section V).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from field.validation import as_points


@dataclass(frozen=True)
class Box:
    """Axis-aligned box [lon_min, lon_max] x [lat_min, lat_max] (closed)."""

    lon_min: float
    lon_max: float
    lat_min: float
    lat_max: float

    def __post_init__(self):
        vals = (self.lon_min, self.lon_max, self.lat_min, self.lat_max)
        if not all(math.isfinite(float(v)) for v in vals):
            raise ValueError(f"box bounds must be finite, got {vals}")
        if not (self.lon_min < self.lon_max and self.lat_min < self.lat_max):
            raise ValueError(f"box needs lon_min < lon_max and lat_min < lat_max, got {vals}")
        for name, v in zip(("lon_min", "lon_max", "lat_min", "lat_max"), vals):
            object.__setattr__(self, name, float(v))
        # (lon, lat) corner pairs for the one-op test in contains (not fields: eq/hash ignore them)
        object.__setattr__(self, "_lo", np.array([self.lon_min, self.lat_min]))
        object.__setattr__(self, "_hi", np.array([self.lon_max, self.lat_max]))

    @property
    def width(self) -> float:
        return self.lon_max - self.lon_min

    @property
    def height(self) -> float:
        return self.lat_max - self.lat_min

    @property
    def diagonal(self) -> float:
        """sqrt(width^2 + height^2): the normaliser of the paper's distance metric."""
        return math.hypot(self.width, self.height)

    @property
    def bounds(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """((lon_min, lon_max), (lat_min, lat_max)), the form scipy.optimize takes."""
        return ((self.lon_min, self.lon_max), (self.lat_min, self.lat_max))

    def contains(self, pts) -> np.ndarray:
        """bool[N]: whether each point lies in the closed box."""
        p = as_points(pts)
        m = (p >= self._lo) & (p <= self._hi)
        return m[:, 0] & m[:, 1]

    def clip(self, pts) -> np.ndarray:
        """float[N, 2]: each point moved to the nearest point of the box."""
        p = as_points(pts)
        return np.column_stack((np.clip(p[:, 0], self.lon_min, self.lon_max),
                                np.clip(p[:, 1], self.lat_min, self.lat_max)))


#: The paper's Pacific sub-region (section V): lon -155.5..-129.5, lat 9..35.
PAPER_BOX = Box(-155.5, -129.5, 9.0, 35.0)
