"""Fleets of real robot processes against N: wall, CPU per robot and per step, the runner's final
work, start-up, and the exchange's bytes and latency (issues 12 "32 robots" and 14 "5-second fleets").

    python benchmarks/bench_scale.py --robots 4 8 16 32 [--budget 130] [--repeats 3]
        [--tree NAME=DIR ...] [--router] [--json] [-- EXTRA hotspot run FLAGS]

Each mission is `python -m agents.cli run --robots N --budget B --seed i --json` as a
user runs it (robot processes, the recorder, MCAP logs), with cwd and PYTHONPATH set to the tree
measured: this checkout, or each `--tree NAME=DIR` (an export of another commit, e.g.
`git archive COMMIT | tar -x -C DIR`), interleaved run by run so that trees see the same machine.
`--router` runs the router topology: a `hotspot router` process, every process connected to it
only (`hotspot run --connect`), against the default peer mesh.

Beside every mission, in the same run: the baseline (benchmarks/baseline.py: its CPU seconds,
and its wall seconds, which show the contention of the moment) and the 1-minute load average.
Per fleet size (medians over repeats; per robot: median over robots):
- wall: the command, process start to summary written and exit;
- exit, barrier timeouts, datasets equal (every survivor's digest the same);
- per robot CPU (process_time, all threads): start-up (before the first step: interpreter,
  imports, numba's cache, setups, Zenoh), planning, GP (own samples), surfacings split into merge
  (GP update with received rows), partition (Voronoi cells) and protocol (the rest: encoding,
  decoding, Zenoh); per step = (planning + GP + surfacings) / budget;
- runner's final work: the CPU of the final fit and the metric curves at n = N x budget,
  recomputed here on robot 0's final dataset with the runner's own functions;
- exchange: bytes published per surfacing (summary comms, all robots) and the latency from the
  last robot's arrival at a surfacing to the last robot having received all of it (robot logs).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")  # as every hotspot process (and CPU time counts every BLAS thread)

HERE = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(HERE))

from benchmarks.baseline import baseline_s  # noqa: E402
from benchmarks.bench_fleet import exchange_ms  # noqa: E402


def med(xs):
    xs = [x for x in xs if x is not None]
    return statistics.median(xs) if xs else None


def baseline() -> dict:
    t = time.perf_counter()
    cpu = baseline_s()
    return {"cpu_s": cpu, "wall_s": time.perf_counter() - t, "load1": os.getloadavg()[0]}


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run_mission(tree: Path, n: int, budget: int, seed: int, out: Path, extra: list[str], router: bool) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree), OPENBLAS_NUM_THREADS="1")
    cmd = [sys.executable, "-m", "agents.cli", "run", "--robots", str(n), "--budget", str(budget),
           "--seed", str(seed), "--out", str(out), "--json", *extra]
    rproc = None
    if router:
        ep = f"tcp/127.0.0.1:{free_port()}"
        rproc = subprocess.Popen([sys.executable, "-m", "agents.cli", "router", "--listen", ep],
                                 cwd=tree, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(1.0)
        cmd += ["--connect", ep]
    t0 = time.perf_counter()
    try:
        p = subprocess.run(cmd, cwd=tree, env=env, capture_output=True)
    finally:
        if rproc is not None:
            rproc.terminate()
            rproc.wait()
    wall = time.perf_counter() - t0
    try:
        s = json.loads(p.stdout)
    except ValueError:
        return {"wall_s": wall, "exit": p.returncode, "error": p.stderr.decode()[-1500:]}
    return {"wall_s": wall, "exit": p.returncode, "summary": s}


def final_work(out: Path, cfg: dict) -> float | None:
    """CPU of the runner's final fit and curves on robot 0's final dataset (what fleet_summary does)."""
    from agents.gp.hyper import Hyper
    from agents.plan.config import MissionConfig
    from agents.results.outcome import mission_science, pooled_curve, truth_at
    from agents.plan.setups import build_setups
    from field import samples
    from field.spec import load_field
    from logs.reader import open_recording

    try:
        body = None
        for m in open_recording(out / "robot-0.mcap").messages("/robot/0/final"):
            body = json.loads(m.data)
        if body is None:
            return None
        mc = MissionConfig.from_json(json.dumps(cfg))
        field = load_field(mc.field)
        setup0 = build_setups(mc, field)[0]
        rows = samples.as_rows(body["samples"])
        c = time.process_time()
        tv = truth_at(field, rows[:, samples.XY])
        last = Hyper.from_dict(body["hyper"])
        mission_science(field, rows, tv, last, setup0.noise_std, mc.grid_n, mc.detect_radius)
        pooled_curve(field, rows, tv, last, mc.n_steps, mc.grid_n)
        return time.process_time() - c
    except Exception as e:  # noqa: BLE001 - a figure missing, not a failed benchmark
        sys.stderr.write(f"final work not measured: {type(e).__name__}: {e}\n")
        return None


def digest(res: dict, out: Path, n: int, budget: int, with_final: bool) -> dict:
    row = {"wall_s": res["wall_s"], "exit": res["exit"]}
    s = res.get("summary")
    if s is None:
        row["error"] = res.get("error")
        return row
    alive = [r for r in s["robots"] if r.get("alive")]
    tim = [r["timing"] for r in alive if r.get("timing")]
    c = s.get("comms") or {}
    n_surf = None
    if s.get("config"):
        from agents.plan.config import MissionConfig, n_surfacings

        n_surf = n_surfacings(MissionConfig.from_json(json.dumps(s["config"])))

    def per_robot(key):
        return med([t.get(key) for t in tim])

    row.update({
        "barrier_timeouts": c.get("barrier_timeouts"), "alive": len(alive), "lost": len(s.get("lost") or []),
        "datasets_equal": len({r["dataset_digest"] for r in alive}) == 1,
        "dataset_size": alive[0]["dataset_size"] if alive else None,
        "summary_wall_s": s.get("wall_s"),
        "startup_s": per_robot("startup_s"), "startup_cpu_s": per_robot("startup_cpu_s"),
        "plan_cpu_s": per_robot("plan_cpu_s"), "gp_cpu_s": per_robot("gp_cpu_s"),
        "surface_cpu_s": per_robot("surface_cpu_s"), "merge_cpu_s": per_robot("merge_cpu_s"),
        "partition_cpu_s": per_robot("partition_cpu_s"), "surface_wall_s": per_robot("surface_s"),
        "messages_sent": c.get("messages_sent"), "bytes_sent": c.get("bytes_sent"), "surfacings": n_surf,
    })
    if row["surface_cpu_s"] is not None:
        row["protocol_cpu_s"] = row["surface_cpu_s"] - (row["merge_cpu_s"] or 0) - (row["partition_cpu_s"] or 0)
        row["cpu_per_step_ms"] = 1e3 * (row["plan_cpu_s"] + row["gp_cpu_s"] + row["surface_cpu_s"]) / budget
    ex = exchange_ms(out, n)
    row["exchange_ms_median"] = med(ex)
    row["exchange_ms_max"] = max(ex) if ex else None
    if with_final and s.get("config"):
        row["final_work_cpu_s"] = final_work(out, s["config"])
    return row


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--robots", type=int, nargs="+", default=[4, 8, 16, 32])
    ap.add_argument("--budget", type=int, default=130)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--tree", action="append", default=[], metavar="NAME=DIR",
                    help="also measure the tree in DIR (interleaved); this checkout is 'this'")
    ap.add_argument("--router", action="store_true", help="also run each mission in the router topology")
    ap.add_argument("--no-final", action="store_true", help="skip recomputing the runner's final work")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("extra", nargs="*", help="after --: more `hotspot run` flags")
    a = ap.parse_args()
    trees = [("this", HERE)] + [(t.split("=", 1)[0], Path(t.split("=", 1)[1]).resolve()) for t in a.tree]
    topologies = [("mesh", False)] + ([("router", True)] if a.router else [])
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in a.robots:
            for i in range(a.repeats):
                for name, tree in trees:
                    for topo, router in topologies:
                        b0 = baseline()
                        out = Path(tmp) / f"{name}-{topo}-n{n}-{i}"
                        res = run_mission(tree, n, a.budget, i, out, a.extra, router)
                        b1 = baseline()
                        row = {"tree": name, "topology": topo, "robots": n, "seed": i,
                               "baseline_before": b0, "baseline_after": b1,
                               **digest(res, out, n, a.budget, with_final=not a.no_final and name == "this")}
                        rows.append(row)
                        sys.stderr.write(f"{name} {topo} N={n} seed={i}: wall {row['wall_s']:.2f} s, exit "
                                         f"{row['exit']}, bt {row.get('barrier_timeouts')}, equal "
                                         f"{row.get('datasets_equal')}, load {b0['load1']:.1f}, baseline "
                                         f"{b0['cpu_s']:.3f} s cpu / {b0['wall_s']:.3f} s wall\n")
    if a.json:
        print(json.dumps(rows, indent=1))
        return
    keys = ["wall_s", "startup_s", "startup_cpu_s", "plan_cpu_s", "gp_cpu_s", "merge_cpu_s", "partition_cpu_s",
            "protocol_cpu_s", "cpu_per_step_ms", "final_work_cpu_s", "exchange_ms_median", "exchange_ms_max"]
    print(f"budget {a.budget}, medians over {a.repeats} run(s); per-robot figures: median over robots (CPU s)")
    print("tree   topo    N " + " ".join(f"{k[:-2] if k.endswith('_s') else k:>12}" for k in keys)
          + "  bytes/surf  bt  equal exit  load  base cpu/wall")
    for n in a.robots:
        for name, _ in trees:
            for topo, _ in topologies:
                g = [r for r in rows if r["robots"] == n and r["tree"] == name and r["topology"] == topo]
                vals = [med([r.get(k) for r in g]) for k in keys]
                bps = med([r["bytes_sent"] / r["surfacings"] for r in g if r.get("bytes_sent") and r.get("surfacings")])
                print(f"{name:6} {topo:6} {n:2} " + " ".join(f"{v:12.3f}" if v is not None else f"{'-':>12}"
                                                              for v in vals)
                      + f"  {bps if bps is not None else float('nan'):10.0f} {sum(r.get('barrier_timeouts') or 0 for r in g):3}"
                      + f"  {all(r.get('datasets_equal') for r in g)!s:5} {','.join(str(r['exit']) for r in g):4}"
                      + f" {med([r['baseline_before']['load1'] for r in g]):5.1f}"
                      + f"  {med([r['baseline_before']['cpu_s'] for r in g]):.3f}/"
                      + f"{med([r['baseline_before']['wall_s'] for r in g]):.3f}")


if __name__ == "__main__":
    main()
