"""Product Matern kernels (agents/gp/kernel.py) beside the SE one: each 1-D factor is
scikit-learn's Matern in one dimension, the 2-D kernel is the product of the factors (not
scikit-learn's 2-D Matern, which is a function of the Euclidean distance), the likelihood
gradients are right, the Kronecker fit equals the dense likelihood, and the grid GP's posterior
equals the textbook one."""

import numpy as np
import pytest
from sklearn.gaussian_process.kernels import Matern

from agents.gp.hyper import Hyper, _LML, fit_hyper, log_marginal_likelihood
from agents.gp.kernel import axis_factor, cov
from agents.gp.posterior import GridGP
from agents.gp.truegp import _KronLML

NU = {"matern32": 1.5, "matern52": 2.5}


@pytest.mark.parametrize("kind", ["matern32", "matern52"])
def test_each_axis_factor_is_sklearns_1d_matern(kind):
    rng = np.random.default_rng(0)
    a, b = rng.uniform(-10, 10, 40), rng.uniform(-10, 10, 30)
    for ls in (0.5, 2.3, 13.0):
        ref = Matern(length_scale=ls, nu=NU[kind])(a[:, None], b[:, None])
        np.testing.assert_allclose(axis_factor(a, b, ls, kind), ref, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("kind", ["matern32", "matern52"])
def test_the_2d_kernel_is_the_product_of_the_factors(kind):
    rng = np.random.default_rng(1)
    A, B = rng.uniform(-5, 5, (25, 2)), rng.uniform(-5, 5, (20, 2))
    h = Hyper(0.7, (1.5, 4.0), 0.05, kind)
    f0 = Matern(length_scale=1.5, nu=NU[kind])(A[:, :1], B[:, :1])
    f1 = Matern(length_scale=4.0, nu=NU[kind])(A[:, 1:], B[:, 1:])
    np.testing.assert_allclose(cov(A, B, h), 0.49 * f0 * f1, rtol=1e-12)
    # and it is not scikit-learn's 2-D (Euclidean-distance) Matern
    iso = 0.49 * Matern(length_scale=[1.5, 4.0], nu=NU[kind])(A, B)
    assert np.max(np.abs(cov(A, B, h) - iso)) > 1e-3


@pytest.mark.parametrize("kind", ["se", "matern32", "matern52"])
def test_likelihood_gradients_match_finite_differences(kind):
    rng = np.random.default_rng(2)
    X = rng.uniform(0, 10, (30, 2))
    y = np.sin(X[:, 0]) + 0.3 * np.cos(X[:, 1]) + 0.05 * rng.standard_normal(30)
    h = Hyper(0.9, (2.0, 3.0), 0.1, kind)
    v, g = log_marginal_likelihood(X, y, h, eval_gradient=True)
    th = np.log([0.9, 2.0, 3.0, 0.1])
    f = _LML(X, y, None, kind)
    eps = 1e-6
    num = [(-f(th + eps * e)[0] + f(th - eps * e)[0]) / (2 * eps) for e in np.eye(4)]
    np.testing.assert_allclose(g, num, rtol=1e-5, atol=1e-6)
    fit = fit_hyper(X, y, init=h, noise_std=0.1)
    assert fit.kernel == kind and log_marginal_likelihood(X, y, fit) >= v - 1e-9


@pytest.mark.parametrize("kind", ["matern32", "matern52"])
def test_the_kronecker_fit_equals_the_dense_likelihood(kind):
    lon, lat = np.linspace(0, 10, 7), np.linspace(-3, 5, 6)
    X = np.column_stack([np.tile(lon, lat.size), np.repeat(lat, lon.size)])
    y = np.sin(X[:, 0] / 2) * np.cos(X[:, 1] / 3)
    th = np.log([0.8, 2.5, 1.7, 0.05])
    neg_k, g_k = _KronLML(lon, lat, y.reshape(lat.size, lon.size), kind)(th)
    neg_d, g_d = _LML(X, y, None, kind)(th)
    assert neg_k == pytest.approx(neg_d, rel=1e-9)
    np.testing.assert_allclose(g_k, g_d, rtol=1e-7, atol=1e-8)


@pytest.mark.parametrize("kind", ["matern32", "matern52"])
def test_the_grid_posterior_is_the_textbook_one(kind):
    rng = np.random.default_rng(3)
    lon, lat = np.linspace(-5, 5, 21), np.linspace(0, 8, 17)
    G = np.column_stack([np.tile(lon, lat.size), np.repeat(lat, lon.size)])
    h = Hyper(0.6, (1.2, 2.0), 0.05, kind)
    gp = GridGP(h, G, capacity=8)
    X = rng.uniform([-5, 0], [5, 8], (30, 2))
    y = np.sin(X[:, 0]) * X[:, 1] / 8
    gp.add(X[:12], y[:12])  # beyond its capacity and in blocks, as a robot merges
    for i in range(12, 30):
        gp.add(X[i:i + 1], y[i:i + 1])
    K = cov(X, X, h) + 0.05 ** 2 * np.eye(30)
    Ks = cov(X, G, h)
    mu = Ks.T @ np.linalg.solve(K, y)
    var = 0.36 - np.einsum("ij,ij->j", Ks, np.linalg.solve(K, Ks))
    np.testing.assert_allclose(gp.mean, mu, atol=1e-10)
    np.testing.assert_allclose(gp.var, var, atol=1e-10)


def test_a_large_matern_gp_agrees_with_the_textbook_one():
    """Above 600 samples the grid GP may go through the axes' numerical rank: a Matern factor's
    rank is higher than an SE one's, and the result must still be the posterior."""
    rng = np.random.default_rng(4)
    lon, lat = np.linspace(-5, 5, 41), np.linspace(0, 8, 33)
    G = np.column_stack([np.tile(lon, lat.size), np.repeat(lat, lon.size)])
    h = Hyper(0.6, (3.0, 4.0), 0.1, "matern52")
    X = rng.uniform([-5, 0], [5, 8], (650, 2))
    y = np.sin(X[:, 0]) * X[:, 1] / 8 + 0.1 * rng.standard_normal(650)
    gp = GridGP(h, G, capacity=700)
    gp.add(X[:600], y[:600])
    gp.add(X[600:], y[600:])
    K = cov(X, X, h) + 0.01 * np.eye(650)
    mu = cov(X, G, h).T @ np.linalg.solve(K, y)
    np.testing.assert_allclose(gp.mean, mu, atol=1e-8)
