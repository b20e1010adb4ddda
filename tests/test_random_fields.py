"""Random field families `gp:SEED[,lengthscale=L]` and `bumps:SEED[,k=K]` (field/random_fields.py)."""
from __future__ import annotations

import subprocess
import time

import numpy as np
import pytest
from scipy import ndimage
from scipy.interpolate import RectBivariateSpline

from agents.gp.truegp import fit_field_hyper
from field.box import PAPER_BOX
from field.errors import FieldSpecError
from field.random_fields import MIN_PROMINENCE, BumpsField, GPField, _axis_factor
from field.spec import load_field
from tests.conftest import hotspot_cmd

SEEDS = range(50)
_EIGHT = np.ones((3, 3), dtype=bool)


@pytest.fixture(scope="module")
def families():
    """{family: ([fields of seeds 0..49], [construction seconds])}."""
    out = {}
    for cls in (GPField, BumpsField):
        fields, secs = [], []
        for s in SEEDS:
            t0 = time.perf_counter()
            fields.append(cls(s))
            secs.append(time.perf_counter() - t0)
        out[cls.__name__] = (fields, secs)
    return out


def test_axis_factor_is_a_square_root_of_the_se_gram_matrix_and_the_kronecker_identity_holds():
    x = np.linspace(9.0, 35.0, 105)
    A = _axis_factor(9.0, 35.0, 105, 5.0)
    K = np.exp(-0.5 * ((x[:, None] - x[None, :]) / 5.0) ** 2)
    assert np.abs(A @ A.T - K).max() < 1e-12
    # (A (x) B) vec(Z) = vec(A Z B^T) for row-major vec: the draw's tensor-grid form
    rng = np.random.default_rng(0)
    A2, B2, Z = _axis_factor(0.0, 1.0, 4, 0.7), _axis_factor(0.0, 2.0, 5, 0.7), rng.normal(size=(4, 5))
    assert np.allclose(np.kron(A2, B2) @ Z.ravel(), (A2 @ Z @ B2.T).ravel(), atol=1e-14)


def test_gp_draw_recovers_its_lengthscale_when_fitted():
    # the TrueGP fit (30 x 30 noise-free samples) of a draw finds about the lengthscale it was
    # drawn with: the draw is an SE-kernel GP sample, not just some smooth surface
    for ls, lo, hi in ((5.0, 4.0, 6.5), (2.0, 1.6, 2.6)):
        fitted = [np.mean(fit_field_hyper(GPField(s, ls), 30)[1]) for s in range(3)]
        assert lo < np.mean(fitted) < hi, (ls, fitted)


@pytest.mark.parametrize("ls, tol", [(1.0, 1e-3), (5.0, 1e-4)])
def test_gp_spline_between_nodes_is_accurate(ls, tol):
    # a spline through every other node (spacing 2h) predicts the left-out nodes to `tol` of the
    # range; the field's own spline (spacing h) is ~2^4 times closer still
    for s in range(3):
        f = GPField(s, ls)
        G, lat, lon = f.nodes, f.node_grid.lat, f.node_grid.lon
        coarse = RectBivariateSpline(lat[::2], lon[::2], G[::2, ::2], kx=3, ky=3, s=0)
        assert np.abs(coarse(lat[1::2], lon[1::2]) - G[1::2, 1::2]).max() < tol * np.ptp(G)
        # and the field passes through its nodes (normalised)
        lo, span = f._scale
        pts = f.node_grid.points[::97]
        assert np.allclose(f.values(pts), (G.ravel()[::97] - lo) / span, atol=1e-12)


def test_fields_are_normalised_continuous_and_evaluable_anywhere(families):
    rng = np.random.default_rng(5)
    q = rng.uniform([PAPER_BOX.lon_min, PAPER_BOX.lat_min], [PAPER_BOX.lon_max, PAPER_BOX.lat_max],
                    size=(5000, 2))
    for fields, _ in families.values():
        for f in fields[:5]:
            assert f.f_max == 1.0 and f.f_min == 0.0
            v = f.values(q)
            assert v.min() >= -1e-9 and v.max() <= 1 + 1e-9
            # continuity: moving 1e-4 deg changes the value by a Lipschitz-small amount
            dv = np.abs(f.values(q + 1e-4) - v)
            assert dv.max() < 1e-2
            # a point's value is the same alone or in a batch (replays agree with live runs)
            assert f.values(q[7])[0] == v[7]


