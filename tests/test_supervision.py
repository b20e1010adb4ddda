"""Supervision, end to end: real runner, robot and recorder processes on loopback, real
signals, real Zenoh; every reproduction of the issue has a test here, and a seeded chaos test
draws signals at mission times and checks what the user gets.

What every mission test checks once its runner has exited (`Mission.finish`):
- no process of the mission is left: none whose command line names the mission, none in the
  process groups its children ran in (both seen while it ran);
- the exit code is the documented one (docs/errors.md);
- summary.json is there (unless the runner itself was SIGKILLed) and says truthfully whether
  the mission is complete and who was lost, why and when;
- every MCAP file is readable, or `replay recover` makes a finished copy of it;
- every sample a survivor holds (its own log's final record) is in the survivors' dataset the
  summary's science was computed from.
Nothing here sleeps in place of a condition: each wait is for a process exit, a file's content
or a line of the runner's stderr, with a deadline. Every test kills what it started in finally.
"""

from __future__ import annotations

import fcntl
import json
import os
import random
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from logs.reader import RecordingError, open_recording
from logs.salvage import recover
from tests.conftest import hotspot_cmd, proc_argv

N, BUDGET, EPOCH = 3, 150, 5
FLEET = ["--robots", str(N), "--budget", str(BUDGET), "--epoch-steps", str(EPOCH), "--iterations", "10",
         "--barrier-timeout", "2"]
#: the longest any wait below may take (a mission here runs for about 10 to 30 s)
LIMIT_S = 150.0


# ---------------------------------------------------------------------------- processes
def proc_table() -> dict[int, tuple[int, str, list[str]]]:
    """pid -> (pgid, state, argv) of every process we can see."""
    out = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            argv = proc_argv(d.name)
            fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue
        out[int(d.name)] = (int(fields[2]), fields[0], argv)
    return out


def mission_procs(mission: str) -> dict[int, tuple[int, str, list[str]]]:
    return {pid: v for pid, v in proc_table().items() if mission in v[2] and v[1] != "Z"}


