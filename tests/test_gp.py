"""agents.gp.posterior, agents.gp.hyper and agents.gp.truegp against scikit-learn's GaussianProcessRegressor (the oracle)."""
import json
import math

import numpy as np
import pytest
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

from agents.gp import truegp as hyper_mod
from agents.plan import kernel_cache
from agents.gp.hyper import (Hyper, HyperBounds, adapt_hyper, fit_hyper,
                             log_marginal_likelihood)
from agents.gp.kernel import se_kernel
from agents.gp.linalg import JITTER
from agents.gp.posterior import GridGP

BOX = (-155.5, -129.5, 9.0, 35.0)
TOL = 1e-8


def tensor_grid(W=23, H=19, box=BOX):
    lon, lat = np.linspace(box[0], box[1], W), np.linspace(box[2], box[3], H)
    return np.column_stack([np.tile(lon, H), np.repeat(lat, W)])


def random_points(rng, n, box=BOX):
    return np.column_stack([rng.uniform(box[0], box[1], n), rng.uniform(box[2], box[3], n)])


def oracle(X, y, h: Hyper):
    k = ConstantKernel(h.signal_std ** 2, "fixed") * RBF(list(h.lengthscales), "fixed")
    return GaussianProcessRegressor(k, alpha=h.noise_std ** 2, optimizer=None, normalize_y=False).fit(X, y)


@pytest.fixture
def data():
    rng = np.random.default_rng(7)
    X = random_points(rng, 60)
    y = np.sin(X[:, 0] / 3.0) + np.cos(X[:, 1] / 4.0) + 0.05 * rng.standard_normal(60)
    return X, y


H0 = Hyper(0.8, (4.0, 6.5), 0.05)


# ------------------------------------------------------------------------------------------ Hyper
def test_hyper_roundtrip_is_json_safe():
    h = Hyper(np.float64(0.25), (np.float32(5.0), 4), np.float64(0.05))
    d = json.loads(json.dumps(h.to_dict()))
    assert Hyper.from_dict(d) == h
    assert all(type(v) is float for v in (h.signal_std, *h.lengthscales, h.noise_std))


@pytest.mark.parametrize("bad", [dict(signal_std=0.0), dict(signal_std=-1.0), dict(noise_std=0.0),
                                 dict(noise_std=math.inf), dict(lengthscales=(1.0, math.nan)),
                                 dict(lengthscales=(1.0,)), dict(signal_std="x")])
def test_hyper_rejects_bad_values(bad):
    kw = dict(signal_std=1.0, lengthscales=(1.0, 2.0), noise_std=0.1) | bad
    with pytest.raises(ValueError):
        Hyper(**kw)


def test_hyper_from_dict_rejects_missing_keys():
    with pytest.raises(ValueError, match="missing"):
        Hyper.from_dict({"signal_std": 1.0, "noise_std": 0.1})


# ------------------------------------------------------------------------------------------ kernel
def test_se_kernel_matches_sklearn(data):
    X, _ = data
    B = tensor_grid(5, 4)
    k = ConstantKernel(H0.signal_std ** 2) * RBF(list(H0.lengthscales))
    np.testing.assert_allclose(se_kernel(X, B, H0), k(X, B), rtol=1e-13, atol=1e-15)


# ------------------------------------------------------------------------------------------ GridGP vs oracle
@pytest.mark.parametrize("grid_kind", ["tensor", "scattered"])
def test_posterior_matches_sklearn(data, grid_kind):
    X, y = data
    rng = np.random.default_rng(3)
    grid = tensor_grid() if grid_kind == "tensor" else random_points(rng, 300)
    gp = GridGP(H0, grid)
    assert gp.tensor_grid == (grid_kind == "tensor")  # both kernel paths are exercised
    gp.add(X, y)
    ref = oracle(X, y, H0)
    mu, sd = ref.predict(grid, return_std=True)
    assert np.max(np.abs(gp.mean - mu)) < TOL
    assert np.max(np.abs(gp.std - sd)) < TOL
    np.testing.assert_allclose(gp.var, gp.std ** 2, atol=1e-14)
    P = random_points(rng, 40)
    mu_p, sd_p = gp.predict(P)
    mu_r, sd_r = ref.predict(P, return_std=True)
    assert np.max(np.abs(mu_p - mu_r)) < TOL and np.max(np.abs(sd_p - sd_r)) < TOL


