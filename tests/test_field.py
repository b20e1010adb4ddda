"""Tests of field/: boxes, grids, the synthetic and interpolated fields, loaders, specs, plots."""
from __future__ import annotations

import subprocess
import sys
import warnings

import numpy as np
import pytest
from scipy.interpolate import RBFInterpolator

from field.base import Field
from field.box import PAPER_BOX, Box
from field.grid import Grid
from field.chlorophyll import load_neo_csv
from field.errors import FieldSpecError
from field.interpolated import InterpolatedField, load_npz
from field.spec import load_field
from field.synthetic import BUMP_CENTRES, SyntheticField


# ----- helpers -------------------------------------------------------------------------------
def smooth(lon, lat):
    """A smooth test field with one clear maximum at (-148.5, 31.5) inside the paper box."""
    return (0.1 + 0.02 * np.sin(lon / 3.0) * np.cos(lat / 4.0)
            + 0.08 * np.exp(-((lon + 148.5) ** 2 + (lat - 31.5) ** 2) / 8.0))


def write_neo(path, res, func=smooth, nodata=None, box=None):
    """A NEO-format CSV at `res` deg; cells where `nodata(lon, lat)` is true hold 99999.0.

    With `box`, only cells within 2 deg of it get values (the rest are no-data), which keeps the
    0.1-deg file quick to write.
    """
    W, H = int(round(360 / res)), int(round(180 / res))
    lon = -180.0 + res * (np.arange(W) + 0.5)
    lat = 90.0 - res * (np.arange(H) + 0.5)
    blank = ",".join(["99999.0"] * W)
    cols = np.arange(W) if box is None else np.flatnonzero(
        (lon > box.lon_min - 2) & (lon < box.lon_max + 2))
    rows_with_data = np.arange(H) if box is None else np.flatnonzero(
        (lat > box.lat_min - 2) & (lat < box.lat_max + 2))
    lines = [blank] * H
    for i in rows_with_data:
        v = np.full(W, 99999.0)
        v[cols] = func(lon[cols], np.full(cols.size, lat[i]))
        if nodata is not None:
            v[cols[nodata(lon[cols], np.full(cols.size, lat[i]))]] = 99999.0
        lines[i] = ",".join(f"{x:.9g}" for x in v)
    path.write_text("\n".join(lines) + "\n")
    return path


def holes(lon, lat):
    """Deterministic scattered no-data cells (about 1 in 7) for the loaders' tests."""
    return (np.round(lon * 2).astype(int) * 3 + np.round(lat * 2).astype(int) * 5) % 7 == 0


@pytest.fixture(scope="module")
def synthetic():
    return SyntheticField()


@pytest.fixture(scope="module")
def neo05(tmp_path_factory):
    return write_neo(tmp_path_factory.mktemp("neo") / "neo05.csv", 0.5, nodata=holes)


# ----- Box and Grid --------------------------------------------------------------------------
def test_box_geometry_contains_is_inclusive_and_clip_projects():
    b = Box(-2.0, 1.0, 3.0, 7.0)
    assert (b.width, b.height, b.diagonal) == (3.0, 4.0, 5.0)
    pts = np.array([[-2, 3], [1, 7], [0, 5], [-2.0001, 5], [0, 7.0001]])
    assert b.contains(pts).tolist() == [True, True, True, False, False]
    clipped = b.clip([[-5, 10], [0.5, 4], [3, 0]])
    assert np.array_equal(clipped, [[-2, 7], [0.5, 4], [1, 3]])
    assert b.contains(clipped).all()
    assert PAPER_BOX == Box(-155.5, -129.5, 9.0, 35.0)
    with pytest.raises(ValueError):
        Box(1, 0, 0, 1)
    with pytest.raises(ValueError):
        b.contains(np.zeros((3, 3)))


