"""Fields given as values on a lon/lat grid (NaN = no data), queried anywhere by a local RBF.

The paper RBF-interpolates the chlorophyll grid and takes the interpolant as the true field
(section V). A dense RBF on the paper's box at 0.1 deg (~68,000 cells) needs a 68,000^2 matrix
(37 GB), so the interpolant here is local:

    Tiled thin-plate spline. The data's bounding box is cut into square tiles of side
    L = `tile` x the data spacing. Tile t owns the `neighbors` valid cells nearest its centre
    z_t (a disc reaching ~2 cells past the tile's corners with the defaults 3 and 64) and the
    interpolant through them,

        s_t(x) = sum_i c_i phi(|u - u_i|) + a_0 + a_1 u_lon + a_2 u_lat,   u = (x - z_t) / L,
        phi(r) = r^2 log r,   [Phi P; P^T 0] [c; a] = [v; 0]

    (the thin-plate spline with a degree-1 polynomial, exactly what
    scipy.interpolate.RBFInterpolator(kernel="thin_plate_spline", degree=1) solves on the same
    points; tests/test_field.py checks the two agree). A query x is answered by the tile it lies
    in (points outside the data's extent by the nearest tile). All tile systems are solved at
    build time as one batched np.linalg.solve and queries are vectorised, so there is no Python
    loop per cell or per query point.

Why not RBFInterpolator(neighbors=k) itself: it re-solves a k-point system per distinct
neighbourhood of the query points in a Python loop, about 1 s per 16,900 points (the 130 x 130
grid) and 6.7 s for the 520 x 520 fine grid the field's maximum and hotspots come from (0.5-deg
data); the tiled form queries 16,900 points in ~20 ms (docs/fields.md has the measurements) and is
continuous except for small jumps at tile borders, where the two neighbouring interpolants both
pass through the same nearby data.
"""
from __future__ import annotations

from pathlib import Path
from typing import NoReturn

import numpy as np
from scipy.spatial import cKDTree

from field.base import Field
from field.box import Box
from field.errors import FieldSpecError

_CHUNK = 4096  # query points per vectorised block (bounds the (chunk, neighbors) temporaries)
_TILE_CHUNK = 512  # tile systems per batched solve


def _sqdist(ax, ay, bx, by) -> np.ndarray:
    """Broadcast squared distances, per axis (3x faster than summing a trailing axis of 2)."""
    dx = ax - bx
    d2 = dx * dx
    dy = ay - by
    d2 += dy * dy
    return d2


def _tps(d2: np.ndarray) -> np.ndarray:
    """phi(r) = r^2 log r as a function of d2 = r^2, with phi(0) = 0."""
    return 0.5 * d2 * np.log(np.maximum(d2, 1e-300))


