"""Benchmark: the robot's GP per mission step, against refitting scikit-learn every step.

    python benchmarks/bench_gp.py [--quick] [--json] [--threads N] [--seed S]

For n = 50, 100, 200, 350, 700, 1500 samples along a robot-like random walk (unit steps) on the
paper's box, it times
  - GridGP: add one sample (O(n G) rank-1 update on the factored cross-covariances,
    agents/gp/crosscov.py) and read mean and std on the 130 x 130 grid;
  - scikit-learn: GaussianProcessRegressor(optimizer=None) fit on the n samples, then
    predict(grid, return_std=True) -- what a robot without an incremental GP does each step;
and their ratio, all in the same run, medians over repeats. Then, at n = 350:
  - OptGP step: add, fit_hyper warm-started from the previous step's result (noise fixed),
    set_hyper (refit of L and the grid posterior), read mean and std -- a step that refits,
    the worst case (agents/robot.py refits only when the optimum moves by more than 1%);
  - a refit alone (set_hyper + read), which is also what an AdaptGP step costs.
A machine-speed baseline (benchmarks/baseline.py) is measured in the same run for the absolute figures.
Targets: >= 50x faster than the scikit-learn refit at n = 350; OptGP <= 100 ms/step.
The machine's load average is printed too: timings on a shared machine vary.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from agents.gp.hyper import Hyper, fit_hyper  # noqa: E402
from agents.gp.posterior import GridGP  # noqa: E402
from baseline import baseline_s  # noqa: E402  (benchmarks/baseline.py)

BOX = (-155.5, -129.5, 9.0, 35.0)
NOISE = 0.05
NS = (50, 100, 200, 350, 700, 1500)
QUICK_NS = (50, 100, 200, 350)


def field_values(P: np.ndarray) -> np.ndarray:
    """The project's synthetic field if field/ provides it, else a 3-bump stand-in of the same scale."""
    try:
        from field.synthetic import SyntheticField  # noqa: PLC0415
        return np.asarray(SyntheticField().values(P), dtype=float)
    except Exception:  # field/ not written yet, or a different constructor
        out = np.zeros(len(P))
        for cx, cy, a, w in ((-135.6, 29.0, 1.0, 4.0), (-149.0, 16.0, 0.6, 3.5), (-140.0, 14.0, 0.5, 3.0)):
            out += a * np.exp(-((P[:, 0] - cx) ** 2 + (P[:, 1] - cy) ** 2) / (2 * w * w))
        return out


def random_walk(n: int, rng: np.random.Generator) -> np.ndarray:
    """n unit steps from (-149, 16), heading turning within +-pi/4, reflected at the box edge."""
    turns = rng.uniform(-math.pi / 4, math.pi / 4, n)
    pts, pos, ang = np.empty((n, 2)), np.array([-149.0, 16.0]), 0.0
    for i in range(n):  # data generation only, outside every timed region
        ang += turns[i]
        nxt = pos + (math.cos(ang), math.sin(ang))
        if not (BOX[0] <= nxt[0] <= BOX[1] and BOX[2] <= nxt[1] <= BOX[3]):
            ang += math.pi
            nxt = pos + (math.cos(ang), math.sin(ang))
        pos = nxt
        pts[i] = pos
    return pts


def grid_points(n: int = 130) -> np.ndarray:
    lon, lat = np.linspace(BOX[0], BOX[1], n), np.linspace(BOX[2], BOX[3], n)
    return np.column_stack([np.tile(lon, n), np.repeat(lat, n)])


def median_ms(ts) -> float:
    return float(np.median(ts) * 1e3)


def bench_steps(X, y, grid, hyper, ns, reps_gp, reps_sk):
    from sklearn.gaussian_process import GaussianProcessRegressor  # noqa: PLC0415
    from sklearn.gaussian_process.kernels import RBF, ConstantKernel  # noqa: PLC0415

    kernel = ConstantKernel(hyper.signal_std ** 2, "fixed") * RBF(list(hyper.lengthscales), "fixed")
    gp = GridGP(hyper, grid)
    rows = []
    for n in ns:
        gp.add(X[gp.n:n - 1], y[gp.n:n - 1])
        gp.mean  # fold the block in before timing
        ts = []
        for k in range(reps_gp):
            i = n - 1 + k
            t0 = time.perf_counter()
            gp.add(X[i], y[i])
            mu, sd = gp.mean, gp.std
            ts.append(time.perf_counter() - t0)
        sk = []
        for _ in range(reps_sk):
            t0 = time.perf_counter()
            ref = GaussianProcessRegressor(kernel, alpha=hyper.noise_std ** 2, optimizer=None).fit(X[:n], y[:n])
            mu_s, sd_s = ref.predict(grid, return_std=True)
            sk.append(time.perf_counter() - t0)
        g_ms, s_ms = median_ms(ts), median_ms(sk)
        rows.append({"n": n, "gridgp_ms": g_ms, "sklearn_ms": s_ms, "speedup": s_ms / g_ms,
                     "reps_gridgp": reps_gp, "reps_sklearn": reps_sk})
        print(f"  n={n:5d}  GridGP {g_ms:9.2f} ms   sklearn {s_ms:9.1f} ms   x{s_ms / g_ms:7.1f}", file=sys.stderr)
    return rows