def test_grid_points_are_row_major_lon_fastest():
    lon, lat = np.array([0.0, 1.0, 2.0, 3.0]), np.array([10.0, 20.0, 30.0])
    g = Grid(lon, lat)
    assert g.shape == (3, 4) and g.size == 12
    for i in range(3):
        for j in range(4):
            assert tuple(g.points[i * 4 + j]) == (lon[j], lat[i])
    img = g.image(np.arange(12))
    assert img[2, 1] == 2 * 4 + 1
    r = Grid.regular(PAPER_BOX, 130)
    assert r.shape == (130, 130)
    assert (r.lon[0], r.lon[-1], r.lat[0], r.lat[-1]) == (-155.5, -129.5, 9.0, 35.0)


# ----- the synthetic field -------------------------------------------------------------------
def test_synthetic_global_max_is_one_at_paper_location_and_min_is_zero(synthetic):
    f = synthetic
    assert f.box == PAPER_BOX
    assert f.f_max == pytest.approx(1.0, abs=1e-12)
    assert np.hypot(*(f.argmax - [-135.6, 29.0])) < 0.05
    assert f.f_min == pytest.approx(0.0, abs=1e-12)
    assert f.range == pytest.approx(1.0, abs=1e-12)
    # the refined extrema really are the extrema: nothing on a dense random sample beats them
    pts = np.random.default_rng(0).uniform([-155.5, 9.0], [-129.5, 35.0], size=(200_000, 2))
    v = f.values(pts)
    assert v.max() <= f.f_max + 1e-12 and v.min() >= f.f_min - 1e-12


def test_synthetic_has_four_separated_hotspots_one_near_the_start(synthetic):
    hs = synthetic.hotspots(4)
    assert hs.shape == (4, 2)
    assert np.array_equal(hs[0], synthetic.argmax)
    # each hotspot is one of the bumps (tails move them only slightly), all four found
    d = np.linalg.norm(hs[:, None, :] - BUMP_CENTRES[None, :, :], axis=-1)
    assert sorted(d.argmin(axis=1).tolist()) == [0, 1, 2, 3] and d.min(axis=1).max() < 0.1
    sep = np.linalg.norm(hs[:, None] - hs[None], axis=-1) + np.eye(4) * 99
    assert sep.min() > 10.0
    assert np.linalg.norm(hs - [-149.0, 16.0], axis=1).min() < 3.0  # the trap
    vals = synthetic.values(hs)
    assert vals[0] == pytest.approx(1.0) and np.all(vals[1:] < 0.9)
    # each is a strict local maximum: a ring of radius 0.2 deg around it is lower
    ang = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    ring = 0.2 * np.column_stack((np.cos(ang), np.sin(ang)))
    for h, fh in zip(hs, vals):
        assert synthetic.values(h + ring).max() < fh


@pytest.fixture(scope="module")
def synthetic_fit(synthetic):
    """The paper's procedure: SE kernel fitted by scikit-learn on the noise-free 30 x 30 grid."""
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

    g = Grid.regular(synthetic.box, 30)
    kernel = (ConstantKernel(1.0) * RBF(length_scale=[1.0, 1.0])
              + WhiteKernel(1e-3, noise_level_bounds=(1e-5, 1.0)))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the noise sits at its 1e-5 bound, as in the paper
        gp = GaussianProcessRegressor(kernel, normalize_y=False, n_restarts_optimizer=0,
                                      random_state=0).fit(g.points, synthetic.values(g.points))
    k = gp.kernel_
    return (float(np.sqrt(k.k1.k1.constant_value)), np.asarray(k.k1.k2.length_scale),
            float(k.k2.noise_level))