def comm(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/comm").read_text().strip()
    except OSError:
        return ""


def group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
        return True
    except ProcessLookupError:
        return False


def wait_for(pred, limit: float = LIMIT_S, what: str = "condition", every: float = 0.05):
    end = time.monotonic() + limit
    while True:
        v = pred()
        if v:
            return v
        if time.monotonic() > end:
            raise AssertionError(f"timed out after {limit:.0f} s waiting for {what}")
        time.sleep(every)  # polling a condition (a file, /proc), never standing in for one


# ---------------------------------------------------------------------------- a mission
class Mission:
    """`hotspot run` as a user starts it, with its output in files (no pipe can fill up)."""

    def __init__(self, tmp: Path, name: str, *extra: str, fleet=FLEET, env=None, out: Path | None = None):
        self.name = f"{name}-{os.getpid()}"
        self.out = out or tmp / name
        self.err_path, self.json_path = tmp / f"{name}.stderr", tmp / f"{name}.stdout"
        cmd = hotspot_cmd("run", *fleet, "--mission", self.name, "--out", str(self.out), "--json", *extra)
        self.proc = subprocess.Popen(cmd, stdout=open(self.json_path, "wb"), stderr=open(self.err_path, "wb"),
                                     stdin=subprocess.DEVNULL, env=env)
        self.pgids: set[int] = set()
        self.seen: dict[int, tuple] = {}

    # what is running
    def look(self) -> dict:
        ps = {pid: v for pid, v in mission_procs(self.name).items() if pid != self.proc.pid}
        self.seen.update(ps)
        self.pgids.update(v[0] for v in ps.values() if v[0] != os.getpgrp())  # never our own group
        return ps

    def pid(self, role: str, rid: int | None = None) -> int | None:
        for pid, (_, _, argv) in self.look().items():
            i = argv.index(role) if role in argv else -1
            if i < 0:
                continue
            if role == "record" or argv[i + 1:i + 3] == ["--id", str(rid)]:
                return pid
        return None

    def stderr(self) -> str:
        return self.err_path.read_text(errors="replace")

    def last_t(self, rid: int) -> int:
        try:
            rec = open_recording(self.out / f"robot-{rid}.mcap")
            return max((json.loads(m.data)["t"] for m in rec.messages(f"/robot/{rid}/step")), default=0)
        except (RecordingError, OSError):
            return -1

    def wait_t(self, rid: int, t: int) -> bool:
        """Until robot rid has taken step t (True), or the runner has exited (False)."""
        def cond():
            self.look()
            return self.last_t(rid) >= t or self.proc.poll() is not None
        wait_for(cond, what=f"robot {rid} at t = {t}")
        return self.last_t(rid) >= t

    def wait_line(self, needle: str) -> bool:
        wait_for(lambda: needle in self.stderr() or self.proc.poll() is not None, what=repr(needle))
        return needle in self.stderr()

    # the end
    def finish(self, code: int, limit: float = LIMIT_S) -> dict | None:
        """Wait for the runner, check the exit code and that nothing of the mission is left;
        returns summary.json (None if there is none)."""
        try:
            self.proc.wait(timeout=limit)
        except subprocess.TimeoutExpired:
            raise AssertionError(f"the runner did not exit within {limit:.0f} s:\n{self.stderr()[-3000:]}")
        assert self.proc.returncode == code, f"exit {self.proc.returncode}, expected {code}:\n{self.stderr()[-3000:]}"
        wait_for(lambda: not mission_procs(self.name) and not any(group_alive(g) for g in self.pgids),
                 limit=60, what="every process of the mission to be gone")
        f = self.out / "summary.json"
        return json.loads(f.read_text()) if f.exists() else None

    def kill(self) -> None:
        """In finally: nothing of the mission survives a failed test."""
        for g in self.pgids:
            try:
                os.killpg(g, signal.SIGKILL)
            except ProcessLookupError:
                pass
        for pid in list(mission_procs(self.name)):
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


# ---------------------------------------------------------------------------- what the files say
def assert_files_recoverable(out: Path, tmp: Path) -> dict[str, bool]:
    """Every MCAP file reads (tolerantly); an unfinished one is recovered to a finished copy
    with the same messages. Returns name -> finished?"""
    done = {}
    for f in sorted(out.glob("*.mcap")):
        rec = open_recording(f)
        n = sum(c for _, c in rec.channels.values())
        done[f.name] = rec.report.complete
        if not rec.report.complete:
            copy = tmp / f"recovered-{out.name}-{f.name}"
            r = recover(f, copy)
            back = open_recording(copy)
            assert back.report.complete and r.messages == n == sum(c for _, c in back.channels.values()), f
    return done


def held(out: Path, rid: int) -> set | None:
    """The samples robot rid held at its end: its own log's final record (None if it has none)."""
    rec = open_recording(out / f"robot-{rid}.mcap")
    finals = [json.loads(m.data) for m in rec.messages(f"/robot/{rid}/final")]
    return None if not finals else {(r[0], r[1]) for r in finals[-1]["samples"]}


def assert_survivors_in_summary(s: dict, out: Path) -> None:
    """No sample a survivor holds is missing from the dataset the summary's science used."""
    survivors = [r["id"] for r in s["robots"] if r["alive"]]
    if not survivors or s.get("dataset") is None:
        return
    union = set()
    for rid in survivors:
        h = held(out, rid)
        assert h is not None, f"survivor {rid} has no final record"
        union |= h
    d = s["dataset"]
    assert d["size"] == len(union)
    assert {int(k): v for k, v in d["by_origin"].items()} == {o: sum(1 for k in union if k[0] == o) for o in range(N)}


def assert_lock_free(out: Path) -> None:
    lock = out / "hotspot.lock"
    if lock.exists():  # left by a SIGKILLed runner: not held by anyone
        with open(lock) as f:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)