def test_log_marginal_likelihood_matches_sklearn(data):
    X, y = data
    gp = GridGP(H0, tensor_grid())
    gp.add(X, y)
    ref = oracle(X, y, H0).log_marginal_likelihood_value_
    assert gp.log_marginal_likelihood() == pytest.approx(ref, abs=1e-8)
    assert log_marginal_likelihood(X, y, H0) == pytest.approx(ref, abs=1e-8)


def test_sequential_block_and_batch_agree(data):
    X, y = data
    grid = tensor_grid()
    seq = GridGP(H0, grid)
    for i in range(len(y)):  # read after every add, so each one is a rank-1 update
        seq.add(X[i], y[i])
        seq.mean
    mixed = GridGP(H0, grid)
    mixed.add(X[:10], y[:10])
    mixed.std
    for i in range(10, 13):
        mixed.add(X[i:i + 1], y[i:i + 1])
        mixed.std
    mixed.add(X[13:], y[13:])  # one block of peers' samples
    batch = GridGP(H0, grid)
    batch.add(X, y)
    for g in (seq, mixed):
        assert g.n == batch.n == len(y)
        np.testing.assert_allclose(g.mean, batch.mean, atol=1e-10)
        np.testing.assert_allclose(g.std, batch.std, atol=1e-10)
        np.testing.assert_allclose(g._L[:g.n, :g.n], batch._L[:g.n, :g.n], atol=1e-10)
        assert g.log_marginal_likelihood() == pytest.approx(batch.log_marginal_likelihood(), abs=1e-9)


def test_set_hyper_refit_matches_sklearn(data):
    X, y = data
    grid = tensor_grid()
    gp = GridGP(H0, grid)
    gp.add(X[:40], y[:40])
    gp.mean
    h2 = Hyper(0.3, (2.0, 3.0), 0.1)
    gp.set_hyper(h2)
    assert gp.hyper == h2
    gp.add(X[40:], y[40:])  # samples added after set_hyper are part of the refit
    mu, sd = oracle(X, y, h2).predict(grid, return_std=True)
    assert np.max(np.abs(gp.mean - mu)) < TOL and np.max(np.abs(gp.std - sd)) < TOL
    gp.add(X[:1] + 0.3, y[:1])  # and incremental updates continue from the refit factors
    X2, y2 = np.vstack([X, X[:1] + 0.3]), np.append(y, y[:1])
    mu, sd = oracle(X2, y2, h2).predict(grid, return_std=True)
    assert np.max(np.abs(gp.mean - mu)) < TOL and np.max(np.abs(gp.std - sd)) < TOL


def test_capacity_grows_past_initial(data):
    rng = np.random.default_rng(11)
    X = random_points(rng, 300)
    y = np.sin(X[:, 0] / 2.0) * np.cos(X[:, 1] / 5.0) + 0.05 * rng.standard_normal(300)
    grid = tensor_grid(12, 10)
    gp = GridGP(H0, grid, capacity=4)
    gp.add(X[:3], y[:3])
    gp.mean
    for i in range(3, 9):
        gp.add(X[i], y[i])
        gp.mean
    gp.add(X[9:], y[9:])
    assert gp.capacity == 512 and gp.n == 300
    mu, sd = oracle(X, y, H0).predict(grid, return_std=True)
    assert np.max(np.abs(gp.mean - mu)) < TOL and np.max(np.abs(gp.std - sd)) < TOL
    np.testing.assert_array_equal(gp.X, X)
    np.testing.assert_array_equal(gp.y, y)


