"""Real link cuts at random moments of a two-host mission (root; tools/netns.py).

The README's two-host layout: host a runs the runner, the recorder and robots 0, 1; host b runs
robots 2, 3 (`--external 2 3`). A *schedule* (`draw(seed)`, seeded) picks where in the mission
b's link is cut and for how long:

- ``join``: ``at`` seconds after b's robots are launched (the fleet is still joining);
- ``epochs``: once robot 2's log shows mission time ``at`` (a surfacing between);
- ``final``: once robot 2's log shows its last step (the final surfacing is under way);
- ``reports``: once robot 2's log holds its final surfacing record (reconciled, reporting);

then restored after ``length_s`` seconds (lengths 1 to 20 s by default). `predict` says what
the schedule must give: a cut within the mission's remote deadline (the runner's patience with
a robot on another host, `deadlines.report_s` in summary.json) is absorbed, exit 0, one digest,
every sample everywhere; a cut past it loses b's robots as unreachable (exit 1, the survivors
agreeing), unless the cut came when b had nothing left to say (its reports in). `run` runs one
schedule in a fresh lab and returns the outcome; `check` compares it with the prediction.

Used by tests/test_netns.py (a few schedules) and benchmarks/random_cuts.py (30).
"""

from __future__ import annotations

import json
import os
import random
import re
import subprocess
import sys
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PHASES = ("join", "epochs", "final", "reports")
#: Zenoh's lease shortened to 3 s (longer than the barrier timeout, 2 s: a surfacing that meets a
#: cut times out before the liveliness goes), a cut dialler retrying every 0.25-0.5 s
LEASE_MS = 3000
FLEET_JSON5 = """{ mode: "peer", scouting: { multicast: { enabled: false } },
  listen: { endpoints: ["tcp/0.0.0.0:0"] },
  connect: { retry: { period_init_ms: 250, period_max_ms: 500 } },
  transport: { link: { tx: { lease: %d } } } }
""" % LEASE_MS
BUDGET = 40
MISSION = ["--budget", str(BUDGET), "--epoch-steps", "5", "--barrier-timeout", "2", "--seed", "11"]
PORT = 7447
WAIT_S = 400.0  # an upper bound on one schedule (never a sleep)


@dataclass(frozen=True)
class CutSchedule:
    seed: int
    phase: str
    at: float | None  # join: seconds after b's launch; epochs: robot 2's mission time
    length_s: float

    def __str__(self) -> str:
        at = "" if self.at is None else (f" {self.at:g} s after b's launch" if self.phase == "join"
                                         else f" at t = {self.at:g}")
        return f"seed {self.seed}: cut {self.length_s:g} s in the {self.phase}{at}"


def draw(seed: int, lengths=(1.0, 20.0), budget: int = BUDGET, phase: str | None = None) -> CutSchedule:
    """A schedule from `seed`: the phase (unless given), the moment in it and the length."""
    rng = random.Random(seed)
    phase = rng.choice(PHASES) if phase is None else phase
    at = {"join": round(rng.uniform(0.0, 3.0), 1), "epochs": rng.randint(1, budget - 1)}.get(phase)
    return CutSchedule(seed, phase, at, round(rng.uniform(*lengths), 1))


def predict(s: CutSchedule, deadlines: dict) -> str:
    """'absorbed' (exit 0, one digest, every sample everywhere), 'unreachable' (b's robots lost,
    exit 1, a's robots agreeing), 'start_failed' (a join cut past the start deadline: exit 1, one
    line naming who never joined) or 'either' (within a margin of a deadline, or a long cut after
    b's reports went in: not asserted). `deadlines`: the runner's (summary.json's, or the start
    deadline it printed)."""
    margin = 2 * LEASE_MS / 1000 + 5.0  # the lease on both sides, the re-dial, a surfacing
    if s.phase == "join" and "start_s" in deadlines:
        if s.length_s > deadlines["start_s"] + margin:
            return "start_failed"
        if s.length_s > deadlines["start_s"] - margin:
            return "either"
    remote = deadlines.get("report_s")
    if remote is None:
        return "either"
    if s.length_s < remote - margin:
        return "absorbed"
    if s.phase == "reports" or s.length_s < remote + margin:
        return "either"
    return "unreachable"


