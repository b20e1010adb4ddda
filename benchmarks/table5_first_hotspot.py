"""Why does a 3-robot Voronoi fleet detect its first hotspot later than No Partition (Table V's
first row)? The README's earlier explanation: the cells push the robots away from the maximum
beside the start. This script tests it on held-out seeds, in process (the same robots and
protocol as the processes):

    python benchmarks/table5_first_hotspot.py [--trials 15] [--seed 100] [--robots 3]

For each method and trial it reports which hotspot is detected first (0 = global, then by
prominence), when, by which robot, and, for Voronoi, whether any robot's first cell (from the
start positions, Lloyd on the initial UCB) contains the hotspot nearest the start.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agents.plan.config import MissionConfig  # noqa: E402
from agents.mission.inprocess import InProcessFleet  # noqa: E402
from field import samples  # noqa: E402
from field.metrics import DEFAULT_DETECT_RADIUS  # noqa: E402
from field.spec import load_field  # noqa: E402


def first_detection(rows: np.ndarray, hotspots: np.ndarray, radius: float):
    """(hotspot index, time, robot) of the earliest sample within `radius` of any hotspot."""
    xy, t = rows[:, samples.XY], rows[:, samples.T]
    d = np.hypot(xy[:, None, 0] - hotspots[None, :, 0], xy[:, None, 1] - hotspots[None, :, 1])
    hit = d <= radius
    if not hit.any():
        return None
    rows_hit = np.nonzero(hit.any(axis=1))[0]
    i = rows_hit[np.argmin(t[rows_hit])]
    return int(np.argmax(hit[i])), int(t[i]), int(rows[i, samples.ORIGIN])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--trials", type=int, default=15)
    ap.add_argument("--seed", type=int, default=100)
    ap.add_argument("--robots", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    field = load_field("synthetic")
    hot = np.asarray(field.hotspots(4))
    out = {}
    for method, part in (("No Partition", "none"), ("Voronoi", "voronoi")):
        rows_out = []
        for i in range(a.trials):
            cfg = MissionConfig(robots=a.robots, budget=130, partition=part, seed=a.seed + i,
                                mission=f"t5-{i}").validated()
            fleet = InProcessFleet(cfg, field)
            fleet.start()
            near = int(np.argmin(np.hypot(*(hot - np.mean([s.start for s in fleet.setups], axis=0)).T)))
            owner = None
            if part == "voronoi":
                owner = [rid for rid in range(a.robots)
                         if fleet.nodes[rid].robot.region.contains(hot[near][None, :])[0]]
            for t in range(1, cfg.n_steps + 1):
                fleet.step(t)
                fleet.surface(t)
            reports = fleet.report()
            fleet.close()
            rows = samples.as_rows(reports[min(reports)]["samples"])
            rows_out.append({"seed": cfg.seed, "first": first_detection(rows, hot, DEFAULT_DETECT_RADIUS),
                             "nearest_to_start": near, "cell_holding_it": owner})
        out[method] = rows_out
    if a.json:
        print(json.dumps(out, indent=2))
        return 0
    for method, rows in out.items():
        firsts = [r["first"] for r in rows if r["first"]]
        times = [f[1] for f in firsts]
        which = [f[0] for f in firsts]
        print(f"{method}: first detection at t = {np.mean(times):.2f} ± {np.std(times, ddof=1):.2f} "
              f"(median {np.median(times):.0f}); first hotspot found: "
              + ", ".join(f"#{k}: {which.count(k)}" for k in sorted(set(which)))
              + f"; nearest to the start: #{rows[0]['nearest_to_start']}")
        if method == "Voronoi":
            print("  robots whose first cell holds that hotspot: "
                  + ", ".join(str(r["cell_holding_it"]) for r in rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
