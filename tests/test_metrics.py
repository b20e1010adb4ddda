"""Tests of field/metrics.py: the paper's four percent metrics and the hotspot detection times."""
from __future__ import annotations

import numpy as np
import pytest

from field.grid import Grid
from field.metrics import DEFAULT_DETECT_RADIUS, detect_times, metrics
from field.synthetic import SyntheticField

KEYS = {"terminal_regret_pct", "avg_cumulative_regret_pct", "rmse_pct", "distance_pct"}


@pytest.fixture(scope="module")
def f():
    return SyntheticField()


def test_perfect_estimate_scores_zero(f):
    m = metrics(f, f.argmax, f.truth(130), [f.f_max] * 3)
    assert set(m) == KEYS and all(isinstance(v, float) for v in m.values())
    assert all(abs(v) < 1e-9 for v in m.values())


def test_metric_values_follow_their_definitions(f):
    x_hat = f.argmin  # where f = f_min: the worst possible report
    mu = f.truth(130) + 0.05
    path = np.array([f.f_max, f.f_min, f.f_min + 0.25 * f.range])
    m = metrics(f, x_hat, mu.reshape(130, 130), path)
    assert m["terminal_regret_pct"] == pytest.approx(100.0)
    assert m["avg_cumulative_regret_pct"] == pytest.approx(100 * (0 + 1 + 0.75) / 3)
    assert m["rmse_pct"] == pytest.approx(100 * 0.05 / f.range)
    d = np.linalg.norm(x_hat - f.argmax)
    assert m["distance_pct"] == pytest.approx(100 * d / f.box.diagonal)


def test_distance_and_regret_at_an_offset_report(f):
    x_hat = f.argmax + [3.0, -4.0]
    m = metrics(f, x_hat, f.truth(130), [0.5])
    assert m["distance_pct"] == pytest.approx(100 * 5.0 / f.box.diagonal)
    assert m["terminal_regret_pct"] == pytest.approx(100 * (f.f_max - f.values(x_hat)[0]) / f.range)
    assert 0 < m["terminal_regret_pct"] < 100


def test_metrics_on_a_custom_grid_and_bad_input(f):
    g = Grid.regular(f.box, 30)
    m = metrics(f, f.argmax, f.values(g.points), [1.0], grid=g)
    assert m["rmse_pct"] == pytest.approx(0.0, abs=1e-12)
    assert metrics(f, f.argmax, np.zeros(900), [1.0], grid=g)["rmse_pct"] > 10
    with pytest.raises(ValueError, match="mu_grid"):
        metrics(f, f.argmax, np.zeros(100), [1.0])
    with pytest.raises(ValueError, match="path_values"):
        metrics(f, f.argmax, f.truth(130), [])
    with pytest.raises(ValueError, match="x_hat"):
        metrics(f, np.zeros((2, 2)), f.truth(130), [1.0])


def test_detect_times_counts_distinct_hotspots_in_time_order(f):
    hs = f.hotspots(4)
    far = np.array([-155.0, 34.5])
    xy = np.array([hs[2] + [0.3, 0.0],   # t=5: hotspot 2
                   hs[0] + [0.0, 0.5],   # t=9: hotspot 0 again (later, ignored)
                   hs[0] - [0.2, 0.2],   # t=3: hotspot 0 (first)
                   hs[2],                # t=7: hotspot 2 again, no new detection
                   far])                 # t=1: nothing
    t = np.array([5, 9, 3, 7, 1])
    assert detect_times(f, xy, t) == [3, 5, None, None]
    assert detect_times(f, np.empty((0, 2)), np.empty(0, dtype=int)) == [None] * 4
    # k=2 counts only the two most prominent hotspots, 0 and 1: hotspot 2 is not one of them
    assert detect_times(f, xy, t, k=2) == [3, None]


def test_detect_radius_is_inclusive_and_configurable(f):
    h = f.hotspots(4)[1]
    r = DEFAULT_DETECT_RADIUS
    inside, outside = h + [r * 0.999, 0.0], h + [r * 1.001, 0.0]
    assert detect_times(f, [inside], [4])[0] == 4
    assert detect_times(f, [outside], [4])[0] is None
    assert detect_times(f, [outside], [4], radius=2 * r)[0] == 4
    with pytest.raises(ValueError):
        detect_times(f, [inside], [4], radius=0.0)
    with pytest.raises(ValueError):
        detect_times(f, [inside, outside], [4])
    with pytest.raises(ValueError):
        detect_times(f, [inside], [4.5])


def test_detect_times_agrees_with_a_plain_loop(f):
    """Random multi-robot samples near the hotspots against a direct reading of the definition."""
    rng = np.random.default_rng(7)
    hs = f.hotspots(4)
    for _ in range(20):
        n = int(rng.integers(1, 60))
        xy = hs[rng.integers(0, 4, n)] + rng.normal(0, 1.5, (n, 2))
        t = rng.integers(1, 100, n)
        first = []
        for h in hs:
            hit = [ti for (p, ti) in zip(xy, t) if np.hypot(*(p - h)) <= DEFAULT_DETECT_RADIUS]
            if hit:
                first.append(min(hit))
        want = sorted(first) + [None] * (4 - len(first))
        got = detect_times(f, xy, t)
        assert got == want
        assert all(isinstance(v, int) for v in got if v is not None)
