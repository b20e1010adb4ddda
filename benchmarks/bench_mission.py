"""Compute time of whole single-robot missions, in-process (no Zenoh), with a same-run baseline.

    python benchmarks/bench_mission.py [--repeats 3] [--budget 350] [--json]

Reports, as medians over repeats: CPU seconds (process_time) and wall seconds of a
TrueGP-MCTS mission of `budget` steps (planning, GP updates, measurements and the final
hyperparameter fit and estimate; not the per-step metric curves, which are analysis), the
per-step cost of AdaptGP and OptGP missions, OptGP's step times over its last 50 steps (median,
mean, max, and the steps that refit the grid posterior), and a fixed
machine-speed baseline measured in the same run (200 Cholesky factorisations of a 350 x 350
SPD matrix plus 200 GP-UCB grid updates), so a figure from a loaded machine can be read
against the machine's state at the time.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import agents  # noqa: E402,F401  (one BLAS thread, before numpy loads)

from agents.programs.config import MissionConfig  # noqa: E402
from agents.programs.inprocess import make_robots, simulate  # noqa: E402
from field.spec import load_field  # noqa: E402

from baseline import baseline_s  # noqa: E402  (benchmarks/baseline.py)


def mission(gp: str, budget: int, seed: int) -> tuple[float, float]:
    cfg = MissionConfig(robots=1, gp=gp, budget=budget, seed=seed, mission=f"bench-{seed}").validated()
    fld = load_field("synthetic")
    c0, w0 = time.process_time(), time.perf_counter()
    simulate(cfg, fld, curves=False)  # the mission itself; the per-step metric curves are analysis
    return time.process_time() - c0, time.perf_counter() - w0


def opt_steps(budget: int, seed: int, last: int = 50) -> dict:
    """Per-step CPU time of an OptGP-MCTS mission (plan, measure, fit, refit if the optimum moved),
    over its last ``last`` steps, where n approaches the budget."""
    cfg = MissionConfig(robots=1, gp="opt", budget=budget, seed=seed, mission=f"bench-{seed}").validated()
    (robot,), (sensor,) = make_robots(cfg, load_field("synthetic"))
    ts, refit = [], []
    for _ in range(budget):
        before = robot.refits
        t0 = time.process_time()
        robot.step(sensor)
        ts.append(time.process_time() - t0)
        refit.append(robot.refits > before)
    tail, rtail = ts[-last:], refit[-last:]
    with_refit = [t for t, r in zip(tail, rtail) if r]
    return {"last_steps": last, "median_ms": 1e3 * statistics.median(tail), "mean_ms": 1e3 * statistics.mean(tail),
            "max_ms": 1e3 * max(tail), "refits": sum(rtail),
            "median_refit_step_ms": 1e3 * statistics.median(with_refit) if with_refit else None}


def _positive(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {v}")
    return v


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=_positive, default=3)
    ap.add_argument("--budget", type=_positive, default=350)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    load_field("synthetic").hotspots(4)  # warm the field caches (not part of a mission)
    out = {"budget": a.budget, "repeats": a.repeats}
    out["baseline_cpu_s"] = statistics.median(baseline_s() for _ in range(a.repeats))
    for gp in ("true", "adapt", "opt"):
        runs = [mission(gp, a.budget, i) for i in range(a.repeats)]
        out[gp] = {"cpu_s": statistics.median(r[0] for r in runs), "wall_s": statistics.median(r[1] for r in runs),
                   "ms_per_step": 1e3 * statistics.median(r[0] for r in runs) / a.budget}
    out["opt_last_steps"] = opt_steps(a.budget, 0)
    if a.json:
        print(json.dumps(out, indent=2))
        return
    print(f"budget {a.budget}, medians of {a.repeats}; same-run baseline {out['baseline_cpu_s']:.3f} s CPU")
    for gp in ("true", "adapt", "opt"):
        r = out[gp]
        print(f"  {gp:5s}GP-MCTS: {r['cpu_s']:6.2f} s CPU, {r['wall_s']:6.2f} s wall, {r['ms_per_step']:6.1f} ms/step")
    o = out["opt_last_steps"]
    print(f"  OptGP, last {o['last_steps']} steps of seed 0: median {o['median_ms']:.1f} ms, mean {o['mean_ms']:.1f} ms, "
          f"max {o['max_ms']:.1f} ms; {o['refits']} refits, a step with a refit {o['median_refit_step_ms'] or 0:.1f} ms (median)")


if __name__ == "__main__":
    main()
