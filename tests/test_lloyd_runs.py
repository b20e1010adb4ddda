"""The compiled Lloyd iteration's runs along grid rows (agents/planning/lloyd_kernel.py) give the
numpy path's labels and sums bit for bit where the runs are hardest to get right: generators
sharing a longitude (s_i = 0), mirror images across a grid row (exact ties), near ties 1e-13
apart, duplicates, generators on grid nodes, far outside the box, and fleets up to 64."""

import numpy as np

from agents.planning import partition as P
from field.box import PAPER_BOX
from field.grid import Grid, tensor_axes


def _numpy_labels_and_sums(X, g, w):
    lab = P.nearest_generator(X, g)
    k = len(g)
    return lab, [np.bincount(lab, weights=v, minlength=k) for v in (w, w * X[:, 0], w * X[:, 1])]


def test_runs_give_the_numpy_labels_and_sums_bit_for_bit():
    assert P.warm_lloyd()
    from agents.planning.lloyd_kernel import cell_sums

    X = Grid.regular(PAPER_BOX, 130).points
    lon, lat = tensor_axes(X)
    rng = np.random.default_rng(23)
    for trial in range(160):
        k = int(rng.integers(1, 65))
        g = np.column_stack([rng.uniform(PAPER_BOX.lon_min, PAPER_BOX.lon_max, k),
                             rng.uniform(PAPER_BOX.lat_min, PAPER_BOX.lat_max, k)])
        kind = trial % 8
        if kind == 1 and k > 1:
            g[1] = g[0]  # a duplicate: a tie everywhere, to the lower index
        elif kind == 2:
            g = X[rng.integers(0, len(X), k)].copy()  # on grid nodes
        elif kind == 3:
            g = np.round(g)  # shared coordinates, many exact ties
        elif kind == 4 and k > 2:
            g[1:, 0] = g[0, 0]  # one longitude for all: no run ever ends by slope
        elif kind == 5 and k > 1:
            g[1, 0], g[1, 1] = g[0, 0], 2 * lat[60] - g[0, 1]  # mirror images: a tied grid row
        elif kind == 6 and k > 1:
            g[1] = g[0] + 1e-13  # a near tie below any margin
        elif kind == 7:
            g[-1] = (PAPER_BOX.lon_min - 50.0, PAPER_BOX.lat_min - 50.0)  # far outside: an empty cell
        w = rng.normal(size=len(X))
        lab, *sums = cell_sums(lon, lat, g, w, w * X[:, 0], w * X[:, 1])
        ref_lab, ref_sums = _numpy_labels_and_sums(X, g, w)
        assert np.array_equal(lab, ref_lab), (trial, k)
        for got, ref in zip(sums, ref_sums):
            assert got.tobytes() == ref.tobytes(), (trial, k)