# ---------------------------------------------------------------------------- the chaos test
#: what the chaos test does to whom
KINDS = [("runner", "SIGINT"), ("runner", "SIGTERM"), ("runner", "SIGKILL"),
         ("robot", "SIGKILL"), ("robot", "SIGSTOP"), ("recorder", "SIGKILL"), ("recorder", "SIGSTOP")]
#: the seeds the suite runs (together they draw every kind: test_chaos_seeds_cover_every_kind)
SEEDS = [2, 4, 5, 6, 7, 9, 23]
CLOCK = 0  # the robot whose log is the mission clock: never a victim


def draw(seed: int) -> list[tuple[str, str, int | None, int]]:
    """One or two actions (target, signal, robot id or None, mission time), in time order; a
    runner action, if any, comes last (after it there is no mission to act on)."""
    rng = random.Random(seed)
    acts = []
    for _ in range(rng.choice([1, 2])):
        target, sig = rng.choice(KINDS)
        rid = rng.choice([1, 2]) if target == "robot" else None
        acts.append((target, sig, rid, rng.randint(3, BUDGET - 40)))
    acts.sort(key=lambda a: (a[0] == "runner", a[3]))
    runner = [a for a in acts if a[0] == "runner"]
    others = [a for a in acts if a[0] != "runner"]
    if len(runner) > 1:
        runner = runner[:1]
    victims = set()
    kept = []
    for a in sorted(others, key=lambda a: a[3]):  # one action per victim
        if (a[0], a[2]) not in victims:
            victims.add((a[0], a[2]))
            kept.append(a)
    if runner and kept:
        runner = [(*runner[0][:3], max(runner[0][3], kept[-1][3]))]
    return kept + runner


def test_chaos_seeds_cover_every_kind():
    drawn = {(a[0], a[1]) for s in SEEDS for a in draw(s)}
    assert drawn == set(KINDS), sorted(set(KINDS) - drawn)


@pytest.mark.parametrize("seed", SEEDS)
def test_chaos(tmp_path, seed):
    actions = draw(seed)
    m = Mission(tmp_path, f"chaos{seed}")
    fired = []
    try:
        for target, sig, rid, t in actions:
            if not m.wait_t(CLOCK, t):
                break  # the mission ended first: nothing left to act on
            if target == "runner" and m.last_t(CLOCK) >= BUDGET - 10:
                break  # too late to be sure the signal finds the mission still running
            pid = m.proc.pid if target == "runner" else m.pid("record" if target == "recorder" else "robot", rid)
            assert pid is not None, (target, rid)
            os.kill(pid, getattr(signal, sig))
            fired.append((target, sig, rid, t, m.last_t(CLOCK)))  # the clock when it was sent, and after
            if target == "robot":  # the runner has seen it before anything else happens
                assert m.wait_line(f"lost robot {rid} "), m.stderr()[-2000:]
            elif target == "recorder":
                assert m.wait_line("lost the recorder"), m.stderr()[-2000:]
        runner = [a for a in fired if a[0] == "runner"]
        code = {"SIGINT": 130, "SIGTERM": 143, "SIGKILL": -9}[runner[0][1]] if runner else (1 if fired else 0)
        s = m.finish(code)
        lost_robots = {a[2] for a in fired if a[0] == "robot"}
        recorder_lost = any(a[0] == "recorder" for a in fired)
        if runner and runner[0][1] == "SIGKILL":
            assert s is None
            # the children stopped on their own when the runner went, and finished their logs
            for rid in set(range(N)) - lost_robots:
                assert open_recording(m.out / f"robot-{rid}.mcap").report.complete, rid
            assert_lock_free(m.out)
        else:
            assert s is not None
            assert s["exit_code"] == code
            assert s["complete"] is (not runner)
            if runner:
                assert s["stopped_by"]["signal"] == runner[0][1] and not s["stopped_by"]["cut_short"]
            assert s["degraded"] is bool(lost_robots or recorder_lost)
            assert {x["id"] for x in s["lost"] if x["id"] is not None} == lost_robots
            assert any(x["who"] == "the recorder" for x in s["lost"]) is recorder_lost
            rec = s["comms"]["recorder"]  # what mission.mcap holds, also when the recorder was lost
            assert rec.get("lost", False) is recorder_lost and isinstance(rec["recorded"], int)
            assert rec["recorded"] > 0 or recorder_lost  # (a recorder stopped early may have flushed nothing yet)
            for r in s["robots"]:
                assert isinstance(r["last_t"], int) and 0 <= r["last_t"] <= BUDGET
                if r["id"] in lost_robots:
                    sig = next(a[1] for a in fired if a[2] == r["id"])
                    t0, t1 = next(a[3:] for a in fired if a[2] == r["id"])
                    assert not r["alive"] and r["lost_reason"] == ("died" if sig == "SIGKILL" else "hung")
                    assert r["lost_at"] == r["last_t"] and t0 - EPOCH <= r["lost_at"] <= t1 + EPOCH, (r, t0, t1)
                else:
                    assert r["alive"] and "lost_reason" not in r
                    if not runner:
                        assert r["last_t"] == BUDGET
                    else:  # it finished the step in hand, near the signal's time
                        assert runner[0][3] - EPOCH <= r["last_t"] <= BUDGET
            assert_survivors_in_summary(s, m.out)
            assert not (m.out / "hotspot.lock").exists()
        assert_files_recoverable(m.out, tmp_path)
    finally:
        m.kill()