def bench_opt(X, y, grid, hyper, n, reps):
    gp = GridGP(hyper, grid)
    h = fit_hyper(X[:n - 1], y[:n - 1], hyper, noise_std=NOISE)
    gp.set_hyper(h)
    gp.add(X[:n - 1], y[:n - 1])
    gp.mean
    fit, refit, total = [], [], []
    for k in range(reps):
        i = n - 1 + k
        t0 = time.perf_counter()
        gp.add(X[i], y[i])
        h = fit_hyper(gp.X, gp.y, init=h, noise_std=NOISE)
        t1 = time.perf_counter()
        gp.set_hyper(h)
        mu, sd = gp.mean, gp.std
        t2 = time.perf_counter()
        fit.append(t1 - t0)
        refit.append(t2 - t1)
        total.append(t2 - t0)
    return {"n": n, "fit_ms": median_ms(fit), "refit_ms": median_ms(refit), "step_ms": median_ms(total),
            "reps": reps, "final_hyper": h.to_dict()}


def blas_info(threads):
    try:
        from threadpoolctl import threadpool_info, threadpool_limits  # noqa: PLC0415
    except ImportError:
        return None, "unknown"
    limiter = threadpool_limits(limits=threads, user_api="blas") if threads else None
    info = [f"{d.get('internal_api')} {d.get('version')} threads={d.get('num_threads')}"
            for d in threadpool_info() if d.get("user_api") == "blas"]
    return limiter, "; ".join(info) or "unknown"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="n up to 350 and fewer repeats")
    ap.add_argument("--json", action="store_true", help="print one JSON document on stdout")
    ap.add_argument("--threads", type=int, default=0, help="limit BLAS threads (default: library default)")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    warnings.filterwarnings("ignore")
    _limiter, blas = blas_info(a.threads)

    ns = QUICK_NS if a.quick else NS
    rng = np.random.default_rng(a.seed)
    X = random_walk(max(ns) + 20, rng)
    y = field_values(X) + NOISE * rng.standard_normal(len(X))
    grid = grid_points(130)
    hyper = Hyper(0.251, (5.04, 5.04), NOISE)  # the paper's TrueGP kernel, sensor noise

    load0 = os.getloadavg()
    print(f"bench_gp: grid 130x130, BLAS {blas}, load {load0[0]:.2f}", file=sys.stderr)
    steps = bench_steps(X, y, grid, hyper, ns, reps_gp=5 if a.quick else 9, reps_sk=2 if a.quick else 3)
    opt = bench_opt(X, y, grid, hyper, 350, reps=5 if a.quick else 9)
    base = float(np.median([baseline_s() for _ in range(3)]))
    load1 = os.getloadavg()

    at350 = next(r for r in steps if r["n"] == 350)
    targets = {"speedup_at_350": {"value": at350["speedup"], "target": ">= 50", "met": at350["speedup"] >= 50},
               "optgp_ms_at_350": {"value": opt["step_ms"], "target": "<= 100", "met": opt["step_ms"] <= 100}}
    doc = {"benchmark": "bench_gp", "grid": [130, 130], "hyper": hyper.to_dict(), "blas": blas,
           "threads_limit": a.threads or None, "cpus": os.cpu_count(), "python": platform.python_version(),
           "load_avg_before": load0[0], "load_avg_after": load1[0], "baseline_cpu_s": base,
           "steps": steps, "optgp": opt,
           "targets": targets, "command": "python benchmarks/bench_gp.py" + (" --quick" if a.quick else "")
           + (f" --threads {a.threads}" if a.threads else "")}
    if a.json:
        print(json.dumps(doc, indent=1))
        return 0
    print("GP step on the 130 x 130 grid (add one sample + mean/std) vs scikit-learn refit + predict")
    print(f"BLAS: {blas}; load average {load0[0]:.2f} -> {load1[0]:.2f}; medians; "
          f"same-run baseline {base:.3f} s CPU (benchmarks/baseline.py)")
    print(f"{'n':>6} {'GridGP ms':>10} {'sklearn ms':>11} {'speed-up':>9}")
    for r in steps:
        print(f"{r['n']:>6} {r['gridgp_ms']:>10.2f} {r['sklearn_ms']:>11.1f} {r['speedup']:>8.1f}x")
    print(f"OptGP step at n=350: fit_hyper {opt['fit_ms']:.1f} ms + refit {opt['refit_ms']:.1f} ms "
          f"= {opt['step_ms']:.1f} ms   (refit alone = an AdaptGP step)")
    for name, t in targets.items():
        print(f"target {name}: {t['value']:.1f} (want {t['target']}) {'met' if t['met'] else 'NOT met'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
