"""agents.gp.crosscov: the factored cross-covariances against explicit matrices, and GridGP at mission
scale (130 x 130 grid, a robot-like path of 350 unit steps) against scikit-learn."""
import math

import numpy as np
import pytest
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel

from agents.gp import crosscov
from agents.gp.crosscov import DenseCross, TensorCross, make_cross
from agents.gp.hyper import Hyper
from agents.gp.kernel import se_kernel
from agents.gp.linalg import chol_jitter as _chol_jitter, tri_inverse as _tri_inverse
from agents.gp.posterior import GridGP

BOX = (-155.5, -129.5, 9.0, 35.0)
LON, LAT = np.linspace(BOX[0], BOX[1], 130), np.linspace(BOX[2], BOX[3], 130)
GRID = np.column_stack([np.tile(LON, LAT.size), np.repeat(LAT, LON.size)])


def walk(n, seed):
    """n unit steps from (-149, 16), heading turning within +-pi/4, turned back at the box edge."""
    rng = np.random.default_rng(seed)
    pts, pos, ang = np.empty((n, 2)), np.array([-149.0, 16.0]), 0.0
    for i in range(n):
        ang += rng.uniform(-math.pi / 4, math.pi / 4)
        nxt = pos + (math.cos(ang), math.sin(ang))
        if not (BOX[0] <= nxt[0] <= BOX[1] and BOX[2] <= nxt[1] <= BOX[3]):
            ang += math.pi
            nxt = pos + (math.cos(ang), math.sin(ang))
        pts[i] = pos = nxt
    return pts


def inverse_factor(X, h):
    K = se_kernel(X, X, h)
    K[np.diag_indices(len(X))] += h.noise_std ** 2
    return _tri_inverse(_chol_jitter(K, 1e-10 * h.signal_std ** 2))


def test_make_cross_picks_the_factored_form_only_for_tensor_grids():
    assert isinstance(make_cross(GRID, 4), TensorCross)
    rng = np.random.default_rng(0)
    assert isinstance(make_cross(GRID[rng.permutation(len(GRID))], 4), DenseCross)


@pytest.mark.parametrize("kind", ["tensor", "dense"])
def test_combine_equals_the_explicit_product(kind):
    rng = np.random.default_rng(1)
    X = walk(40, 1)
    h = Hyper(0.4, (3.0, 6.0), 0.05)
    grid = GRID[::7] if kind == "dense" else GRID
    c = make_cross(grid, 16)  # capacity 16 < 40: exercises grow
    c.set(0, X[:16], h)
    c.grow(64, 16)
    c.set(16, X[16:], h)
    K = se_kernel(X, grid, h)
    np.testing.assert_allclose(c.combine(np.eye(40)[:, 5:9]), K[5:9], rtol=1e-13, atol=1e-16)
    C = rng.standard_normal((40, 21))  # more columns than one combine chunk
    np.testing.assert_allclose(c.combine(C), C.T @ K, rtol=1e-10, atol=1e-13)


