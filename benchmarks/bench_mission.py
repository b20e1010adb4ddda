"""Compute time of whole single-robot missions, in-process (no Zenoh), with a same-run baseline.

    python benchmarks/bench_mission.py [--repeats 3] [--budget 350] [--reference] [--json]

Reports, as medians over repeats: CPU seconds (process_time) and wall seconds of a
TrueGP-MCTS mission of `budget` steps (planning, GP updates, measurements and the final
hyperparameter fit and estimate; not the per-step metric curves, which are analysis) against the
target of 1.0 s CPU for 350 steps, the per-step cost of AdaptGP and OptGP missions,
OptGP's step times over its last 50 steps (median, mean, max, and the steps that refit the grid
posterior), and a fixed machine-speed baseline measured in the same run (200 Cholesky
factorisations of a 350 x 350 SPD matrix plus 200 GP-UCB grid updates), so a figure from a
loaded machine can be read against the machine's state at the time.

Planner costs: each `robot.plan()` of one TrueGP mission (seed 0) timed alone: median and mean
per plan, per UCT iteration (a plan / 50), the rollouts' mean length and boundary redraws; with
`--reference` the same for the numpy reference search (mcts_kernel numpy), slower by an
order of magnitude. Start-up: in a fresh process, the CPU time to import numba and the kernel
module and to make the first plan (the compiled search loaded from numba's on-disk cache); it is
paid once per robot process and is not in the mission figures (the kernel is warmed first).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import agents  # noqa: E402,F401  (one BLAS thread, before numpy loads)

from agents.planning.mcts import MCTSPlanner, warm_kernel  # noqa: E402
from agents.plan.config import MissionConfig  # noqa: E402
from agents.mission.inprocess import simulate  # noqa: E402
from agents.plan.setups import make_robots  # noqa: E402
from field.spec import load_field  # noqa: E402

from baseline import baseline_s  # noqa: E402  (benchmarks/baseline.py)

TARGET_CPU_S = 1.0  # the target: a 350-step TrueGP-MCTS mission

_STARTUP = """
import time
c0 = time.process_time()
import numpy as np
import agents
from agents.planning.mcts import MCTSPlanner, _load_kernel
from agents.planning.region import Region
from agents.planning.ucb import UCBMap
from field.box import PAPER_BOX
from field.grid import Grid
c1 = time.process_time()
_load_kernel()
c2 = time.process_time()
g = Grid.regular(PAPER_BOX, 130)
u = UCBMap(g, np.zeros(g.size), np.ones(g.size), 1.0)
MCTSPlanner().plan((-140.0, 20.0), 0.0, u, Region.whole(PAPER_BOX), 350, np.random.default_rng(0))
c3 = time.process_time()
print(c1 - c0, c2 - c1, c3 - c2)
"""


def mission(gp: str, budget: int, seed: int) -> tuple[float, float]:
    cfg = MissionConfig(robots=1, gp=gp, budget=budget, seed=seed, mission=f"bench-{seed}").validated()
    fld = load_field("synthetic")
    c0, w0 = time.process_time(), time.perf_counter()
    simulate(cfg, fld, curves=False)  # the mission itself; the per-step metric curves are analysis
    return time.process_time() - c0, time.perf_counter() - w0


def plan_costs(budget: int, seed: int, kernel: str | None = None) -> dict:
    """CPU time of each plan of one TrueGP-MCTS mission (the planner alone; the robot still moves,
    measures and learns between plans)."""
    cfg = MissionConfig(robots=1, gp="true", budget=budget, seed=seed, mission=f"bench-{seed}").validated()
    (robot,), (sensor,) = make_robots(cfg, load_field("synthetic"))
    if kernel:
        robot.planner = MCTSPlanner(robot.planner.params, kernel=kernel)
    ts, stats = [], []
    for _ in range(budget):
        t0 = time.process_time()
        planned = robot.plan()
        ts.append(time.process_time() - t0)
        stats.append(planned[2])
        robot.apply(planned, sensor)
    its = [s["iterations"] for s in stats if s.get("iterations")]
    per_it = [t / s["iterations"] for t, s in zip(ts, stats) if s.get("iterations")]
    return {"kernel": stats[0].get("kernel", "-"), "plans": len(ts), "median_ms": 1e3 * statistics.median(ts),
            "mean_ms": 1e3 * statistics.mean(ts), "total_s": sum(ts),
            "per_iteration_us": 1e6 * statistics.median(per_it), "iterations": statistics.median(its),
            "rollout_mean_len": statistics.mean(s.get("rollout_mean_len", 0.0) for s in stats),
            "redraws_per_plan": statistics.median(s.get("boundary_redraws", 0) for s in stats)}


def startup(repeats: int) -> dict:
    """Fresh-process CPU costs: imports, numba and the kernel module, the first plan (cache load)."""
    runs = []
    for _ in range(repeats):
        p = subprocess.run([sys.executable, "-c", _STARTUP], capture_output=True, text=True, cwd=ROOT,
                           env=dict(os.environ, PYTHONPATH=str(ROOT)), check=True)
        runs.append([float(x) for x in p.stdout.split()])
    med = [statistics.median(r[i] for r in runs) for i in range(3)]
    return {"imports_s": med[0], "numba_import_s": med[1], "first_plan_s": med[2]}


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
    ap.add_argument("--reference", action="store_true", help="also time the numpy reference search")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    load_field("synthetic").hotspots(4)  # warm the field caches (not part of a mission)
    c0 = time.process_time()
    compiled = warm_kernel()  # compile, or load numba's cache: once per process, reported apart
    out = {"budget": a.budget, "repeats": a.repeats, "kernel": "numba" if compiled else "numpy",
           "warm_kernel_s": time.process_time() - c0}
    out["baseline_cpu_s"] = statistics.median(baseline_s() for _ in range(a.repeats))
    for gp in ("true", "adapt", "opt"):
        runs = [mission(gp, a.budget, i) for i in range(a.repeats)]
        out[gp] = {"cpu_s": statistics.median(r[0] for r in runs), "wall_s": statistics.median(r[1] for r in runs),
                   "ms_per_step": 1e3 * statistics.median(r[0] for r in runs) / a.budget}
    out["plans"] = plan_costs(a.budget, 0)
    if a.reference:
        out["plans_reference"] = plan_costs(a.budget, 0, kernel="numpy")
    out["opt_last_steps"] = opt_steps(a.budget, 0)
    if compiled:
        out["startup"] = startup(a.repeats)
    out["baseline_cpu_s_end"] = statistics.median(baseline_s() for _ in range(a.repeats))
    if a.json:
        print(json.dumps(out, indent=2))
        return
    print(f"budget {a.budget}, medians of {a.repeats}; same-run baseline {out['baseline_cpu_s']:.3f} s CPU "
          f"(at the end {out['baseline_cpu_s_end']:.3f} s); search kernel {out['kernel']}")
    for gp in ("true", "adapt", "opt"):
        r = out[gp]
        print(f"  {gp:5s}GP-MCTS: {r['cpu_s']:6.2f} s CPU, {r['wall_s']:6.2f} s wall, {r['ms_per_step']:6.1f} ms/step")
    if a.budget == 350:
        cpu = out["true"]["cpu_s"]
        print(f"  target: a 350-step TrueGP-MCTS mission in <= {TARGET_CPU_S:.1f} s CPU: {cpu:.2f} s, "
              f"{'met' if cpu <= TARGET_CPU_S else 'NOT met'}")
    for key in ("plans", "plans_reference"):
        if key in out:
            p = out[key]
            print(f"  planner ({p['kernel']}): {p['median_ms']:.2f} ms per plan (median; mean {p['mean_ms']:.2f}, "
                  f"{p['total_s']:.2f} s over {p['plans']} plans), {p['per_iteration_us']:.1f} us per iteration; "
                  f"rollouts {p['rollout_mean_len']:.0f} steps on average, {p['redraws_per_plan']:.0f} redraws per plan")
    o = out["opt_last_steps"]
    print(f"  OptGP, last {o['last_steps']} steps of seed 0: median {o['median_ms']:.1f} ms, mean {o['mean_ms']:.1f} ms, "
          f"max {o['max_ms']:.1f} ms; {o['refits']} refits, a step with a refit {o['median_refit_step_ms'] or 0:.1f} ms (median)")
    if "startup" in out:
        s = out["startup"]
        print(f"  per robot process (fresh process, CPU): imports {s['imports_s']:.2f} s, numba + kernel module "
              f"{s['numba_import_s']:.2f} s, first plan from the on-disk cache {s['first_plan_s']:.2f} s "
              f"(this run's warm-up: {out['warm_kernel_s']:.2f} s)")


if __name__ == "__main__":
    main()
