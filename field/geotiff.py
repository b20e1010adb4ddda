"""Reading the GeoTIFFs a NASA Earth Observations (NEO) user downloads: values and georeferencing.

NEO offers each chlorophyll-a product (MY1DMW_CHLORA 8-day, MY1DMM_CHLORA monthly) as a
"floating point" GeoTIFF (float32 mg/m^3, 99999.0 = no data) and as a palette GeoTIFF (uint8
index i with a colour map; i = 255 is no data, otherwise 0.01 * 10^(0.01524 i) mg/m^3, the
product's log scale: 0.01 to 74.3 mg/m^3 in 254 steps). Both are LZW-compressed, big-endian,
3600 x 1800 cells of 0.1 deg (measured on the files in shared/data/neo, see its README).

The pixels are decoded by tifffile (with imagecodecs for LZW; docs/fields.md says why this reader).
The georeferencing is read here from the raw GeoTIFF tags (GeoTIFF 1.1, OGC 19-008r4), not taken
on trust from a library's interpretation:

- ModelTransformationTag (34264), a 4 x 4 row-major matrix M: (lon, lat) of raster point (x, y)
  = (M[0] x + M[1] y + M[3], M[4] x + M[5] y + M[7]). M[1] or M[4] != 0 is a rotated or sheared
  raster and is refused.
- otherwise ModelTiepointTag (33922) (I, J, K, X, Y, Z) with ModelPixelScaleTag (33550)
  (Sx, Sy, Sz): lon = X + (x - I) Sx, lat = Y - (y - J) Sy (one tie point only; several tie
  points describe a warped raster and are refused).
- GeoKeyDirectoryTag (34735): the CRS must be geographic EPSG:4326 (GeographicTypeGeoKey 2048 =
  4326, no ProjectedCSTypeGeoKey 3072, GTModelTypeGeoKey 1024 = 2 if given, GeogAngularUnitsGeoKey
  2054 = 9102 degree if given). GTRasterTypeGeoKey (1025) = 1 PixelIsArea (the default): raster
  point (c, r) is a cell's corner, its centre is (c + 1/2, r + 1/2); = 2 PixelIsPoint: (c, r) is
  the centre.

For NEO's files this gives the centre of row r, column c at (-180 + 0.1 c + 0.05,
90 - 0.1 r - 0.05). Longitudes are wrapped to [-180, 180), so a 0..360 raster works too.
Any problem raises FieldSpecError with one line naming the file.
"""
from __future__ import annotations

import logging
import math
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import NoReturn

import numpy as np

from field.box import Box
from field.errors import FieldSpecError

#: the first four bytes of a classic (42) or BigTIFF (43) file, little- or big-endian
TIFF_MAGICS = (b"II*\x00", b"MM\x00*", b"II+\x00", b"MM\x00+")
#: NEO's no-data value in floating-point files (and CSVs)
NEO_NODATA = 99999.0
#: NEO palette files: index 255 is no data
NEO_PALETTE_NODATA = 255
#: a NEO 0.1-deg global raster has 6.48 M cells; refuse files claiming far more before decoding
MAX_CELLS = 64_000_000

_TAG_TRANSFORM, _TAG_TIEPOINT, _TAG_SCALE, _TAG_GEOKEYS, _TAG_GDAL_NODATA = (
    34264, 33922, 33550, 34735, 42113)
_KEY_MODEL, _KEY_RASTER, _KEY_GEOGRAPHIC, _KEY_ANGULAR, _KEY_PROJECTED = 1024, 1025, 2048, 2054, 3072


def neo_index_to_mg(index) -> np.ndarray:
    """NEO chlorophyll palette index i (0..254) -> mg/m^3: 0.01 * 10^(0.01524 i)."""
    return 0.01 * 10.0 ** (0.01524 * np.asarray(index, dtype=np.float64))


def is_tiff(head: bytes) -> bool:
    """Whether a file starting with `head` is a TIFF (by its magic number)."""
    return head[:4] in TIFF_MAGICS


@dataclass(frozen=True)
class Raster:
    """Cells of a geographic raster near a box: centres lon (W,), lat (H,) in degrees (lon
    wrapped to [-180, 180), either order), values (H, W) float64 in mg/m^3 with NaN = no data,
    `res` the cell size (deg), `encoding` "float" or "palette"."""

    lon: np.ndarray
    lat: np.ndarray
    values: np.ndarray
    res: float
    encoding: str


def _fail(path, what: str) -> NoReturn:
    raise FieldSpecError(f"{path}: {what}")


