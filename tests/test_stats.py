"""Experiment statistics (agents/experiments/stats.py): the signed-rank p against scipy's public
permutation test, Holm-Bonferroni by hand, the win rule, mission averages, curve bands."""

import math

import numpy as np
import pytest
from scipy import stats as sps

from agents.experiments import stats
from agents.experiments.stats import compare, holm, mean_interval, paired, trial_metrics, wilcoxon_p, win


def scipy_exact(d):
    if np.count_nonzero(d) < 2:  # scipy's permutation test needs two observations; its default answers
        return float(sps.wilcoxon(d, zero_method="wilcox").pvalue)
    return float(sps.wilcoxon(d, zero_method="wilcox", alternative="two-sided",
                              method=sps.PermutationMethod(n_resamples=np.inf)).pvalue)


CASES = [np.array([0.0, 1.0, 1.0, -2.0]), np.array([3.0]), np.array([0.0, 0.0, 5.0]), np.arange(1.0, 11.0),
         np.array([1.0, -1.0] * 5), np.array([130.0, 130.0, 12.0, -3.0, 130.0, 0.0, 7.0, 7.0, -7.0])]


@pytest.mark.parametrize("k", range(len(CASES) + 4))
def test_the_signed_rank_p_is_scipys_permutation_test(k):
    """Ties (censored detect times), zeros and tiny samples: the exact enumeration equals
    scipy.stats.wilcoxon with method=PermutationMethod (exact), through its public API."""
    if k < len(CASES):
        d = CASES[k]
    else:
        rng = np.random.default_rng(k)
        d = np.round(rng.normal(size=int(rng.integers(5, 12))) * 3, int(rng.integers(0, 2)))
    assert wilcoxon_p(d) == pytest.approx(scipy_exact(d), rel=1e-12, abs=0)


def test_the_signed_rank_p_falls_back_to_scipy_on_any_failure(monkeypatch):
    d = np.array([1.0, 2.0, 2.0, -0.5, 3.0, 4.0])

    def broken(nz):
        raise TypeError("a changed signature")

    monkeypatch.setattr(stats, "_exact_signed_rank_p", broken)
    assert wilcoxon_p(d) == float(sps.wilcoxon(d, zero_method="wilcox").pvalue)
    d = np.arange(1.0, 26.0)  # above the exact enumeration's size: scipy answers
    monkeypatch.undo()
    assert wilcoxon_p(d) == float(sps.wilcoxon(d, zero_method="wilcox").pvalue)


def test_holm_by_hand():
    # sorted 0.01, 0.02, 0.03, 0.5 -> 4 x 0.01, 3 x 0.02, max(0.06, 2 x 0.03), max(0.06, 0.5)
    got = holm([0.03, None, 0.01, 0.5, 0.02])
    assert got[1] is None
    assert got[2] == pytest.approx(0.04) and got[4] == pytest.approx(0.06)
    assert got[0] == pytest.approx(0.06) and got[3] == pytest.approx(0.5)
    assert holm([0.4, 0.3]) == [pytest.approx(0.6), pytest.approx(0.6)]  # monotone: max with the previous


def test_a_win_needs_the_adjusted_p_and_the_interval():
    assert win({"ci95": [1.0, 2.0], "wilcoxon_p": 0.001, "p_holm": 0.01})
    assert not win({"ci95": [1.0, 2.0], "wilcoxon_p": 0.001, "p_holm": 0.2})
    assert not win({"ci95": [-1.0, 2.0], "wilcoxon_p": 0.001, "p_holm": 0.001})
    assert not win({"ci95": [1.0, 2.0], "wilcoxon_p": None, "p_holm": None})


def _trial(method, i, tr, curve):
    return {"method": method, "trial": i, "n_steps": len(curve), "detect_times": [3, None],
            "metrics": {"terminal_regret_pct": tr, "avg_cumulative_regret_pct": 1.0, "rmse_pct": 2.0,
                        "distance_pct": 3.0},
            "curves": {k: list(curve) for k in ("terminal_regret_pct", "avg_cumulative_regret_pct", "rmse_pct",
                                                "distance_pct")}}


def test_paired_entries_carry_p_holm_over_the_family_and_mission_averages():
    trials = []
    for i in range(10):
        trials.append(_trial("A", i, 10.0 + i, [4.0, 2.0, 0.0]))
        trials.append(_trial("B", i, 1.0 + 0.1 * i, [1.0, 1.0, 1.0]))
        trials.append(_trial("C", i, 5.0 + (i % 3), [2.0, 2.0, 2.0]))
    m = trial_metrics(trials[0])
    assert m["terminal_regret_pct@1-3"] == 2.0  # the mission average, t = 1..T
    doc = paired(trials, seed=0)
    assert list(doc) == ["A vs B", "A vs C", "B vs C"]
    raw = [doc[p]["terminal_regret_pct"]["wilcoxon_p"] for p in doc]
    adj = [doc[p]["terminal_regret_pct"]["p_holm"] for p in doc]
    assert adj == [pytest.approx(v) for v in holm(raw)] and all(a >= r for a, r in zip(adj, raw))
    # every A - B difference positive, 10 trials: exact p = 2/1024, times 3 pairs at most
    assert raw[0] == pytest.approx(2 / 1024) and adj[0] <= 3 * 2 / 1024 and doc["A vs B"]["terminal_regret_pct"]["win"]
    only = paired(trials, seed=0, pairs=[("A", "C")])
    assert list(only) == ["A vs C"]
    assert only["A vs C"]["terminal_regret_pct"]["p_holm"] == only["A vs C"]["terminal_regret_pct"]["wilcoxon_p"]


def test_curve_bands_are_the_interval_of_the_mean():
    c = np.array([[0.0, 1.0], [2.0, 1.0], [4.0, 1.0]])
    lo, hi = mean_interval(c)
    half = sps.t.ppf(0.975, 2) * 2.0 / math.sqrt(3)
    assert lo[0] == pytest.approx(2.0 - half) and hi[0] == pytest.approx(2.0 + half)
    assert lo[1] == hi[1] == 1.0
    r = compare(np.array([1.0, 2.0, 3.0]), np.random.default_rng(0), resamples=2000)
    assert r["n"] == 3 and r["ci95"][0] >= 1.0 and r["ci95"][1] <= 3.0