# ---------------------------------------------------------------------------- signals to the runner
def test_a_second_signal_cuts_the_orderly_stop_short(tmp_path):
    """Issue: a second Ctrl-C orphaned the recorder for good. Now it kills every child at once,
    and still leaves every file recoverable, a summary saying so, and nothing running."""
    m = Mission(tmp_path, "twice")
    try:
        assert m.wait_t(CLOCK, 10)
        m.proc.send_signal(signal.SIGINT)
        assert m.wait_line("stopping the mission")
        m.proc.send_signal(signal.SIGINT)
        s = m.finish(130)
        assert s["complete"] is False and s["stopped_by"]["signal"] == "SIGINT" and s["stopped_by"]["cut_short"]
        assert s["metrics"] is None  # the second signal stops the runner's own work too
        assert all(isinstance(r["last_t"], int) for r in s["robots"])
        assert_files_recoverable(m.out, tmp_path)
        assert not (m.out / "hotspot.lock").exists()
    finally:
        m.kill()


def test_in_process_missions_stop_in_order_too(tmp_path):
    m = Mission(tmp_path, "inproc-int", "--in-process", "--progress",
                fleet=["--robots", "2", "--budget", "400", "--epoch-steps", "10", "--iterations", "10"])
    try:
        assert m.wait_line("mission time 80/400")
        m.proc.send_signal(signal.SIGINT)
        s = m.finish(130)
        assert s["complete"] is False and s["stopped_by"]["signal"] == "SIGINT"
        assert all(80 <= r["last_t"] < 400 for r in s["robots"])
        assert s["metrics"] is not None and s["dataset"]["size"] == sum(r["last_t"] for r in s["robots"])
    finally:
        m.kill()


