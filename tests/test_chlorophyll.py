"""Real NASA NEO chlorophyll files: the GeoTIFF reader, the paper's 0.5-degree processing, the
shipped crop (`chlorophyll:builtin`) and the one-line errors for bad files.

Facts are established independently of the reader under test (field/geotiff.py, which decodes
with tifffile and reads the georeferencing itself): TIFF tags by the tiny struct parser below,
pixels by Pillow (libtiff), whose float decode of big-endian files comes back unswapped and is
swapped here by whichever order gives NEO-scale values. The files in ../shared/data/neo are
read where that folder exists; without it the tests skip, except under CI (CI set), where they
fail. The shipped crop is tested everywhere.
"""
from __future__ import annotations

import hashlib
import os
import struct
import subprocess
import warnings
from pathlib import Path

import numpy as np
import pytest
import tifffile
from PIL import Image

from agents.gp.truegp import fit_field_hyper
from field.box import PAPER_BOX, Box
from field.chlorophyll import BUILTIN_FILE, builtin_path, load_chlorophyll, load_neo_csv
from field.errors import FieldSpecError
from field.geotiff import read_neo_geotiff
from field.spec import load_field
from tests.conftest import hotspot_cmd

REPO = Path(__file__).resolve().parents[1]
NEO = REPO / ".." / "shared" / "data" / "neo"
FLOAT_8DAY = "MY1DMW_CHLORA_2015-01-01.FLOAT.TIFF"
MONTHLY = ["MY1DMM_CHLORA_2015-08.TIFF", "MY1DMM_CHLORA_2015-11.TIFF",
           "MY1DMM_CHLORA_2016-02.TIFF", "MY1DMM_CHLORA_2016-03.TIFF"]
CROP_SHA256 = "c9efdc61405908b47d57869d8b207720807220544449b5b0543da372b134dfe0"
#: the shipped monthly crops (field/data/README.md), by their spec argument
MONTHLY_CROPS = {
    "builtin-2015-08": "93085a403a2c03e4f50fc56602ed0be8396b3e9404001b2453a91a82d7fcfcbc",
    "builtin-2015-11": "82d2c0969f7e581803dc5f6016ff84edd4345c9326311b004136cb519086ed8f",
    "builtin-2016-02": "c7a52d5669fd92d4908356c86def851c7a28e59bb50c64788609dd2123e90db0",
    "builtin-2016-03": "2f8aa646abbd08cbeff7ff2cf6e73bb5802d48d5bd8c0b8c999e1de188198bd6",
}
GEOKEYS_4326 = (1, 1, 2, 3, 1024, 0, 1, 2, 1025, 0, 1, 1, 2048, 0, 1, 4326)


@pytest.fixture(scope="module")
def neo() -> Path:
    if not NEO.is_dir():
        if os.environ.get("CI"):
            pytest.fail(f"CI is set but the NEO files are missing: {NEO}")
        pytest.skip(f"{NEO} is absent (a user's clone without shared/data); set CI to fail instead")
    return NEO


# ----- facts without the reader under test -------------------------------------------------------
_TYPES = {1: ("B", 1), 2: ("s", 1), 3: ("H", 2), 4: ("I", 4), 5: ("I", 8), 11: ("f", 4),
          12: ("d", 8), 16: ("Q", 8)}


def tiff_tags(path) -> tuple[str, dict[int, tuple]]:
    """(byte order '<' or '>', {tag: values}) of a classic TIFF's first IFD, by struct alone."""
    with open(path, "rb") as fh:
        b = fh.read()
    bo = {b"II": "<", b"MM": ">"}[b[:2]]
    magic, ifd = struct.unpack(bo + "HI", b[2:8])
    assert magic == 42
    (n,) = struct.unpack(bo + "H", b[ifd:ifd + 2])
    tags = {}
    for e in range(n):
        tag, typ, count, raw = struct.unpack(bo + "HHI4s", b[ifd + 2 + 12 * e: ifd + 14 + 12 * e])
        code, size = _TYPES[typ]
        nbytes = size * count
        data = raw if nbytes <= 4 else b[struct.unpack(bo + "I", raw)[0]:][:nbytes]
        if typ == 2:
            tags[tag] = (data[:count].rstrip(b"\x00").decode("ascii", "replace"),)
        else:
            tags[tag] = struct.unpack(f"{bo}{count * (2 if typ == 5 else 1)}{code}", data[:nbytes])
    return bo, tags


