"""Random field families `gp:SEED[,lengthscale=L]` and `bumps:SEED[,k=K]` (field/random_fields.py)."""
from __future__ import annotations

import math
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage
from scipy.interpolate import RectBivariateSpline

from agents.gp.truegp import fit_field_hyper
from field.box import PAPER_BOX
from field.errors import FieldSpecError
from field.random_fields import (MIN_PROMINENCE, WRAP, BumpsField, GPField, _axis_spectrum, _exp_neg,
                                 _smooth_len)
from field.spec import load_field
from tests.conftest import hotspot_cmd

SEEDS = range(50)
ROOT = Path(__file__).resolve().parents[1]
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


@pytest.mark.parametrize("n, h, ls", [(105, 0.25, 5.0), (209, 0.125, 1.0), (105, 0.25, 8.0),
                                       (105, 26 / 104, 2.0)])
def test_embedding_spectrum_gives_the_se_kernel_between_nodes(n, h, ls):
    # the circulant's first column c_m = (1/M) sum_j lambda_j e^{2 pi i j m / M} is the covariance
    # of two nodes m h apart: the SE kernel's to rounding (docstring bound 5e-18 + the spectrum's
    # j^2 eps recurrence error, ~1e-14), both ways round the torus
    s = _axis_spectrum(n, h, ls)
    m = s.size
    assert m == _smooth_len(m) and m >= n - 1 + WRAP * ls / h
    lam = s * s * m
    assert np.all(lam >= 0) and np.array_equal(s[1:], s[1:][::-1])  # real, even spectrum
    c = np.fft.ifft(lam).real
    k = np.exp(-0.5 * (np.arange(n) * h / ls) ** 2)
    assert np.abs(c[:n] - k).max() < 1e-13 and np.abs(c[::-1][:n - 1] - k[1:]).max() < 1e-13
    # the series exp and the 5-smooth lengths
    assert all(abs(_exp_neg(a) - math.exp(-a)) <= 2e-16 for a in np.linspace(0, 1, 101))
    assert [_smooth_len(x) for x in (1, 7, 11, 97, 284, 289)] == [1, 8, 12, 100, 288, 300]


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
    # Recorded once. gp: PCG64 normals, IEEE products and pocketfft (no BLAS, no libm, no run-time
    # SIMD dispatch) give the same bits under every BLAS kernel and numpy SIMD level (the next
    # test); 1e-11 is the bound for another FFT build (Higham, Accuracy and Stability, thm 24.2:
    # ||dy||_2 <= log2(N) eta ||y||_2, eta ~ 5 eps, N = 288^2 points, ||y||_2 ~ 288 for unit
    # variance: 2.6e-12 at any node, over a range >= 2.8 (seeds 0..9), times 3 through the
    # normalisation and < 1.5 through the cubic spline). bumps: numpy's exp differs by <= 2 ulp
    # between its AVX-512 and AVX2 code paths (measured 4.4e-16 of the range); 1e-13 bounds
    # 4 ulp for each of 4 bumps over a range >= 0.4, times 3 through the normalisation.
    pts = np.array([[-150.0, 20.0], [-140.123, 30.456], [-131.0, 10.5]])
    ref = {"gp:0": ([0.40116490458234066, 0.6605246555639706, 0.7644067190350193], 1e-11),
           "gp:7": ([0.5180959357470005, 0.9302583513358978, 0.7357706459782134], 1e-11),
           "bumps:0": ([0.3042711737285141, 0.7870116374630964, 0.4506770919121551], 1e-13),
           "bumps:7": ([0.15649315339811207, 0.10090841116732263, 0.0025237419306025884], 1e-13)}
    for spec, (vals, tol) in ref.items():
        assert np.allclose(load_field(spec).values(pts), vals, atol=tol, rtol=0), spec
    assert load_field("gp:0").digest() == GPField(0).digest()  # rebuilt: bit-identical
    assert load_field("bumps:7").digest() == BumpsField(7).digest()


def _variants() -> list[dict[str, str]]:
    """Environments that change the floating-point code paths a process takes on this machine:
    OpenBLAS kernels (x86-64 OpenBLAS only) and numpy's AVX-512 code paths (where present)."""
    out = []
    try:
        from threadpoolctl import threadpool_info

        openblas = any(i.get("internal_api") == "openblas" for i in threadpool_info())
    except ImportError:
        openblas = False
    if openblas and platform.machine() == "x86_64":
        out += [{"OPENBLAS_CORETYPE": "Prescott"}, {"OPENBLAS_CORETYPE": "Haswell"}]
    from numpy._core._multiarray_umath import __cpu_features__

    if __cpu_features__.get("X86_V4"):
        out.append({"NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR"})
    return out


@pytest.mark.skipif(not _variants(), reason="no OpenBLAS kernels or SIMD levels to vary here")
def test_gp_field_is_bit_identical_under_other_blas_kernels_and_simd_levels():
    code = ("from field.random_fields import GPField; "
            "print(GPField(7).digest(), GPField(3, 2.5).digest())")
    here = f"{GPField(7).digest()} {GPField(3, 2.5).digest()}"
    for env in _variants():
        p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                           env={**os.environ, "PYTHONPATH": str(ROOT), **env})
        assert p.returncode == 0 and p.stdout.split() == here.split(), (env, p.stdout, p.stderr)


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
    from agents.cli.main import main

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