# ---------------------------------------------------------------------------- unplanned losses
def test_unplanned_deaths_exit_1_with_the_survivors_science(tmp_path):
    """Issue: SIGKILL three of four robots and the mission still exited 0 without a warning."""
    fleet = ["--robots", "4", *FLEET[2:]]
    m = Mission(tmp_path, "three", fleet=fleet)
    try:
        assert m.wait_t(CLOCK, 10)
        for rid in (1, 2, 3):
            os.kill(m.pid("robot", rid), signal.SIGKILL)
        for rid in (1, 2, 3):
            assert m.wait_line(f"lost robot {rid} ")
        s = m.finish(1)
        assert s["degraded"] and s["complete"]
        assert [(x["id"], x["reason"], x["detail"]) for x in s["lost"]] == [(r, "died", "killed by SIGKILL")
                                                                            for r in (1, 2, 3)]
        assert [r["alive"] for r in s["robots"]] == [True, False, False, False]
        assert s["metrics"] is not None and s["dataset"]["size"] == len(held(m.out, 0))
        last = [l for l in m.stderr().splitlines() if l.strip()][-1]
        assert last.startswith("hotspot: mission degraded; lost robot 1") and "robot 3" in last
    finally:
        m.kill()


def test_the_supervisors_verdicts_are_the_same_with_processes(tmp_path):
    """The faults file's supervision events (tests/test_supervisor.py SCHEDULES: a robot that
    hangs (its thread blocks, its liveliness stays up), is killed, freezes (SIGSTOP: its
    liveliness lapses while its process remains); an interrupt) give, with real processes, the
    verdicts the supervisor gives in process: the same exit code, the same robot lost for the
    same reason at the same mission time. The missions run side by side."""
    from comms.faults import faults_from_dict, to_toml
    from tests.test_supervisor import FLEET as F, SCHEDULES, verdicts

    fleet = ["--robots", str(F["robots"]), "--budget", str(F["budget"]), "--epoch-steps", str(F["epoch_steps"]),
             "--iterations", str(F["iterations"]), "--grid", str(F["grid_n"]), "--seed", str(F["seed"]),
             "--barrier-timeout", "2"]
    missions = []
    try:
        for k, (entries, want) in enumerate(SCHEDULES):
            ff = tmp_path / f"s{k}.toml"
            ff.write_text(to_toml(faults_from_dict({"supervision": entries})))
            missions.append((Mission(tmp_path, f"sup{k}", "--faults", str(ff), fleet=fleet), want))
        for m, want in missions:
            s = m.finish(want["exit"])
            assert verdicts(s) == want, (m.name, s["lost"])
            if want["lost"]:
                (x,) = s["lost"]
                if x["reason"] == "hung" and entries_event(m) == "hang":
                    assert x["detail"].startswith("no step or surfacing for")
            survivors = [r for r in s["robots"] if r["alive"]]
            if want["stopped"]:  # stopped in order: each reports what it holds (they may differ mid-surfacing)
                assert not s["complete"] and s["stopped_by"]["t"] >= 10
            else:
                assert survivors and len({r["dataset_digest"] for r in survivors}) == 1
            assert_files_recoverable(m.out, tmp_path)
    finally:
        for m, _ in missions:
            m.kill()


def entries_event(m: "Mission") -> str:
    from comms.faults import load_faults_toml

    return load_faults_toml(m.out / "faults.toml").supervision[0].event


def test_a_robot_stopped_by_someone_else_is_lost_as_stopped(tmp_path):
    """A SIGTERM to one robot (not from the runner): it stops in order and reports, but it did
    not run its budget: lost ("stopped"), not a survivor; the other finishes."""
    m = Mission(tmp_path, "term1", fleet=["--robots", "2", *FLEET[2:]])
    try:
        assert m.wait_t(CLOCK, 10)
        os.kill(m.pid("robot", 1), signal.SIGTERM)
        s = m.finish(1)
        (x,) = s["lost"]
        assert (x["id"], x["reason"]) == (1, "stopped") and x["detail"].startswith("exit 143 (SIGTERM)")
        assert s["robots"][1]["lost_at"] == s["robots"][1]["last_t"] < BUDGET and not s["robots"][1]["alive"]
        assert s["robots"][0]["alive"] and s["robots"][0]["last_t"] == BUDGET
        assert all(assert_files_recoverable(m.out, tmp_path).values())  # it finished its log
    finally:
        m.kill()


