"""Wall time of whole fleet missions over Zenoh, split into start-up, planning, GP and surfacing.

    python benchmarks/bench_fleet.py [--robots 4 8 16] [--budget 130] [--repeats 3] [--json]

Each mission runs `hotspot run` as a user would (real robot processes, the recorder, MCAP logs).
Reported per fleet size, as medians over repeats:
- wall: the whole `hotspot run` command, process start to summary written;
- startup: per robot, from constructing the robot process to the whole fleet being present
  (median over robots; Python imports before that are in wall only);
- plan / gp / surface: per robot, seconds spent planning, updating the GP, and in surfacings
  (surface includes waiting at the barriers for slower peers);
- exchange: per surfacing, from the LAST robot's arrival at the surfacing to the moment the last
  robot has received every message of its three rounds (before its GP update and repartition,
  which are its own computation), read from the robots' MCAP surface records.
The baseline printed beside every figure is a single-robot in-process mission of the same
budget, measured in the same run (`hotspot run --robots 1 --in-process`).
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from logs.reader import open_recording  # noqa: E402


def run(args: list[str], out: Path) -> tuple[float, dict]:
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "agents.cli", "run", *args, "--out", str(out), "--json"],
                       capture_output=True)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        raise SystemExit(f"mission failed: {p.stderr.decode()[-2000:]}")
    return wall, json.loads(p.stdout)


def exchange_ms(out: Path, n: int) -> list[float]:
    """Per surfacing: max(done) - max(arrive) over robots, in ms."""
    arrive: dict[int, list[int]] = {}
    done: dict[int, list[int]] = {}
    for rid in range(n):
        for m in open_recording(out / f"robot-{rid}.mcap").messages(f"/robot/{rid}/surface"):
            rec = json.loads(m.data)
            ex = rec.get("exchange", {})
            if "arrive_ns" in ex:
                arrive.setdefault(rec["epoch"], []).append(ex["arrive_ns"])
                done.setdefault(rec["epoch"], []).append(ex.get("delivered_ns", ex["done_ns"]))
    return [(max(done[e]) - max(arrive[e])) / 1e6 for e in sorted(arrive) if len(arrive[e]) == n]


def med(xs):
    return statistics.median(xs) if xs else float("nan")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--robots", type=int, nargs="+", default=[4, 8, 16])
    ap.add_argument("--budget", type=int, default=130)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--record-cost", action="store_true",
                    help="also run the first fleet size without the recorder (--no-record), same seeds")
    a = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        base = [run(["--robots", "1", "--in-process", "--budget", str(a.budget), "--seed", str(i)],
                    Path(tmp) / f"base{i}")[0] for i in range(a.repeats)]
        for n in a.robots:
            walls, startup, plan, gp, surf, exch = [], [], [], [], [], []
            for i in range(a.repeats):
                out = Path(tmp) / f"n{n}-{i}"
                wall, s = run(["--robots", str(n), "--budget", str(a.budget), "--seed", str(i)], out)
                walls.append(wall)
                tim = [r["timing"] for r in s["robots"] if r.get("timing")]
                startup.append(med([t["startup_s"] for t in tim]))
                plan.append(med([t["plan_s"] for t in tim]))
                gp.append(med([t["gp_s"] for t in tim]))
                surf.append(med([t["surface_s"] for t in tim]))
                exch.extend(exchange_ms(out, n))
            no_rec = None
            if a.record_cost and n == a.robots[0]:
                no_rec = med([run(["--robots", str(n), "--budget", str(a.budget), "--seed", str(i), "--no-record"],
                                  Path(tmp) / f"n{n}-norec-{i}")[0] for i in range(a.repeats)])
            rows.append({"robots": n, "wall_s": med(walls), "wall_no_recorder_s": no_rec, "startup_s": med(startup), "plan_s": med(plan),
                         "gp_s": med(gp), "surface_s": med(surf), "exchange_ms_median": med(exch),
                         "exchange_ms_max": max(exch) if exch else None, "surfacings": len(exch),
                         "baseline_single_inprocess_s": med(base)})
    if a.json:
        print(json.dumps(rows, indent=2))
        return
    print(f"budget {a.budget}, medians over {a.repeats} runs; baseline (1 robot in-process, same budget): "
          f"{med(base):.2f} s")
    print(f"{'robots':>6} {'wall s':>7} {'startup':>8} {'plan':>6} {'gp':>6} {'surface':>8} "
          f"{'exch ms (med/max)':>18}")
    for r in rows:
        if r["wall_no_recorder_s"] is not None:
            print(f"{r['robots']} robots without the recorder: {r['wall_no_recorder_s']:.2f} s wall "
                  f"(with: {r['wall_s']:.2f} s)")
        print(f"{r['robots']:>6} {r['wall_s']:7.2f} {r['startup_s']:8.2f} {r['plan_s']:6.2f} {r['gp_s']:6.2f} "
              f"{r['surface_s']:8.2f} {r['exchange_ms_median']:9.1f}/{r['exchange_ms_max'] or 0:7.1f}")


if __name__ == "__main__":
    main()
