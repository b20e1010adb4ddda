"""Voronoi partition (agents/planning/partition.py) and regions (agents/planning/region.py): labels, weighted
centroids (eq. 2) and their fallbacks, generator rules, cells as regions."""

import numpy as np
import pytest

from agents.planning.partition import cell_of, generators, voronoi_labels, weighted_centroids
from agents.planning.region import Region
from field.box import PAPER_BOX

BOX = PAPER_BOX


def grid(n=40):
    lon = np.linspace(BOX.lon_min, BOX.lon_max, n)
    lat = np.linspace(BOX.lat_min, BOX.lat_max, n)
    return np.stack(np.meshgrid(lon, lat), axis=-1).reshape(-1, 2)


G = grid()
STARTS = np.array([[-151.0, 11.0], [-149.0, 12.0], [-152.0, 13.5], [-147.5, 10.5]])  # clustered, bottom left


def bump(center, width=3.0):
    return np.exp(-((G - np.asarray(center)) ** 2).sum(axis=1) / (2 * width**2))


def test_labels_match_brute_force():
    rng = np.random.default_rng(0)
    gens = rng.uniform([-155, 9], [-130, 35], size=(6, 2))
    lab = voronoi_labels(G, gens)
    for i, x in enumerate(G):
        d = [np.hypot(*(x - g)) for g in gens]
        assert lab[i] == int(np.argmin(d))


def test_ties_go_to_the_lowest_index():
    gens = np.array([[-140.0, 20.0], [-130.0, 20.0]])
    mid = np.array([[-135.0, 25.0]])  # on the bisector
    assert voronoi_labels(mid, gens)[0] == 0
    assert Region(BOX, gens, 0).contains(mid)[0] and not Region(BOX, gens, 1).contains(mid)[0]


def test_centroids_match_a_loop_reference():
    rng = np.random.default_rng(1)
    gens = rng.uniform([-155, 9], [-130, 35], size=(5, 2))
    lab = voronoi_labels(G, gens)
    w = rng.normal(0.3, 0.5, size=len(G))  # some negative: clipped at 0
    got = weighted_centroids(G, lab, w, 5)
    for i in range(5):
        pts, wi = G[lab == i], np.maximum(w[lab == i], 0)
        ref = np.array([sum(wi[j] * pts[j, 0] for j in range(len(pts))), sum(wi[j] * pts[j, 1] for j in range(len(pts)))]) / wi.sum()
        np.testing.assert_allclose(got[i], ref, rtol=1e-12)


def test_centroid_fallbacks():
    gens = np.array([[-150.0, 15.0], [-135.0, 30.0], [-100.0, 80.0]])  # cell 2 is empty (outside the box)
    lab = voronoi_labels(G, gens)
    assert not np.any(lab == 2)
    w = np.where(lab == 0, -1.0, 1.0)  # cell 0: every weight negative -> zero after clipping
    c = weighted_centroids(G, lab, w, 3, fallback=gens)
    np.testing.assert_allclose(c[0], G[lab == 0].mean(axis=0))  # unweighted centroid
    np.testing.assert_allclose(c[1], G[lab == 1].mean(axis=0))  # uniform weights: same
    np.testing.assert_array_equal(c[2], gens[2])  # empty: its generator
    with pytest.raises(ValueError):
        weighted_centroids(G, lab, w, 3)  # empty cell, no fallback


def test_rules_positions_and_centroids():
    w = bump([-136.0, 29.0])
    np.testing.assert_array_equal(generators("positions", STARTS, G, w), STARTS)
    one = generators("centroids", STARTS, G, w)
    ref = weighted_centroids(G, voronoi_labels(G, STARTS), w, 4, fallback=STARTS)
    np.testing.assert_array_equal(one, ref)