# ---------------------------------------------------------------------------- failures to start
def test_an_external_robot_that_never_joins_fails_the_start(tmp_path):
    """Issue: the runner was silent for 600 to 635 s, then exited 1."""
    m = Mission(tmp_path, "ext", "--external", "2", "--start-timeout", "6")
    try:
        s = m.finish(1, limit=60)
        assert s is None
        last = [l for l in m.stderr().splitlines() if l.strip()][-1]
        assert last.startswith("hotspot: the fleet was not complete within 6 s (see --start-timeout): ")
        # a slow robot 0 or 1 may be named first, and a recorder still starting after it (load ~40 here)
        assert "robot 2 (--external) never joined" in last
        assert last.endswith("robot 2 (--external) never joined") or last.endswith(
            "the recorder did not come up (still starting: a loaded machine may need a longer --start-timeout)")
        assert not (m.out / "hotspot.lock").exists()
    finally:
        m.kill()


@pytest.mark.parametrize("event,why", [("freeze", "its process is stopped (SIGSTOP)"),
                                       ("hang", "still starting")])
def test_a_local_robot_kept_from_joining_fails_the_start_naming_it(tmp_path, event, why):
    """Only a robot on this host misses its fleet's start (the faults file's freeze or hang at
    t = 0: before it declares its liveliness): one line naming it, exit 1, never an internal error,
    and nothing of the mission left (the frozen one included)."""
    ff = tmp_path / "f.toml"
    ff.write_text(f'[[supervision]]\nevent = "{event}"\nrobot = 1\nt = 0\n')
    m = Mission(tmp_path, f"nj-{event}", "--faults", str(ff), "--start-timeout", "8",
                fleet=["--robots", "2", *FLEET[2:]])
    try:
        assert m.finish(1, limit=90) is None
        err = m.stderr()
        last = [l for l in err.splitlines() if l.strip()][-1]
        assert "internal error" not in err and "Traceback" not in err
        # the runner's start deadline, or (if robot 0's own wait, counted from its later start,
        # ends first under load) robot 0's one line: both name robot 1
        assert (last.startswith("hotspot: the fleet was not complete within 8 s (see --start-timeout): ")
                and f"robot 1 did not come up ({why}" in last
                or last.endswith("(see --start-timeout): robot 1 never joined")), last
    finally:
        m.kill()


def test_a_recorder_that_cannot_start_fails_the_mission_at_once(tmp_path):
    """Issue: a recorder dying at once on a bad --zenoh-config listen port cost a silent 61 s."""
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        zc = tmp_path / "zenoh.json5"
        zc.write_text('{ listen: { endpoints: ["tcp/127.0.0.1:%d"] } }' % busy.getsockname()[1])
        t0 = time.monotonic()
        m = Mission(tmp_path, "badrec", "--zenoh-config", str(zc))
        try:
            m.finish(2, limit=60)
            took = time.monotonic() - t0
            last = [l for l in m.stderr().splitlines() if l.strip()][-1]
            assert last.startswith("hotspot: error: ") and "failed to start: cannot open a Zenoh session" in last
            assert "Address already in use" in last
            assert took < 30, took  # seconds, not the old minute
        finally:
            m.kill()