def test_synthetic_fitted_hyperparameters_match_the_paper(synthetic_fit):
    """Fitted as the paper did, the field lands near sigma_0 = 0.251, l1 = l2 = 5.04.

    Tolerance +-20%: the paper gives no formula, so the field is a reconstruction matched only on
    the properties it states; the fit is a maximum-likelihood estimate on one 30 x 30 grid whose
    value depends on the bump shapes, not only their widths. Obtained here: signal std 0.252,
    lengthscales 5.04, 5.05, noise 1e-5 (at its bound). Random restarts (2, tried when choosing
    the width) converge to the same optimum, so the test fits once to stay quick.
    """
    std, ls, noise = synthetic_fit
    assert std == pytest.approx(0.251, rel=0.2)
    assert ls.shape == (2,)
    assert ls[0] == pytest.approx(5.04, rel=0.2) and ls[1] == pytest.approx(5.04, rel=0.2)
    assert noise < 1e-3


# ----- Field base behaviour ------------------------------------------------------------------
class Bumps(Field):
    """Sum of isotropic Gaussian bumps on the unit-ish box, for the base class tests."""

    def __init__(self, centres, heights, widths, box=Box(0, 10, 0, 10), name="bumps"):
        super().__init__(name, box)
        self.c, self.h, self.w = map(np.asarray, (centres, heights, widths))

    def _values(self, pts):
        d2 = ((pts[:, None, :] - self.c[None]) ** 2).sum(-1)
        return (self.h * np.exp(-d2 / (2 * self.w ** 2))).sum(-1)


def test_hotspots_rank_by_prominence_not_height():
    # a tall bump on the global peak's shoulder (little prominence) and a lower, isolated one
    f = Bumps([(3, 3), (4.6, 3), (8, 8)], [1.0, 0.7, 0.5], [0.8, 0.5, 0.6])
    f.FINE_N = 200
    hs = f.hotspots(3)
    assert np.linalg.norm(hs[0] - [3, 3]) < 0.2
    assert np.linalg.norm(hs[1] - [8, 8]) < 0.1    # lower but more prominent
    assert np.linalg.norm(hs[2] - [4.6, 3]) < 0.3  # higher, but on the shoulder
    assert f.values(hs[2])[0] > f.values(hs[1])[0]


def test_hotspots_returns_fewer_rows_when_the_field_has_fewer_peaks():
    f = Bumps([(5, 5)], [1.0], [2.0])
    f.FINE_N = 100
    hs = f.hotspots(4)
    assert hs.shape == (1, 2) and np.linalg.norm(hs[0] - [5, 5]) < 1e-4


def test_truth_grid_and_digest(synthetic):
    t = synthetic.truth(130)
    assert t is synthetic.truth(130) and not t.flags.writeable
    assert np.array_equal(t, synthetic.values(synthetic.grid(130).points))
    assert synthetic.grid(130) is synthetic.grid(130)
    d = synthetic.digest()
    assert len(d) == 16 and int(d, 16) >= 0
    assert SyntheticField().digest() == d
    other = Bumps([(5, 5)], [1.0], [2.0], box=PAPER_BOX, name="synthetic")
    assert other.digest() != d
    with pytest.raises(ValueError):
        synthetic.values(np.array([[np.nan, 0.0]]))


def test_values_are_bitwise_the_same_alone_or_in_a_batch(synthetic):
    """Live runs evaluate the sensor one point at a time, metrics and replays in batches."""
    lon, lat = np.linspace(-150, -140, 41), np.linspace(20, 28, 33)
    interp = InterpolatedField(lon, lat, smooth(lon[None, :], lat[:, None]), name="g")
    rng = np.random.default_rng(5)
    for f in (synthetic, interp):
        b = f.box
        pts = rng.uniform([b.lon_min, b.lat_min], [b.lon_max, b.lat_max], size=(5000, 2))
        batch = f.values(pts)
        alone = np.array([f.values(p)[0] for p in pts])
        assert np.array_equal(batch, alone)


