"""No measurement lost, and equal worlds (issues 4 and 10), end to end: real robot processes over
Zenoh, real faults, and the same missions in process over the in-memory network.

Each process mission runs `hotspot run` (robots as OS processes, the recorder, MCAP logs); its
in-process twin runs `hotspot run --in-process` with the same seed, faults and mission name. The
twins must agree on the science (hotspot, metrics, detect times, dataset digests), every per-link
counter, the rejections, the barrier timeouts and the message and byte counts (no key, so no
process-only kinds: docs/DESIGN.md). And everywhere: after the fault-free final surfacing every
surviving robot holds the same dataset, equal, value for value, to the union of what the
survivors measured and what the dead had shared, both computed from the robots' own logs
(`/robot/<id>/sample`, `/robot/<id>/tx/data`), not from the summary. Missions are small
(4 robots, 25 steps, 5 surfacings); each is shared by the asserts that need it.
"""

import json
import os
import signal
import subprocess
import threading
from pathlib import Path

import pytest

from agents.mission.outdir import log_file, log_paths
from comms.codec import peek
from logs.info import LINK_FIELDS, info
from logs.reader import open_recording, read_messages
from tests.conftest import hotspot_cmd, proc_argv

N, BUDGET, EPOCH = 4, 25, 5
FLEET = ["--robots", str(N), "--budget", str(BUDGET), "--epoch-steps", str(EPOCH), "--iterations", "10"]
SURFACINGS = BUDGET // EPOCH  # epochs 1..5, the 5th is the final one

FAULTS = {
    "dropout": "dropout = 0.5\n",
    "burst": "[burst]\np_gb = 0.4\np_bg = 0.3\nloss_good = 0.0\nloss_bad = 1.0\n",
    "blackout": '[blackout]\n"1" = [1, 2]\n"3" = 0.5\n',
    "partition": "[[partitions]]\ngroups = [[0, 1], [2, 3]]\nepochs = [1, 3]\n",
    "delay": "[delay]\nk = 2\np = 0.6\n",
    "range": "range = 2.5\n",
    # everything at once, a crash and a restart included
    "combined": ("dropout = 0.2\n[burst]\np_gb = 0.2\np_bg = 0.4\nloss_bad = 0.8\n[blackout]\n\"3\" = [2]\n"
                 "[[partitions]]\ngroups = [[0, 1], [2, 3]]\nepochs = [3, 3]\n[delay]\nk = 1\np = 0.3\n"
                 "[crash]\n\"1\" = 8\n[restart]\n\"1\" = 13\n"),
}


def run_mission(tmp: Path, name: str, *args, faults: str | None = None, seed: int = 3, in_process: bool = False):
    """`hotspot run` of the small fleet; the mission is named after the case, so twins match."""
    out = tmp / (f"{name}-inproc" if in_process else name)
    extra = ["--mission", f"m-{name}"] + (["--in-process"] if in_process else [])
    if faults is not None:
        f = tmp / f"{name}.toml"
        f.write_text(faults)
        extra += ["--faults", str(f)]
    p = subprocess.run(hotspot_cmd("run", *FLEET, "--seed", str(seed), *extra, *args, "--out", str(out), "--json"),
                       capture_output=True, timeout=300)
    assert p.returncode == 0, p.stderr.decode()[-3000:]
    return json.loads(p.stdout), out


def science(s: dict) -> dict:
    return {"hotspot": s["hotspot"], "metrics": s["metrics"], "detect_times": s["detect_times"],
            "robots": [(r["id"], r["alive"], r["dataset_digest"], r["samples_in_dataset"]) for r in s["robots"]]}


def comms(s: dict) -> dict:
    c = s["comms"]
    return {k: c[k] for k in ("links", "rejected", "barrier_timeouts", "messages_sent", "messages_received",
                              "bytes_sent", "bytes_received", "event_messages", "event_bytes")}


def assert_equal_worlds(proc: dict, inproc: dict) -> None:
    assert science(proc) == science(inproc)
    assert comms(proc) == comms(inproc)


# ------------------------------------------------------------------ what the logs say
_files = log_paths  # every log of robot rid: earlier incarnations first (agents/mission/outdir.py)


def logged(out: Path, rid: int) -> dict:
    """Robot rid's own samples, from its own logs: {(origin, seq): (t, lon, lat, value)}."""
    got = {}
    for f in _files(out, rid):
        if f.exists():
            for m in read_messages(f, f"/robot/{rid}/sample"):
                o = json.loads(m.data)
                got[(o["origin"], o["seq"])] = (o["t"], o["lon"], o["lat"], o["value"])
    return got