# ---------------------------------------------------------------------------- collisions
def test_a_live_mission_name_and_a_used_out_are_refused_and_the_children_are_named(tmp_path):
    """Issue: two missions of one name, or into one --out, destroyed each other's files."""
    from comms.session import free_tcp_port

    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    a = Mission(tmp_path, "first", "--listen", endpoint)
    try:
        assert a.wait_t(CLOCK, 3)
        # the children are named: by `ps -e` (the kernel's name) and by their command line
        names = {pid: comm(pid) for pid in a.look()}
        assert sorted(names.values()) == ["hotspot-record"] + [f"hotspot-robot{i}" for i in range(N)], names
        ps = subprocess.run(["ps", "-e", "-o", "pid=,comm="], capture_output=True, text=True).stdout
        assert all(f"{pid} {names[pid]}" in " ".join(ps.split()) for pid in names)
        assert all(any(Path(x).name == "hotspot" for x in a.seen[pid][2]) for pid in names)
        # the same name on the same Zenoh network (joined through a config file)
        zc = tmp_path / "join.json5"
        zc.write_text('{ connect: { endpoints: ["%s"] } }' % endpoint)
        b = subprocess.run(hotspot_cmd("run", *FLEET, "--mission", a.name, "--zenoh-config", str(zc),
                                       "--out", str(tmp_path / "second")), capture_output=True, timeout=120)
        err = b.stderr.decode().strip().splitlines()
        assert b.returncode == 2 and err[-1].startswith(f"hotspot: error: mission {a.name} is already live"), err
        assert "Traceback" not in b.stderr.decode()
        # another mission into the same directory
        c = subprocess.run(hotspot_cmd("run", *FLEET, "--out", str(a.out)), capture_output=True, timeout=120)
        err = c.stderr.decode().strip().splitlines()
        assert c.returncode == 2 and len(err) == 1, err
        assert f"is in use by mission {a.name} (pid {a.proc.pid}" in err[0]
        s = a.finish(0)
        assert s["complete"] and not s["degraded"]
        assert all(assert_files_recoverable(a.out, tmp_path).values())  # every file finished, none touched
        for rid in range(N):
            assert a.last_t(rid) == BUDGET
    finally:
        a.kill()


def run_cli(*args, timeout=120):
    return subprocess.run(hotspot_cmd(*args), capture_output=True, timeout=timeout)


SMALL = ["--budget", "20", "--epoch-steps", "5", "--iterations", "5", "--in-process"]


def test_a_used_out_is_refused_and_force_replaces_only_the_missions_files(tmp_path):
    """Issue: a new mission into a used --out left robot-2/3.mcap of the old one, and `replay
    report` then reported 4 robots with two digests for a 2-robot mission."""
    out = tmp_path / "out"
    assert run_cli("run", "--robots", "4", *SMALL, "--out", str(out)).returncode == 0
    (out / "notes.txt").write_text("mine\n")
    p = run_cli("run", "--robots", "2", *SMALL, "--out", str(out))
    err = p.stderr.decode().strip().splitlines()
    assert p.returncode == 2 and len(err) == 1 and "is not empty" in err[0] and "--force" in err[0], err
    assert (out / "robot-3.mcap").exists()  # refused: nothing touched
    p = run_cli("run", "--robots", "2", *SMALL, "--out", str(out), "--force")
    assert p.returncode == 0, p.stderr.decode()[-2000:]
    assert "--force: removed" in p.stderr.decode()
    assert sorted(f.name for f in out.glob("robot-*.mcap")) == ["robot-0.mcap", "robot-1.mcap"]
    assert (out / "notes.txt").read_text() == "mine\n"  # not a file of a mission: kept
    r = run_cli("replay", "report", str(out), "--json", "--out", str(tmp_path / "report"))
    assert r.returncode == 0, r.stderr.decode()[-2000:]
    rep = json.loads(r.stdout)
    assert [x["id"] for x in rep["robots"]] == [0, 1] and len({x["dataset_digest"] for x in rep["robots"]}) == 1