@contextmanager
def _captured_tifffile_log():
    """Collect tifffile's log records instead of letting them reach stderr: a bad file must give
    one line, and tifffile logs harmless warnings too (e.g. NEO palette files' GDAL_NODATA "0.0"
    does not parse as its integer type)."""
    log = logging.getLogger("tifffile")
    records: list[logging.LogRecord] = []

    class _Keep(logging.Handler):
        def emit(self, record):
            records.append(record)

    handler, propagate = _Keep(logging.DEBUG), log.propagate
    log.addHandler(handler)
    log.propagate = False
    try:
        yield records
    finally:
        log.removeHandler(handler)
        log.propagate = propagate


def _raise_logged_errors(path, log: list[logging.LogRecord]) -> None:
    errors = [r for r in log if r.levelno >= logging.ERROR]
    if errors:
        _fail(path, f"damaged or truncated TIFF ({' '.join(errors[0].getMessage().split())})")


def _one_line(e: BaseException) -> str:
    text = " ".join(str(e).split())
    return f"{type(e).__name__}: {text}" if text else type(e).__name__


def _geokeys(path, directory) -> dict[int, int]:
    """The SHORT-valued keys of a GeoKeyDirectory (header: version, revision, minor, count; then
    count entries (key id, tag location, count, value); location 0 = the value is inline)."""
    d = [int(v) for v in np.asarray(directory).ravel()]
    if len(d) < 4 or len(d) < 4 + 4 * d[3]:
        _fail(path, "malformed GeoKeyDirectoryTag (shorter than its key count)")
    keys = {}
    for i in range(d[3]):
        key, loc, _count, value = d[4 + 4 * i: 8 + 4 * i]
        if loc == 0:
            keys[key] = value
    return keys


def _check_crs(path, page) -> int:
    """Refuse anything but geographic EPSG:4326; returns GTRasterTypeGeoKey (1 area, 2 point)."""
    tag = page.tags.get(_TAG_GEOKEYS)
    if tag is None:
        _fail(path, "no GeoKeyDirectoryTag, so its CRS is unknown; expected EPSG:4326 (WGS 84 "
                    "lon/lat)")
    keys = _geokeys(path, tag.value)
    if _KEY_PROJECTED in keys or keys.get(_KEY_MODEL) == 1:
        _fail(path, f"projected CRS (ProjectedCSTypeGeoKey {keys.get(_KEY_PROJECTED, '?')}); "
                    f"expected geographic EPSG:4326 (WGS 84 lon/lat)")
    if keys.get(_KEY_MODEL, 2) != 2:
        _fail(path, f"GTModelTypeGeoKey {keys[_KEY_MODEL]} is not geographic; expected EPSG:4326")
    gcs = keys.get(_KEY_GEOGRAPHIC)
    if gcs != 4326:
        what = ("no GeographicTypeGeoKey" if gcs is None else
                "a user-defined geographic CRS" if gcs == 32767 else f"CRS EPSG:{gcs}")
        _fail(path, f"{what}; expected EPSG:4326 (WGS 84 lon/lat)")
    if keys.get(_KEY_ANGULAR, 9102) != 9102:
        _fail(path, f"angular unit {keys[_KEY_ANGULAR]} is not degrees (EPSG:9102)")
    raster_type = keys.get(_KEY_RASTER, 1)
    if raster_type not in (1, 2):
        _fail(path, f"GTRasterTypeGeoKey {raster_type} is neither PixelIsArea (1) nor "
                    f"PixelIsPoint (2)")
    return raster_type


def _affine(path, page) -> tuple[float, float, float, float]:
    """(lon0, dlon, lat0, dlat): lon = lon0 + dlon x, lat = lat0 + dlat y at raster point (x, y)."""
    tags = page.tags
    if _TAG_TRANSFORM in tags:
        m = [float(v) for v in np.asarray(tags[_TAG_TRANSFORM].value, dtype=np.float64).ravel()]
        if len(m) != 16:
            _fail(path, f"ModelTransformationTag has {len(m)} values, not 16")
        if m[1] != 0.0 or m[4] != 0.0:
            _fail(path, f"rotated or sheared raster (ModelTransformationTag row terms "
                        f"{m[1]:g}, {m[4]:g}); only north-up lon/lat grids are supported")
        a = (m[3], m[0], m[7], m[5])
    elif _TAG_TIEPOINT in tags and _TAG_SCALE in tags:
        tp = [float(v) for v in np.asarray(tags[_TAG_TIEPOINT].value, dtype=np.float64).ravel()]
        sc = [float(v) for v in np.asarray(tags[_TAG_SCALE].value, dtype=np.float64).ravel()]
        if len(tp) != 6:
            _fail(path, f"{len(tp) // 6} tie points (a warped raster); one tie point with a "
                        f"ModelPixelScaleTag is supported")
        if len(sc) < 2:
            _fail(path, "ModelPixelScaleTag has fewer than 2 values")
        i, j, _, x, y, _ = tp
        a = (x - i * sc[0], sc[0], y + j * sc[1], -sc[1])
    else:
        _fail(path, "no georeferencing: needs ModelTransformationTag, or ModelTiepointTag with "
                    "ModelPixelScaleTag")
    if not all(math.isfinite(v) for v in a) or a[1] == 0.0 or a[3] == 0.0:
        _fail(path, f"degenerate georeferencing (cell size {a[1]:g} x {a[3]:g} deg)")
    return a