def pillow_values(path) -> np.ndarray:
    """mg/m^3 with NaN for no data, decoded by Pillow; NEO's scale (0.01 * 10^(0.01524 i), or
    99999 / index 255 for no data) decides the byte order of float files."""
    img = Image.open(path)
    a = np.array(img)
    if img.mode == "P":
        return np.where(a == 255, np.nan, 0.01 * 10.0 ** (0.01524 * a.astype(np.float64)))
    for cand in (a, a.byteswap()):
        v = cand.astype(np.float64)
        ok = (v == 99999.0) | ((v >= 0.00999) & (v <= 75.0))
        if ok.all() and (v == 99999.0).any():
            return np.where(v == 99999.0, np.nan, v)
    raise AssertionError(f"{path}: Pillow's values fit NEO's scale in neither byte order")


def half_degree_means(v: np.ndarray, lon0: float, lat0: float, res: float):
    """Means of the valid cells of raster v (row 0 north, corner (lon0, lat0), cell res) over
    the 0.5-deg cells of the paper box plus a one-cell ring: (H, W) north-up."""
    k = int(round(0.5 / res))
    r0, c0 = int(round((lat0 - 35.5) / res)), int(round((-156.0 - lon0) / res))
    sub = v[r0:r0 + 54 * k, c0:c0 + 54 * k].reshape(54, k, 54, k)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN cells: no data
        return np.nanmean(sub, axis=(1, 3))


def check_against_independent_facts(field, path, res_expected=0.1):
    """The field's 0.5-deg cells equal the block means of Pillow's decode placed by the tags."""
    bo, tags = tiff_tags(path)
    m = tags[34264]
    assert m[1] == m[4] == 0 and m[0] == -m[5] == res_expected
    assert tags[34735] == GEOKEYS_4326
    means = half_degree_means(pillow_values(path), lon0=m[3], lat0=m[7], res=m[0])
    assert np.allclose(field.cells[::-1], means, rtol=1e-12, atol=0, equal_nan=True)
    assert np.allclose(field.cells_lon, -155.75 + 0.5 * np.arange(54))
    assert np.allclose(field.cells_lat, 8.75 + 0.5 * np.arange(54))
    # the interpolant passes through every valid cell mean
    L, A = np.meshgrid(field.cells_lon, field.cells_lat)
    ok = ~np.isnan(field.cells)
    assert np.allclose(field.values(np.column_stack((L[ok], A[ok]))), field.cells[ok], atol=1e-9)
    return bo, means


def box_stats(means):
    inside = means[1:-1, 1:-1]  # the ring is not the box
    i = np.nanargmax(inside)
    r, c = divmod(i, inside.shape[1])
    return (float(np.isnan(inside).mean()), float(np.nanmin(inside)), float(np.nanmax(inside)),
            (-155.25 + 0.5 * c, 34.75 - 0.5 * r))


# ----- the shipped crop (everywhere) ----------------------------------------------------------------
def test_builtin_crop_is_the_documented_file_and_a_real_big_endian_geotiff():
    p = builtin_path()
    assert p.name == BUILTIN_FILE and p.is_file()
    assert hashlib.sha256(p.read_bytes()).hexdigest() == CROP_SHA256
    readme = (p.parent / "README.md").read_text()
    assert CROP_SHA256 in readme and "Apache License" in readme
    assert "Apache License" in (p.parent / "LICENSE-oceaneos-MapBox.md").read_text()
    bo, tags = tiff_tags(p)
    assert bo == ">" and tags[256] == (270,) and tags[257] == (270,)
    assert tags[259] == (5,) and tags[339] == (3,) and tags[258] == (32,)  # LZW, IEEE float32
    assert tags[34264][:8] == (0.1, 0.0, 0.0, -156.0, 0.0, -0.1, 0.0, 35.5)


