"""The fault study in process against robot processes: same conditions, same trials, same run.

    python benchmarks/bench_faults.py [--trials 2] [--jobs 2] [--methods "dropout 0.3,burst"] [--json]

Runs `hotspot experiment faults` twice as a user would, once with robot processes over Zenoh and
once `--in-process` (the same protocol and faults over the in-memory network, `--jobs` trials at
a time), on the same conditions and seeds, and reports each one's wall time, the time per
mission, the speed-up, and whether the two studies' results are equal (they must be: the
in-process world reproduces the processes exactly for these faults). The machine's same-run
baseline (benchmarks/baseline.py) is printed beside the absolute figures.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from baseline import baseline_s  # noqa: E402  (benchmarks/baseline.py)


def study(extra: list[str], out: Path) -> tuple[float, dict]:
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "agents.cli", "experiment", "faults", *extra,
                        "--out", str(out), "--json"], capture_output=True)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        sys.exit(f"bench_faults: the study failed: {p.stderr.decode()[-2000:]}")
    return wall, json.loads(p.stdout)


def science(doc: dict) -> dict:
    return {m: {k: v for k, v in r.items() if k != "wall_s"} for m, r in doc["results"].items()}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--trials", type=int, default=2)
    ap.add_argument("--jobs", type=int, default=2, help="in-process trials at a time")
    ap.add_argument("--methods", default=None, help="conditions, comma-separated (default: all ten)")
    ap.add_argument("--in-process-only", action="store_true", help="skip the process run (e.g. the 100-mission figure)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    if a.trials < 1 or a.jobs < 1:
        ap.error("--trials and --jobs must be positive")
    common = ["--trials", str(a.trials)] + (["--methods", a.methods] if a.methods else [])
    base0 = baseline_s()
    with tempfile.TemporaryDirectory() as d:
        inproc_wall, inproc = study(common + ["--in-process", "--jobs", str(a.jobs)], Path(d) / "inproc")
        proc_wall, proc = (None, None) if a.in_process_only else study(common, Path(d) / "proc")
    base1 = baseline_s()
    n = sum(r["terminal_regret_pct"]["n"] for r in inproc["results"].values())
    res = {"missions": n, "trials": a.trials, "jobs": a.jobs, "baseline_s": [round(base0, 3), round(base1, 3)],
           "in_process_wall_s": round(inproc_wall, 2), "in_process_s_per_mission": round(inproc_wall / n, 3)}
    if proc is not None:
        res.update(processes_wall_s=round(proc_wall, 2), processes_s_per_mission=round(proc_wall / n, 3),
                   speedup=round(proc_wall / inproc_wall, 1), results_equal=science(proc) == science(inproc))
    if a.json:
        print(json.dumps(res, indent=2))
    else:
        print(f"fault study, {n} missions ({a.trials} trials per condition); same-run baseline "
              f"{base0:.3f} / {base1:.3f} s")
        print(f"  in process (--jobs {a.jobs}): {inproc_wall:8.1f} s wall, {inproc_wall / n:6.2f} s per mission")
        if proc is not None:
            print(f"  robot processes:      {proc_wall:8.1f} s wall, {proc_wall / n:6.2f} s per mission")
            print(f"  speed-up {proc_wall / inproc_wall:.1f}x; results equal: {res['results_equal']}")
    return 0 if proc is None or res["results_equal"] else 1


if __name__ == "__main__":
    sys.exit(main())
