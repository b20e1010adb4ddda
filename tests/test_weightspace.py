"""agents.gp.weightspace: a large GP's posterior in weight space against the exact path.

The exact path (Cholesky of K + omega^2 I) is the reference: the weight space must give the same
grid posterior to the rounding of the two computations, leave every GP below its threshold on
the exact path, and hand a GP back to the exact path where it does not suit."""
import math

import numpy as np
import pytest

from agents.gp.hyper import FIT_MAX_N, Hyper, fit_hyper, fit_subset
from agents.gp.kernel import axis_factor
from agents.gp.posterior import GridGP
from agents.gp.weightspace import WEIGHT_MIN_N, AxisFeatures, WeightSpace

BOX = (-155.5, -129.5, 9.0, 35.0)
LON, LAT = np.linspace(BOX[0], BOX[1], 130), np.linspace(BOX[2], BOX[3], 130)
GRID = np.column_stack([np.tile(LON, LAT.size), np.repeat(LAT, LON.size)])
#: the synthetic field's TrueGP hyperparameters (sigma, l, omega)
H = Hyper(0.2519, (5.04, 5.05), 0.05)


def fleet_samples(n, seed=0):
    """n samples along 16 random walks of unit steps inside the box, and noisy smooth values."""
    rng = np.random.default_rng(seed)
    k = n // 16 + 1
    steps = rng.uniform(-np.pi, np.pi, (16, k))
    pos = rng.uniform([BOX[0] + 2, BOX[2] + 2], [BOX[1] - 2, BOX[3] - 2], (16, 1, 2))
    path = pos + np.cumsum(np.stack([np.cos(steps), np.sin(steps)], -1), axis=1)
    lo, hi = np.array([BOX[0], BOX[2]]), np.array([BOX[1], BOX[3]])
    span = hi - lo
    path = lo + np.abs((path - lo) % (2 * span) - span)  # reflected at the box's edges
    X = path.reshape(-1, 2)[:n]
    y = 0.2 * np.sin(X[:, 0] / 3) + 0.1 * np.cos(X[:, 1] / 4) + H.noise_std * rng.standard_normal(n)
    return X, y


def exact_gp(hyper=H):
    """A GridGP held on the exact path whatever its size."""
    return GridGP(hyper, GRID, capacity=64, weight_min_n=math.inf)