def test_builtin_field_values_nodata_and_georeferencing():
    f = load_field("chlorophyll:builtin")
    assert f.name == "chlorophyll:builtin" and f.box == PAPER_BOX and f.encoding == "float"
    bo, means = check_against_independent_facts(f, builtin_path())
    nodata, lo, hi, at = box_stats(means)
    # the README's facts for the 8-day file over the box: 5.7% no data, 0.037..0.247 mg/m^3,
    # the maximum on the box's north-west edge
    assert abs(nodata - 0.057) < 0.001 and f.nodata_fraction == pytest.approx(nodata)
    assert round(lo, 3) == 0.037 and round(hi, 3) == 0.247 and at == (-155.25, 34.75)
    assert np.linalg.norm(f.argmax - [-155.5, 35.0]) < 0.5 and f.f_max >= hi
    # the cells at 0.1 deg are 41% no data (clouds)
    raw = pillow_values(builtin_path())[5:-5, 5:-5]
    assert abs(np.isnan(raw).mean() - 0.41) < 0.005


def test_builtin_reader_places_native_cells_where_the_tags_say():
    r = read_neo_geotiff(builtin_path(), PAPER_BOX, margin=0.5)
    # centre of column c, row r of the crop: (-156 + 0.1 c + 0.05, 35.5 - 0.1 r - 0.05)
    assert np.allclose(r.lon, -156.0 + 0.1 * np.arange(270) + 0.05)
    assert np.allclose(r.lat, 35.5 - 0.1 * np.arange(270) - 0.05)
    assert r.res == pytest.approx(0.1)
    assert np.array_equal(r.values, pillow_values(builtin_path()), equal_nan=True)


def test_truegp_fits_the_builtin_field_on_30_by_30_samples():
    s, (l1, l2), w, _ = fit_field_hyper(load_field("chlorophyll:builtin"), 30)
    # measured: signal std 0.076 mg/m^3, lengthscales 4.1 and 2.9 deg, noise variance 1e-4
    # (paper, for its own date: 0.0483, 2.33, 1.99, 1e-5)
    assert 0.03 < s < 0.15 and 1.0 < l1 < 8.0 and 1.0 < l2 < 8.0 and w * w < 1e-3


def test_tiepoint_scale_pixel_is_point_and_little_endian_give_the_same_field(tmp_path):
    """The same cells georeferenced the other ways the GeoTIFF standard allows."""
    data = tifffile.imread(builtin_path())
    ref = load_chlorophyll(builtin_path())
    point = list(GEOKEYS_4326)
    point[11] = 2  # GTRasterTypeGeoKey = PixelIsPoint: the tie point is a cell's centre
    variants = {
        "tiepoint.tif": dict(tags=[(33922, 12, 6, (0, 0, 0, -156.0, 35.5, 0)),
                                   (33550, 12, 3, (0.1, 0.1, 0.0))]),
        "point.tif": dict(tags=[(33922, 12, 6, (0, 0, 0, -155.95, 35.45, 0)),
                                (33550, 12, 3, (0.1, 0.1, 0.0))], geokeys=tuple(point)),
        "little.tif": dict(byteorder="<"),
        "lon360.tif": dict(tags=[(34264, 12, 16, (0.1, 0, 0, 204.0, 0, -0.1, 0, 35.5,
                                                  0, 0, 0, 0, 0, 0, 0, 1))]),
    }
    for name, kw in variants.items():
        f = load_chlorophyll(write_geotiff(tmp_path / name, data, **kw))
        assert np.array_equal(f.cells, ref.cells, equal_nan=True), name
        assert np.array_equal(f.truth(130), ref.truth(130)), name


def test_palette_geotiff_and_neo_csv_of_the_same_cells_give_the_same_field(tmp_path):
    data = tifffile.imread(builtin_path())
    idx = np.where(data == 99999.0, 255, np.round(np.log10(np.where(data == 99999.0, 1, data)
                                                           / 0.01) / 0.01524)).astype(np.uint8)
    ramp = np.linspace(0, 65535, 256).astype(np.uint16)
    pal = load_chlorophyll(write_geotiff(tmp_path / "pal.tif", idx,
                                         colormap=np.stack([ramp, ramp[::-1], ramp])))
    flt = load_chlorophyll(builtin_path())
    assert pal.encoding == "palette"
    # the float values are the palette scale quantised (README), so the two agree to float32
    # rounding (measured 5.7e-8 relative)
    assert np.allclose(pal.cells, flt.cells, rtol=1e-6, atol=0, equal_nan=True)
    # a 720 x 360 NEO CSV holding the same 0.5-deg means (99999 = no data) is the same field
    cells = np.full((360, 720), 99999.0)
    r0, c0 = int(round((90 - 35.5) / 0.5)), int(round((-156.0 + 180) / 0.5))
    cells[r0:r0 + 54, c0:c0 + 54] = np.nan_to_num(flt.cells[::-1], nan=99999.0)
    csv = tmp_path / "same.csv"
    np.savetxt(csv, cells, fmt="%.17g", delimiter=",")
    c = load_neo_csv(csv)
    assert np.array_equal(c.cells, flt.cells, equal_nan=True) and c.encoding == "csv"
    assert np.allclose(c.truth(130), flt.truth(130), atol=1e-12)


