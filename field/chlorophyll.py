"""The paper's chlorophyll field from what a NASA NEO user downloads (paper section V).

The paper took NEO's MODIS Aqua chlorophyll-a (MY1DMW_CHLORA, 2021-10-08), cut the box lon
-155.5..-129.5, lat 9..35, used it at 0.5 deg and RBF-interpolated it to get the true field.
Here, for any of NEO's downloads (float GeoTIFF, palette GeoTIFF, CSV; `load_chlorophyll`):

1. read the cells near the box, in mg/m^3 with NaN for no data (land, cloud): field/geotiff.py
   for GeoTIFFs (georeferencing from the file's tags), `read_neo_csv` for CSVs;
2. average them to the 0.5-deg grid of the globe (cell edges at -180 + 0.5 k, -90 + 0.5 k) over
   the valid cells in each 0.5-deg cell, c_ij = mean{v : v valid, v's centre in cell ij}
   (`paper_cells`; a raster already 0.5 deg or coarser is used as it is), keeping the cells
   whose centres lie in the box plus a ring of one cell, so the interpolant is supported at the
   box's edges; a 0.5-deg cell with no valid datum is no data;
3. refuse the file if more than half of the 0.5-deg cells inside the box are no data;
4. interpolate the valid cells by the tiled thin-plate spline (field/interpolated.py), which fills
   the no-data cells from their neighbours. TrueGP then fits its kernel on 30 x 30 noise-free
   samples of this field (agents/gp/truegp.py), as for any field.

`chlorophyll:builtin` is a crop of a real 8-day file shipped with the package, and
`chlorophyll:builtin-2015-08`, `-2015-11`, `-2016-02`, `-2016-03` crops of four real monthly
files (field/data/README.md: provenance, licence, sha256).
"""
from __future__ import annotations

import io
import math
from pathlib import Path
from typing import NoReturn

import numpy as np

from field.box import PAPER_BOX, Box
from field.errors import FieldSpecError
from field.geotiff import NEO_NODATA, Raster, is_tiff, read_neo_geotiff
from field.interpolated import InterpolatedField

#: the paper's grid (deg)
PAPER_RES = 0.5
#: refuse a file that leaves more of the box's 0.5-deg cells than this without data
MAX_NODATA_FRACTION = 0.5
#: NEO CSV shapes (rows, columns) -> resolution in degrees
NEO_SHAPES = {(360, 720): 0.5, (1800, 3600): 0.1}
#: the shipped crop of MY1DMW_CHLORA 2015-01-01 (8-day, float), named by `chlorophyll:builtin`
BUILTIN_FILE = "MY1DMW_CHLORA_2015-01-01.paper-box.FLOAT.TIFF"
#: every shipped crop by its spec argument: the 8-day file and four monthly (palette) files
BUILTIN_FILES = {
    "builtin": BUILTIN_FILE,
    "builtin-2015-08": "MY1DMM_CHLORA_2015-08.paper-box.TIFF",
    "builtin-2015-11": "MY1DMM_CHLORA_2015-11.paper-box.TIFF",
    "builtin-2016-02": "MY1DMM_CHLORA_2016-02.paper-box.TIFF",
    "builtin-2016-03": "MY1DMM_CHLORA_2016-03.paper-box.TIFF",
}


def builtin_path(name: str = "builtin") -> Path:
    """The shipped crop `chlorophyll:NAME` names (package data beside this module)."""
    return Path(__file__).resolve().parent / "data" / BUILTIN_FILES[name]


def _fail(path, what: str) -> NoReturn:
    raise FieldSpecError(f"{path}: {what}")


def _box_str(box: Box) -> str:
    return f"lon {box.lon_min:g}..{box.lon_max:g}, lat {box.lat_min:g}..{box.lat_max:g}"