def test_empty_gp_is_the_prior():
    grid = tensor_grid(6, 5)
    gp = GridGP(H0, grid)
    assert gp.n == 0 and gp.X.shape == (0, 2) and gp.y.shape == (0,)
    np.testing.assert_array_equal(gp.mean, 0.0)
    np.testing.assert_allclose(gp.std, H0.signal_std)
    mu, sd = gp.predict(grid[:3])
    np.testing.assert_array_equal(mu, 0.0)
    np.testing.assert_allclose(sd, H0.signal_std)
    assert gp.log_marginal_likelihood() == 0.0


def test_state_accessors_are_copies(data):
    X, y = data
    gp = GridGP(H0, tensor_grid(6, 5))
    gp.add(X, y)
    m, xs = gp.mean, gp.X
    m[:] = 99.0
    xs[:] = 0.0
    assert not np.any(gp.mean == 99.0) and np.array_equal(gp.X, X)


def test_duplicate_point_with_tiny_noise_uses_jitter():
    h = Hyper(1.0, (2.0, 2.0), 1e-9)  # noise^2 = 1e-18 << JITTER * sigma^2
    grid = tensor_grid(8, 7)
    x = np.array([[-140.0, 20.0]])
    gp = GridGP(h, grid)
    gp.add(x, [0.5])
    gp.mean
    gp.add(x, [0.5])  # rank-1 path: d^2 ~ 1e-18 -> raised to JITTER
    gp.mean
    blk = GridGP(h, grid)
    blk.add(np.vstack([x, x, x]), [0.5, 0.5, 0.5])  # block path: Cholesky retried with jitter
    for g in (gp, blk):
        assert np.all(np.isfinite(g.mean)) and np.all(np.isfinite(g.std))
        assert np.min(np.diag(g._L[:g.n, :g.n])) ** 2 >= JITTER * h.signal_std ** 2 * (1 - 1e-9)
        mu, sd = g.predict(x)
        assert mu[0] == pytest.approx(0.5, abs=1e-6) and sd[0] < 1e-4


@pytest.mark.parametrize("call", [
    lambda gp: gp.add(np.zeros((3, 3)), np.zeros(3)),
    lambda gp: gp.add(np.zeros((3, 2)), np.zeros(2)),
    lambda gp: gp.add(np.zeros((1, 2)), [np.nan]),
    lambda gp: gp.add([[np.inf, 0.0]], [1.0]),
    lambda gp: gp.predict(np.zeros((2, 3))),
    lambda gp: gp.set_hyper({"signal_std": 1}),
])
def test_gridgp_rejects_bad_input(call):
    gp = GridGP(H0, tensor_grid(4, 3))
    with pytest.raises(ValueError):
        call(gp)


def test_gridgp_rejects_bad_construction():
    with pytest.raises(ValueError):
        GridGP(H0, np.zeros((0, 2)))
    with pytest.raises(ValueError):
        GridGP(H0, tensor_grid(3, 3), capacity=0)
    with pytest.raises(ValueError):
        GridGP({"signal_std": 1.0}, tensor_grid(3, 3))


# ------------------------------------------------------------------------------------------ LML fit
def _theta_hyper(th):
    e = np.exp(th)
    return Hyper(e[0], (e[1], e[2]), e[3])


def test_lml_gradient_matches_finite_differences(data):
    X, y = data
    th = np.log([0.6, 3.0, 7.0, 0.2])
    _, g = log_marginal_likelihood(X, y, _theta_hyper(th), eval_gradient=True)
    eps = 1e-6
    fd = [(log_marginal_likelihood(X, y, _theta_hyper(th + eps * e))
           - log_marginal_likelihood(X, y, _theta_hyper(th - eps * e))) / (2 * eps) for e in np.eye(4)]
    np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-5)