class LocalTPS:
    """Tiled local thin-plate-spline interpolant of scattered values (see the module docstring).

    pts (n, 2) distinct points, vals (n,), spacing: the data's cell size (sets the tile side).
    """

    def __init__(self, pts: np.ndarray, vals: np.ndarray, spacing: float, tile: float = 3.0,
                 neighbors: int = 64):
        pts = np.asarray(pts, dtype=np.float64)
        vals = np.asarray(vals, dtype=np.float64)
        n = pts.shape[0]
        if n < 3:
            raise ValueError(f"a thin-plate spline needs at least 3 valid data points, got {n}")
        centred = pts - pts.mean(axis=0)
        if np.linalg.matrix_rank(centred, tol=1e-9 * max(1.0, np.abs(centred).max())) < 2:
            raise ValueError("the valid data points are collinear; a 2-D interpolant needs more")
        if not (tile > 0 and spacing > 0 and int(neighbors) >= 3):
            raise ValueError("tile and spacing must be > 0 and neighbors >= 3")
        self.L = float(tile) * float(spacing)
        self.origin = pts.min(axis=0)
        extent = pts.max(axis=0) - self.origin
        self.nt = np.maximum(1, np.ceil(extent / self.L - 1e-9).astype(int))  # tiles per axis
        ia, ib = np.meshgrid(np.arange(self.nt[0]), np.arange(self.nt[1]))
        self.centres = self.origin + (np.column_stack((ia.ravel(), ib.ravel())) + 0.5) * self.L
        m = int(min(neighbors, n))
        _, idx = cKDTree(pts).query(self.centres, k=m)
        idx = idx.reshape(len(self.centres), m)
        # (T, m) local coordinates of each tile's data, one contiguous array per axis
        self.ux = (pts[idx, 0] - self.centres[:, :1]) / self.L
        self.uy = (pts[idx, 1] - self.centres[:, 1:]) / self.L
        self.c = np.empty((len(self.centres), m))
        self.a = np.empty((len(self.centres), 3))
        for s in range(0, len(self.centres), _TILE_CHUNK):
            ux, uy = self.ux[s:s + _TILE_CHUNK], self.uy[s:s + _TILE_CHUNK]
            b = ux.shape[0]
            A = np.zeros((b, m + 3, m + 3))
            A[:, :m, :m] = _tps(_sqdist(ux[:, :, None], uy[:, :, None], ux[:, None, :],
                                        uy[:, None, :]))
            A[:, :m, m] = A[:, m, :m] = 1.0
            A[:, :m, m + 1], A[:, :m, m + 2] = ux, uy
            A[:, m + 1, :m], A[:, m + 2, :m] = ux, uy
            rhs = np.zeros((b, m + 3))
            rhs[:, :m] = vals[idx[s:s + b]]
            try:
                sol = np.linalg.solve(A, rhs[..., None])[..., 0]
            except np.linalg.LinAlgError:
                raise ValueError("the local interpolation system is singular: the valid data are "
                                 "too sparse or locally collinear") from None
            self.c[s:s + b] = sol[:, :m]
            self.a[s:s + b] = sol[:, m:]

    def __call__(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        out = np.empty(x.shape[0])
        for s in range(0, x.shape[0], _CHUNK):  # blocks of points, not single points
            xs = x[s:s + _CHUNK]
            ij = np.clip(np.floor((xs - self.origin) / self.L).astype(np.int64), 0, self.nt - 1)
            t = ij[:, 1] * self.nt[0] + ij[:, 0]
            u = (xs - self.centres[t]) / self.L
            phi = _tps(_sqdist(u[:, :1], u[:, 1:], self.ux[t], self.uy[t]))  # (b, m)
            a = self.a[t]
            out[s:s + _CHUNK] = ((phi * self.c[t]).sum(axis=1) + a[:, 0] + a[:, 1] * u[:, 0]
                                 + a[:, 2] * u[:, 1])
        return out


def _check_axis(name: str, a: np.ndarray) -> np.ndarray:
    if a.ndim != 1 or a.size < 2:
        raise ValueError(f"{name} must be a 1-D array of at least 2 values, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite")
    d = np.diff(a)
    if not (np.all(d > 0) or np.all(d < 0)):
        raise ValueError(f"{name} must be strictly monotonic")
    return a


class InterpolatedField(Field):
    """A field from grid values: lon (W,), lat (H,) strictly monotonic, values (H, W) with NaN for
    no data, interpolated by `LocalTPS` through the valid cells.

    box: the field's domain; default the grid's extent. `tile` (cells) and `neighbors` tune the
    local interpolant (see the module docstring).
    """

    def __init__(self, lon, lat, values, name: str, box: Box | None = None, tile: float = 3.0,
                 neighbors: int = 64):
        lon = _check_axis("lon", np.asarray(lon, dtype=np.float64))
        lat = _check_axis("lat", np.asarray(lat, dtype=np.float64))
        values = np.asarray(values, dtype=np.float64)
        if values.shape != (lat.size, lon.size):
            raise ValueError(f"values must have shape (H, W) = ({lat.size}, {lon.size}) to match "
                             f"lat and lon, got {values.shape}")
        if np.any(np.isinf(values)):
            raise ValueError("values must be finite or NaN (no data); found infinities")
        valid = ~np.isnan(values)
        if not valid.any():
            raise ValueError("values hold no valid (non-NaN) data")
        if box is None:
            box = Box(lon.min(), lon.max(), lat.min(), lat.max())
        super().__init__(name, box)
        lon2, lat2 = np.meshgrid(lon, lat)
        pts = np.column_stack((lon2[valid], lat2[valid]))
        spacing = max(np.median(np.abs(np.diff(lon))), np.median(np.abs(np.diff(lat))))
        self.n_data = int(valid.sum())
        # the data as given (NaN = no data), for plots of where data was missing
        self.data_lon, self.data_lat, self.data_values = lon.copy(), lat.copy(), values.copy()
        for a in (self.data_lon, self.data_lat, self.data_values):
            a.flags.writeable = False
        self._interp = LocalTPS(pts, values[valid], spacing, tile=tile, neighbors=neighbors)

    def _values(self, pts: np.ndarray) -> np.ndarray:
        return self._interp(pts)


def _fail(path, what: str) -> NoReturn:
    raise FieldSpecError(f"{path}: {what}")


def load_npz(path) -> InterpolatedField:
    """A user's grid field from an .npz with arrays lon (W), lat (H), values (H x W), NaN = no data.

    lon and lat must be strictly monotonic (either direction); values finite or NaN. The field's
    box is the grid's extent. Raises FieldSpecError naming the file on any problem.
    """
    path = Path(path)
    try:  # numpy reads anything but a zip as a pickle and advises allow_pickle: never
        with open(path, "rb") as f:
            magic = f.read(4)
    except OSError as e:
        _fail(path, f"cannot read as .npz ({e.strerror or e})")
    if magic != b"PK\x03\x04":
        _fail(path, "cannot read as .npz: not a zip of .npy arrays "
                    "(numpy.savez(path, lon=..., lat=..., values=...) writes one)")
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in ("lon", "lat", "values") if k not in z.files]
            if missing:
                _fail(path, f"missing array(s) {', '.join(missing)}; an npz field needs lon (W), "
                            f"lat (H) and values (H x W)")
            arrs = {k: z[k] for k in ("lon", "lat", "values")}
    except FieldSpecError:
        raise
    except (OSError, ValueError, EOFError) as e:
        why = str(e).splitlines()[0] if str(e) else type(e).__name__
        if "pickle" in why:  # an object array inside the zip: never loaded
            why = "it holds object arrays; an npz field holds numeric arrays only"
        _fail(path, f"cannot read as .npz ({why})")
    for k, a in arrs.items():
        if not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
            _fail(path, f"array {k} must be numeric, got dtype {a.dtype}")
    try:
        return InterpolatedField(arrs["lon"], arrs["lat"], arrs["values"], name=f"grid:{path.name}")
    except ValueError as e:
        _fail(path, str(e))
