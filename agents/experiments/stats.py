"""Experiment statistics: per-method summaries and paired comparisons between methods.

A trial's metrics are `NAME` (at the full budget), `NAME@a-b` (the per-step curve averaged over
mission times a..b), `NAME@t` (at mission time t), `detect_time_k` (the time to detect k hotspots;
a trial that never does counts the budget) and `detect_time_k@rR` (the same with detection
radius R degrees). `aggregate` gives, per method and metric, the mean, the sample standard
deviation (ddof 1) and n, and for detect times `n_censored`.

`paired` compares every pair of methods on the trials they share (same seed and field: every
method runs on the same ones): per metric, the mean of the paired differences A - B, a 95%
percentile bootstrap interval of that mean (10,000 resamples, from a seeded generator), and the
Wilcoxon signed-rank p-value (two-sided, exact over the sign flips with ties and zeros handled;
`wilcoxon_p`; null when every difference is zero, where the test is undefined), and `p_holm`,
that p adjusted by Holm-Bonferroni over the family of the comparisons of one metric in one
table (every pair of methods compared on it). A difference is called a win only where the
Holm-adjusted p is below 0.05 and the interval excludes zero (`win`): with 10 trials the
smallest exact two-sided signed-rank p is 2/1024, so a family of more than 25 pairs cannot win.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
from scipy import stats as sps

from agents.results.outcome import METRIC_KEYS

BOOTSTRAP_RESAMPLES = 10_000


def _stat(values) -> dict:
    v = np.asarray(values, dtype=float)
    return {"mean": float(v.mean()), "std": float(v.std(ddof=1)) if v.size > 1 else 0.0, "n": int(v.size)}


def mean_std_cell(st: dict, digits: int, width: int) -> str:
    """One table cell of an aggregate (`aggregate`): "mean ± std", then "(Nc)" where N trials
    never reached it (censored), right-aligned in `width`."""
    cens = f" ({st['n_censored']}c)" if st.get("n_censored") else ""
    return f"{st['mean']:.{digits}f} ± {st['std']:.{digits}f}{cens}".rjust(width)


def trial_metrics(t: dict, windows=(), points=()) -> dict[str, float]:
    """Every metric of one trial result (see the module docstring), as plain floats; with
    curves, always the mission average NAME@1-T (T the mission's steps)."""
    out = {k: float(t["metrics"][k]) for k in METRIC_KEYS}
    n = t["n_steps"]
    if t.get("curves"):
        windows = tuple(dict.fromkeys([(1, n), *windows]))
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
           resamples: int = BOOTSTRAP_RESAMPLES, pairs=None) -> dict:
    """{"A vs B": {METRIC: {mean_diff, ci95 [lo, hi], wilcoxon_p, p_holm, win, n}}} for every
    pair of methods (in first-seen order), or only `pairs` [(A, B)], over the trials both have
    (matched by trial index). `p_holm` is Holm-Bonferroni over the family of one metric: every
    pair of this table compared on it (`holm`)."""
    by = {}
    for t in trials:
        by.setdefault(t["method"], {})[t["trial"]] = trial_metrics(t, windows, points)
    methods = list(by)
    todo = list(itertools.combinations(methods, 2)) if pairs is None else [
        (a, b) for a, b in pairs if a in by and b in by]
    rng_seed = int(seed)
    out = {}
    for a, b in todo:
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
    holm_families(out)
    return out


def holm(pvalues) -> list:
    """Holm-Bonferroni adjusted p-values (None stays None and does not count in the family):
    sorted ascending p_(1) <= ... <= p_(m), adjusted p_(i) = max_{j <= i} min(1, (m - j + 1) p_(j))."""
    idx = [i for i, p in enumerate(pvalues) if p is not None]
    out = [None] * len(pvalues)
    m = len(idx)
    running = 0.0
    for rank, i in enumerate(sorted(idx, key=lambda i: pvalues[i])):
        running = max(running, min(1.0, (m - rank) * pvalues[i]))
        out[i] = running
    return out


