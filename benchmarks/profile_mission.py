"""Where a mission's CPU goes: rusage totals with same-run baselines, and a sampled profile.

    python benchmarks/profile_mission.py cpu [--robots 4] [--budget 130] [--processes] [--repeats 3]
                                             [--tree NAME=DIR ...]
    python benchmarks/profile_mission.py profile [--robots 4] [--budget 130] [--processes] [--rate 100]
    python benchmarks/profile_mission.py classify FILE.raw
    python benchmarks/profile_mission.py cprofile [--robots 4] [--budget 130] [--trial]
    python benchmarks/profile_mission.py cputime [--robots 4] [--budget 130] [--trial]

`cpu`: the CPU time (user + system, from the parent's rusage of its waited-for children, so
every robot, launcher and recorder process is counted) of `hotspot run --robots N --budget B`
(`--in-process` unless `--processes`) and of the same command at `--budget 1` (its start-up: the
imports, the field, the robots' construction, the first plan, the one-step summary and
mission.png); the mission beyond start-up is the difference. Each run has the one-thread baseline
(benchmarks/baseline.py) measured right before and after it; medians over `--repeats`, and each
figure also as a multiple of the mean of its two baselines.

`profile`: py-spy (`pip install py-spy`; sampling, so the profiled code runs at nearly its own
speed) records the same command, every thread and (with `--processes`) every child process, in
py-spy's raw format; `classify` reads such a file. A sample is charged to a *phase* (the
outermost marker frame on its stack: start-up, steps, surfacing, reports, summary, mission.png)
and to an *activity* (the innermost frame of the project's own code, or of an import or numba's
cache load): encoding, decoding and validation, the protocol, the in-memory network, the logs,
the GP, the planner, the partition, the curves and the final fit. py-spy samples wall time of
non-idle threads, so on a loaded machine a runnable thread waiting for a core is counted too: read
the shares, not the seconds.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
from collections import Counter, defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from agents.system.environment import from_environment  # noqa: E402

# One BLAS thread before numpy loads, as every hotspot process has (agents/cli/main.py): the
# in-process modes run the mission in this process, where OpenBLAS's default (a thread per core)
# would add its second thread's spinning to the process's CPU
from_environment()

from baseline import baseline_s  # noqa: E402  (benchmarks/baseline.py)
from logs.mission_files import MISSION_PNG  # noqa: E402

#: phases, by the outermost frame that names one (function name, file fragment)
PHASES = (
    (MISSION_PNG, "mission_png", "mission_plot.py"),
    ("summary (final fit, curves)", "fleet_summary", "summary.py"),
    ("summary (final fit, curves)", "_curves_worker", "summary.py"),
    ("steps", "InProcessFleet.step", "inprocess.py"),
    ("surfacing", "InProcessFleet.surface", "inprocess.py"),
    ("reports and closing", "InProcessFleet.report", "inprocess.py"),
    ("reports and closing", "InProcessFleet.close", "inprocess.py"),
    ("start-up (robots, first plan)", "InProcessFleet.start", "inprocess.py"),
    ("start-up (robots, first plan)", "build_setups", "setups.py"),
)

#: activities that an outer frame decides (anywhere on the stack, the first rule that matches)
OUTER = (
    ("imports", "<frozen importlib", ""),
    ("numba (load the compiled search)", "numba/", ""),
    ("curves (per-step metrics)", "outcome.py", "pooled_curve"),
    ("final fit and estimate", "outcome.py", "mission_science"),
    ("GP merge (surfacing)", "agents/robot.py", "merge"),
)

#: activities, by the innermost frame whose file matches (file fragment, function fragment or "")
ACTIVITIES = (
    ("imports", "<frozen importlib", ""),
    ("numba (load the compiled search)", "numba/", ""),
    ("plotting (matplotlib)", "matplotlib/", ""),
    ("plotting (matplotlib)", "mission_plot.py", ""),
    ("wire: encode", "comms/codec.py", "encode"),
    ("wire: encode", "comms/codec.py", "_builtin"),
    ("wire: encode", "comms/codec.py", "_mac"),
    ("wire: decode and validate", "comms/codec.py", ""),
    ("wire: decode and validate", "comms/validation.py", ""),
    ("wire: decode and validate", "comms/schema", ""),
    ("protocol bookkeeping", "comms/protocol.py", ""),
    ("in-memory network", "comms/memnet.py", ""),
    ("faults and links", "comms/faults.py", ""),
    ("faults and links", "comms/link.py", ""),
    ("logs (MCAP, JSON records)", "logs/", ""),
    ("logs (MCAP, JSON records)", "mcap/", ""),
    ("curves (per-step metrics)", "outcome.py", "pooled_curve"),
    ("curves (per-step metrics)", "field/metrics.py", ""),
    ("final fit (hyperparameters)", "agents/gp/hyper.py", ""),
    ("GP (posterior, appends, merges)", "agents/gp/", ""),
    ("partition (Voronoi, Lloyd)", "agents/planning/partition.py", ""),
    ("partition (Voronoi, Lloyd)", "agents/planning/region.py", ""),
    ("planner (MCTS)", "agents/planning/mcts", ""),
    ("planner (UCB map)", "agents/planning/ucb.py", ""),
    ("planner (BST)", "agents/planning/bst.py", ""),
    ("field", "field/", ""),
    ("robot and node (other)", "agents/robot.py", ""),
    ("robot and node (other)", "agents/mission/robot_node.py", ""),
    ("runner and summary (other)", "agents/mission/", ""),
    ("runner and summary (other)", "agents/results/", ""),
    ("runner and summary (other)", "agents/plan/", ""),
    ("runner and summary (other)", "agents/system/", ""),
    ("runner and summary (other)", "agents/experiments/", ""),
    ("runner and summary (other)", "agents/cli/", ""),
    ("comms (other)", "comms/", ""),
)


def _frames(stack: str) -> list[tuple[str, str]]:
    """[(function, file)] root first, from one py-spy raw stack."""
    out = []
    for fr in stack.split(";"):
        name, _, rest = fr.partition(" (")
        out.append((name, rest.rsplit(":", 1)[0].rstrip(")")))
    return out


def classify(raw_lines) -> dict:
    """{"samples", "by_process", "phases" {phase: n}, "activities" {phase: {activity: n}}}."""
    phases, acts, procs = Counter(), defaultdict(Counter), Counter()
    total = 0
    for line in raw_lines:
        line = line.rstrip("\n")
        if not line:
            continue
        stack, _, n = line.rpartition(" ")
        n = int(n)
        frames = _frames(stack)
        proc = next((f[0] for f in frames if f[0].startswith("process ")), "")
        procs[_proc_name(proc)] += n
        total += n
        phase = next((p for f in frames for p, fn, fl in PHASES if f[0] == fn and fl in f[1]), None)
        if phase is None:
            phase = "start-up (imports, runner)" if any("<frozen importlib" in f[1] for f in frames) \
                else "other"
        if phase == "other" and stack.startswith("thread") and "curves" in stack.split(";", 1)[0]:
            phase = "summary (final fit, curves)"
        act = next((a for a, frag, sub in OUTER for fn, fl in frames if frag in fl and sub in fn), None)
        for fn, fl in reversed(frames if act is None else []):
            hit = next((a for a, frag, sub in ACTIVITIES if frag in fl and sub in fn), None)
            if hit:
                act = hit
                break
        act = act or "other (libraries, interpreter)"
        phases[phase] += n
        acts[phase][act] += n
    return {"samples": total, "by_process": dict(procs.most_common()), "phases": dict(phases.most_common()),
            "activities": {p: dict(c.most_common()) for p, c in acts.items()}}


def _proc_name(frame: str) -> str:
    """'process 123:"python -m agents.cli robot --id 2 ..."' -> 'robot'."""
    if not frame:
        return "main"
    for word, name in (("launcher", "launcher"), (" robot", "robot"), (" record", "recorder"), (" run", "runner")):
        if word in frame:
            return name
    return frame[:60]


def report(c: dict) -> str:
    tot = c["samples"] or 1
    lines = [f"{c['samples']} samples"]
    if len(c["by_process"]) > 1:
        lines.append("by process: " + ", ".join(f"{k} {100 * v / tot:.1f}%" for k, v in c["by_process"].items()))
    for ph, n in c["phases"].items():
        lines.append(f"  {ph:<34s} {100 * n / tot:5.1f}%")
        for a, m in c["activities"][ph].items():
            if 100 * m / tot >= 0.3:
                lines.append(f"      {a:<38s} {100 * m / tot:5.1f}%")
    return "\n".join(lines)


def _command(robots: int, budget: int, processes: bool, out: str) -> list[str]:
    cmd = [sys.executable, "-m", "agents.cli", "run", "--robots", str(robots), "--budget", str(budget),
           "--out", out, "--force", "--json"]
    return cmd if processes else cmd + ["--in-process"]


def children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def timed(cmd: list[str], tree: Path = ROOT) -> float:
    """CPU seconds of one command and every descendant it waited for, run from source tree `tree`."""
    c0 = children_cpu()
    subprocess.run(cmd, cwd=tree, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=True,
                   env=dict(os.environ, PYTHONPATH=str(tree)))
    return children_cpu() - c0


def cpu_main(a) -> dict:
    """Every tree (this one, and each `--tree NAME=DIR`: e.g. the code before a change) runs the
    command in every round, interleaved, so that a before/after comparison shares the machine."""
    trees = [("this", ROOT)] + [(t.split("=", 1)[0], Path(t.split("=", 1)[1]).resolve()) for t in a.tree]
    tmp = tempfile.mkdtemp(prefix="hotspot-profile-")
    runs = []
    try:
        for _ in range(a.repeats):
            for name, tree in trees:
                for budget in (a.budget, 1):
                    b0 = baseline_s()
                    cpu = timed(_command(a.robots, budget, a.processes, tmp), tree)
                    b1 = baseline_s()
                    runs.append({"tree": name, "budget": budget, "cpu_s": cpu, "baseline_before_s": b0,
                                 "baseline_after_s": b1, "x_baseline": cpu / ((b0 + b1) / 2)})
                    print(f"  {name} budget {budget}: {cpu:.2f} s CPU, baseline {b0:.3f} / {b1:.3f} s "
                          f"({runs[-1]['x_baseline']:.2f}x)", file=sys.stderr)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    out = {"command": " ".join(_command(a.robots, a.budget, a.processes, "DIR")[1:]), "repeats": a.repeats,
           "load_avg": os.getloadavg(), "runs": runs, "trees": {}}
    for name, _ in trees:
        full = [r for r in runs if r["tree"] == name and r["budget"] == a.budget]
        start = [r for r in runs if r["tree"] == name and r["budget"] == 1]
        beyond = [f["cpu_s"] - s["cpu_s"] for f, s in zip(full, start)]
        beyond_x = [(f["cpu_s"] - s["cpu_s"]) / ((f["baseline_before_s"] + f["baseline_after_s"]) / 2)
                    for f, s in zip(full, start)]
        out["trees"][name] = {
            "mission_cpu_s": statistics.median(r["cpu_s"] for r in full),
            "startup_cpu_s": statistics.median(r["cpu_s"] for r in start),
            "beyond_startup_cpu_s": statistics.median(beyond),
            "beyond_startup_x_baseline": statistics.median(beyond_x),
            "startup_x_baseline": statistics.median(r["x_baseline"] for r in start),
            "mission_x_baseline": statistics.median(r["x_baseline"] for r in full),
            "baseline_s": statistics.median(b for r in full + start for b in (r["baseline_before_s"],
                                                                                r["baseline_after_s"]))}
    out["median"] = out["trees"]["this"]
    return out


def profile_main(a) -> dict:
    if shutil.which("py-spy") is None:
        sys.exit("profile_mission: py-spy is not installed (pip install py-spy)")
    tmp = tempfile.mkdtemp(prefix="hotspot-profile-")
    raw = Path(a.raw or Path(tmp) / "profile.raw")
    cmd = ["py-spy", "record", "-r", str(a.rate), "--threads", "--nonblocking", "-f", "raw", "-o", str(raw)]
    if a.processes:
        cmd.append("--subprocesses")
    try:
        b0 = baseline_s()
        subprocess.run(cmd + ["--"] + _command(a.robots, a.budget, a.processes, str(Path(tmp) / "out")), cwd=ROOT,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=True,
                       env=dict(os.environ, PYTHONPATH=str(ROOT)))
        b1 = baseline_s()
        c = classify(raw.read_text().splitlines())
    finally:
        if a.raw is None:
            shutil.rmtree(tmp, ignore_errors=True)
    c.update(command=" ".join(cmd[:-1] + ["--"] + _command(a.robots, a.budget, a.processes, "DIR")[1:]),
             baseline_before_s=b0, baseline_after_s=b1, load_avg=os.getloadavg())
    return c


#: cProfile: inclusive time of these (file fragment, function name), the main thread only
INCLUSIVE = (
    ("the whole command (agents.cli.main._main)", "cli/main.py", "_main"),
    ("a trial (inprocess.simulate)", "inprocess.py", "simulate"),
    ("  the runner (everything after the CLI's own imports)", "runner.py", "_run_mission"),
    ("the mission loop (steps, surfacings, reports)", "inprocess.py", "run"),
    ("  robots' construction and first plans", "inprocess.py", "start"),
    ("  steps", "inprocess.py", "step"),
    ("    planning (Robot.plan)", "agents/robot.py", "plan"),
    ("    measure and learn (Robot.apply)", "agents/robot.py", "apply"),
    ("    step logs (RobotLog.step)", "logs/robotlog.py", "step"),
    ("  surfacings (MemoryNetwork.run_surfacing)", "comms/memnet.py", "run_surfacing"),
    ("    in-memory network: delivery (MemoryNetwork.carry)", "comms/memnet.py", "carry"),
    ("    wire: encode (comms.codec.encode)", "comms/codec.py", "encode"),
    ("    wire: decode and validate (comms.codec.decode)", "comms/codec.py", "decode"),
    ("    protocol (SurfacingProtocol.handle)", "comms/protocol.py", "handle"),
    ("    protocol: begin", "comms/protocol.py", "begin"),
    ("    GP merges (Robot.merge)", "agents/robot.py", "merge"),
    ("    after a surfacing (RobotNode._surfaced)", "robot_node.py", "_surfaced"),
    ("      partition (Robot.repartition)", "agents/robot.py", "repartition"),
    ("      surface logs (RobotLog.surface)", "logs/robotlog.py", "surface"),
    ("    logs of messages (RobotLog.tx/rx)", "logs/robotlog.py", "rx"),
    ("    logs of messages (RobotLog.tx)", "logs/robotlog.py", "tx"),
    ("    mission recording (the network's tap)", "logs/recorder.py", "message"),
    ("  reports (InProcessFleet.report)", "inprocess.py", "report"),
    ("summary (fleet_summary: final fit here, curves on a thread)", "summary.py", "fleet_summary"),
    ("  final fit and estimate (mission_science)", "outcome.py", "mission_science"),
    ("mission.png (mission_png)", "mission_plot.py", "mission_png"),
)


def cprofile_main(a) -> dict:
    """The command in this process under cProfile (wall-clock timer: on a loaded machine a
    thread's preemption falls evenly on its code, so the shares hold; cProfile's own cost per
    call inflates call-heavy Python code). Only the main thread is profiled: the curves thread
    of the summary is not in it. `--timer cpu`: the main thread's CPU time (time.thread_time)
    instead, so that a preemption on a loaded machine is charged to nobody (a short call hit by
    one otherwise shows tens of milliseconds it never ran)."""
    import cProfile
    import pstats
    import time

    import contextlib

    tmp = tempfile.mkdtemp(prefix="hotspot-profile-")
    argv = _command(a.robots, a.budget, a.processes, str(Path(tmp) / "out"))[3:]
    prof = cProfile.Profile(time.thread_time) if a.timer == "cpu" else cProfile.Profile()
    if a.trial:  # an experiment's trial in a warm worker: simulate() again, no output directory
        from agents.plan.config import MissionConfig
        from agents.mission.inprocess import simulate
        from field.spec import load_field

        cfg = MissionConfig(robots=a.robots, budget=a.budget, mission="profile").validated()
        fld = load_field(cfg.field)
        simulate(cfg, fld, curves=True)  # warm: imports, field caches, the compiled search
        argv = ["trial", f"--robots {a.robots} --budget {a.budget}"]
    b0 = baseline_s()
    c0, w0 = time.process_time(), time.perf_counter()
    try:
        if a.trial:
            prof.runcall(simulate, cfg, fld, curves=True)
        else:
            from agents.cli.main import _main

            with open(os.devnull, "w") as null, contextlib.redirect_stdout(null):
                prof.runcall(_main, argv)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    b1 = baseline_s()
    st = pstats.Stats(prof)
    top = ("inprocess.py", "simulate") if a.trial else ("cli/main.py", "_main")
    total = sum(v[3] for k, v in st.stats.items() if k[2] == top[1] and k[0].endswith(top[0])) or 1.0
    rows = []
    for label, frag, fn in INCLUSIVE:
        cum = sum(v[3] for k, v in st.stats.items() if k[0].endswith(frag) and k[2] == fn)
        calls = sum(v[1] for k, v in st.stats.items() if k[0].endswith(frag) and k[2] == fn)
        rows.append({"what": label, "s": cum, "share": cum / total, "calls": calls})
    if a.raw:
        prof.dump_stats(a.raw)
    return {"command": "python benchmarks/profile_mission.py cprofile " + " ".join(argv), "profiled_s": total,
            "cpu_s": cpu, "wall_s": wall, "baseline_before_s": b0, "baseline_after_s": b1, "load_avg": os.getloadavg(),
            "rows": rows}


#: `cputime`: CPU (thread time) spent inside each of these, inclusive: (module, qualified name, label)
TIMED = (
    ("agents.mission.inprocess", "InProcessFleet.start", "robots' construction, first cells"),
    ("agents.mission.inprocess", "InProcessFleet.step", "steps (all robots)"),
    ("agents.robot", "Robot.plan", "  planning (Robot.plan)"),
    ("agents.robot", "Robot.apply", "  measure and learn (Robot.apply)"),
    ("logs.robotlog", "RobotLog.step", "  step logs (RobotLog.step)"),
    ("agents.mission.inprocess", "InProcessFleet.surface", "surfacings (all robots)"),
    ("comms.codec", "encode", "  wire: encode"),
    ("comms.codec", "decode", "  wire: decode and validate"),
    ("comms.protocol", "SurfacingProtocol.begin", "  protocol: begin"),
    ("comms.protocol", "SurfacingProtocol.handle", "  protocol: handle"),
    ("agents.robot", "Robot.merge", "  merges (Robot.merge: the rows; the GP folds them at its next read)"),
    ("agents.robot", "Robot.repartition", "  partition (Robot.repartition)"),
    ("logs.robotlog", "RobotLog.surface", "  surface logs (RobotLog.surface)"),
    ("logs.robotlog", "RobotLog.tx", "  message logs (RobotLog.tx)"),
    ("logs.robotlog", "RobotLog.rx", "  message logs (RobotLog.rx)"),
    ("logs.recorder", "MissionRecording.message", "  the mission recording (tap)"),
    ("agents.mission.inprocess", "InProcessFleet.report", "reports"),
    ("agents.results.summary", "fleet_summary", "summary (final fit here, curves on a thread)"),
    ("agents.results.outcome", "mission_science", "  final fit and estimate (mission_science)"),
    ("agents.results.outcome", "pooled_curve", "  per-step curves (pooled_curve, its own thread)"),
    ("agents.results.mission_plot", "mission_png", MISSION_PNG),
    ("agents.gp.posterior", "GridGP._update", "across all: the GP folding in new rows (GridGP._update)"),
    ("agents.gp.hyper", "fit_hyper", "across all: hyperparameter fits (fit_hyper)"),
    ("agents.planning.partition", "generators", "across all: Lloyd / Voronoi generators"),
)


def _instrument(acc: dict) -> list:
    """Wrap every TIMED function (in its module and wherever it was imported by name) with a
    thread-CPU accumulator; returns the undo list."""
    import functools
    import importlib
    import time

    undo = []
    for mod_name, qual, label in TIMED:
        try:
            mod = importlib.import_module(mod_name)
        except ImportError:
            continue
        owner, _, name = qual.rpartition(".")
        holder = getattr(mod, owner) if owner else mod
        orig = holder.__dict__.get(name) if owner else getattr(mod, name, None)
        if orig is None:
            continue

        def wrap(f, label=label):
            @functools.wraps(f)
            def timed_call(*args, **kw):
                c = time.thread_time()
                try:
                    return f(*args, **kw)
                finally:
                    a = acc.setdefault(label, [0.0, 0])
                    a[0] += time.thread_time() - c
                    a[1] += 1
            return timed_call

        w = wrap(orig)
        if owner:
            targets = [(holder, name)]
        else:  # the module's own name and every `from ... import f [as g]` of it
            targets = [(m, k) for m in list(sys.modules.values()) if m is not None
                       for k, v in list(getattr(m, "__dict__", {}).items()) if v is orig]
        for t, k in targets:
            undo.append((t, k, orig))
            setattr(t, k, w)
    return undo


def cputime_main(a) -> dict:
    """CPU per part of the mission by instrumentation (thread CPU time inside each TIMED
    function, inclusive; a few thousand calls, so nothing like a profiler's overhead), against
    the process's whole CPU. In process only."""
    import contextlib
    import time

    from agents.plan.config import MissionConfig
    from agents.mission.inprocess import simulate
    from field.spec import load_field

    cfg = MissionConfig(robots=a.robots, budget=a.budget, mission="profile").validated()
    fld = load_field(cfg.field)
    tmp = tempfile.mkdtemp(prefix="hotspot-profile-")
    if a.trial:
        simulate(cfg, fld, curves=True)  # warm: imports, field caches, the compiled search
    acc: dict = {}
    b0 = baseline_s()
    undo = _instrument(acc)
    c0 = time.process_time()
    try:
        if a.trial:
            simulate(cfg, fld, curves=True)
        else:
            from agents.cli.main import _main

            with open(os.devnull, "w") as null, contextlib.redirect_stdout(null):
                _main(_command(a.robots, a.budget, False, str(Path(tmp) / "out"))[3:])
    finally:
        cpu = time.process_time() - c0
        for t, name, orig in reversed(undo):
            setattr(t, name, orig)
        shutil.rmtree(tmp, ignore_errors=True)
    b1 = baseline_s()
    rows = [{"what": label, "cpu_s": acc.get(label, [0.0, 0])[0], "calls": acc.get(label, [0.0, 0])[1],
             "share": acc.get(label, [0.0, 0])[0] / cpu} for _, _, label in TIMED]
    what = (f"a trial: simulate() in a warm process, {a.robots} robot(s), budget {a.budget}" if a.trial else
            " ".join(["hotspot"] + _command(a.robots, a.budget, False, "DIR")[3:]) + " (in this process)")
    return {"command": f"python benchmarks/profile_mission.py cputime --robots {a.robots} --budget {a.budget}"
                       + (" --trial" if a.trial else ""), "what": what, "cpu_s": cpu,
            "baseline_before_s": b0, "baseline_after_s": b1, "load_avg": os.getloadavg(), "rows": rows}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    for name in ("cpu", "profile", "cprofile", "cputime"):
        p = sub.add_parser(name)
        p.add_argument("--robots", type=int, default=4)
        p.add_argument("--budget", type=int, default=130)
        p.add_argument("--processes", action="store_true", help="robot processes over Zenoh, not --in-process")
        p.add_argument("--json", action="store_true")
        if name == "cpu":
            p.add_argument("--repeats", type=int, default=3)
            p.add_argument("--tree", action="append", default=[], metavar="NAME=DIR",
                           help="also run the command from this source tree, interleaved (repeatable)")
        elif name == "profile":
            p.add_argument("--rate", type=int, default=100, help="py-spy samples per second")
            p.add_argument("--raw", help="keep py-spy's raw file here")
        elif name == "cputime":
            p.add_argument("--trial", action="store_true",
                           help="an experiment's trial instead: simulate() in a warm process, no output directory")
        else:
            p.add_argument("--raw", help="keep cProfile's stats file here")
            p.add_argument("--timer", choices=("wall", "cpu"), default="wall",
                           help="cProfile's clock: wall time (default) or the main thread's CPU time")
            p.add_argument("--trial", action="store_true",
                           help="an experiment's trial instead: simulate() in a warm process, no output directory")
    p = sub.add_parser("classify")
    p.add_argument("file")
    p.add_argument("--json", action="store_true")
    a = ap.parse_args()
    if a.cmd == "classify":
        out = classify(Path(a.file).read_text().splitlines())
    elif a.cmd == "cpu":
        out = cpu_main(a)
    elif a.cmd == "cprofile":
        out = cprofile_main(a)
    elif a.cmd == "cputime":
        out = cputime_main(a)
    else:
        out = profile_main(a)
    if a.json:
        print(json.dumps(out, indent=2))
    elif a.cmd == "cpu":
        print(f"{out['command']}: medians of {out['repeats']}; load {out['load_avg']}")
        for name, m in out["trees"].items():
            print(f"  {name}: baseline {m['baseline_s']:.3f} s; mission {m['mission_cpu_s']:.2f} s CPU "
                  f"({m['mission_x_baseline']:.2f}x), start-up (budget 1) {m['startup_cpu_s']:.2f} s ({m['startup_x_baseline']:.2f}x), beyond start-up "
                  f"{m['beyond_startup_cpu_s']:.2f} s ({m['beyond_startup_x_baseline']:.2f}x)")
    elif a.cmd == "cputime":
        print(f"{out['command']}: {out['what']}: {out['cpu_s']:.2f} s CPU; baseline {out['baseline_before_s']:.3f} / "
              f"{out['baseline_after_s']:.3f} s; load {out['load_avg']}")
        for r in out["rows"]:
            print(f"  {r['what']:<70s} {r['cpu_s']:6.3f} s {100 * r['share']:5.1f}%  ({r['calls']} calls)")
    elif a.cmd == "cprofile":
        print(f"{out['command']}: {out['profiled_s']:.2f} s profiled ({out['cpu_s']:.2f} s CPU under the profiler), "
              f"baseline {out['baseline_before_s']:.3f} / {out['baseline_after_s']:.3f} s; load {out['load_avg']}")
        for r in out["rows"]:
            print(f"  {r['what']:<62s} {r['s']:6.2f} s {100 * r['share']:5.1f}%  ({r['calls']} calls)")
    else:
        if "command" in out:
            print(f"{out['command']}\nbaseline {out['baseline_before_s']:.3f} / {out['baseline_after_s']:.3f} s; "
                  f"load {out['load_avg']}")
        print(report(out))


if __name__ == "__main__":
    main()