# ----- interpolated fields -------------------------------------------------------------------
def test_local_tps_equals_scipy_thin_plate_spline_when_it_holds_all_points():
    lon, lat = np.linspace(0, 6, 7), np.linspace(0, 5, 6)
    vals = np.sin(lon[None, :]) + np.cos(lat[:, None] / 2)
    vals[2, 3] = np.nan
    f = InterpolatedField(lon, lat, vals, name="tiny")  # 41 points < 64 neighbours
    L2, A2 = np.meshgrid(lon, lat)
    ok = ~np.isnan(vals)
    ref = RBFInterpolator(np.column_stack((L2[ok], A2[ok])), vals[ok],
                          kernel="thin_plate_spline", degree=1)
    q = np.random.default_rng(1).uniform([0, 0], [6, 5], size=(500, 2))
    assert np.allclose(f.values(q), ref(q), atol=1e-8, rtol=0)


def test_interpolated_field_passes_through_data_and_is_accurate_between(tmp_path):
    lon, lat = np.linspace(-150, -140, 41), np.linspace(20, 28, 33)  # 0.25 deg, > 64 points
    vals = smooth(lon[None, :], lat[:, None])
    f = InterpolatedField(lon, lat, vals, name="g")
    L2, A2 = np.meshgrid(lon, lat)
    assert np.allclose(f.values(np.column_stack((L2.ravel(), A2.ravel()))), vals.ravel(),
                       atol=1e-9, rtol=0)
    q = np.random.default_rng(2).uniform([-150, 20], [-140, 28], size=(20_000, 2))
    err = np.abs(f.values(q) - smooth(q[:, 0], q[:, 1]))
    assert err.max() < 1e-2 * np.ptp(vals) and np.median(err) < 1e-4 * np.ptp(vals)
    assert f.box == Box(-150, -140, 20, 28)


def test_load_neo_csv_05_cuts_the_box_and_interpolates(neo05):
    f = load_neo_csv(neo05)
    assert f.box == PAPER_BOX and f.name == "chlorophyll:neo05.csv"
    # data at cell centres (lon -179.75 + 0.5 j, lat 89.75 - 0.5 i) are reproduced exactly
    lon_c = np.arange(-155.25, -129.5, 0.5)
    lat_c = np.arange(9.25, 35.0, 0.5)
    L2, A2 = np.meshgrid(lon_c, lat_c)
    valid = ~holes(L2, A2)
    cells = np.column_stack((L2[valid], A2[valid]))
    assert np.allclose(f.values(cells), smooth(cells[:, 0], cells[:, 1]), atol=1e-7)
    # no-data cells are filled by interpolation
    gaps = np.column_stack((L2[~valid], A2[~valid]))
    assert np.abs(f.values(gaps) - smooth(gaps[:, 0], gaps[:, 1])).max() < 5e-3
    assert np.linalg.norm(f.argmax - [-148.5, 31.5]) < 0.3
    assert f.f_max > f.f_min
    assert f.n_data == int(np.sum(~holes(*np.meshgrid(np.arange(-155.75, -129.0, 0.5),
                                                      np.arange(8.75, 35.5, 0.5)))))


def test_load_neo_csv_01_is_averaged_to_the_papers_half_degree_cells(tmp_path):
    box = Box(-140.0, -138.0, 20.0, 22.0)
    p = write_neo(tmp_path / "neo01.csv", 0.1, box=box)
    f = load_neo_csv(p, box=box)
    # 4 x 4 half-degree cells inside plus a one-cell ring, each the mean of its 5 x 5 0.1-deg cells
    assert f.n_data == 6 * 6 and f.cells.shape == (6, 6) and f.inside.sum() == 16
    assert np.allclose(f.cells_lon, np.arange(-140.25, -137.5, 0.5))
    assert np.allclose(f.cells_lat, np.arange(19.75, 22.5, 0.5))
    sub = np.arange(5) * 0.1 - 0.2  # offsets of a cell's 0.1-deg centres from its centre
    for lon, lat in [(-139.75, 20.25), (-138.25, 21.75), (-140.25, 22.25)]:
        expect = smooth(lon + sub[None, :], lat + sub[:, None]).mean()
        assert f.values([[lon, lat]])[0] == pytest.approx(expect, abs=1e-7)
    assert f.source_res == 0.1 and f.encoding == "csv" and f.nodata_fraction == 0.0