def holm_families(paired_doc: dict) -> None:
    """Add `p_holm` and `win` to every entry of a `paired` document, a family being one metric
    over every pair of the table."""
    metrics = dict.fromkeys(k for res in paired_doc.values() for k in res)
    for k in metrics:
        cells = [res[k] for res in paired_doc.values() if k in res]
        for c, p in zip(cells, holm([c["wilcoxon_p"] for c in cells])):
            c["p_holm"] = p
            c["win"] = win(c)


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


#: the exact sign-flip enumeration runs up to this many non-zero differences (2**20 flips)
EXACT_MAX_N = 20


def wilcoxon_p(d: np.ndarray) -> float:
    """Two-sided Wilcoxon signed-rank p of the paired differences ``d``, zeros dropped
    (``zero_method="wilcox"``), ties given their average rank.

    The test is exact: the signed-rank statistic T+ = sum of the ranks of |d| over the positive
    differences, against its distribution over all 2**n sign flips, p = min(1, 2 min(P(T+ <=
    t), P(T+ >= t))), which is ``scipy.stats.wilcoxon(d, zero_method="wilcox",
    method=scipy.stats.PermutationMethod(n_resamples=inf)).pvalue`` (the test that handles ties
    and zeros; tests/test_experiments.py checks the equality), enumerated here as one matrix
    product per 65,536 flips instead of scipy's slower loop. Above EXACT_MAX_N differences, or
    on any failure of that path, scipy.stats.wilcoxon(d, zero_method="wilcox") (exact without
    ties, tie-corrected normal approximation with them) answers."""
    d = np.asarray(d, dtype=float)
    try:
        nz = d[d != 0]
        n = nz.size
        if d.ndim == 1 and 0 < n <= EXACT_MAX_N:
            return _exact_signed_rank_p(nz)
    except Exception:  # noqa: BLE001 - the fast path failed: scipy answers, whatever went wrong
        pass
    return float(sps.wilcoxon(d, zero_method="wilcox", alternative="two-sided").pvalue)


def _exact_signed_rank_p(nz: np.ndarray) -> float:
    r = sps.rankdata(np.abs(nz))
    n = r.size
    t_obs = float(r[nz > 0].sum())
    tol = 1e-9 * max(1.0, abs(t_obs))
    less = greater = 0
    total = 1 << n
    chunk = 1 << min(n, 16)
    bits = np.arange(n, dtype=np.int64)
    for lo in range(0, total, chunk):
        codes = np.arange(lo, min(lo + chunk, total), dtype=np.int64)
        t = ((codes[:, None] >> bits) & 1).astype(float) @ r
        less += int(np.count_nonzero(t <= t_obs + tol))
        greater += int(np.count_nonzero(t >= t_obs - tol))
    return float(min(1.0, 2.0 * min(less, greater) / total))


#: a win needs the Holm-adjusted p below this and a 95% interval that excludes zero
ALPHA = 0.05
#: fewer trials than this: the table says its intervals and tests are weak
FEW_TRIALS = 10


def win(cmp: dict) -> bool:
    """A difference is a win (either way) only where its interval excludes zero and its
    Holm-adjusted signed-rank p (the unadjusted one where no family was formed) is below ALPHA."""
    lo, hi = cmp["ci95"]
    p = cmp.get("p_holm", cmp.get("wilcoxon_p"))
    return (lo > 0 or hi < 0) and p is not None and p < ALPHA


def mean_interval(curves: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pointwise 95% t interval of the mean over trials (rows) of curves (trials, T): the band a
    study's curves draw (a mean +- std band says where trials lie, not where the mean does)."""
    c = np.asarray(curves, dtype=float)
    m = c.mean(axis=0)
    n = c.shape[0]
    if n < 2:
        return m, m
    half = sps.t.ppf(0.975, n - 1) * c.std(axis=0, ddof=1) / math.sqrt(n)
    return m - half, m + half