def test_lloyd_moves_generators_toward_heavy_weight_and_spreads_them():
    hot = np.array([-136.0, 29.0])
    w = 0.05 + bump(hot, 4.0)
    pos = STARTS
    lloyd = generators("lloyd", pos, G, w, iters=100, tol=1e-8)
    # the nearest generator ends up much closer to the heavy weight than any start was
    assert np.hypot(*(lloyd - hot).T).min() < 0.5 * np.hypot(*(pos - hot).T).min()
    # Lloyd spreads the clustered starts out: cells become comparable in weight
    lab = voronoi_labels(G, lloyd)
    mass = np.bincount(lab, weights=w, minlength=4)
    mass0 = np.bincount(voronoi_labels(G, pos), weights=w, minlength=4)
    assert mass.min() / mass.max() > mass0.min() / mass0.max()
    # at convergence the generators are their own cells' weighted centroids
    np.testing.assert_allclose(weighted_centroids(G, lab, w, 4, fallback=lloyd), lloyd, atol=1e-6)


def test_lloyd_stops_at_tol_or_iters():
    w = 0.05 + bump([-136.0, 29.0], 4.0)
    one = generators("lloyd", STARTS, G, w, iters=1)
    np.testing.assert_array_equal(one, generators("centroids", STARTS, G, w))
    a = generators("lloyd", STARTS, G, w, iters=200, tol=1e-3)
    b = generators("lloyd", STARTS, G, w, iters=200, tol=1e-3)
    np.testing.assert_array_equal(a, b)  # deterministic


def test_bad_input_raises():
    w = np.ones(len(G))
    with pytest.raises(ValueError):
        generators("kmeans", STARTS, G, w)
    with pytest.raises(ValueError):
        generators("lloyd", STARTS, G, w[:-1])
    with pytest.raises(ValueError):
        voronoi_labels(G, np.zeros((3, 3)))
    with pytest.raises(ValueError):
        weighted_centroids(G, np.full(len(G), 7), w, 3)
    with pytest.raises(ValueError):
        Region(BOX, STARTS, owner=4)


def test_cell_of_agrees_with_labels_and_partitions_the_box():
    gens = generators("lloyd", STARTS, G, 0.05 + bump([-136.0, 29.0], 4.0))
    lab = voronoi_labels(G, gens)
    masks = np.array([cell_of(i, gens, BOX, grid_points=G).grid_mask(G) for i in range(4)])
    np.testing.assert_array_equal(masks, lab[None, :] == np.arange(4)[:, None])
    assert (masks.sum(axis=0) == 1).all()


def test_region_polygon_matches_contains():
    gens = np.array([[-150.0, 14.0], [-135.0, 15.0], [-148.0, 30.0], [-134.0, 31.0]])
    g = grid(120)
    for i in range(4):
        r = Region(BOX, gens, i)
        V = r.vertices()
        x, y = V.T
        area = 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))
        frac = r.contains(g).mean()
        assert area / (26.0 * 26.0) == pytest.approx(frac, abs=0.02)
        A, b = r.halfplanes()
        assert np.all(g[r.contains(g)] @ A.T <= b + 1e-9)


def test_anchor_is_in_the_region():
    gens = np.array([[-150.0, 14.0], [-120.0, 14.0]])  # generator 1 lies outside the box
    r1 = Region(BOX, gens, 1)
    assert not r1.contains(gens[1:])[0]
    a = r1.anchor
    assert r1.contains(a[None, :])[0]
    assert a[0] == pytest.approx(BOX.lon_max, abs=0.5)  # nearest in-region point to (-120, 14)
    r0 = Region(BOX, gens, 0, grid_points=G)
    np.testing.assert_array_equal(r0.anchor, gens[0])  # the generator itself
    assert Region.whole(BOX).contains(Region.whole(BOX).anchor[None, :])[0]


