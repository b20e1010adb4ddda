"""Paired comparison of two runs of the same experiment (e.g. before and after a planner change).

    python benchmarks/paired_trials.py BEFORE/trials.json AFTER/trials.json [--method TrueGP-MCTS] [--json]

Trials are paired by (method, seed). For each metric at the full budget, each window average
``NAME@a-b`` (the mean of the per-step curve over mission times a..b, as the experiment tables
compute it) and each detection time (a trial that never detects counts the budget), it prints
both means, the mean paired difference AFTER - BEFORE, a 95% percentile bootstrap interval of
that mean (10,000 resamples, seed 0) and the Wilcoxon signed-rank p-value (None when every
difference is zero). A difference whose interval excludes zero is marked ``*``.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

WINDOWS = ((1, 100), (101, 200), (201, 350))


def trial_metrics(t: dict) -> dict[str, float]:
    out = {k: float(v) for k, v in t["metrics"].items()}
    for k, curve in t.get("curves", {}).items():
        for a, b in WINDOWS:
            if len(curve) >= b:
                out[f"{k}@{a}-{b}"] = float(np.mean(curve[a - 1:b]))
    for i, d in enumerate(t.get("detect_times", []) or []):
        out[f"detect_time_{i + 1}"] = float(t["n_steps"] if d is None else d)
    return out


def paired(before: list[dict], after: list[dict], method: str | None = None, resamples: int = 10_000) -> dict:
    from scipy.stats import wilcoxon

    key = lambda t: (t["method"], t["seed"])  # noqa: E731
    b = {key(t): trial_metrics(t) for t in before if method in (None, t["method"])}
    a = {key(t): trial_metrics(t) for t in after if method in (None, t["method"])}
    common = sorted(set(a) & set(b))
    rng = np.random.default_rng(0)
    out: dict = {}
    for meth in sorted({k[0] for k in common}):
        keys = [k for k in common if k[0] == meth]
        names = sorted(set.intersection(*(set(b[k]) & set(a[k]) for k in keys)))
        res = {}
        for name in names:
            x = np.array([b[k][name] for k in keys])
            y = np.array([a[k][name] for k in keys])
            d = y - x
            idx = rng.integers(0, len(d), size=(resamples, len(d)))
            lo, hi = np.percentile(d[idx].mean(axis=1), [2.5, 97.5])
            p = None if not np.any(d) else float(wilcoxon(d).pvalue)
            res[name] = {"before": float(x.mean()), "after": float(y.mean()), "mean_diff": float(d.mean()),
                         "ci95": [float(lo), float(hi)], "wilcoxon_p": p, "n": len(d)}
        out[meth] = res
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("before")
    ap.add_argument("after")
    ap.add_argument("--method")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    try:
        with open(a.before) as f:
            before = json.load(f)
        with open(a.after) as f:
            after = json.load(f)
    except (OSError, ValueError) as e:
        print(f"paired_trials: {e}", file=sys.stderr)
        sys.exit(2)
    out = paired(before, after, a.method)
    if a.json:
        print(json.dumps(out, indent=2))
        return
    for meth, res in out.items():
        print(f"{meth} (n = {next(iter(res.values()))['n'] if res else 0} paired trials): before -> after, "
              "mean diff [95% bootstrap], Wilcoxon p")
        for name, r in res.items():
            lo, hi = r["ci95"]
            star = "*" if lo > 0 or hi < 0 else " "
            p = "   -  " if r["wilcoxon_p"] is None else f"{r['wilcoxon_p']:.3f}"
            print(f"  {name:34s} {r['before']:8.2f} -> {r['after']:8.2f}  {r['mean_diff']:+8.2f} "
                  f"[{lo:+8.2f}, {hi:+8.2f}]{star} p {p}")


if __name__ == "__main__":
    main()