def test_lml_gradient_matches_sklearn(data):
    X, y = data
    h = Hyper(0.6, (3.0, 7.0), 0.2)
    k = ConstantKernel(h.signal_std ** 2) * RBF(list(h.lengthscales)) + WhiteKernel(h.noise_std ** 2)
    ref = GaussianProcessRegressor(k, alpha=0.0, optimizer=None).fit(X, y)
    lml, g_ref = ref.log_marginal_likelihood(ref.kernel_.theta, eval_gradient=True)
    val, g = log_marginal_likelihood(X, y, h, eval_gradient=True)
    assert val == pytest.approx(lml, abs=1e-8)
    # sklearn's theta: log sigma^2, log l1, log l2, log omega^2 -> d/dlog sigma = 2 d/dlog sigma^2
    np.testing.assert_allclose(g, [2 * g_ref[0], g_ref[1], g_ref[2], 2 * g_ref[3]], rtol=1e-7, atol=1e-8)


@pytest.fixture(scope="module")
def gp_sample():
    """y ~ GP(0, k_true) + noise on 200 random points of a 20 x 20 square."""
    rng = np.random.default_rng(2024)
    h = Hyper(1.0, (3.0, 3.0), 0.1)
    X = rng.uniform(0.0, 20.0, (200, 2))
    K = se_kernel(X, X, h) + (h.noise_std ** 2 + 1e-10) * np.eye(200)
    y = np.linalg.cholesky(K) @ rng.standard_normal(200)
    return X, y, h


@pytest.mark.filterwarnings("ignore::sklearn.exceptions.ConvergenceWarning")
def test_fit_hyper_improves_lml_and_recovers_lengthscale(gp_sample):
    X, y, h_true = gp_sample
    init = Hyper(0.3, (10.0, 10.0), h_true.noise_std)
    h = fit_hyper(X, y, init, noise_std=h_true.noise_std)
    assert h.noise_std == h_true.noise_std
    assert log_marginal_likelihood(X, y, h) > log_marginal_likelihood(X, y, init) + 10.0
    for l in h.lengthscales:
        assert abs(l / 3.0 - 1.0) < 0.25
    assert abs(h.signal_std - 1.0) < 0.5
    # at least as good as scikit-learn's own optimiser from the same start (which, unscaled,
    # falls into the white-noise corner here: lengthscale at its lower bound)
    k = ConstantKernel(init.signal_std ** 2, (1e-8, 1e8)) * RBF(list(init.lengthscales), (1e-2, 1e3))
    ref = GaussianProcessRegressor(k, alpha=h_true.noise_std ** 2).fit(X, y)
    assert log_marginal_likelihood(X, y, h) >= ref.log_marginal_likelihood_value_ - 1e-6
    # the default tolerances stop within a small fraction of a nat of scipy's tight ones
    tight = fit_hyper(X, y, init, noise_std=h_true.noise_std, ftol=2.2e-9, gtol=1e-5)
    assert log_marginal_likelihood(X, y, h) >= log_marginal_likelihood(X, y, tight) - 1e-2
    np.testing.assert_allclose(h.lengthscales, tight.lengthscales, rtol=1e-2)


def test_fit_hyper_with_free_noise_is_deterministic_and_bounded(gp_sample):
    X, y, h_true = gp_sample
    init = Hyper(0.5, (5.0, 5.0), 0.5)
    a = fit_hyper(X, y, init, restarts=1, rng=np.random.default_rng(5))
    b = fit_hyper(X, y, init, restarts=1, rng=np.random.default_rng(5))
    assert a == b
    assert 0.05 < a.noise_std < 0.2  # generated with 0.1
    # noise-free data drives the noise to its floor sqrt(1e-5), never below
    f = np.sin(X[:, 0] / 4.0) + np.cos(X[:, 1] / 5.0)
    c = fit_hyper(X, f, init)
    assert c.noise_std == pytest.approx(math.sqrt(1e-5), rel=1e-6)


def test_fit_hyper_respects_bounds_and_edge_cases(gp_sample):
    X, y, _ = gp_sample
    init = Hyper(1.0, (3.0, 3.0), 0.1)
    b = HyperBounds(signal_std=(0.1, 10.0), lengthscale=(5.0, 8.0))
    h = fit_hyper(X, y, init, noise_std=0.1, bounds=b)
    assert all(5.0 - 1e-9 <= l <= 8.0 + 1e-9 for l in h.lengthscales)
    assert fit_hyper(X[:0], y[:0], init, noise_std=0.2) == init.replace(noise_std=0.2)
    one = fit_hyper(X[:1], y[:1], init, noise_std=0.1)  # a single point: finite, within bounds
    assert np.isfinite(one.signal_std)
    with pytest.raises(ValueError):
        fit_hyper(X, y[:-1], init)
    with pytest.raises(ValueError):
        fit_hyper(X, y, init, noise_std=-1.0)


