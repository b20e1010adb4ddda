"""Where one mission's wall time goes: the moments a `hotspot run` reaches, from its start.

    python benchmarks/mission_timeline.py [--robots 4] [--budget 130] [--repeats 3] [--json]
        [-- EXTRA hotspot run FLAGS]

Per run, seconds from the command's start: config.json written (the runner's start), each robot
log's first and last record (its log opens after its start-up; its last record is its final
one), mission.mcap closed (the recorder done), summary.json and mission.png written, and the
exit. Read from the files' modification times and the MCAP logs' statistics, so the mission runs
exactly as a user runs it. With the same-run baseline (benchmarks/baseline.py).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(HERE))

from benchmarks.baseline import baseline_s  # noqa: E402


def one(robots: int, budget: int, seed: int, extra: list[str]) -> dict:
    from mcap.reader import make_reader

    out = Path(tempfile.mkdtemp(prefix="timeline-")) / "m"
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", PYTHONPATH=str(HERE))
    t0 = time.time()
    p = subprocess.run([sys.executable, "-m", "agents.cli", "run", "--robots", str(robots), "--budget",
                        str(budget), "--seed", str(seed), "--out", str(out), "--json", *extra],
                       capture_output=True, env=env, cwd=HERE)
    row = {"exit": p.returncode, "wall_s": time.time() - t0}
    try:
        first, last = [], []
        for rid in range(robots):
            with open(out / f"robot-{rid}.mcap", "rb") as f:
                st = make_reader(f).get_summary().statistics
            first.append(st.message_start_time / 1e9 - t0)
            last.append(st.message_end_time / 1e9 - t0)
        row.update(robot_logs_open_s=[min(first), max(first)], robots_done_s=max(last))
        for key, name in (("config_s", "config.json"), ("recorder_done_s", "mission.mcap"),
                          ("summary_s", "summary.json"), ("png_s", "mission.png")):
            row[key] = (out / name).stat().st_mtime - t0
    finally:
        shutil.rmtree(out.parent, ignore_errors=True)
    return row


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--robots", type=int, default=4)
    ap.add_argument("--budget", type=int, default=130)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("extra", nargs="*", help="after --: more `hotspot run` flags")
    a = ap.parse_args()
    if a.robots < 1 or a.budget < 1 or a.repeats < 1:
        ap.error("--robots, --budget and --repeats must be positive")
    b0 = baseline_s()
    rows = []
    for i in range(a.repeats):
        rows.append(one(a.robots, a.budget, i, a.extra))
        r = rows[-1]
        if not a.json:
            print(f"run {i + 1}: exit {r['exit']}, wall {r['wall_s']:.2f} s; config {r.get('config_s', 0):.2f}, "
                  f"robot logs open {r['robot_logs_open_s'][0]:.2f}-{r['robot_logs_open_s'][1]:.2f}, robots done "
                  f"{r['robots_done_s']:.2f}, recorder done {r['recorder_done_s']:.2f}, summary {r['summary_s']:.2f}, "
                  f"png {r['png_s']:.2f}")
    res = {"runs": rows, "median_wall_s": statistics.median(r["wall_s"] for r in rows),
           "baseline_s": [round(b0, 3), round(baseline_s(), 3)], "loadavg": os.getloadavg()}
    if a.json:
        print(json.dumps(res, indent=2))
    else:
        print(f"median wall {res['median_wall_s']:.2f} s; same-run baseline {res['baseline_s'][0]:.3f} / "
              f"{res['baseline_s'][1]:.3f} s CPU")
    return 0 if all(r["exit"] == 0 for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