@pytest.mark.parametrize("shape", [(360, 719), (359, 720), (100, 200)])
def test_load_neo_csv_rejects_other_shapes(tmp_path, shape):
    p = tmp_path / "bad.csv"
    np.savetxt(p, np.ones(shape), delimiter=",", fmt="%g")
    with pytest.raises(FieldSpecError) as e:
        load_neo_csv(p)
    msg = str(e.value)
    assert "bad.csv" in msg and "720 x 360" in msg and "3600 x 1800" in msg and "\n" not in msg


def test_load_neo_csv_errors_name_the_file(tmp_path):
    empty_box = write_neo(tmp_path / "cloudy.csv", 0.5,
                          nodata=lambda lon, lat: PAPER_BOX.contains(np.column_stack((lon, lat))))
    with pytest.raises(FieldSpecError, match=r"cloudy\.csv.*no valid data inside the box"):
        load_neo_csv(empty_box)
    ragged = tmp_path / "ragged.csv"
    ragged.write_text("\n".join(["1,2,3"] * 359 + ["1,2"]))
    with pytest.raises(FieldSpecError, match="ragged.csv"):
        load_neo_csv(ragged)
    words = tmp_path / "words.csv"
    rows = [",".join(["0.1"] * 720)] * 360
    rows[50] = ",".join(["abc"] * 720)  # row 50 is lat 64.75: outside the box, never parsed
    rows[120] = ",".join(["abc"] * 720)  # lat 29.75: inside
    words.write_text("\n".join(rows))
    with pytest.raises(FieldSpecError, match="words.csv.*not all values are numbers"):
        load_neo_csv(words)
    with pytest.raises(FieldSpecError, match="missing.csv"):
        load_neo_csv(tmp_path / "missing.csv")


def test_load_npz_round_trip_and_descending_lat(tmp_path):
    lon, lat = np.linspace(-10, 10, 21), np.linspace(5, -5, 11)  # lat north to south
    vals = np.exp(-(lon[None, :] ** 2 + lat[:, None] ** 2) / 20)
    vals[0, 0] = np.nan
    p = tmp_path / "mine.npz"
    np.savez(p, lon=lon, lat=lat, values=vals)
    f = load_npz(p)
    assert f.name == "grid:mine.npz" and f.box == Box(-10, 10, -5, 5)
    assert f.values([[2.0, -3.0]])[0] == pytest.approx(vals[8, 12])
    assert np.linalg.norm(f.argmax) < 1e-3


@pytest.mark.parametrize("arrays, what", [
    ({"lon": np.arange(4.0), "lat": np.arange(3.0)}, "missing array"),
    ({"lon": np.arange(4.0), "lat": np.arange(3.0), "values": np.ones((4, 3))}, "shape"),
    ({"lon": np.array([0, 2, 1, 3.0]), "lat": np.arange(3.0), "values": np.ones((3, 4))},
     "monotonic"),
    ({"lon": np.arange(4.0), "lat": np.arange(3.0), "values": np.full((3, 4), np.inf)},
     "finite or NaN"),
    ({"lon": np.arange(4.0), "lat": np.arange(3.0), "values": np.full((3, 4), np.nan)},
     "no valid"),
    ({"lon": np.arange(4.0), "lat": np.arange(3.0), "values": np.array([["a"] * 4] * 3)},
     "numeric"),
])
def test_load_npz_rejects_malformed_files(tmp_path, arrays, what):
    p = tmp_path / "bad.npz"
    np.savez(p, **arrays)
    with pytest.raises(FieldSpecError, match=what) as e:
        load_npz(p)
    assert "bad.npz" in str(e.value) and "\n" not in str(e.value)