# ------------------------------------------------------------------------------------------ schedules
def test_adapt_hyper_schedule():
    l0 = math.hypot(26.0, 26.0)
    h1, h2 = adapt_hyper(1, l0, 0.05), adapt_hyper(2, l0, 0.05)
    assert h1 == h2  # t_eff = max(t, 2): log 1 = 0 would be a zero prior
    assert h2.signal_std == pytest.approx(math.log(2.0))
    assert h2.lengthscales[0] == pytest.approx(l0 / math.log(2.0))
    he = adapt_hyper(math.e, l0, 0.05)
    assert he.signal_std == pytest.approx(1.0) and he.lengthscales == pytest.approx((l0, l0))
    h350 = adapt_hyper(350, (10.0, 20.0), 0.05, sigma0=0.5)
    assert h350.signal_std == pytest.approx(0.5 * math.log(350))
    assert h350.lengthscales == pytest.approx((10.0 / math.log(350), 20.0 / math.log(350)))
    assert h350.noise_std == 0.05
    s = [adapt_hyper(t, l0, 0.05) for t in (2, 10, 100, 1000)]  # sigma up, lengthscale down
    assert all(a.signal_std < b.signal_std and a.lengthscales[0] > b.lengthscales[0] for a, b in zip(s, s[1:]))


def test_fit_status_says_whether_lbfgsb_converged(data):
    X, y = data
    h, (ok, msg) = fit_hyper(X, y, H0, noise_std=0.05, return_status=True)
    assert ok and h == fit_hyper(X, y, H0, noise_std=0.05)
    h, lml, (ok, _) = fit_hyper(X, y, H0, noise_std=0.05, return_lml=True, return_status=True)
    assert np.isfinite(lml) and ok
    # an objective that is NaN everywhere: no line search can accept a step (every comparison
    # with NaN is false, IEEE 754), so L-BFGS-B stops abnormally whatever the rounding; a case
    # that depends on the line search's path (e.g. a gradient pointing the wrong way) ends as
    # "converged" on some BLAS kernels and "ABNORMAL" on others
    from agents.gp.hyper import minimize_scaled

    _, _, ok, msg = minimize_scaled(lambda th: (math.nan, np.ones(2)), np.array([1.0, 2.0]),
                                    np.array([[-5.0, 5.0], [-5.0, 5.0]]))
    assert not ok and "ABNORMAL" in msg.upper()


# ------------------------------------------------------------------------------------------ true_hyper
class _Box:
    lon_min, lon_max, lat_min, lat_max = BOX
    diagonal = math.hypot(BOX[1] - BOX[0], BOX[3] - BOX[2])


class StandInField:
    """Stand-in for field.base.Field: three smooth bumps on the paper's box."""

    box = _Box()

    def __init__(self, tag="a", width=4.0):
        self.tag, self.width, self.calls = tag, width, 0

    def values(self, pts):
        self.calls += 1
        P = np.asarray(pts, dtype=float)
        out = np.zeros(len(P))
        for (cx, cy, a) in ((-135.6, 29.0, 1.0), (-149.0, 16.0, 0.6), (-140.0, 14.0, 0.5)):
            out += a * np.exp(-((P[:, 0] - cx) ** 2 + (P[:, 1] - cy) ** 2) / (2 * self.width ** 2))
        return out

    def digest(self):
        return f"standin-{self.tag}-{self.width}"


@pytest.fixture(autouse=True)
def _fresh_memo():
    kernel_cache._MEMO.clear()
    yield
    kernel_cache._MEMO.clear()