def feed(gp, X, y):
    """As a fleet robot: its own samples one by one, peers' rows in blocks of 150, reads between."""
    i = 0
    while i < len(X):
        m = 1 if (i // 150) % 2 else 150
        gp.add(X[i:i + m], y[i:i + m])
        gp.mean  # fold now (as a robot's next step reads it)
        i += m


def test_nystrom_features_reproduce_the_axis_kernel():
    rng = np.random.default_rng(0)
    a, b = rng.uniform(LON[0], LON[-1], 300), rng.uniform(LON[0], LON[-1], 300)
    f = AxisFeatures(LON, 5.04)
    assert 15 <= f.k <= 30
    err = np.abs(f.of(a) @ f.of(b).T - axis_factor(a, b, 5.04))
    assert err.max() < 1e-13
    # the grid's own nodes have the features G = V Lambda^{1/2} (phi(u_j) in exact arithmetic)
    assert np.abs(f.of(a) @ f.G.T - axis_factor(a, LON, 5.04)).max() < 1e-13


def test_large_gp_in_weight_space_agrees_with_the_exact_path():
    # a lower threshold keeps the test fast; the full-size figure (n = 4,000 at the default
    # threshold: mean 3e-13 sigma, std 2e-13 sigma, 8e-12 relative) is benchmarks/bench_weightspace.py's
    n = 1200
    X, y = fleet_samples(n)
    ref = exact_gp()
    feed(ref, X, y)
    gp = GridGP(H, GRID, capacity=64, weight_min_n=700)
    feed(gp, X, y)
    assert gp.weight_space and not ref.weight_space and gp.n == ref.n == n
    s = H.signal_std
    assert np.abs(gp.mean - ref.mean).max() < 1e-10 * s
    assert np.abs(gp.std - ref.std).max() < 1e-10 * s
    assert (np.abs(gp.std - ref.std) / ref.std).max() < 1e-8
    assert gp.log_marginal_likelihood() == pytest.approx(ref.log_marginal_likelihood(), abs=1e-8)
    P = X[::97] + 0.3
    np.testing.assert_allclose(gp.predict(P)[0], ref.predict(P)[0], rtol=0, atol=1e-10 * s)
    np.testing.assert_allclose(gp.predict(P)[1], ref.predict(P)[1], rtol=0, atol=1e-10 * s)
    # a change of hyperparameters (AdaptGP, OptGP): a refit in weight space, still the same posterior
    h2 = Hyper(0.3, (4.0, 6.5), 0.05)
    gp.set_hyper(h2)
    ref.set_hyper(h2)
    assert gp.weight_space and not ref.weight_space
    assert np.abs(gp.mean - ref.mean).max() < 1e-10 * h2.signal_std
    assert np.abs(gp.std - ref.std).max() < 1e-10 * h2.signal_std


def test_weight_space_state_does_not_grow_with_n():
    X, y = fleet_samples(WEIGHT_MIN_N + 1000)
    gp = GridGP(H, GRID, capacity=len(X))  # a robot's GP: sized for the whole mission
    gp.add(X[:WEIGHT_MIN_N], y[:WEIGHT_MIN_N])
    assert gp.weight_space
    b0 = gp.state_bytes
    gp.add(X[WEIGHT_MIN_N:], y[WEIGHT_MIN_N:])
    gp.mean
    assert gp.state_bytes == b0  # the samples' buffers are preallocated; the rest is r x r
    assert gp.state_bytes < 30 * 2**20 < 8 * len(X) ** 2


def test_threshold_leaves_small_gps_on_the_exact_path():
    X, y = fleet_samples(WEIGHT_MIN_N)
    gp = GridGP(H, GRID, capacity=WEIGHT_MIN_N + 1)
    gp.add(X[:WEIGHT_MIN_N - 1], y[:WEIGHT_MIN_N - 1])
    assert not gp.weight_space
    gp.add(X[-1:], y[-1:])
    assert gp.weight_space
    # a mission-sized GP (4 robots x 130 steps) is the exact path, bit for bit, at any capacity
    a, b = GridGP(H, GRID, capacity=521), GridGP(H, GRID, capacity=8321)
    for g in (a, b):
        feed(g, X[:520], y[:520])
    assert not a.weight_space and not b.weight_space
    assert np.array_equal(a.mean, b.mean) and np.array_equal(a.var, b.var)


@pytest.mark.parametrize("case", ["matern", "short", "dense"])
def test_large_gps_the_weight_space_does_not_suit_stay_exact(case):
    X, y = fleet_samples(400)
    h = {"matern": H.replace(kernel="matern52"), "short": H.replace(lengthscales=(1.0, 1.0))}.get(case, H)
    grid = GRID[np.random.default_rng(0).permutation(len(GRID))][:400] if case == "dense" else GRID
    gp = GridGP(h, grid, capacity=64, weight_min_n=300)
    gp.add(X, y)
    assert not gp.weight_space
    ref = GridGP(h, grid, capacity=64, weight_min_n=math.inf)
    ref.add(X, y)
    np.testing.assert_array_equal(gp.mean, ref.mean)


def test_a_sample_off_the_grid_sends_the_gp_back_to_the_exact_path():
    X, y = fleet_samples(405)
    gp = GridGP(H, GRID, capacity=64, weight_min_n=300)
    gp.add(X[:-5], y[:-5])
    assert gp.weight_space
    off = np.array([[BOX[1] + 8.0, 20.0]])  # 8 lon units (1.6 lengthscales) past the grid's edge
    gp.add(off, [0.1])
    assert not gp.weight_space
    ref = exact_gp()
    ref.add(np.vstack([X[:-5], off]), np.r_[y[:-5], 0.1])
    np.testing.assert_allclose(gp.mean, ref.mean, rtol=0, atol=1e-12)


def test_weight_space_rank1_steps_match_a_block_solve():
    X, y = fleet_samples(600)
    a, b = WeightSpace(LON, LAT, H), WeightSpace(LON, LAT, H)
    a.add(X[:300], y[:300])
    for i in range(300, 600):
        a.add(X[i:i + 1], y[i:i + 1])
    b.add(X, y)
    assert np.abs(a.mean - b.mean).max() < 1e-12 and np.abs(a.var - b.var).max() < 1e-14


def test_fit_subsamples_large_datasets_evenly():
    assert fit_subset(FIT_MAX_N) is None and FIT_MAX_N >= 520  # every table's mission: all samples
    idx = fit_subset(3 * FIT_MAX_N + 7)
    assert len(idx) == FIT_MAX_N and idx[0] == 0 and np.all(np.diff(idx) >= 3) and idx[-1] < 3 * FIT_MAX_N + 7
    X, y = fleet_samples(500)
    init = H.replace(signal_std=0.4)
    sub = fit_subset(len(X), 200)
    full = fit_hyper(X, y, init=init, noise_std=H.noise_std, diagonal=36.77, max_n=200)
    assert full == fit_hyper(X[sub], y[sub], init=init, noise_std=H.noise_std, diagonal=36.77)
    assert full != fit_hyper(X, y, init=init, noise_std=H.noise_std, diagonal=36.77)