def test_load_npz_rejects_a_file_that_is_not_npz(tmp_path):
    p = tmp_path / "junk.npz"
    p.write_bytes(b"this is not a zip archive")
    with pytest.raises(FieldSpecError, match="junk.npz.*cannot read"):
        load_npz(p)


# ----- specs ---------------------------------------------------------------------------------
def test_load_field_specs_and_cache(neo05, tmp_path):
    s = load_field("synthetic")
    assert isinstance(s, SyntheticField) and load_field("synthetic") is s
    c = load_field(f"chlorophyll:{neo05}")
    assert c is load_field(f"chlorophyll:{neo05}") and c.box == PAPER_BOX
    p = tmp_path / "g.npz"
    np.savez(p, lon=np.arange(5.0), lat=np.arange(4.0), values=np.arange(20.0).reshape(4, 5))
    g = load_field(f"grid:{p}")
    assert g.values([[2.0, 1.0]])[0] == pytest.approx(7.0)


@pytest.mark.parametrize("spec, what", [
    ("nonsense", "unknown field spec"),
    ("synthetic:x", "unknown field spec"),
    ("chlorophyll:", "names no file"),
    ("grid:/nonexistent/x.npz", "x.npz: no such file"),
    ("chlorophyll:/nonexistent/y.csv", "y.csv: no such file"),
])
def test_load_field_bad_specs(spec, what):
    with pytest.raises(FieldSpecError, match=what) as e:
        load_field(spec)
    assert "\n" not in str(e.value) and isinstance(e.value, ValueError)


def test_load_field_directory_is_not_a_file(tmp_path):
    with pytest.raises(FieldSpecError, match="not a regular file"):
        load_field(f"grid:{tmp_path}")


# ----- plots ---------------------------------------------------------------------------------
def test_plot_field_writes_png(synthetic, tmp_path):
    from field.plot import plot_field

    out = plot_field(synthetic, tmp_path / "sub" / "f.png",
                     paths=[np.array([[-149, 16], [-148, 16.5]]), np.zeros((0, 2))],
                     mu_grid=synthetic.truth(130) * 0.5, hotspot=(-140, 20), title="t")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ValueError):
        plot_field(synthetic, tmp_path / "g.png", mu_grid=np.zeros(17))


def test_science_modules_do_not_import_matplotlib():
    code = ("import sys, field.box, field.grid, field.base, field.synthetic, field.interpolated, "
            "field.spec, field.metrics, field.errors, field.random_fields, field.chlorophyll, "
            "field.geotiff; assert 'matplotlib' not in sys.modules; "
            "assert 'tifffile' not in sys.modules  # only loading a GeoTIFF imports it")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_synthetic_field_from_the_extrema_cache_is_bit_identical(tmp_path, monkeypatch):
    """The second process to build the synthetic field reads the raw sum's extrema back from
    field/cache.py instead of searching for them: every value, extremum and hotspot the same bits."""
    import numpy as np

    from field import cache, synthetic

    monkeypatch.setattr(cache, "_dir", tmp_path)
    first = synthetic.SyntheticField()
    assert synthetic._raw_extrema_cached(first.box) is not None
    second = synthetic.SyntheticField()
    assert second._fine_cache is None  # the fine search was skipped
    pts = np.random.default_rng(3).uniform([-155.5, 9], [-129.5, 35], (500, 2))
    assert np.array_equal(first.values(pts), second.values(pts))
    assert second._scale == first._scale
    assert np.array_equal(first.argmax, second.argmax) and first.f_max == second.f_max
    assert np.array_equal(first.argmin, second.argmin) and first.f_min == second.f_min
    assert np.array_equal(first.hotspots(4), second.hotspots(4))
    assert np.array_equal(first.truth(30), second.truth(30))
    assert first.digest() == second.digest()
    g1, img1 = first._fine()
    g2, img2 = second._fine()
    assert np.array_equal(img1, img2)