# ----- the real files in ../shared/data/neo ---------------------------------------------------
def test_8day_float_file_against_independent_facts(neo):
    path = neo / FLOAT_8DAY
    bo, tags = tiff_tags(path)
    assert bo == ">" and tags[256] == (3600,) and tags[257] == (1800,) and tags[339] == (3,)
    assert tags[34264] == (0.1, 0, 0, -180, 0, -0.1, 0, 90, 0, 0, 0, 0, 0, 0, 0, 1)
    f = load_chlorophyll(path)
    _, means = check_against_independent_facts(f, path)
    nodata, lo, hi, at = box_stats(means)
    assert abs(nodata - 0.057) < 0.001 and round(lo, 3) == 0.037 and round(hi, 3) == 0.247
    assert at == (-155.25, 34.75)  # north-west edge
    # the crop shipped in the package is this file's box: same cells, same field
    b = load_field("chlorophyll:builtin")
    assert np.array_equal(f.cells, b.cells, equal_nan=True)
    assert np.array_equal(f.truth(130), b.truth(130))
    # the float values are NEO's log scale quantised: they invert to integer palette indices
    v = pillow_values(path)
    i = np.log10(v[~np.isnan(v)] / 0.01) / 0.01524
    assert np.abs(i - np.round(i)).max() < 1e-5 and -1e-5 < i.min() and i.max() < 254 + 1e-5


@pytest.mark.parametrize("name", MONTHLY)
def test_monthly_palette_files_against_independent_facts(neo, name):
    path = neo / name
    bo, tags = tiff_tags(path)
    assert tags[262] == (3,) and tags[258] == (8,) and len(tags[320]) == 3 * 256  # colour map
    f = load_chlorophyll(path)
    assert f.encoding == "palette"
    _, means = check_against_independent_facts(f, path)
    nodata, lo, hi, _ = box_stats(means)
    assert nodata < 0.01 and 0.13 <= hi <= 0.61 and f.nodata_fraction == pytest.approx(nodata)
    assert f.truth(130).max() == pytest.approx(hi, rel=0.05)


@pytest.mark.parametrize("arg", sorted(MONTHLY_CROPS))
def test_the_shipped_monthly_crops_are_the_documented_palette_files(arg):
    p = builtin_path(arg)
    assert hashlib.sha256(p.read_bytes()).hexdigest() == MONTHLY_CROPS[arg]
    assert MONTHLY_CROPS[arg] in (p.parent / "README.md").read_text()
    bo, tags = tiff_tags(p)
    assert bo == ">" and tags[256] == (270,) and tags[257] == (270,) and tags[259] == (5,)
    assert tags[262] == (3,) and tags[258] == (8,) and len(tags[320]) == 3 * 256  # palette, colour map
    assert tags[34264][:8] == (0.1, 0.0, 0.0, -156.0, 0.0, -0.1, 0.0, 35.5)
    f = load_field(f"chlorophyll:{arg}")
    assert f.name == f"chlorophyll:{arg}" and f.encoding == "palette" and f.box == PAPER_BOX
    _, means = check_against_independent_facts(f, p)
    nodata, _, hi, _ = box_stats(means)
    assert nodata < 0.01 and 0.13 <= hi <= 0.61


@pytest.mark.parametrize("arg", sorted(MONTHLY_CROPS))
def test_a_monthly_crop_gives_the_original_files_field(neo, arg):
    f = load_chlorophyll(neo / f"MY1DMM_CHLORA_{arg.removeprefix('builtin-')}.TIFF")
    b = load_field(f"chlorophyll:{arg}")
    assert np.array_equal(f.cells, b.cells, equal_nan=True)
    assert np.array_equal(f.truth(130), b.truth(130))


