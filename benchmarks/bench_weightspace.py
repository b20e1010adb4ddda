"""The GP's exact path against its weight space (agents/gp/weightspace.py), by the samples it holds.

    python benchmarks/bench_weightspace.py [--n 520 1040 2048 4160] [--repeats 3] [--json]

For a GP on the paper's 130 x 130 grid with the synthetic field's TrueGP hyperparameters, holding
n samples along 16 random walks (tests/test_weightspace.py's `fleet_samples`), CPU ms (process_time,
one BLAS thread, median of --repeats) of:
- merge m: fold a block of m new rows into the posterior (a surfacing's merge: m = 150 for 16
  robots, 630 for 64, at epoch_steps 10), then read the mean;
- own: fold one sample (a robot's own step);
- refit: a change of hyperparameters (AdaptGP every step, OptGP when its fit moves);
and the GP's state in MB (``GridGP.state_bytes``), for the exact path (weight_min_n = inf, the
factor allocated for n + 630 samples) and the weight space (weight_min_n = 0), plus their largest
differences on the grid (mean, std: absolute in units of sigma, and std relative per point).
The exact path above ~4,000 samples costs seconds per figure; --n decides what is measured.
The baseline (benchmarks/baseline.py) is measured before and after.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
HERE = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE / "tests"))

import numpy as np  # noqa: E402

from agents.gp.hyper import Hyper  # noqa: E402
from agents.gp.posterior import GridGP  # noqa: E402
from benchmarks.baseline import baseline_s  # noqa: E402
from test_weightspace import GRID, H, fleet_samples  # noqa: E402


def cpu_ms(make, act, repeats):
    ts = []
    for _ in range(repeats):
        gp = make()
        c = time.process_time()
        act(gp)
        ts.append(1e3 * (time.process_time() - c))
    return statistics.median(ts)


def measure(n: int, repeats: int) -> dict:
    X, y = fleet_samples(n + 631, seed=1)
    h2 = Hyper(H.signal_std * 1.1, (H.lengthscales[0] * 0.9, H.lengthscales[1] * 1.1), H.noise_std)
    row = {"n": n}
    gps = {}
    for name, wmin in (("exact", math.inf), ("weight", 0)):
        def make():
            g = GridGP(H, GRID, capacity=n + 631, weight_min_n=wmin)
            g.add(X[:n], y[:n])
            g.mean
            return g

        for m in (150, 630):
            row[f"{name}_merge{m}_ms"] = cpu_ms(make, lambda g: (g.add(X[n:n + m], y[n:n + m]), g.mean), repeats)
        row[f"{name}_own_ms"] = cpu_ms(make, lambda g: (g.add(X[n:n + 1], y[n:n + 1]), g.mean), repeats)
        row[f"{name}_refit_ms"] = cpu_ms(make, lambda g: (g.set_hyper(h2), g.mean), repeats)
        g = make()
        row[f"{name}_state_mb"] = g.state_bytes / 2**20
        gps[name] = g
    e, w = gps["exact"], gps["weight"]
    s = H.signal_std
    row["mean_diff_sigma"] = float(np.abs(w.mean - e.mean).max() / s)
    row["std_diff_sigma"] = float(np.abs(w.std - e.std).max() / s)
    row["std_diff_rel"] = float((np.abs(w.std - e.std) / e.std).max())
    return row


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, nargs="+", default=[520, 1040, 2048, 4160])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    b0 = baseline_s()
    rows = [measure(n, a.repeats) for n in a.n]
    b1 = baseline_s()
    if a.json:
        print(json.dumps({"baseline_before_s": b0, "baseline_after_s": b1, "rows": rows}, indent=1))
        return
    print(f"baseline {b0:.3f} s before, {b1:.3f} s after (CPU; medians of {a.repeats})")
    print("| n | merge 150 ms exact / weight | merge 630 ms | own sample ms | refit ms | state MB | "
          "mean diff (sigma) | std diff (sigma) | std diff (relative) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['n']} | {r['exact_merge150_ms']:.1f} / {r['weight_merge150_ms']:.1f} "
              f"| {r['exact_merge630_ms']:.1f} / {r['weight_merge630_ms']:.1f} "
              f"| {r['exact_own_ms']:.2f} / {r['weight_own_ms']:.2f} | {r['exact_refit_ms']:.0f} / {r['weight_refit_ms']:.0f} "
              f"| {r['exact_state_mb']:.1f} / {r['weight_state_mb']:.1f} | {r['mean_diff_sigma']:.1e} "
              f"| {r['std_diff_sigma']:.1e} | {r['std_diff_rel']:.1e} |")


if __name__ == "__main__":
    main()