class _Proc:
    def __init__(self, lab, host, argv, cwd):
        env = dict(os.environ, PYTHONPATH=str(ROOT))  # started in a host's directory: this checkout
        self.p = lab.popen(host, argv, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
        self.err: list[str] = []
        self.out = b""
        self.t = threading.Thread(target=lambda: self.err.extend(r.decode(errors="replace") for r in self.p.stderr),
                                  daemon=True)
        self.t.start()
        self.o = threading.Thread(target=self._read_out, daemon=True)
        self.o.start()

    def _read_out(self):
        self.out = self.p.stdout.read()


def _cli(*args) -> list[str]:
    return [sys.executable, "-m", "agents.cli", *args]


def records(log: Path, rid: int, kind: str) -> list[dict]:
    """robot rid's /robot/<rid>/<kind> records so far (its log is being written: a torn tail is
    no record yet)."""
    from logs.reader import RecordingError, read_messages

    if not log.exists():
        return []
    try:
        return [json.loads(m.data) for m in read_messages(log, [f"/robot/{rid}/{kind}"])]
    except (RecordingError, ValueError):
        return []


def _triggered(s: CutSchedule, log: Path, launched: float, n_surf: int) -> bool:
    if s.phase == "join":
        return time.monotonic() - launched >= s.at
    if s.phase == "epochs":
        return any(r["t"] >= s.at for r in records(log, 2, "step"))
    if s.phase == "final":
        return any(r["t"] >= BUDGET for r in records(log, 2, "step"))
    return any(r["epoch"] >= n_surf for r in records(log, 2, "surface"))


def run(s: CutSchedule, tmp: Path, mission: str = "cuts", extra=()) -> dict:
    """Run one schedule in a fresh two-host lab (`extra`: more `hotspot run` flags); returns its
    outcome."""
    sys.path.insert(0, str(ROOT))
    from agents.plan.config import MissionConfig, n_surfacings
    from tools.netns import Lab

    n_surf = n_surfacings(MissionConfig(robots=4, budget=BUDGET, epoch_steps=5).validated())
    with Lab(["a", "b"]) as lab:
        for h in "ab":
            (tmp / h).mkdir(parents=True, exist_ok=True)
            (tmp / h / "fleet.json5").write_text(FLEET_JSON5)
        t0 = time.monotonic()
        run_p = _Proc(lab, "a", _cli("run", "--robots", "4", "--external", "2", "3", "--mission", mission,
                                     "--listen", f"tcp/0.0.0.0:{PORT}", "--zenoh-config", "fleet.json5", *MISSION,
                                     *extra, "--json"), tmp / "a")
        while not any("waiting for robot 3 to join" in line for line in run_p.err):
            if run_p.p.poll() is not None or time.monotonic() - t0 > WAIT_S:
                raise RuntimeError("the runner did not start: " + "".join(run_p.err)[-2000:])
            time.sleep(0.05)  # polling the runner's stderr for its first lines
        robots = [_Proc(lab, "b", _cli("robot", "--id", str(i), "--mission", mission, "--connect",
                                       f"tcp/{lab.addr('a')}:{PORT}", "--zenoh-config", "fleet.json5"), tmp / "b")
                  for i in (2, 3)]
        launched = time.monotonic()
        log = tmp / "b" / "runs" / mission / "robot-2.mcap"
        procs = [run_p, *robots]
        cut_at = None
        while cut_at is None:
            if _triggered(s, log, launched, n_surf):
                lab.cut("b")
                cut_at = time.monotonic()
            elif any(p.p.poll() is not None for p in procs) or time.monotonic() - launched > WAIT_S:
                break  # the mission ended (or failed) before the moment came: say so
            else:
                time.sleep(0.05)  # polling robot 2's log (a file host b writes)
        restored_at = None
        while cut_at is not None and restored_at is None:
            if time.monotonic() - cut_at >= s.length_s:
                lab.restore("b")
                restored_at = time.monotonic()
            else:
                time.sleep(0.05)  # the schedule's cut length, measured on this clock
        codes = []
        for p in procs:
            try:
                codes.append(p.p.wait(max(1.0, WAIT_S - (time.monotonic() - t0))))
            except subprocess.TimeoutExpired:
                p.p.kill()
                codes.append(None)
            p.t.join(5)
            p.o.join(5)
        wall = time.monotonic() - t0
    try:
        summ = json.loads(run_p.out) if run_p.out else None
    except ValueError:
        summ = None
    out = {"schedule": asdict(s), "cut": cut_at is not None,
           "cut_at_s": None if cut_at is None else round(cut_at - launched, 1),
           "run_exit": codes[0], "robot_exits": codes[1:], "wall_s": round(wall, 1),
           "run_line": next((ln.strip() for ln in reversed(run_p.err) if ln.startswith("hotspot:")), ""),
           "robot_lines": [next((ln.strip() for ln in reversed(p.err) if ln.startswith("hotspot:")), "")
                           for p in robots],
           "stderr_tails": {name: [ln.rstrip() for ln in p.err[-6:]] for name, p in zip(("run", "robot 2", "robot 3"),
                                                                                        procs)}}
    m = next((re.search(r"deadlines: start ([0-9.]+) s", ln) for ln in run_p.err if "deadlines: start" in ln), None)
    deadlines = {"start_s": float(m.group(1))} if m else {}
    out["predicted"] = predict(s, deadlines)
    if summ:
        a = summ.get("agreement") or {}
        out.update(deadlines=summ.get("deadlines"), agree=a.get("agree"), lacking=a.get("lacking"),
                   digests=len(set((a.get("digests") or {}).values())),
                   sizes=[r["dataset_size"] for r in summ["robots"]],
                   lost={r["id"]: r["lost_reason"] for r in summ["robots"] if "lost_reason" in r},
                   barrier_timeouts=summ["comms"]["barrier_timeouts"])
        out["predicted"] = predict(s, dict(deadlines, **summ["deadlines"]))
    return out


def check(o: dict) -> list[str]:
    """What differs from the schedule's prediction (empty: as predicted)."""
    if o["predicted"] == "start_failed":
        ok = o["run_exit"] == 1 and "never joined" in o["run_line"] and "internal error" not in o["run_line"]
        return [] if ok else [f"runner exit {o['run_exit']} ({o['run_line']}): a start failure expected"]
    if "sizes" not in o:
        return [] if o["predicted"] == "either" else [f"no summary.json (runner exit {o['run_exit']}: "
                                                      f"{o['run_line']})"]
    bad = []
    full = 4 * BUDGET
    if o["predicted"] == "absorbed":
        if o["run_exit"] != 0:
            bad.append(f"runner exit {o['run_exit']} ({o['run_line']})")
        if not o["agree"] or o["digests"] != 1 or o["sizes"] != [full] * 4:
            bad.append(f"datasets: agree {o['agree']}, {o['digests']} digests, sizes {o['sizes']}, "
                       f"lacking {o['lacking']}")
        if o["lost"]:
            bad.append(f"lost {o['lost']}")
    elif o["predicted"] == "unreachable":
        if o["run_exit"] != 1 or sorted(o["lost"]) != [2, 3] or set(o["lost"].values()) != {"unreachable"}:
            bad.append(f"runner exit {o['run_exit']}, lost {o['lost']} (b's robots unreachable expected)")
        if not o["agree"]:
            bad.append(f"the survivors disagree: lacking {o['lacking']}")
    return bad
