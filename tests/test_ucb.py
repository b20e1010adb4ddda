"""agents.planning.ucb: the beta_t schedules and the bilinear UCB map."""
import math
from types import SimpleNamespace

import numpy as np
import pytest

from agents.planning.ucb import UCBMap, beta_t, srinivas_beta_t


def grid(lon, lat):
    return SimpleNamespace(lon=np.asarray(lon, float), lat=np.asarray(lat, float))


def points(g):
    return np.column_stack([np.tile(g.lon, g.lat.size), np.repeat(g.lat, g.lon.size)])


UNIFORM = grid(np.linspace(-155.5, -129.5, 14), np.linspace(9.0, 35.0, 11))
NONUNIFORM = grid([0.0, 0.5, 2.0, 2.1, 5.0], [-1.0, 0.0, 3.0, 7.5])


# ------------------------------------------------------------------------------------------ beta
def test_beta_t_paper_schedule():
    c = math.log(16900 * math.pi ** 2 / 0.6)
    assert beta_t(1) == pytest.approx(2 * c)
    assert beta_t(350, 16900, 0.1) == pytest.approx(2 * math.sqrt(350) * c)
    assert beta_t(4) == pytest.approx(2 * beta_t(1))  # sqrt(t) growth
    assert beta_t(0) == beta_t(-3) == beta_t(1)  # t clipped to >= 1
    assert beta_t(9, n_grid=100, delta=0.5) == pytest.approx(6 * math.log(100 * math.pi ** 2 / 3.0))


def test_srinivas_beta_t():
    assert srinivas_beta_t(1) == pytest.approx(2 * math.log(16900 * math.pi ** 2 / 0.6))
    assert srinivas_beta_t(10) - srinivas_beta_t(1) == pytest.approx(4 * math.log(10))
    assert srinivas_beta_t(0.2) == srinivas_beta_t(1)


@pytest.mark.parametrize("fn", [beta_t, srinivas_beta_t])
@pytest.mark.parametrize("kw", [dict(delta=0.0), dict(delta=1.0), dict(n_grid=0)])
def test_beta_rejects_bad_parameters(fn, kw):
    with pytest.raises(ValueError):
        fn(5, **kw)


# ------------------------------------------------------------------------------------------ UCBMap
@pytest.mark.parametrize("g", [UNIFORM, NONUNIFORM], ids=["uniform", "nonuniform"])
def test_exact_at_grid_nodes(g):
    rng = np.random.default_rng(0)
    G = g.lon.size * g.lat.size
    mu, std = rng.normal(size=G), rng.uniform(0, 1, G)
    m = UCBMap(g, mu, std, beta=4.0)
    np.testing.assert_allclose(m.values, mu + 2.0 * std, rtol=0, atol=1e-15)
    np.testing.assert_allclose(m(points(g)), m.values, rtol=0, atol=1e-12)


@pytest.mark.parametrize("g", [UNIFORM, NONUNIFORM], ids=["uniform", "nonuniform"])
def test_reproduces_bilinear_functions_everywhere(g):
    """Bilinear interpolation is exact for u = a + b x + c y + d x y, so it is linear between nodes."""
    f = lambda P: 0.3 - 0.2 * P[..., 0] + 1.5 * P[..., 1] + 0.05 * P[..., 0] * P[..., 1]
    m = UCBMap(g, f(points(g)), np.zeros(g.lon.size * g.lat.size), beta=10.0)
    rng = np.random.default_rng(1)
    P = np.column_stack([rng.uniform(g.lon[0], g.lon[-1], 500), rng.uniform(g.lat[0], g.lat[-1], 500)])
    np.testing.assert_allclose(m(P), f(P), rtol=1e-12, atol=1e-10)


def test_linear_along_a_cell_edge_and_not_beyond_the_cell():
    g = NONUNIFORM
    u = np.zeros((4, 5))
    u[1, 2] = 1.0  # a single bump at node (lon 2.0, lat 0.0)
    m = UCBMap(g, u.ravel(), np.zeros(20), beta=1.0)
    s = np.linspace(0, 1, 11)
    # along lat = 0 from lon 0.5 to 2.0 (one cell) the value rises linearly 0 -> 1
    P = np.column_stack([0.5 + 1.5 * s, np.zeros_like(s)])
    np.testing.assert_allclose(m(P), s, atol=1e-12)
    # and from lon 2.0 to 2.1 it falls linearly 1 -> 0
    P = np.column_stack([2.0 + 0.1 * s, np.zeros_like(s)])
    np.testing.assert_allclose(m(P), 1 - s, atol=1e-12)
    assert m(np.array([[3.0, 0.0]]))[0] == 0.0


def test_points_outside_are_clamped_to_the_edge():
    rng = np.random.default_rng(2)
    g = UNIFORM
    m = UCBMap(g, rng.normal(size=154), rng.uniform(0, 1, 154), beta=2.0)
    inside = np.array([[-150.0, 35.0], [-129.5, 20.0], [-155.5, 9.0]])
    outside = np.array([[-150.0, 40.0], [-100.0, 20.0], [-170.0, -5.0]])
    np.testing.assert_allclose(m(outside), m(inside), atol=1e-15)


def test_any_leading_shape_and_argmax():
    rng = np.random.default_rng(3)
    g = UNIFORM
    mu = rng.normal(size=154)
    m = UCBMap(g, mu, np.zeros(154), beta=0.0)
    P = rng.uniform([-155.5, 9.0], [-129.5, 35.0], size=(4, 7, 2))
    out = m(P)
    assert out.shape == (4, 7)
    np.testing.assert_allclose(out.reshape(-1), m(P.reshape(-1, 2)))
    assert m(np.array([-140.0, 20.0])).shape == ()
    k = int(np.argmax(mu))
    np.testing.assert_array_equal(m.argmax_point(), points(g)[k])
    assert m.grid_values.shape == (11, 14)


def test_ucb_is_mean_plus_sqrt_beta_std():
    g = UNIFORM
    rng = np.random.default_rng(4)
    mu, std = rng.normal(size=154), rng.uniform(0, 1, 154)
    a, b = UCBMap(g, mu, std, beta=0.0), UCBMap(g, mu, std, beta=9.0)
    P = rng.uniform([-155.5, 9.0], [-129.5, 35.0], size=(50, 2))
    np.testing.assert_allclose(b(P) - a(P), 3.0 * UCBMap(g, np.zeros(154), std, 1.0)(P), atol=1e-12)


@pytest.mark.parametrize("args", [
    (UNIFORM, np.zeros(10), np.zeros(154), 1.0),
    (UNIFORM, np.zeros(154), -np.ones(154), 1.0),
    (UNIFORM, np.zeros(154), np.zeros(154), -1.0),
    (UNIFORM, np.full(154, np.nan), np.zeros(154), 1.0),
    (grid([0.0, 0.0, 1.0], [0.0, 1.0]), np.zeros(6), np.zeros(6), 1.0),
    (grid([0.0], [0.0, 1.0]), np.zeros(2), np.zeros(2), 1.0),
])
def test_rejects_bad_input(args):
    with pytest.raises(ValueError):
        UCBMap(*args)


def test_rejects_bad_points():
    m = UCBMap(UNIFORM, np.zeros(154), np.zeros(154), 1.0)
    with pytest.raises(ValueError):
        m(np.zeros((3, 3)))
    with pytest.raises(ValueError):
        m(np.array([[np.nan, 20.0]]))