class ChlorophyllField(InterpolatedField):
    """A chlorophyll field (mg/m^3): the interpolant of the 0.5-deg cell means.

    Besides InterpolatedField's attributes: `cells_lon` (W,), `cells_lat` (H,) ascending and
    `cells` (H, W) the 0.5-deg means with NaN = no data (the box plus a one-cell ring),
    `inside` (H, W) which of them lie in the box, `nodata_fraction` of those inside,
    `source` (the file), `encoding` ("float", "palette" or "csv"), `source_res` (deg).
    """

    units = "mg/m^3"

    def __init__(self, lon, lat, cells, inside, name: str, box: Box, source: str,
                 encoding: str, source_res: float):
        super().__init__(lon, lat, cells, name=name, box=box)
        self.cells_lon, self.cells_lat, self.cells = self.data_lon, self.data_lat, self.data_values
        inside = np.array(inside, dtype=bool)
        inside.flags.writeable = False
        self.inside = inside
        self.nodata_fraction = float(np.isnan(self.cells)[inside].mean())
        self.source, self.encoding, self.source_res = str(source), encoding, float(source_res)

    @property
    def caption(self) -> str:
        """One line for plots: the source and where data was missing."""
        return (f"{Path(self.source).name} ({self.encoding}, {self.source_res:g} deg) in "
                f"{self.units}; {100 * self.nodata_fraction:.1f}% of the box's "
                f"{PAPER_RES:g}-deg cells without data (hatched)")


def paper_cells(r: Raster, box: Box, res: float = PAPER_RES):
    """Means of the valid cells of `r` on the globe's `res`-deg grid over `box` plus one cell.

    Returns (lon (W,), lat (H,) ascending cell centres, means (H, W) with NaN where a cell holds
    no valid datum, inside (H, W) bool: centre in the box). A raster of cells `res` or coarser
    is returned as it is (sorted, cropped to the box plus one of its cells).
    """
    eps = 1e-9
    if r.res >= res - eps:
        cl, rl = np.argsort(r.lon), np.argsort(r.lat)
        lon, lat, v = r.lon[cl], r.lat[rl], r.values[np.ix_(rl, cl)]
        keep_c = (lon >= box.lon_min - r.res - eps) & (lon <= box.lon_max + r.res + eps)
        keep_r = (lat >= box.lat_min - r.res - eps) & (lat <= box.lat_max + r.res + eps)
        lon, lat, means = lon[keep_c], lat[keep_r], v[np.ix_(keep_r, keep_c)]
    else:
        # bins k with centre -180 + res (k + 1/2) within one bin of the box (same for lat, -90)
        kx0 = math.ceil((box.lon_min - res + 180.0) / res - 0.5 - eps)
        kx1 = math.floor((box.lon_max + res + 180.0) / res - 0.5 + eps)
        ky0 = math.ceil((box.lat_min - res + 90.0) / res - 0.5 - eps)
        ky1 = math.floor((box.lat_max + res + 90.0) / res - 0.5 + eps)
        nx, ny = kx1 - kx0 + 1, ky1 - ky0 + 1
        lon = -180.0 + res * (np.arange(kx0, kx1 + 1) + 0.5)
        lat = -90.0 + res * (np.arange(ky0, ky1 + 1) + 0.5)
        bx = np.floor((r.lon + 180.0) / res).astype(np.int64) - kx0  # (W,) bin of each column
        by = np.floor((r.lat + 90.0) / res).astype(np.int64) - ky0  # (H,) bin of each row
        ok = (~np.isnan(r.values) & ((bx >= 0) & (bx < nx))[None, :]
              & ((by >= 0) & (by < ny))[:, None])
        flat = (by[:, None] * nx + bx[None, :])[ok]
        sums = np.bincount(flat, weights=r.values[ok], minlength=nx * ny).reshape(ny, nx)
        counts = np.bincount(flat, minlength=nx * ny).reshape(ny, nx)
        means = np.full((ny, nx), np.nan)
        np.divide(sums, counts, out=means, where=counts > 0)
    inside = ((lat[:, None] >= box.lat_min - eps) & (lat[:, None] <= box.lat_max + eps)
              & (lon[None, :] >= box.lon_min - eps) & (lon[None, :] <= box.lon_max + eps))
    return lon, lat, means, inside