def test_the_lloyd_loop_centroids_are_weighted_centroids_exactly():
    """partition._centroids (the Lloyd loop's fast path) equals weighted_centroids bit for bit,
    zero-weight and empty cells included."""
    from agents.planning.partition import _centroids

    rng = np.random.default_rng(4)
    X = rng.uniform(0, 10, (500, 2))
    w = rng.normal(0.2, 1.0, 500)
    lab = rng.integers(0, 5, 500)
    lab[lab == 3] = 2  # cell 3 empty
    w[lab == 1] = -1.0  # cell 1 weightless: unweighted centroid
    fb = rng.uniform(0, 10, (5, 2))
    wc = np.maximum(w, 0.0)
    got = _centroids(X, lab, wc, wc * X[:, 0], wc * X[:, 1], 5, fb)
    assert np.array_equal(got, weighted_centroids(X, lab, w, 5, fallback=fb))


def test_nearest_generator_equals_the_argmin_of_the_distance_matrix():
    """The running-minimum form (agents/planning/region.py) against the matrix argmin it replaced:
    the same labels bit for bit, ties (generators on grid points, duplicated generators, rounded
    positions) included, for 1 to 40 generators."""
    from agents.planning.region import nearest_generator, nearest_generator_tensor

    def reference(pts, g):
        dx = pts[:, 0:1] - g[:, 0]
        dy = pts[:, 1:2] - g[:, 1]
        return np.argmin(dx * dx + dy * dy, axis=1)

    rng = np.random.default_rng(12)
    lon, lat = np.linspace(-155.5, -129.5, 130), np.linspace(9, 35, 130)
    grid = np.array(np.meshgrid(lon, lat)).reshape(2, -1).T.copy()
    for trial in range(300):
        k = int(rng.integers(1, 41))
        if trial % 3 == 0:
            g = grid[rng.integers(0, len(grid), k)]
        elif trial % 3 == 1:
            g = np.round(rng.uniform([-155.5, 9], [-129.5, 35], (k, 2)), 1)
        else:
            g = rng.uniform([-155.5, 9], [-129.5, 35], (k, 2))
        if k > 1 and trial % 5 == 0:
            g[k - 1] = g[0]
        got = nearest_generator(grid, g)
        assert got.dtype == reference(grid, g).dtype or np.issubdtype(got.dtype, np.integer)
        assert np.array_equal(got, reference(grid, g))
        assert np.array_equal(nearest_generator_tensor(lon, lat, g), got)  # the per-axis form too
    assert len(nearest_generator(grid[:0], g)) == 0


def test_compiled_lloyd_iteration_gives_the_numpy_bits(monkeypatch):
    """partition.generators through agents/planning/lloyd_kernel.py equals the numpy path bit
    for bit: fleets of 2..33 generators, duplicated generators and generators on grid points
    (ties), cells with no positive weight and empty cells (the fallbacks), rules lloyd and
    centroids."""
    from agents.planning import partition as P
    from field.box import PAPER_BOX
    from field.grid import Grid

    assert P.warm_lloyd()
    X = Grid.regular(PAPER_BOX, 130).points
    rng = np.random.default_rng(7)
    checked = 0
    for trial in range(60):
        k = int(rng.integers(2, 34))
        pos = np.column_stack([rng.uniform(PAPER_BOX.lon_min, PAPER_BOX.lon_max, k),
                               rng.uniform(PAPER_BOX.lat_min, PAPER_BOX.lat_max, k)])
        if trial % 5 == 0:
            pos[1] = pos[0]
        if trial % 7 == 0:
            pos = X[rng.integers(0, len(X), k)]
        w = rng.normal(size=len(X)) + (trial % 3) * np.sin(X[:, 0] / 3)
        if trial % 4 == 0:
            w[X[:, 0] < -140] = -1.0  # cells without positive weight: unweighted centroids
        if trial % 6 == 0:
            pos[-1] = (PAPER_BOX.lon_min - 50.0, PAPER_BOX.lat_min - 50.0)  # far outside: an empty cell
        for rule in ("lloyd", "centroids"):
            compiled = P.generators(rule, pos, X, w)
            monkeypatch.setattr(P, "_LLOYD", False)
            reference = P.generators(rule, pos, X, w)
            monkeypatch.undo()
            assert compiled.tobytes() == reference.tobytes(), (trial, rule, k)
            checked += 1
    assert checked == 120