def test_same_spec_same_field_pinned_reference_values():
    # numbers recorded once (numpy PCG64 streams are platform independent); 1e-9 allows for
    # BLAS/LAPACK rounding on other machines, not for a different draw
    pts = np.array([[-150.0, 20.0], [-140.123, 30.456], [-131.0, 10.5]])
    ref = {"gp:0": [0.287212979012, 0.284388634983, 0.334835876203],
           "gp:7": [0.015011859231, 0.362433091605, 0.490882731983],
           "bumps:0": [0.304271173729, 0.787011637463, 0.450677091912],
           "bumps:7": [0.156493153398, 0.100908411167, 0.002523741931]}
    for spec, vals in ref.items():
        assert np.allclose(load_field(spec).values(pts), vals, atol=1e-9, rtol=0), spec
    assert load_field("gp:0").digest() == GPField(0).digest()  # rebuilt: bit-identical
    assert load_field("bumps:7").digest() == BumpsField(7).digest()


def test_every_field_of_seeds_0_to_49_has_four_prominent_hotspots(families):
    """Independent of Field.hotspots' sweep: at level v - 0.05 below hotspot h (height v), the
    connected component of {f >= level} on a 130 x 130 grid that holds h holds nothing higher
    than h, i.e. h's prominence is at least 0.05 of the range (the families guarantee 0.1 on
    their check grid; half of it allows for the coarser grid here)."""
    for name, (fields, _) in families.items():
        for f in fields:
            hs = f.hotspots(4)
            assert hs.shape == (4, 2), (f.name, hs)
            assert np.allclose(hs[0], f.argmax)
            g = f.grid(130)
            img = g.image(f.truth(130))
            d = np.linalg.norm(hs[:, None] - hs[None], axis=2) + np.eye(4) * 99
            assert d.min() > 1.0, (f.name, hs)
            for h in hs[1:]:
                v = f.values(h)[0]
                lab, _ = ndimage.label(img >= v - MIN_PROMINENCE / 2, structure=_EIGHT)
                r, c = np.argmin(np.abs(g.lat - h[1])), np.argmin(np.abs(g.lon - h[0]))
                assert lab[r, c] > 0 and img[lab == lab[r, c]].max() <= v + 1e-9, (f.name, h)


def test_digests_differ_across_seeds_and_construction_is_cheap(families):
    for name, (fields, secs) in families.items():
        digests = {f.digest() for f in fields}
        assert len(digests) == len(fields), name
        assert np.median(secs) < 0.5 and max(secs) < 3.0, (name, np.median(secs), max(secs))


def test_options_change_the_field_and_canonical_specs_share_one_object():
    assert load_field("gp:3") is load_field(" GP:3 , lengthscale = 5 ")
    assert load_field("bumps:3") is load_field("bumps:3,k=4")
    b8 = load_field("bumps:3,k=8")
    assert b8.name == "bumps:3,k=8" and len(b8.centres) == 8
    assert b8.digest() != load_field("bumps:3").digest()
    g2 = load_field("gp:3,lengthscale=2.5")
    assert g2.name == "gp:3,lengthscale=2.5" and g2.digest() != load_field("gp:3").digest()
    assert g2.hotspots(4).shape == (4, 2)


@pytest.mark.parametrize("spec, what", [
    ("gp:abc", "SEED must be a non-negative integer"),
    ("gp:-1", "SEED must be a non-negative integer"),
    ("gp:", "names no seed"),
    ("gp:1,lengthscale=-1", "lengthscale must be"),
    ("gp:1,lengthscale=nan", "lengthscale must be"),
    ("gp:1,lengthscale=50", "lengthscale must be"),
    ("gp:1,k=4", "unknown option 'k'"),
    ("gp:1,lengthscale=3,lengthscale=4", "given twice"),
    ("bumps:1,k=2", "k must be an integer in"),
    ("bumps:1,k=4.5", "k must be an integer in"),
    ("bumps:1,width=3", "unknown option 'width'"),
    ("bumps:1,k", "NAME=VALUE"),
    ("bumps", "unknown field spec"),
])
def test_malformed_family_specs_raise_one_line(spec, what):
    with pytest.raises(FieldSpecError, match=what) as e:
        load_field(spec)
    assert "\n" not in str(e.value) and spec.split(",")[0] in str(e.value)


def test_malformed_family_specs_exit_2_with_one_line_through_the_cli(tmp_path, capsys):
    from agents.programs.cli import main

    out = tmp_path / "x.png"
    for spec in ["gp:abc", "gp:1,lengthscale=-1", "bumps:1,k=2", "gp:1,colour=red"]:
        assert main(["field", "show", spec, "--out", str(out)]) == 2, spec
        cap = capsys.readouterr()
        assert cap.out == "" and cap.err.count("\n") == 1 and spec in cap.err, (spec, cap)
    # and as a real process: exit 2, one line on stderr, no traceback
    p = subprocess.run(hotspot_cmd("field", "show", "bumps:1,k=2", "--out", str(out)),
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and p.stdout == "" and p.stderr.count("\n") == 1, p
    assert "Traceback" not in p.stderr and "bumps:1,k=2" in p.stderr
    assert not out.exists()
