"""Fleets of 4 to 64 robots: wall time, memory per robot and in all, and the surfacing's cost per robot.

    python benchmarks/bench_fleet_sizes.py --robots 4 8 16 32 64 [--budget 130] [--repeats 1]
        [--in-process] [--tree NAME=DIR ...] [--json OUT.json]
    python benchmarks/bench_fleet_sizes.py --plot OUT.json [OUT2.json ...] --png docs/img/fleet-sizes.png

Each mission is `python -m agents.cli run --robots N --budget B --seed i --json` as a user
runs it (robot processes forked by the launcher, the recorder, MCAP logs; or `--in-process`), with
cwd and PYTHONPATH set to the tree measured (this checkout, or each `--tree NAME=DIR`, an export of
another commit, interleaved run by run). Beside every mission, right before and right after it,
the baseline (benchmarks/baseline.py: CPU s, and its wall s, which shows the contention).

Memory: every 0.25 s the sampler reads /proc/PID/smaps_rollup of the `hotspot run` process and
of every process below it (robots are reparented to the runner, the launcher and the recorder are
its children): per process its peak RSS and peak PSS (proportional set size: pages shared
copy-on-write with the launcher, or between robots, divided among the sharers, so PSS sums to
what the fleet really occupies), and the peak over time of the PSS summed over every process.
Robots are the processes whose command line holds `robot --id`.

Per mission (medians over robots where per robot): wall (process start to exit), the CPU of every
process of the mission (user + sys, the runner's rusage of its waited children), exit, barrier
timeouts, datasets equal (one digest), samples per dataset, per robot CPU s from summary.json
`robots[].timing` (start-up, planning, GP, surfacing = merge + partition + protocol), the GP's
state at the end (`gp_state_bytes`), the robots' peak RSS and PSS, the fleet's peak PSS in all,
and summary.json's `memory` block.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

HERE = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(HERE))

from benchmarks.bench_scale import baseline, med  # noqa: E402  (the same baseline and median)


def _children(pid: int) -> list[int]:
    try:
        with open(f"/proc/{pid}/task/{pid}/children") as f:
            return [int(x) for x in f.read().split()]
    except OSError:
        return []


def _rollup(pid: int) -> tuple[int, int] | None:
    """(Rss, Pss) in bytes from /proc/PID/smaps_rollup, None if gone."""
    try:
        rss = pss = 0
        with open(f"/proc/{pid}/smaps_rollup") as f:
            for line in f:
                if line.startswith("Rss:"):
                    rss = int(line.split()[1]) * 1024
                elif line.startswith("Pss:"):
                    pss = int(line.split()[1]) * 1024
        return rss, pss
    except (OSError, ValueError, IndexError):
        return None


_TICK = os.sysconf("SC_CLK_TCK")


def _cpu(pid: int) -> float | None:
    """The process's own CPU so far (user + system, /proc/PID/stat), s; None if gone."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            rest = f.read().rsplit(")", 1)[1].split()
        return (int(rest[11]) + int(rest[12])) / _TICK  # fields 14 and 15: utime, stime
    except (OSError, ValueError, IndexError):
        return None


def _role(cmd: str) -> str:
    """Which part of a mission a process is, from its command line."""
    for word, role in (("robot --id", "robots"), (" record", "recorder"), ("launcher", "launcher"), (" run ", "runner")):
        if word in cmd:
            return role
    return "other"