def test_kron_lml_equals_dense():
    f = StandInField()
    lon, lat, X, y, _ = hyper_mod._grid_data(f, 9)
    h = Hyper(0.4, (3.0, 6.0), 0.02)
    th = np.log([h.signal_std, *h.lengthscales, h.noise_std])
    neg, g = hyper_mod._KronLML(lon, lat, y.reshape(9, 9))(th)
    val, g_dense = log_marginal_likelihood(X, y, h, eval_gradient=True)
    assert -neg == pytest.approx(val, abs=1e-8)
    np.testing.assert_allclose(-g, g_dense, rtol=1e-8, atol=1e-8)


def test_true_hyper_fits_uses_sensor_noise_and_caches(tmp_path):
    f = StandInField()
    h = true_hyper_call(f, tmp_path)
    assert h.noise_std == 0.05
    s, ls, w, lml = hyper_mod.fit_field_hyper(f, 30)
    assert (h.signal_std, h.lengthscales) == (s, ls)
    assert w == pytest.approx(math.sqrt(1e-5), rel=1e-6)  # noise-free values: the floor
    # the dense LML at the fit is at least that at nearby lengthscales (a maximum)
    _, _, X, y, _ = hyper_mod._grid_data(f, 30)
    best = log_marginal_likelihood(X, y, Hyper(s, ls, w))
    for k in (0.9, 1.1):
        assert best > log_marginal_likelihood(X, y, Hyper(s, (ls[0] * k, ls[1] * k), w))
    path = kernel_cache.cache_path(f.digest(), 30, tmp_path)
    rec = json.loads(path.read_text())
    assert rec["digest"] == f.digest() and rec["lengthscales"] == list(ls)
    calls = f.calls
    assert true_hyper_call(f, tmp_path, noise=0.1) == h.replace(noise_std=0.1)  # in-process memo
    kernel_cache._MEMO.clear()
    assert true_hyper_call(f, tmp_path) == h  # from the file, no new fit
    assert f.calls == calls


def true_hyper_call(f, d, noise=0.05):
    return kernel_cache.true_hyper(f, noise, cache_dir=d)


def test_true_hyper_corrupt_cache_is_rewritten(tmp_path):
    f = StandInField(width=3.0)
    path = kernel_cache.cache_path(f.digest(), 30, tmp_path)
    path.write_text("{not json")
    h = true_hyper_call(f, tmp_path)
    assert json.loads(path.read_text())["signal_std"] == h.signal_std
    path.write_text(json.dumps({"version": hyper_mod.FIT_VERSION, "digest": "other", "n": 30,
                                "signal_std": 9.0, "lengthscales": [1, 1], "fit_noise_std": 1.0}))
    kernel_cache._MEMO.clear()
    assert true_hyper_call(f, tmp_path) == h  # a record for another field is not trusted
    path.write_text("[1, 2]")
    kernel_cache._MEMO.clear()
    assert true_hyper_call(f, tmp_path) == h


def test_true_hyper_cache_dir_from_env(tmp_path, monkeypatch):
    from agents.system.environment import from_environment
    from field import cache

    monkeypatch.setattr(cache, "_dir", cache._dir)  # restored after the test
    monkeypatch.setenv("HOTSPOT_CACHE", str(tmp_path / "env"))
    from_environment()  # what an entry point does first
    f = StandInField(tag="env")
    kernel_cache.true_hyper(f, 0.05)
    assert kernel_cache.cache_path(f.digest(), 30).parent == tmp_path / "env"
    assert kernel_cache.cache_path(f.digest(), 30).exists()


def test_true_hyper_unwritable_cache_is_not_an_error(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    h = kernel_cache.true_hyper(StandInField(tag="ro"), 0.05, cache_dir=blocker / "sub")
    assert h.noise_std == 0.05


def test_true_hyper_rejects_bad_input(tmp_path):
    with pytest.raises(ValueError):
        kernel_cache.true_hyper(StandInField(), 0.0, cache_dir=tmp_path)
    with pytest.raises(ValueError):
        kernel_cache.true_hyper(StandInField(), 0.05, n=1, cache_dir=tmp_path)