def test_a_stale_lock_is_taken_over_and_a_held_one_refuses(tmp_path):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = tmp_path / "stale"
    stale.mkdir()
    (stale / "hotspot.lock").write_text(json.dumps({"pid": dead.pid, "mission": "gone"}) + "\n")
    p = run_cli("run", "--robots", "1", *SMALL, "--out", str(stale))
    assert p.returncode == 0, p.stderr.decode()[-2000:]
    assert f"took over the lock of mission gone (pid {dead.pid}, no longer running)" in p.stderr.decode()
    assert not (stale / "hotspot.lock").exists()
    held_dir = tmp_path / "held"
    held_dir.mkdir()
    holder = subprocess.Popen(
        [sys.executable, "-c", "import fcntl, json, os, sys; f = open(sys.argv[1], 'w'); "
                               "fcntl.flock(f, fcntl.LOCK_EX); json.dump({'pid': os.getpid(), 'mission': 'other'}, f); "
                               "f.flush(); print('ready', flush=True); sys.stdin.read()", str(held_dir / "hotspot.lock")],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE)
    try:
        assert holder.stdout.readline() == b"ready\n"
        p = run_cli("run", "--robots", "1", *SMALL, "--out", str(held_dir))
        err = p.stderr.decode().strip().splitlines()
        assert p.returncode == 2 and len(err) == 1 and f"in use by mission other (pid {holder.pid}" in err[0], err
    finally:
        holder.kill()
        holder.wait()


def test_recover_refuses_another_name_of_its_input(tmp_path):
    """Issue: `replay recover a.mcap --out b.mcap` with b a hard link of a destroyed a."""
    from logs.writer import McapLog

    a = tmp_path / "a.mcap"
    with McapLog(a) as log:
        log.channel("/x", "hotspot.Event", {"type": "object"})
        for i in range(5):
            log.write("/x", {"t": i}, i + 1)
    before = a.read_bytes()
    os.link(a, tmp_path / "hard.mcap")
    os.symlink(a, tmp_path / "soft.mcap")
    for other in ("hard.mcap", "soft.mcap"):
        p = run_cli("replay", "recover", str(a), "--out", str(tmp_path / other))
        err = p.stderr.decode().strip().splitlines()
        assert p.returncode == 2 and len(err) == 1 and "destination other than its source" in err[0], err
    assert a.read_bytes() == before


# ---------------------------------------------------------------------------- bad input
@pytest.mark.parametrize("args, needle", [
    (["run", "--budget", "0"], "budget"),
    (["run", "--budget", "30", "--crash", "1@500"], "crash.'1' at t = 500 is beyond the budget's 30 steps"),
    (["run", "--budget", "30", "--crash", "1@10", "--restart", "1@500"], "restart.'1' at t = 500"),
    (["run", "--robots", "4", "--external", "9"], "--external 9 is not a robot of this 4-robot mission"),
    (["run", "--budget", "100000", "--kernel", "matern52"], "needs about"),  # a Matern GP stays exact: 8 n^2 bytes
    (["run", "--out", "{file}"], "exists and is not a directory"),
    (["run", "--out", "{file}/sub"], "is not a directory"),
    (["replay", "recover", "{file}", "--out", "{tmp}/no/such/dir/b.mcap"], "does not exist"),
    (["record", "--connect", "tcp/127.0.0.1:1", "--mission", "m", "--out", "{tmp}/no/such/m.mcap"], "does not exist"),
    (["replay", "report", "{tmp}", "--out", "{file}"], "exists and is not a directory"),
    (["field", "show", "synthetic", "--out", "{tmp}/no/such/f.png"], "does not exist"),
    (["experiment", "table1", "--trials", "0"], "--trials must be >= 1"),
    (["experiment", "table1", "--budget", "0"], "--budget must be >= 1"),
])
def test_bad_input_exits_2_with_one_line(tmp_path, args, needle):
    f = tmp_path / "a-file"
    f.write_text("x")
    args = [a.format(file=f, tmp=tmp_path) for a in args]
    p = run_cli(*args)
    err = p.stderr.decode()
    assert p.returncode == 2, err
    lines = [l for l in err.strip().splitlines() if l.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    assert needle in lines[0], lines[0]
    if "needs about" in needle:  # the estimate is in the message
        assert "TiB of memory" in lines[0] and "available" in lines[0]