def _cmdline(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            return f.read().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


class MemorySampler(threading.Thread):
    """Peak RSS and PSS per process of a process tree, and the peak of the tree's PSS in all."""

    def __init__(self, root: int, period: float = 0.25):
        super().__init__(daemon=True)
        self.root, self.period = root, period
        self.peak: dict[int, dict] = {}
        self.total_pss_peak = 0
        self.stop = threading.Event()

    def run(self) -> None:
        while not self.stop.is_set():
            pids, todo = [], [self.root]
            while todo:
                p = todo.pop()
                pids.append(p)
                todo += _children(p)
            total = 0
            for p in pids:
                r = _rollup(p)
                if r is None:
                    continue
                total += r[1]
                e = self.peak.setdefault(p, {"rss": 0, "pss": 0, "cmd": "", "cpu": 0.0})
                if not e["cmd"] or "robot --id" not in e["cmd"]:
                    e["cmd"] = _cmdline(p)  # (a forked robot renames itself after its fork)
                e["rss"], e["pss"] = max(e["rss"], r[0]), max(e["pss"], r[1])
                e["cpu"] = max(e["cpu"], _cpu(p) or 0.0)
            self.total_pss_peak = max(self.total_pss_peak, total)
            self.stop.wait(self.period)

    def result(self) -> dict:
        robots = [e for e in self.peak.values() if "robot --id" in e["cmd"]]
        runner = self.peak.get(self.root, {"rss": None, "pss": None})
        cpu: dict[str, float] = {}
        for e in self.peak.values():  # (sampled: up to one period's CPU of each process is missed)
            cpu[_role(e["cmd"])] = cpu.get(_role(e["cmd"]), 0.0) + e["cpu"]
        return {"total_pss_peak_b": self.total_pss_peak, "processes": len(self.peak),
                "cpu_sampled_s": {k: round(v, 2) for k, v in sorted(cpu.items())},
                "robot_rss_peak_b_median": med([e["rss"] for e in robots]),
                "robot_rss_peak_b_max": max([e["rss"] for e in robots], default=None),
                "robot_pss_peak_b_median": med([e["pss"] for e in robots]),
                "robot_pss_peak_b_max": max([e["pss"] for e in robots], default=None),
                "robots_pss_peak_b_sum": sum(e["pss"] for e in robots) if robots else None,
                "runner_rss_peak_b": runner["rss"], "runner_pss_peak_b": runner["pss"], "robots_seen": len(robots)}


def cli_module(tree: Path) -> str:
    """The tree's `hotspot` entry point (the programs' rooms moved it from agents/programs/cli.py)."""
    return "agents.programs.cli" if (tree / "agents" / "programs" / "cli.py").exists() else "agents.cli"


def run_mission(tree: Path, n: int, budget: int, seed: int, out: Path, in_process: bool, extra: list[str]) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree), OPENBLAS_NUM_THREADS="1")
    cmd = [sys.executable, "-m", cli_module(tree), "run", "--robots", str(n), "--budget", str(budget),
           "--seed", str(seed), "--out", str(out), "--json", *(["--in-process"] if in_process else []), *extra]
    import resource

    ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    p = subprocess.Popen(cmd, cwd=tree, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    sampler = MemorySampler(p.pid)
    sampler.start()
    stdout, stderr = p.communicate()
    wall = time.perf_counter() - t0
    sampler.stop.set()
    sampler.join()
    ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    # every process of the mission is waited for by the runner (the robots are reparented to it)
    cpu = (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)
    row = {"wall_s": wall, "exit": p.returncode, "cpu_total_s": cpu, "memory_sampled": sampler.result(),
           "stderr_tail": stderr.decode(errors="replace")[-3000:]}
    try:
        row["summary"] = json.loads(stdout)
    except ValueError:
        row["error"] = stderr.decode(errors="replace")[-1500:]
    return row


def digest(res: dict) -> dict:
    row = {"wall_s": res["wall_s"], "exit": res["exit"], "cpu_total_s": res["cpu_total_s"], **res["memory_sampled"],
           "stderr_tail": res.get("stderr_tail")}
    s = res.get("summary")
    if s is None:
        row["error"] = res.get("error")
        return row
    alive = [r for r in s["robots"] if r.get("alive")]
    tim = [r["timing"] for r in alive if r.get("timing")]

    def per_robot(key, f=med):
        return f([t.get(key) for t in tim if t.get(key) is not None]) if tim else None

    row.update({
        "summary_wall_s": s.get("wall_s"), "alive": len(alive), "lost": s.get("lost"),
        # the science, to compare trees on the same seed: the estimate, the metrics, the dataset
        "science": {"hotspot": s.get("hotspot"), "metrics": s.get("metrics"), "detect_times": s.get("detect_times"),
                    "digests": sorted({r["dataset_digest"] for r in alive})},
        "barrier_timeouts": (s.get("comms") or {}).get("barrier_timeouts"),
        "datasets_equal": len({r["dataset_digest"] for r in alive}) == 1 and len(alive) == len(s["robots"]),
        "dataset_size": alive[0]["dataset_size"] if alive else None,
        "startup_cpu_s": per_robot("startup_cpu_s"), "plan_cpu_s": per_robot("plan_cpu_s"),
        "gp_cpu_s": per_robot("gp_cpu_s"), "surface_cpu_s": per_robot("surface_cpu_s"),
        "surface_cpu_s_max": per_robot("surface_cpu_s", max), "merge_cpu_s": per_robot("merge_cpu_s"),
        "partition_cpu_s": per_robot("partition_cpu_s"), "surface_wall_s": per_robot("surface_s"),
        "gp_state_b": per_robot("gp_state_bytes"), "memory": s.get("memory"),
    })
    if row["surface_cpu_s"] is not None and row["merge_cpu_s"] is not None:
        row["protocol_cpu_s"] = row["surface_cpu_s"] - row["merge_cpu_s"] - (row["partition_cpu_s"] or 0)
    return row


def measure(a) -> list[dict]:
    trees = [("this", HERE)] + [(t.split("=", 1)[0], Path(t.split("=", 1)[1]).resolve()) for t in a.tree]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in a.robots:
            for i in range(a.repeats):
                for name, tree in trees:
                    b0 = baseline()
                    out = Path(tmp) / f"{name}-n{n}-{i}"
                    res = run_mission(tree, n, a.budget, i, out, a.in_process, a.extra)
                    b1 = baseline()
                    row = {"tree": name, "robots": n, "seed": i, "budget": a.budget, "in_process": a.in_process,
                           "baseline_before": b0, "baseline_after": b1, **digest(res)}
                    rows.append(row)
                    sys.stderr.write(
                        f"{name} N={n} seed={i}: wall {row['wall_s']:.1f} s exit {row['exit']} equal "
                        f"{row.get('datasets_equal')} size {row.get('dataset_size')} surface/robot "
                        f"{row.get('surface_cpu_s')} s, robot PSS {_mb(row.get('robot_pss_peak_b_median'))} "
                        f"RSS {_mb(row.get('robot_rss_peak_b_median'))}, total PSS {_mb(row['total_pss_peak_b'])}; "
                        f"baseline {b0['cpu_s']:.3f}/{b1['cpu_s']:.3f} s cpu, load {b0['load1']:.1f}\n")
                    if row.get("error"):
                        sys.stderr.write(row["error"] + "\n")
                    shutil_rm(out)
    return rows


def shutil_rm(p: Path) -> None:
    import shutil

    shutil.rmtree(p, ignore_errors=True)


def _mb(b) -> str:
    return "-" if b is None else f"{b / 2**20:.0f} MB"


def table(rows: list[dict]) -> str:
    head = ("| N | mode | wall s | CPU s (all) | exit | equal | samples | robot PSS peak | robot RSS peak | all PSS peak "
            "| GP state/robot | surface CPU/robot s (max) | merge | partition | protocol | baseline before/after |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in rows:
        f = (lambda k, d=2: "-" if r.get(k) is None else f"{r[k]:.{d}f}")
        lines.append(
            f"| {r['robots']} | {'in process' if r['in_process'] else 'processes'}{'' if r['tree'] == 'this' else ' ' + r['tree']} "
            f"| {r['wall_s']:.1f} | {f('cpu_total_s', 1)} | {r['exit']} | {r.get('datasets_equal')} | {r.get('dataset_size')} "
            f"| {_mb(r.get('robot_pss_peak_b_median'))} | {_mb(r.get('robot_rss_peak_b_median'))} "
            f"| {_mb(r.get('total_pss_peak_b'))} | {_mb(r.get('gp_state_b'))} "
            f"| {f('surface_cpu_s')} ({f('surface_cpu_s_max')}) | {f('merge_cpu_s')} | {f('partition_cpu_s')} "
            f"| {f('protocol_cpu_s')} | {r['baseline_before']['cpu_s']:.3f} / {r['baseline_after']['cpu_s']:.3f} |")
    return "\n".join(lines)


def plot(rows: list[dict], png: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.4))
    for mode, mk in ((False, "o-"), (True, "s--")):
        g = sorted((r for r in rows if r["in_process"] == mode and r["tree"] == "this" and r["exit"] == 0),
                   key=lambda r: r["robots"])
        if not g:
            continue
        label = "in process" if mode else "processes"
        N = np.array([r["robots"] for r in g], float)
        axes[0].plot(N, [r["wall_s"] for r in g], mk, label=f"wall ({label})")
        axes[0].plot(N, [r["cpu_total_s"] for r in g], mk, alpha=0.5, label=f"CPU, all processes ({label})")
        # in process a robot's surfacing timer spans every robot's work of that surfacing (one
        # process_time): not a per-robot figure, so only fleets of processes are drawn
        s = np.array([np.nan if mode else (r.get("surface_cpu_s") or np.nan) for r in g])
        if not mode:
            axes[1].plot(N, s, mk, label=f"surfacing ({label})")
            for key, name in (("merge_cpu_s", "merge"), ("partition_cpu_s", "partition"),
                              ("protocol_cpu_s", "protocol")):
                axes[1].plot(N, [r.get(key) or np.nan for r in g], mk, alpha=0.45, lw=1, ms=3, label=f"  {name}")
        ok = np.isfinite(s) & (s > 0)
        if ok.sum() >= 2:
            k, c = np.polyfit(np.log(N[ok]), np.log(s[ok]), 1)
            axes[1].plot(N, np.exp(c) * N ** k, ":", color="gray", label=f"fit ~ N^{k:.2f} ({label})")
        if mode:
            axes[2].plot(N, [r["runner_rss_peak_b"] / 2**30 for r in g], mk, label="the process's RSS (in process)")
        else:
            axes[2].plot(N, [r["total_pss_peak_b"] / 2**30 for r in g], mk, label="all processes, PSS (processes)")
            axes[2].plot(N, [r["robot_pss_peak_b_median"] / 2**30 for r in g], "o:", label="per robot, PSS")
            axes[2].plot(N, [r["robot_rss_peak_b_median"] / 2**30 for r in g], "o-.", label="per robot, RSS")
    for ax, t, yl in ((axes[0], "wall time and CPU (nice 10, shared 2 cores)", "s"), (axes[1], "surfacing CPU per robot (whole mission)", "CPU s"),
                      (axes[2], "peak memory", "GiB")):
        ax.set_xscale("log", base=2)
        ax.set_yscale("log")
        ax.set_xlabel("robots (budget 130)")
        ax.set_ylabel(yl)
        ax.set_title(t)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(png, dpi=110)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--robots", type=int, nargs="+", default=[4, 8, 16, 32, 64])
    ap.add_argument("--budget", type=int, default=130)
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--in-process", action="store_true")
    ap.add_argument("--tree", action="append", default=[], metavar="NAME=DIR")
    ap.add_argument("--json", metavar="OUT", help="write the rows here (and print the table)")
    ap.add_argument("--plot", nargs="+", metavar="JSON", help="plot rows written by earlier runs instead")
    ap.add_argument("--png", default=str(HERE / "docs" / "img" / "fleet-sizes.png"))
    ap.add_argument("extra", nargs="*", help="after --: more `hotspot run` flags")
    a = ap.parse_args()
    if a.plot:
        rows = [r for p in a.plot for r in json.loads(Path(p).read_text())]
        plot(rows, Path(a.png))
        print(table(rows))
        return
    rows = measure(a)
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=1) + "\n")
    print(table(rows))


if __name__ == "__main__":
    main()
