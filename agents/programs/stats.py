"""Experiment statistics: per-method summaries and paired comparisons between methods.

A trial's metrics are `NAME` (at the full budget), `NAME@a-b` (the per-step curve averaged over
mission times a..b), `NAME@t` (at mission time t), `detect_time_k` (the time to detect k hotspots;
a trial that never does counts the budget) and `detect_time_k@rR` (the same with detection
radius R degrees). `aggregate` gives, per method and metric, the mean, the sample standard
deviation (ddof 1) and n, and for detect times `n_censored`.

`paired` compares every pair of methods on the trials they share (same seed and field: every
method runs on the same ones): per metric, the mean of the paired differences A - B, a 95%
percentile bootstrap interval of that mean (10,000 resamples, from a seeded generator), and the
Wilcoxon signed-rank p-value (scipy.stats.wilcoxon, two-sided; null when every difference is
zero, where the test is undefined). A difference is called a win only where the interval
excludes zero (README).
"""

from __future__ import annotations

import itertools
import math

import numpy as np
from scipy import stats as sps

from agents.programs.outcome import METRIC_KEYS

BOOTSTRAP_RESAMPLES = 10_000


def _stat(values) -> dict:
    v = np.asarray(values, dtype=float)
    return {"mean": float(v.mean()), "std": float(v.std(ddof=1)) if v.size > 1 else 0.0, "n": int(v.size)}


def trial_metrics(t: dict, windows=(), points=()) -> dict[str, float]:
    """Every metric of one trial result (see the module docstring), as plain floats."""
    out = {k: float(t["metrics"][k]) for k in METRIC_KEYS}
    n = t["n_steps"]
    if t.get("curves"):
        for a, b in windows:
            if b <= n:
                for k in METRIC_KEYS:
                    out[f"{k}@{a}-{b}"] = float(np.mean(t["curves"][k][a - 1:b]))
        for p in points:
            if p <= n:
                for k in METRIC_KEYS:
                    out[f"{k}@{p}"] = float(t["curves"][k][p - 1])
    for name, times in _detect_series(t):
        for i, v in enumerate(times):
            out[f"detect_time_{i + 1}{name}"] = float(n if v is None else v)
    return out


def _detect_series(t: dict):
    yield "", t["detect_times"]
    for r, times in sorted((t.get("detect_times_at") or {}).items(), key=lambda kv: float(kv[0])):
        yield f"@r{r}", times


def aggregate(trials: list[dict], windows=(), points=()) -> dict:
    """{METHOD: {METRIC: {mean, std, n[, n_censored]}}}, methods in first-seen order."""
    out: dict[str, dict] = {}
    for method in dict.fromkeys(t["method"] for t in trials):
        ts = [t for t in trials if t["method"] == method]
        per = [trial_metrics(t, windows, points) for t in ts]
        keys = [k for k in per[0] if all(k in p for p in per)]
        res = {k: _stat([p[k] for p in per]) for k in keys}
        for t0 in ts[:1]:
            for name, times in _detect_series(t0):
                for i in range(len(times)):
                    key = f"detect_time_{i + 1}{name}"
                    series = [dict(_detect_series(t))[name] for t in ts]
                    res[key]["n_censored"] = sum(s[i] is None for s in series)
        res["wall_s"] = _stat([t["wall_s"] for t in ts])
        out[method] = res
    return out


def paired(trials: list[dict], seed: int = 0, windows=(), points=(),
           resamples: int = BOOTSTRAP_RESAMPLES) -> dict:
    """{"A vs B": {METRIC: {mean_diff, ci95 [lo, hi], wilcoxon_p, n}}} for every pair of methods
    (in first-seen order), over the trials both have (matched by trial index)."""
    by = {}
    for t in trials:
        by.setdefault(t["method"], {})[t["trial"]] = trial_metrics(t, windows, points)
    methods = list(by)
    rng_seed = int(seed)
    out = {}
    for a, b in itertools.combinations(methods, 2):
        shared = sorted(set(by[a]) & set(by[b]))
        if not shared:
            continue
        keys = [k for k in by[a][shared[0]] if all(k in by[a][i] and k in by[b][i] for i in shared)]
        res = {}
        for j, k in enumerate(keys):
            d = np.array([by[a][i][k] - by[b][i][k] for i in shared])
            # one generator per (pair, metric), seeded from the experiment's seed: reproducible
            rng = np.random.default_rng([rng_seed, len(out), j])
            res[k] = compare(d, rng, resamples)
        out[f"{a} vs {b}"] = res
    return out


def compare(d: np.ndarray, rng: np.random.Generator, resamples: int = BOOTSTRAP_RESAMPLES) -> dict:
    """Mean paired difference, 95% percentile bootstrap interval, Wilcoxon signed-rank p."""
    d = np.asarray(d, dtype=float)
    n = d.size
    idx = rng.integers(0, n, size=(resamples, n))
    means = d[idx].mean(axis=1)
    lo, hi = np.percentile(means, [2.5, 97.5])
    if np.all(d == 0):
        p = None  # the signed-rank test is undefined when every difference is zero
    else:
        p = wilcoxon_p(d)
        p = None if math.isnan(p) else p
    return {"mean_diff": float(d.mean()), "ci95": [float(lo), float(hi)], "wilcoxon_p": p, "n": int(n)}


def wilcoxon_p(d: np.ndarray) -> float:
    """Two-sided Wilcoxon signed-rank p of the paired differences ``d`` (zeros dropped), exactly
    ``scipy.stats.wilcoxon(d, zero_method="wilcox", alternative="two-sided").pvalue``.

    With ties or zeros and n <= 13 scipy runs an exact permutation test over the 2**n sign
    flips, evaluating its statistic one flip at a time (~0.3 s a call: the fault study's 45
    pairs x 20 metrics spent minutes there). Here the same test is run with the same statistic
    (scipy's own), the same flips and the same p-value rule, but vectorised over the flips;
    anything else goes to scipy as before. tests/test_experiments.py checks the equality."""
    d = np.asarray(d, dtype=float)
    try:
        from scipy.stats._wilcoxon import _wilcoxon_statistic
    except ImportError:  # another scipy layout: its own path, slower, same answer
        _wilcoxon_statistic = None
    if _wilcoxon_statistic is not None and d.ndim == 1 and 0 < d.size <= 13:
        r_plus, _, _, _, _, has_ties = _wilcoxon_statistic(d, "auto", "wilcox", xp=np)
        if has_ties or np.any(d == 0):
            res = sps.permutation_test(
                (d,), lambda x, axis: _wilcoxon_statistic(x, "auto", "wilcox", xp=np)[0], vectorized=True,
                permutation_type="samples", n_resamples=9999, alternative="two-sided", axis=-1)
            return float(res.pvalue)
    return float(sps.wilcoxon(d, zero_method="wilcox", alternative="two-sided").pvalue)


def win(cmp: dict) -> bool:
    """A difference is a win (either way) only where its interval excludes zero."""
    lo, hi = cmp["ci95"]
    return lo > 0 or hi < 0