def read_neo_geotiff(path, box: Box, margin: float) -> Raster:
    """The cells of a NEO chlorophyll GeoTIFF whose centres lie within `margin` deg of `box`.

    Float files: no data = 99999.0, NaN, or the GDAL_NODATA tag's value. Palette files (8-bit
    with a colour map): 255 = no data, otherwise `neo_index_to_mg`. NEO's palette files carry
    GDAL_NODATA "0.0"; index 0 never occurs in them and NEO's own convention is 255, so that
    tag is not used for palette files. Raises FieldSpecError (one line, naming the file).
    """
    import tifffile  # local: 31 ms of CPU, the GeoTIFF loader's dependency only

    path = Path(path)
    with _captured_tifffile_log() as log:
        try:
            with tifffile.TiffFile(path) as tif:
                page = tif.pages.first if hasattr(tif.pages, "first") else tif.pages[0]
                _raise_logged_errors(path, log)  # e.g. tags pointing past the end of the file
                if page.samplesperpixel != 1 or len(page.shape) != 2:
                    _fail(path, f"not a single-band raster (shape {page.shape}, "
                                f"{page.samplesperpixel} samples per pixel)")
                h, w = page.shape
                if h * w > MAX_CELLS:
                    _fail(path, f"{w} x {h} cells is larger than any NEO raster")
                raster_type = _check_crs(path, page)
                lon0, dlon, lat0, dlat = _affine(path, page)
                dtype = np.dtype(page.dtype)
                palette = page.photometric == 3
                if dtype.kind == "f":
                    encoding = "float"
                elif dtype == np.uint8 and palette:
                    encoding = "palette"
                else:
                    _fail(path, f"{dtype} samples{' with a colour map' if palette else ''}; "
                                f"expected a NEO floating-point (float32) or palette (8-bit with a "
                                f"colour map) GeoTIFF")
                gdal_nodata = None
                if encoding == "float" and _TAG_GDAL_NODATA in page.tags:
                    try:
                        gdal_nodata = float(str(page.tags[_TAG_GDAL_NODATA].value).strip("\x00 "))
                    except ValueError:
                        pass
                data = page.asarray(maxworkers=1)
        except FieldSpecError:
            raise
        except MemoryError:
            _fail(path, "too large to decode")
        except Exception as e:  # noqa: BLE001 - an untrusted file: any decoder failure is bad input
            _fail(path, f"not a readable GeoTIFF, damaged or truncated ({_one_line(e)})")
        _raise_logged_errors(path, log)

    off = 0.5 if raster_type == 1 else 0.0
    lon = (lon0 + dlon * (np.arange(w) + off) + 180.0) % 360.0 - 180.0
    lat = lat0 + dlat * (np.arange(h) + off)
    eps = 1e-9
    cols = np.flatnonzero((lon >= box.lon_min - margin - eps) & (lon <= box.lon_max + margin + eps))
    rows = np.flatnonzero((lat >= box.lat_min - margin - eps) & (lat <= box.lat_max + margin + eps))
    if rows.size == 0 or cols.size == 0:
        _fail(path, f"the raster (lon {lon.min():g}..{lon.max():g}, lat {min(lat[0], lat[-1]):g}.."
                    f"{max(lat[0], lat[-1]):g}) does not reach the box lon {box.lon_min:g}.."
                    f"{box.lon_max:g}, lat {box.lat_min:g}..{box.lat_max:g}")
    block = data[np.ix_(rows, cols)]
    if encoding == "palette":
        vals = np.where(block == NEO_PALETTE_NODATA, np.nan, neo_index_to_mg(block))
    else:
        vals = block.astype(np.float64)
        nodata = (vals == NEO_NODATA) | np.isnan(vals)
        if gdal_nodata is not None:
            nodata |= vals == gdal_nodata
        vals[nodata] = np.nan
        if np.any(np.isinf(vals)) or np.any(vals <= 0):
            _fail(path, "holds values <= 0 or infinite where the box is; a NEO chlorophyll file "
                        "holds mg/m^3 >= 0.01 or 99999.0 for no data")
    return Raster(lon[cols], lat[rows], vals, max(abs(dlon), abs(dlat)), encoding)
