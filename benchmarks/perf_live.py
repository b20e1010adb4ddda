"""Where `--live` spends CPU, counted by the kernel: perf samples of every thread of a mission.

    python benchmarks/perf_live.py [--rounds 5] [--variants live,viewer] [--robots 4] [--budget 130] [--json]

Each round runs a mission without `--live` (off) and each variant (benchmarks/bench_live.py:
``live`` nobody watching, ``viewer``, ``viewer-nice``, ``viewer-raw``), the order rotated round
by round, each under ``perf record -e cpu-clock -F 999 -a`` (needs perf and root). Samples go to
the mission's processes by PID (read from /proc while it runs: runner, launcher, robots,
recorder, viewer) and, within a process, to Zenoh's threads (``rx-``, ``tx-``, ``acc-``,
``net-``, ``app-``), the Foxglove server's (``tokio-rt-worker``) and the rest (the Python
threads). Reported: medians per variant in CPU milliseconds (one sample is 1/999 s), the
difference to off, and the drift: the launcher's CPU live / off. The launcher does the same
work in every variant, so on a shared machine, where a mission's CPU time moves by 10-15 %
between neighbouring runs, its ratio says how much of a difference is the machine; threads
that only `--live` runs (the server's, and the telemetry's Zenoh traffic) show its own cost.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from bench_live import VARIANTS, one_mission  # noqa: E402

ZENOH_THREAD = re.compile(r"(rx|tx|acc|net|app)-\d+$")


def thread_class(comm: str) -> str:
    if ZENOH_THREAD.match(comm):
        return "zenoh"
    if comm.startswith("tokio-rt"):
        return "server"
    return "python"


def samples_by_thread(data: Path) -> dict[tuple[int, str], int]:
    """{(pid, comm): samples} of a perf.data file."""
    out = subprocess.run(["perf", "script", "-i", str(data), "-F", "comm,pid,tid"], capture_output=True,
                         text=True).stdout
    counts: dict[tuple[int, str], int] = {}
    for line in out.splitlines():
        m = re.match(r"\s*(.*?)\s+(\d+)/(\d+)\s*$", line)
        if m:
            key = (int(m.group(2)), m.group(1))
            counts[key] = counts.get(key, 0) + 1
    return counts


def one(variant: str, robots: int, budget: int, port: int, seed: int) -> dict[str, float]:
    """CPU ms of one mission by '<process kind>/<thread class>'."""
    d = Path(tempfile.mkdtemp(prefix="perf-live-"))
    rec = subprocess.Popen(["perf", "record", "-q", "-e", "cpu-clock", "-F", "999", "-a", "-o", str(d / "p.data")],
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        r = one_mission(variant, robots, budget, port, seed, per_kind=True)
    finally:
        rec.send_signal(signal.SIGINT)
        rec.wait(60)
    pids = r["pids"]
    ms: dict[str, float] = {}
    for (pid, comm), n in samples_by_thread(d / "p.data").items():
        kind = pids.get(pid)
        if kind is None:
            continue
        kind = "robots" if kind.startswith("hotspot-robot") else kind.replace("hotspot-", "")
        key = f"{kind}/{thread_class(comm)}"
        ms[key] = ms.get(key, 0.0) + n * 1000.0 / 999
    shutil.rmtree(d, ignore_errors=True)
    ms["all"] = sum(ms.values())
    ms["wall_ms"] = r["wall_s"] * 1000
    return ms


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--variants", default="live,viewer", metavar="V,V,...")
    ap.add_argument("--robots", type=int, default=4)
    ap.add_argument("--budget", type=int, default=130)
    ap.add_argument("--port", type=int, default=18766)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    asked = [v.strip() for v in a.variants.split(",") if v.strip()]
    if not asked or any(v not in VARIANTS[1:] for v in asked):
        ap.error(f"--variants wants a comma-separated subset of {','.join(VARIANTS[1:])}")
    if a.rounds < 1 or a.robots < 1 or a.budget < 1:
        ap.error("--rounds, --robots and --budget must be positive")
    if shutil.which("perf") is None or os.geteuid() != 0:
        ap.error("needs perf and root (perf record -a)")
    from baseline import baseline_s

    kinds = ["off", *asked]
    b0 = baseline_s()
    one(kinds[0], a.robots, 5, a.port, 0)  # untimed: numba's cache filled
    res: dict[str, list[dict]] = {v: [] for v in kinds}
    for k in range(a.rounds):
        for v in kinds[k % len(kinds):] + kinds[:k % len(kinds)]:
            res[v].append(one(v, a.robots, a.budget, a.port, k))
            print(f"  round {k + 1}/{a.rounds} {v:11s} all {res[v][-1]['all']:7.0f} ms CPU, wall "
                  f"{res[v][-1]['wall_ms']:6.0f} ms", file=sys.stderr)
    names = sorted(set().union(*(m for rs in res.values() for m in rs)))
    med = {v: {n: statistics.median(m.get(n, 0.0) for m in rs) for n in names} for v, rs in res.items()}
    out = {"rounds": a.rounds, "variants": kinds, "median_cpu_ms": med,
           "minus_off_ms": {v: {n: med[v][n] - med["off"][n] for n in names} for v in kinds[1:]},
           "drift_launcher_ratio": {v: med[v].get("launch/python", 0) / max(med["off"].get("launch/python", 0), 1e-9)
                                    for v in kinds[1:]},
           "baseline_s": [round(b0, 3), round(baseline_s(), 3)], "loadavg": os.getloadavg()}
    if a.json:
        print(json.dumps(out, indent=2))
        return 0
    print(f"CPU ms per mission by process/thread, medians of {a.rounds} rounds (perf cpu-clock, 999 Hz); "
          f"baseline {out['baseline_s'][0]:.3f} / {out['baseline_s'][1]:.3f} s")
    print(f"  {'':22s} {'off':>8s}" + "".join(f" {v:>12s} {'diff':>7s}" for v in kinds[1:]))
    for n in names:
        print(f"  {n:22s} {med['off'][n]:8.0f}" + "".join(
            f" {med[v][n]:12.0f} {out['minus_off_ms'][v][n]:+7.0f}" for v in kinds[1:]))
    print("  drift (the launcher's CPU, same work in every variant, variant / off): " + ", ".join(
        f"{v} {r:.3f}" for v, r in out["drift_launcher_ratio"].items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