def shared(out: Path, rid: int) -> set:
    """Identities robot rid put on the wire in its data messages (its own log's tx records)."""
    ids = set()
    for f in _files(out, rid):
        if f.exists():
            for m in read_messages(f, f"/robot/{rid}/tx/data"):
                ids.update((r[0], r[1]) for r in peek(m.data)["body"]["samples"])
    return ids


def final_dataset(out: Path, rid: int) -> dict:
    (m,) = list(read_messages(log_file(out, rid), f"/robot/{rid}/final"))
    return {(r[0], r[1]): tuple(r[2:]) for r in json.loads(m.data)["samples"]}


def assert_no_loss(s: dict, out: Path, dead=()) -> dict:
    """Survivors agree, and hold exactly the survivors' samples plus what the dead had shared."""
    alive = [r["id"] for r in s["robots"] if r["alive"]]
    assert sorted(alive) == sorted(set(range(N)) - set(dead))
    assert len({r["dataset_digest"] for r in s["robots"] if r["alive"]}) == 1
    expected = {}
    for rid in range(N):
        mine = logged(out, rid)
        if rid in dead:
            mine = {k: v for k, v in mine.items() if k in shared(out, rid)}
        expected.update(mine)
    for rid in alive:
        assert final_dataset(out, rid) == expected, f"robot {rid}"
    assert s["dataset"]["agree"] and s["dataset"]["size"] == len(expected)
    return expected


def total(s: dict, what: str) -> int:
    return sum(v[what] for v in s["comms"]["links"].values())


# ------------------------------------------------------------------ injected faults
@pytest.fixture(scope="module")
def tmp(tmp_path_factory):
    return tmp_path_factory.mktemp("faults")


@pytest.fixture(scope="module")
def missions(tmp):
    """One mission per fault model, run on demand and kept for the module."""
    cache = {}

    def get(kind, in_process=False):
        if (kind, in_process) not in cache:
            cache[(kind, in_process)] = run_mission(tmp, kind, faults=FAULTS[kind], in_process=in_process)
        return cache[(kind, in_process)]
    return get


@pytest.mark.parametrize("kind", list(FAULTS))
def test_in_process_equals_processes_under_each_fault_model(missions, kind):
    """The same protocol and faults over the in-memory network give the same mission."""
    (s, out), (si, outi) = missions(kind), missions(kind, in_process=True)
    assert_equal_worlds(s, si)
    assert assert_no_loss(s, out) == assert_no_loss(si, outi)  # nobody is lost for good, even in 'combined'
    if kind == "combined":
        assert s["robots"][1]["restarted_at"] == 13 and si["robots"][1]["restarted_at"] == 13


@pytest.mark.parametrize("kind", [k for k in FAULTS if k != "combined"])
def test_no_sample_lost_under_each_fault_model(missions, kind):
    s, out = missions(kind)
    expected = assert_no_loss(s, out)
    assert len(expected) == N * BUDGET  # nobody died: every sample of every robot
    assert s["comms"]["barrier_timeouts"] == 0  # injected faults never make anyone wait
    links = s["comms"]["links"]
    assert len(links) == N * (N - 1) and all(v["sent"] == SURFACINGS for v in links.values())
    if kind in ("dropout", "burst"):
        assert total(s, "dropped") > 0 and total(s, "repaired") > 0
    if kind == "range":  # whether a relay is in range of both ends depends on the paths: out-of-range
        # samples may all come at the final surfacing (fault-free), so repairs are not required here
        assert total(s, "dropped") > 0
    if kind == "delay":
        assert total(s, "late") > 0 and total(s, "dropped") == 0
    if kind == "blackout":  # robot 1 misses surfacings 1 and 2 entirely
        for j in (0, 2, 3):
            assert links[f"1->{j}"]["dropped"] >= 2 and links[f"{j}->1"]["dropped"] >= 2
    if kind == "partition":  # 2+2 for surfacings 1..3, whole again for 4 and 5
        for i in range(N):
            for j in range(N):
                if i != j:
                    cut = (i < 2) != (j < 2)
                    assert links[f"{i}->{j}"]["dropped"] == (3 if cut else 0), (i, j)


def test_every_fault_decision_crossed_the_network_and_was_recorded(missions):
    """The recorder's file alone (the robots' event envelopes) gives the same link table."""
    s, out = missions("dropout")
    assert s["comms"]["event_messages"] > 0
    # the recording's table has the exchange counts (bytes are counted by the receivers only)
    counted = {k: {f: v[f] for f in LINK_FIELDS} for k, v in s["comms"]["links"].items()}
    assert info(out / "mission.mcap")["links"] == counted