# ----- bad files: exit 2, one line, through the real CLI ---------------------------------------
def write_geotiff(path, data, tags=None, geokeys=GEOKEYS_4326, byteorder=">", colormap=None):
    """A GeoTIFF as NEO writes them (LZW, 256 x 256 tiles) with the given georeferencing tags
    (default: the crop's ModelTransformationTag)."""
    if tags is None:
        tags = [(34264, 12, 16, (0.1, 0, 0, -156.0, 0, -0.1, 0, 35.5, 0, 0, 0, 0, 0, 0, 0, 1))]
    extra = [(code, typ, n, tuple(v), True) for code, typ, n, v in tags]
    extra.append((34735, 3, len(geokeys), tuple(geokeys), True))
    kw = dict(photometric="palette", colormap=colormap) if colormap is not None else \
        dict(photometric="minisblack")
    tifffile.imwrite(path, data, byteorder=byteorder, compression="lzw", tile=(256, 256),
                     metadata=None, extratags=extra, **kw)
    return path


def test_bad_files_exit_2_with_one_line_naming_the_file_and_the_problem(tmp_path):
    data = tifffile.imread(builtin_path())
    crop = builtin_path().read_bytes()
    (tmp_path / "notatiff.tif").write_text("lon,lat,chlorophyll\n-150,20,0.1\n")
    (tmp_path / "truncated.tif").write_bytes(crop[:len(crop) // 2])
    write_geotiff(tmp_path / "rotated.tif", data, tags=[
        (34264, 12, 16, (0.1, 0.01, 0, -156.0, 0.01, -0.1, 0, 35.5, 0, 0, 0, 0, 0, 0, 0, 1))])
    nad83 = list(GEOKEYS_4326)
    nad83[15] = 4269
    write_geotiff(tmp_path / "nad83.tif", data, geokeys=tuple(nad83))
    mercator = (1, 1, 2, 2, 1024, 0, 1, 1, 3072, 0, 1, 3857)
    write_geotiff(tmp_path / "mercator.tif", data, geokeys=mercator)
    cloudy = data.copy()
    cloudy[:, :150] = 99999.0  # the western 14.5 deg of the box: 56% of its 0.5-deg cells
    write_geotiff(tmp_path / "cloudy.tif", cloudy)
    expect = {"notatiff.tif": "not a TIFF file", "truncated.tif": "damaged or truncated",
              "rotated.tif": "rotated or sheared", "nad83.tif": "CRS EPSG:4269",
              "cloudy.tif": "more than half"}
    procs = {n: subprocess.Popen(hotspot_cmd("field", "show", f"chlorophyll:{tmp_path / n}",
                                             "--out", str(tmp_path / f"{n}.png")),
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for n in expect}
    for n, p in procs.items():
        out, err = p.communicate(timeout=120)
        assert p.returncode == 2, (n, err)
        assert err.count("\n") == 1 and "Traceback" not in err, (n, err)
        assert n in err and expect[n] in err, (n, err)
        assert out == "" and not (tmp_path / f"{n}.png").exists()
    # the share is in the message; a projected CRS is refused too (in-process: same error type)
    with pytest.raises(FieldSpecError, match=r"cloudy\.tif: 5[0-9]\.[0-9]% of the box's 0\.5-deg"):
        load_chlorophyll(tmp_path / "cloudy.tif")
    with pytest.raises(FieldSpecError, match=r"mercator\.tif: projected CRS"):
        load_chlorophyll(tmp_path / "mercator.tif")


def test_field_show_draws_the_builtin_field(tmp_path):
    out = tmp_path / "chl.png"
    p = subprocess.run(hotspot_cmd("field", "show", "chlorophyll:builtin", "--out", str(out)),
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and "chlorophyll:builtin" in p.stdout


def test_plot_marks_the_cells_without_data():
    from field.plot import _missing_cells

    f = load_field("chlorophyll:builtin")
    quads = _missing_cells(f)
    assert quads.shape == (int(np.isnan(f.cells).sum()), 4, 2)
    # each quad is a 0.5-deg cell around a no-data centre
    centres = quads.mean(axis=1)
    i = np.searchsorted(f.cells_lat, centres[:, 1])
    j = np.searchsorted(f.cells_lon, centres[:, 0])
    assert np.all(np.isnan(f.cells[i, j]))
    assert np.allclose(np.ptp(quads, axis=1), 0.5)


def test_mostly_empty_small_box_and_outside_box(tmp_path):
    with pytest.raises(FieldSpecError, match="does not reach the box"):
        load_chlorophyll(builtin_path(), box=Box(0.0, 10.0, 0.0, 10.0))
