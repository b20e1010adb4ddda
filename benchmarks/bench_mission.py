"""Compute time of whole single-robot missions, in-process (no Zenoh), with a same-run baseline.

    python benchmarks/bench_mission.py [--repeats 3] [--budget 350] [--json]

Reports, as medians over repeats: CPU seconds (process_time) and wall seconds of a
TrueGP-MCTS mission of `budget` steps (planning, GP updates, measurements and the final
hyperparameter fit and estimate; not the per-step metric curves, which are analysis), the per-step cost of AdaptGP and OptGP missions, and a fixed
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

import agents  # noqa: E402,F401  (one BLAS thread, before numpy loads)
import numpy as np  # noqa: E402

from agents.config import MissionConfig  # noqa: E402
from agents.sim import simulate  # noqa: E402
from field.spec import load_field  # noqa: E402


def baseline() -> float:
    rng = np.random.default_rng(0)
    a = rng.standard_normal((350, 350))
    s = a @ a.T + 350 * np.eye(350)
    v = rng.standard_normal(16900)
    t0 = time.process_time()
    for _ in range(200):
        np.linalg.cholesky(s)
        np.sqrt(np.abs(v)) * 3.0 + v
    return time.process_time() - t0


def mission(gp: str, budget: int, seed: int) -> tuple[float, float]:
    cfg = MissionConfig(robots=1, gp=gp, budget=budget, seed=seed, mission=f"bench-{seed}").validated()
    fld = load_field("synthetic")
    c0, w0 = time.process_time(), time.perf_counter()
    simulate(cfg, fld, curves=False)  # the mission itself; the per-step metric curves are analysis
    return time.process_time() - c0, time.perf_counter() - w0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--budget", type=int, default=350)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    load_field("synthetic").hotspots(4)  # warm the field caches (not part of a mission)
    out = {"budget": a.budget, "repeats": a.repeats}
    out["baseline_cpu_s"] = statistics.median(baseline() for _ in range(a.repeats))
    for gp in ("true", "adapt", "opt"):
        runs = [mission(gp, a.budget, i) for i in range(a.repeats)]
        out[gp] = {"cpu_s": statistics.median(r[0] for r in runs), "wall_s": statistics.median(r[1] for r in runs),
                   "ms_per_step": 1e3 * statistics.median(r[0] for r in runs) / a.budget}
    if a.json:
        print(json.dumps(out, indent=2))
        return
    print(f"budget {a.budget}, medians of {a.repeats}; same-run baseline {out['baseline_cpu_s']:.3f} s CPU")
    for gp in ("true", "adapt", "opt"):
        r = out[gp]
        print(f"  {gp:5s}GP-MCTS: {r['cpu_s']:6.2f} s CPU, {r['wall_s']:6.2f} s wall, {r['ms_per_step']:6.1f} ms/step")


if __name__ == "__main__":
    main()