def test_same_seed_same_faults_same_science(missions, tmp):
    s1, _ = missions("dropout")
    s2, _ = run_mission(tmp, "dropout-again", faults=FAULTS["dropout"])
    assert s1["mission"] != s2["mission"]
    assert s1["hotspot"] == s2["hotspot"] and s1["metrics"] == s2["metrics"]
    # the exchange counts (a link's bytes depend on the mission name's length in every envelope)
    assert {k: {f: v[f] for f in LINK_FIELDS} for k, v in s1["comms"]["links"].items()} == \
        {k: {f: v[f] for f in LINK_FIELDS} for k, v in s2["comms"]["links"].items()}
    assert [r["dataset_digest"] for r in s1["robots"]] == [r["dataset_digest"] for r in s2["robots"]]


# ------------------------------------------------------------------ crash and restart
CRASH_T = 12  # mid-epoch: the samples of t = 11, 12 were never shared


@pytest.fixture(scope="module")
def crashed(tmp):
    return run_mission(tmp, "crash", "--crash", f"2@{CRASH_T}")


@pytest.fixture(scope="module")
def crashed_in_process(tmp):
    return run_mission(tmp, "crash", "--crash", f"2@{CRASH_T}", in_process=True)


def test_a_killed_robot_loses_nothing_it_measured(crashed, crashed_in_process):
    """SIGKILL mid-epoch, then every sample it took is recovered from its own log."""
    s, out = crashed
    rec = open_recording(out / "robot-2.mcap")
    assert not rec.report.complete and rec.report.lost_bytes == 0  # unfinished, nothing cut off
    mine = logged(out, 2)
    assert sorted(mine) == [(2, q) for q in range(CRASH_T)]
    assert [mine[(2, q)][0] for q in range(CRASH_T)] == list(range(1, CRASH_T + 1))
    # the same samples, value for value, and the same mission as in process (same seed): the
    # in-process crash leaves its log unfinished too
    si, outi = crashed_in_process
    assert mine == logged(outi, 2)
    assert not open_recording(outi / "robot-2.mcap").report.complete
    assert_equal_worlds(s, si)
    events = [json.loads(m.data) for m in read_messages(out / "robot-2.mcap", "/robot/2/event")]
    assert [e["detail"]["t"] for e in events if e["kind"] == "crash"] == [CRASH_T]


def test_the_dead_robots_shared_samples_reach_every_survivor(crashed):
    s, out = crashed
    expected = assert_no_loss(s, out, dead=(2,))
    last_surfacing = CRASH_T - CRASH_T % EPOCH
    assert {k for k in expected if k[0] == 2} == {(2, q) for q in range(last_surfacing)}
    r2 = s["robots"][2]
    assert not r2["alive"] and r2["crashed_at"] == CRASH_T
    assert r2["samples_logged"] == CRASH_T and r2["samples_in_dataset"] == last_surfacing
    assert s["comms"]["barrier_timeouts"] == 0  # a scheduled crash is not waited for


RESTART_T = 17


@pytest.fixture(scope="module")
def restarted(tmp):
    return run_mission(tmp, "restart", "--crash", f"2@{CRASH_T}", "--restart", f"2@{RESTART_T}")


def test_a_restarted_robot_recovers_its_samples_and_rejoins(restarted, tmp):
    s, out = restarted
    expected = assert_no_loss(s, out)
    si, outi = run_mission(tmp, "restart", "--crash", f"2@{CRASH_T}", "--restart", f"2@{RESTART_T}",
                           in_process=True)
    assert_equal_worlds(s, si)
    assert assert_no_loss(si, outi) == expected
    r2 = s["robots"][2]
    assert r2["alive"] and r2["inc"] == 1 and r2["restarted_at"] == RESTART_T
    assert r2["previous_pids"] and r2["pid"] not in r2["previous_pids"]
    assert (out / "robot-2.inc0.mcap").exists()  # the first incarnation's log, as it was
    # all of its samples reach everyone: the unshared ones of t = 11, 12 too
    lost_budget = RESTART_T - CRASH_T
    assert r2["samples_taken"] == r2["samples_in_dataset"] == BUDGET - lost_budget
    own = sorted((k, v) for k, v in expected.items() if k[0] == 2)
    assert [k[1] for k, _ in own] == list(range(BUDGET - lost_budget))  # sequence numbers continue
    times = [v[0] for _, v in own]
    assert times == list(range(1, CRASH_T + 1)) + list(range(RESTART_T + 1, BUDGET + 1))
    # it resumes from its last position: one step (length 1) from where it died
    (x0, y0), (x1, y1) = own[CRASH_T - 1][1][1:3], own[CRASH_T][1][1:3]
    assert ((x1 - x0) ** 2 + (y1 - y0) ** 2) ** 0.5 <= 1.0 + 1e-9
    events = [json.loads(m.data) for m in read_messages(out / "robot-2.mcap", "/robot/2/event")]
    (ev,) = [e for e in events if e["kind"] == "restart"]
    assert ev["detail"]["samples"] == CRASH_T and ev["detail"]["inc"] == 1
    assert s["comms"]["barrier_timeouts"] == 0  # the fleet waited for it at its first surfacing