def read_neo_csv(path, box: Box, margin: float, raw: bytes | None = None) -> Raster:
    """The cells of a NEO CSV whose centres lie within max(margin, res) deg of `box`.

    Format: headerless comma-separated floats, rows north to south, columns west to east, values
    at cell centres, the first centred half a cell from (-180, 90); 99999.0 = no data; 720 x 360
    values at 0.5 deg or 3600 x 1800 at 0.1 deg (resolution from the shape). Only the rows near
    the box are parsed.
    """
    path = Path(path)
    if raw is None:
        try:
            raw = path.read_bytes()
        except OSError as e:
            _fail(path, f"cannot read NEO CSV ({e.strerror or e})")
    if b"\x00" in raw[:4096]:
        _fail(path, "neither a GeoTIFF (no TIFF header) nor a NEO CSV (binary data)")
    lines = [ln.strip().rstrip(b",") for ln in raw.splitlines()]
    while lines and not lines[-1]:
        lines.pop()
    if not lines:
        _fail(path, "empty file, expected a NEO CSV or GeoTIFF")
    ncols = {ln.count(b",") + 1 for ln in lines}
    shape = (len(lines), ncols.pop() if len(ncols) == 1 else -1)
    if shape not in NEO_SHAPES:
        got = (f"{shape[1]} x {shape[0]}" if shape[1] > 0
               else f"{len(lines)} rows of unequal length")
        _fail(path, f"a NEO CSV must hold 720 x 360 values (0.5 deg) or 3600 x 1800 (0.1 deg), "
                    f"columns x rows; got {got}")
    res = NEO_SHAPES[shape]
    m = max(margin, res) + 1e-9
    lat_c = 90.0 - res * (np.arange(shape[0]) + 0.5)
    lon_c = -180.0 + res * (np.arange(shape[1]) + 0.5)
    rows = np.flatnonzero((lat_c >= box.lat_min - m) & (lat_c <= box.lat_max + m))
    cols = np.flatnonzero((lon_c >= box.lon_min - m) & (lon_c <= box.lon_max + m))
    if rows.size == 0 or cols.size == 0:
        _fail(path, f"the box {_box_str(box)} lies outside the globe's grid")
    try:
        block = np.loadtxt(io.BytesIO(b"\n".join(lines[r] for r in rows)), delimiter=",",
                           dtype=np.float64, ndmin=2)
    except ValueError as e:
        _fail(path, f"malformed NEO CSV, not all values are numbers ({str(e).splitlines()[0]})")
    vals = block[:, cols]
    vals[(vals == NEO_NODATA) | ~np.isfinite(vals)] = np.nan
    return Raster(lon_c[cols], lat_c[rows], vals, res, "csv")


def load_chlorophyll(path, box: Box = PAPER_BOX, name: str | None = None) -> ChlorophyllField:
    """The chlorophyll field of a NEO file (GeoTIFF float or palette, or CSV; told apart by the
    TIFF header), processed as the module docstring says. Raises FieldSpecError (one line,
    naming the file) for a file that is not such a raster, a rotated or non-EPSG:4326 raster,
    or one that leaves more than half of the box's 0.5-deg cells without data."""
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            head = fh.read(8)
    except OSError as e:
        _fail(path, f"cannot read ({e.strerror or e})")
    if is_tiff(head):
        raster = read_neo_geotiff(path, box, margin=PAPER_RES)
    elif path.suffix.lower() in (".tif", ".tiff"):
        _fail(path, f"not a TIFF file (starts with {head[:4]!r}, not a TIFF header)")
    else:
        raster = read_neo_csv(path, box, margin=PAPER_RES)
    return _field_from(path, raster, box, name)


def load_neo_csv(path, box: Box = PAPER_BOX) -> ChlorophyllField:
    """A NEO CSV as a chlorophyll field (`load_chlorophyll` for a file known to be a CSV)."""
    return _field_from(Path(path), read_neo_csv(path, box, margin=PAPER_RES), box, None)


def _field_from(path: Path, raster: Raster, box: Box, name: str | None) -> ChlorophyllField:
    """Steps 2 to 4 of the module docstring."""
    lon, lat, cells, inside = paper_cells(raster, box)
    missing = np.isnan(cells)[inside]
    if missing.size == 0:
        _fail(path, f"no {PAPER_RES:g}-deg cell lies inside the box {_box_str(box)}")
    if missing.all():
        _fail(path, f"no valid data inside the box {_box_str(box)} (every cell there is no "
                    f"data: land or cloud)")
    if missing.mean() > MAX_NODATA_FRACTION:
        _fail(path, f"{100 * missing.mean():.1f}% of the box's {PAPER_RES:g}-deg cells hold no "
                    f"data (land or cloud), more than half ({_box_str(box)})")
    try:
        return ChlorophyllField(lon, lat, cells, inside, name or f"chlorophyll:{path.name}", box,
                                source=str(path), encoding=raster.encoding,
                                source_res=raster.res)
    except ValueError as e:
        _fail(path, str(e))