@pytest.mark.parametrize("l", [1.0, 5.0, 30.0])
def test_combine_low_rank_equals_direct(l, monkeypatch):
    """On a GP past _LOWRANK_MIN_N samples (a big fleet) ``combine`` goes through the axes' bases
    and agrees with the direct product to rounding, for blocks and single columns; below it the
    direct path is taken exactly (bit for bit: small fleets' GPs are unchanged)."""
    n = crosscov._LOWRANK_MIN_N + 100
    X = np.vstack([walk(n // 4, s) for s in range(4)])
    h = Hyper(0.25, (l, 1.1 * l), 0.05)
    c = TensorCross(LON, LAT, 64)
    c.set(0, X[:64], h)
    c.grow(2 * n, 64)
    c.set(64, X[64:], h)
    K = se_kernel(X, GRID, h)
    rng = np.random.default_rng(3)
    for r in (1, 3, 40):
        C = rng.standard_normal((n, r))
        f = c._lowrank_factors(n, r)
        if l > 1.0:  # (at l = 1 the ranks, ~75, make the direct product cheaper: no low rank)
            assert f is not None and f[0].shape[1] < 40
        direct = C.T @ K
        scale = np.abs(C).sum(axis=0)[:, None] * h.signal_std ** 2  # bound of |C^T K| per row
        assert np.max(np.abs(c.combine(C) - direct) / scale) < 1e-13
        Lt = np.tril(rng.uniform(0.5, 1.0, (r, r))) + 2 * np.eye(r)
        ref = np.linalg.solve(Lt, direct)
        np.testing.assert_allclose(c.combine_solved(C, Lt), ref, rtol=0, atol=1e-12 * np.abs(ref).max())
    small = c.combine(C[:n - 200])  # below the threshold
    monkeypatch.setattr(crosscov, "_LOWRANK_MIN_N", 10 ** 9)  # the direct path only
    assert np.array_equal(small, c.combine(C[:n - 200]))
    if l > 1.0:
        assert not np.array_equal(c.combine(C), direct)  # (the threshold did switch paths above)


def test_whitened_appends_equal_the_direct_path(monkeypatch):
    """Past the threshold GridGP appends through the whitened low-rank rows (one sample at a time
    and in blocks, as a big fleet's robot does); its posterior equals the direct path's."""
    h = Hyper(0.25, (5.0, 5.5), 0.05)
    X = np.vstack([walk(200, s) for s in range(5)])
    y = np.sin(X[:, 0] / 3) * np.cos(X[:, 1] / 4)
    n0 = crosscov._LOWRANK_MIN_N

    def run():
        gp = GridGP(h, GRID, capacity=len(X))
        gp.add(X[:n0 - 5], y[:n0 - 5])
        _ = gp.mean
        for i in range(n0 - 5, n0 + 20):  # rank-1 appends across the threshold
            gp.add(X[i:i + 1], y[i:i + 1])
            _ = gp.mean
        for a in range(n0 + 20, len(X), 120):  # blocks
            gp.add(X[a:a + 120], y[a:a + 120])
            _ = gp.std
        return gp

    low = run()
    assert low._cross._wz_n == len(X)  # the whitened rows were used and kept in step
    monkeypatch.setattr(crosscov, "_LOWRANK_MIN_N", 10 ** 9)
    ref = run()
    assert ref._cross._wz_n == 0
    np.testing.assert_allclose(low.mean, ref.mean, rtol=0, atol=1e-10)
    np.testing.assert_allclose(low.var, ref.var, rtol=0, atol=1e-10)
    np.testing.assert_allclose(low.predict(GRID[::97])[0], ref.predict(GRID[::97])[0], rtol=0, atol=1e-10)


def test_a_sample_off_the_grid_falls_back_to_the_direct_product():
    """A sample whose factor row the axis basis cannot represent (far outside the grid) switches
    that GP to the direct product, which stays exact; new hyperparameters start afresh."""
    n = crosscov._LOWRANK_MIN_N + 10
    X = np.vstack([walk(n // 2, s) for s in range(2)])[:n]
    X[-1] = (BOX[1] + 3.0, BOX[3] + 4.0)  # outside the box: its row is not in the grid's span
    h = Hyper(0.25, (5.0, 5.0), 0.05)
    c = TensorCross(LON, LAT, n)
    c.set(0, X, h)
    assert c._lowrank_factors(n - 1, 16) is not None
    assert c._lowrank_factors(n, 16) is None and c._lr_bad
    C = np.random.default_rng(4).standard_normal((n, 16))
    np.testing.assert_allclose(c.combine(C), C.T @ se_kernel(X, GRID, h), rtol=1e-10, atol=1e-13)
    c.set(0, X[:-1], Hyper(0.25, (5.5, 5.0), 0.05))
    assert not c._lr_bad and c._lowrank_factors(n - 1, 16) is not None


def test_large_fleet_merge_matches_refit():
    """GridGP's block append on a GP past the low-rank threshold (a 16-robot surfacing: 150 rows
    into 1100) gives the posterior of a refit from scratch."""
    h = Hyper(0.4, (3.0, 3.3), 0.05)
    X = np.vstack([walk(325, s) for s in range(4)])
    y = np.sin(X[:, 0] / 3) + np.cos(X[:, 1] / 4)
    gp = GridGP(h, GRID, capacity=64)
    gp.add(X[:1150], y[:1150])
    _ = gp.mean
    gp.add(X[1150:], y[1150:])
    ref = GridGP(h, GRID, capacity=64)
    ref.add(X, y)
    np.testing.assert_allclose(gp.mean, ref.mean, rtol=0, atol=1e-9)
    np.testing.assert_allclose(gp.var, ref.var, rtol=0, atol=1e-9)


@pytest.mark.parametrize("l", [2.0, 5.0, 30.0])
def test_quad_low_rank_equals_direct(l):
    """The low-rank path is the direct sum to rounding, for short, the paper's and long lengthscales."""
    X = walk(200, 2)
    h = Hyper(0.25, (l, 1.1 * l), 0.05)
    c = TensorCross(LON, LAT, 200)
    c.set(0, X, h)
    Li = inverse_factor(X, h)
    direct = c._quad_direct(Li)
    ax, rx = crosscov._truncated(c._ex[:200])
    ay, ry = crosscov._truncated(c._ey[:200])
    assert ax.shape[1] < 130 and ay.shape[1] < 130  # the factors are numerically low-rank
    np.testing.assert_allclose(c._quad_lowrank(Li, ax, rx, ay, ry), direct, rtol=0, atol=1e-13 * h.signal_std ** 2)
    np.testing.assert_allclose(c.quad(Li), direct, rtol=0, atol=1e-13 * h.signal_std ** 2)
    # and the direct sum is what it claims: sum over rows of (Li K)^2
    K = se_kernel(X, GRID, h)
    np.testing.assert_allclose(direct, np.sum((Li @ K) ** 2, axis=0), rtol=1e-12, atol=1e-15)


def test_dense_quad_equals_explicit():
    X = walk(30, 3)
    h = Hyper(0.25, (5.0, 5.0), 0.05)
    grid = GRID[::11]
    c = DenseCross(grid, 30)
    c.set(0, X, h)
    Li = inverse_factor(X, h)
    np.testing.assert_allclose(c.quad(Li), np.sum((Li @ se_kernel(X, grid, h)) ** 2, axis=0), rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("h", [Hyper(0.251, (5.04, 5.04), 0.05), Hyper(0.3, (2.0, 3.0), 0.05),
                               Hyper(2.0, (30.0, 30.0), 0.05)], ids=["paper", "short", "long"])
def test_gridgp_at_mission_scale_matches_sklearn(h):
    """350 samples on a path, the 130 x 130 grid: a refit (set_hyper), a run of rank-1 appends and a
    block of peers' samples all agree with scikit-learn to 1e-8."""
    X = walk(350, 4)
    y = np.sin(X[:, 0] / 3.0) + np.cos(X[:, 1] / 4.0) + 0.05 * np.random.default_rng(4).standard_normal(350)
    gp = GridGP(Hyper(1.0, (10.0, 10.0), 0.05), GRID, capacity=64)
    gp.add(X[:250], y[:250])
    gp.mean
    gp.set_hyper(h)  # refit of 250 samples
    gp.mean
    for i in range(250, 320):  # rank-1 appends
        gp.add(X[i], y[i])
        gp.std
    gp.add(X[320:], y[320:])  # a block of 30
    k = ConstantKernel(h.signal_std ** 2, "fixed") * RBF(list(h.lengthscales), "fixed")
    mu, sd = GaussianProcessRegressor(k, alpha=h.noise_std ** 2, optimizer=None).fit(X, y).predict(GRID, return_std=True)
    assert np.max(np.abs(gp.mean - mu)) < 1e-8
    assert np.max(np.abs(gp.std - sd)) < 1e-8


@pytest.mark.parametrize("case", ["tiny-l", "huge-l", "one-place"])
def test_gridgp_degenerate_factors_match_the_dense_formula(case):
    """Lengthscales at fit_hyper's bounds and samples all at one place give factors of rank ~0, 1
    or full; the posterior still equals the textbook dense formula."""
    rng = np.random.default_rng(5)
    X = np.tile([[-140.0, 20.0]], (25, 1)) if case == "one-place" else walk(60, 5)
    y = rng.standard_normal(len(X))
    h = Hyper(0.5, {"tiny-l": (1e-2, 1e-2), "huge-l": (1e3, 1e3), "one-place": (5.0, 5.0)}[case], 0.05)
    grid = np.column_stack([np.tile(LON[::5], 26), np.repeat(LAT[::5], 26)])
    gp = GridGP(h, grid)
    gp.add(X, y)
    K = se_kernel(X, X, h) + h.noise_std ** 2 * np.eye(len(X))
    Ks = se_kernel(X, grid, h)
    mu = Ks.T @ np.linalg.solve(K, y)
    var = h.signal_std ** 2 - np.einsum("ig,ig->g", Ks, np.linalg.solve(K, Ks))
    np.testing.assert_allclose(gp.mean, mu, atol=1e-9)
    np.testing.assert_allclose(gp.var, np.maximum(var, 0), atol=1e-9)