# ------------------------------------------------------------------ a real fault: SIGSTOP
def robot_pid(mission: str, rid: int) -> int | None:
    want = ["robot", "--id", str(rid), "--mission", mission]
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            args = proc_argv(d.name)
        except OSError:
            continue
        if any(args[i:i + len(want)] == want for i in range(len(args))):
            return int(d.name)
    return None


def test_a_stopped_robot_is_left_behind_then_catches_up(tmp):
    import zenoh

    from comms.session import free_tcp_port, open_session

    mission = f"stop-{os.getpid()}"
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    out = tmp / "stop"
    run = subprocess.Popen(hotspot_cmd("run", "--robots", "3", "--budget", "30", "--epoch-steps", "5",
                                       "--iterations", "10", "--seed", "5", "--barrier-timeout", "2",
                                       "--mission", mission, "--listen", endpoint, "--out", str(out), "--json"),
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    surfaced, timed_out = threading.Event(), threading.Event()

    def on_data(sample: zenoh.Sample):
        if peek(sample.payload.to_bytes())["body"]["epoch"] >= 1:
            surfaced.set()

    def on_event(sample: zenoh.Sample):
        env = json.loads(sample.payload.to_bytes())
        b = env["body"]
        if env["sender"] != 2 and b["kind"] == "barrier_timeout" and 2 in b["detail"]["missing"]:
            timed_out.set()

    pid = None
    try:
        with open_session(["tcp/127.0.0.1:0"], [endpoint]) as z:
            subs = [z.declare_subscriber(f"hotspot/{mission}/data/2", on_data),
                    z.declare_subscriber(f"hotspot/{mission}/event/*", on_event)]
            assert surfaced.wait(120), "robot 2 never surfaced"
            pid = robot_pid(mission, 2)
            assert pid is not None
            os.kill(pid, signal.SIGSTOP)
            try:
                assert timed_out.wait(60), "no peer's barrier timed out on the stopped robot"
            finally:
                os.kill(pid, signal.SIGCONT)
            for sub in subs:
                sub.undeclare()
        stdout, stderr = run.communicate(timeout=300)
    finally:
        if run.poll() is None:
            run.kill()
            run.communicate()
    assert run.returncode == 0, stderr.decode()[-3000:]
    s = json.loads(stdout)
    assert s["comms"]["barrier_timeouts"] >= 1
    alive = [r["id"] for r in s["robots"] if r["alive"]]
    assert alive == [0, 1, 2] and s["robots"][2]["pid"] == pid
    assert len({r["dataset_digest"] for r in s["robots"]}) == 1
    expected = {}
    for rid in range(3):
        expected.update(logged(out, rid))
    assert len(expected) == 3 * 30
    for rid in range(3):
        assert final_dataset(out, rid) == expected
    # the peers left it behind (their own logs say so too) and heard it again later, and at the end
    left = []
    for rid in (0, 1):
        for m in read_messages(log_file(out, rid), f"/robot/{rid}/event"):
            ev = json.loads(m.data)
            if ev["kind"] == "barrier_timeout" and 2 in ev["detail"]["missing"]:
                left.append((rid, ev["epoch"]))
    assert left
    for rid, epoch in left:
        surf = [json.loads(m.data) for m in read_messages(log_file(out, rid), f"/robot/{rid}/surface")]
        later = [x["exchange"]["heard"] for x in surf if x["epoch"] > epoch]
        assert later and all(2 in h for h in later[-1:]) and any(2 in h for h in later)


# ------------------------------------------------------------------ every GP mode, no oracle
@pytest.mark.parametrize("gp", ["adapt", "opt"])
def test_in_process_equals_processes_for_every_gp_mode_and_replay_agrees(tmp, gp):
    """The final fit starts from what the reporting robot used last and the curves use
    what it used at each t (from its logs), so both worlds and replay agree for AdaptGP and
    OptGP too, and no number comes from the TrueGP kernel."""
    s, out = run_mission(tmp, f"gp-{gp}", "--gp", gp, "--dropout", "0.3")
    si, _ = run_mission(tmp, f"gp-{gp}", "--gp", gp, "--dropout", "0.3", in_process=True)
    assert_equal_worlds(s, si)
    assert s["curves"] == si["curves"] and s["final_fit"] == si["final_fit"]
    # the final fit did not start from the TrueGP kernel: the reporting robot's last one is not it
    last = json.loads(next(iter(read_messages(out / "robot-0.mcap", "/robot/0/final"))).data)["hyper"]
    true_h = json.loads(next(iter(read_messages(out / "robot-0.mcap", "/mission/field"))).data)["true_hyper"]
    assert last != true_h
    rep = subprocess.run(hotspot_cmd("replay", "report", str(out), "--out", str(tmp / f"rep-{gp}"), "--json"),
                         capture_output=True, timeout=300)
    assert rep.returncode == 0, rep.stderr.decode()[-2000:]
    r = json.loads(rep.stdout)
    assert r["metrics"] == s["metrics"] and r["curves"] == s["curves"] and r["detect_times"] == s["detect_times"]


def test_agreement_names_what_each_survivor_lacks_and_a_disagreement_exits_1():
    """summary.json `agreement` from the survivors' reports, and the exit rule built on it."""
    from agents.mission.runner import mission_outcome
    from agents.results.summary import agreement

    def rep(rid, have):  # a report holding seqs 0..n-1 of each origin
        rows = [[o, q, 1, -150.0, 20.0, 0.0] for o, n in have.items() for q in range(n)]
        return {"samples": rows, "dataset_digest": "d" + "".join(f"{o}{n}" for o, n in sorted(have.items()))}

    a = agreement({0: rep(0, {0: 3, 1: 3, 2: 2}), 1: rep(1, {0: 3, 1: 3, 2: 2})})
    assert a == {"agree": True, "digests": {"0": "d031322", "1": "d031322"}, "lacking": {"0": 0, "1": 0}}
    assert mission_outcome({"agreement": a, "lost": []}) == (0, "")
    # the halves of a cut that outlasted the mission, unreconciled: each lacks the other's
    a = agreement({0: rep(0, {0: 3, 1: 3}), 1: rep(1, {0: 3, 1: 3}), 2: rep(2, {2: 4, 3: 4}), 3: rep(3, {2: 4, 3: 4})})
    assert not a["agree"] and a["lacking"] == {"0": 8, "1": 8, "2": 6, "3": 6}  # the other half's own samples
    code, line = mission_outcome({"agreement": a, "lost": []})
    assert code == 1 and "robot 0 lacks 8; robot 1 lacks 8; robot 2 lacks 6; robot 3 lacks 6" in line
    assert "(robots 0, 1)" in line and "(robots 2, 3)" in line and "\n" not in line
    # a dead robot's samples (origin 2, not a survivor) that only robot 0 got: nobody lacks a
    # survivor's sample, but the datasets differ all the same
    a = agreement({0: rep(0, {0: 3, 1: 3, 2: 2}), 1: rep(1, {0: 3, 1: 3})})
    assert not a["agree"] and a["lacking"] == {"0": 0, "1": 0}
    assert mission_outcome({"agreement": a, "lost": []})[0] == 1
    # nobody survived: nothing to disagree about; the losses alone make the exit 1
    assert agreement({}) == {"agree": True, "digests": {}, "lacking": {}}
    lost = [{"who": "robot 0", "reason": "hung", "detail": "no step", "at": 1}]
    code, line = mission_outcome({"agreement": agreement({}), "lost": lost, "metrics": None})
    assert code == 1 and "differ" not in line and "no survivor" in line


def test_the_runners_lost_verdict_reaches_a_robots_link_and_is_withdrawn_with_its_token():
    """A `lost/<id>` liveliness token (agents/mission/runner.py `_declare_lost`) is what ends a
    survivor's wait for that robot in the reconciliation (comms/link.py `MissionLink.lost`, fed
    to the protocol as `gone`); real Zenoh sessions on loopback."""
    from comms import keys
    from comms.link import MissionLink
    from comms.session import free_tcp_port, open_session
    from field.box import PAPER_BOX

    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    with open_session([ep], None, None) as run:
        link = MissionLink("m-lost", 0, 3, 0, PAPER_BOX, 100, connect=[ep])
        try:
            tok = run.liveliness().declare_token(keys.key("m-lost", "lost", 2))
            assert link.wait_for(lambda: link.lost == {2}, 30), link.lost
            run.liveliness().declare_token(keys.key("m-lost", "lost", 7))  # not a robot of the mission
            tok.undeclare()
            assert link.wait_for(lambda: link.lost == set(), 30), link.lost
        finally:
            link.close()
