"""End-to-end: real robot processes over Zenoh on loopback, a real recorder, real MCAP files.

The in-process simulator (agents/mission/inprocess.py) runs the same Robot code with ideal surfacings; a
fault-free fleet of processes must reproduce it exactly (same hotspot, metrics and digests).
"""

import json
import subprocess

import pytest

from agents.plan.config import MissionConfig
from agents.mission.inprocess import simulate
from field.spec import load_field
from logs.reader import open_recording
from tests.conftest import hotspot_cmd

FLEET = ["--robots", "3", "--budget", "20", "--epoch-steps", "5", "--iterations", "15"]


def run_cli(tmp_path, *args, name="m"):
    out = tmp_path / name
    p = subprocess.run(hotspot_cmd("run", *args, "--out", str(out), "--json"), capture_output=True, timeout=300)
    assert p.returncode == 0, p.stderr.decode()[-3000:]
    summary = json.loads(p.stdout)  # stdout is exactly one JSON document
    return summary, out


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("fleet")
    return run_cli(tmp, *FLEET, "--seed", "7", name="a")


def test_processes_exchange_at_every_surfacing_and_end_identical(fleet):
    s, out = fleet
    robots = s["robots"]
    assert [r["alive"] for r in robots] == [True] * 3
    assert len({r["pid"] for r in robots}) == 3  # one OS process per robot
    assert len({r["dataset_digest"] for r in robots}) == 1
    assert all(r["dataset_size"] == 3 * 20 for r in robots)
    # every directed link delivered one exchange per surfacing (4 epochs of 5 steps)
    assert set(s["comms"]["links"]) == {f"{i}->{j}" for i in range(3) for j in range(3) if i != j}
    for link, v in s["comms"]["links"].items():
        assert v["sent"] == 4 and v["delivered"] == 4 and v["dropped"] == 0, (link, v)
    assert s["comms"]["barrier_timeouts"] == 0
    # each robot's log shows a received data message from each peer at each surfacing
    for rid in range(3):
        rec = open_recording(out / f"robot-{rid}.mcap")
        assert rec.channels[f"/robot/{rid}/rx/data"][1] == 2 * 4
        assert rec.channels[f"/robot/{rid}/step"][1] == 20


def test_recorder_heard_every_surfacing_message(fleet):
    s, out = fleet
    rec = open_recording(out / "mission.mcap")
    data = sum(c for topic, (_, c) in rec.channels.items() if "/data/" in topic)
    assert data == 3 * 4
    assert s["comms"]["recorder"]["recorded"] >= 3 * 4 * 3  # data + ack + repair per robot per surfacing


def test_processes_match_the_in_process_reference(fleet):
    s, _ = fleet
    cfg = MissionConfig(robots=3, budget=20, epoch_steps=5, iterations=15, seed=7, mission="ref").validated()
    ref = simulate(cfg, load_field("synthetic"))
    assert s["hotspot"] == ref["hotspot"]
    assert s["detect_times"] == ref["detect_times"]
    assert [r["dataset_digest"] for r in s["robots"]] == [r["dataset_digest"] for r in ref["robots"]]
    for k, v in ref["metrics"].items():
        assert s["metrics"][k] == pytest.approx(v, abs=1e-9)


def test_same_seed_twice_same_science(fleet, tmp_path):
    s1, _ = fleet
    s2, _ = run_cli(tmp_path, *FLEET, "--seed", "7", name="b")
    assert s1["mission"] != s2["mission"]  # fresh key space per run
    assert s1["hotspot"] == s2["hotspot"] and s1["metrics"] == s2["metrics"]
    assert [r["dataset_digest"] for r in s1["robots"]] == [r["dataset_digest"] for r in s2["robots"]]


def test_replay_report_reproduces_the_live_metrics_from_mcap_alone(fleet, tmp_path):
    s, out = fleet
    p = subprocess.run(hotspot_cmd("replay", "report", str(out), "--json", "--out", str(tmp_path / "rep")),
                       capture_output=True, timeout=300)
    assert p.returncode == 0, p.stderr.decode()[-2000:]
    rep = json.loads(p.stdout)
    assert rep["metrics"] == s["metrics"]  # exactly, not approximately
    assert rep["hotspot"] == s["hotspot"] and rep["detect_times"] == s["detect_times"]
    assert rep["curves"] == s["curves"]
    # every link counter, the receivers' byte counters included (from their last surface records)
    assert rep["comms"]["links"] == s["comms"]["links"]
    # the same figure as the run drew, byte for byte, from the recordings alone
    assert (tmp_path / "rep" / "mission.png").read_bytes() == (out / "mission.png").read_bytes()


def test_replay_info_counts(fleet):
    s, out = fleet
    p = subprocess.run(hotspot_cmd("replay", "info", str(out / "mission.mcap"), "--json"), capture_output=True,
                       timeout=120)
    assert p.returncode == 0, p.stderr.decode()
    d = json.loads(p.stdout)
    assert d["robots"] == [0, 1, 2]
    wire = sum(c["count"] for topic, c in d["channels"].items() if not topic.startswith("/"))
    assert wire == s["comms"]["recorder"]["recorded"]
    # everything the robots say they sent (their reports come after the counters were read)
    assert s["comms"]["recorder"]["recorded"] == s["comms"]["messages_sent"] + len(s["robots"])


def test_a_robot_started_by_hand_joins_and_takes_the_config_over_zenoh(tmp_path):
    """`run --external 2` waits for robot 2; `hotspot robot` (no --config) asks the mission."""
    from comms.session import free_tcp_port

    port = free_tcp_port()
    ep = f"tcp/127.0.0.1:{port}"
    out = tmp_path / "ext"
    run = subprocess.Popen(hotspot_cmd("run", *FLEET, "--seed", "7", "--mission", "ext-join", "--external", "2",
                                       "--listen", ep, "--out", str(out), "--json"),
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    robot = subprocess.run(hotspot_cmd("robot", "--id", "2", "--mission", "ext-join", "--connect", ep,
                                       "--out", str(out)), capture_output=True, timeout=300)
    stdout, stderr = run.communicate(timeout=300)
    assert robot.returncode == 0, robot.stderr.decode()[-2000:]
    assert run.returncode == 0, stderr.decode()[-2000:]
    s = json.loads(stdout)
    assert [r["alive"] for r in s["robots"]] == [True] * 3
    cfg = MissionConfig(robots=3, budget=20, epoch_steps=5, iterations=15, seed=7, mission="ref").validated()
    ref = simulate(cfg, load_field("synthetic"))
    assert [r["dataset_digest"] for r in s["robots"]] == [r["dataset_digest"] for r in ref["robots"]]


def test_a_real_missions_files_pass_the_independent_readers(fleet):
    """The npm @mcap/core indexed reader (CRCs on) and pymcap-cli doctor, on a real mission."""
    import shutil
    import sys
    from pathlib import Path

    _, out = fleet
    files = sorted(out.glob("*.mcap"))
    assert len(files) == 4
    checker = Path(__file__).resolve().parents[1] / "tools" / "mcap-check"
    node = shutil.which("node")
    if node and (checker / "node_modules" / "@mcap" / "core").is_dir():
        p = subprocess.run([node, str(checker / "check.mjs"), *map(str, files)], capture_output=True, text=True,
                           timeout=120)
        assert p.returncode == 0, p.stdout + p.stderr
        for line, f in zip(p.stdout.splitlines(), files):
            d = json.loads(line)
            assert d["ok"] and d["messages"] == open_recording(f).report.messages, d
    else:
        pytest.skip("node or tools/mcap-check/node_modules missing (CI runs npm ci)")
    exe = shutil.which("pymcap-cli") or str(Path(sys.executable).with_name("pymcap-cli"))
    for f in files:
        p = subprocess.run([exe, "doctor", str(f), "--format", "jsonl"], capture_output=True, text=True, timeout=120)
        errors = [x for x in map(json.loads, (l for l in p.stdout.splitlines() if l.startswith("{")))
                  if x.get("severity") == "error"]
        assert p.returncode == 0 and not errors, (f, errors)


def test_replay_play_republishes_under_its_own_prefix(fleet):
    """`replay play` puts every recorded wire message back on Zenoh, under `--prefix`, in order."""
    import threading

    from comms.session import free_tcp_port, open_session

    s, out = fleet
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    want = s["comms"]["recorder"]["recorded"]
    got, done = [], threading.Event()

    def on(sample):
        got.append(str(sample.key_expr))
        if len(got) >= want:
            done.set()

    with open_session([ep]) as sess:
        sub = sess.declare_subscriber("rp/**", on)
        topics = [t for t in open_recording(out / "mission.mcap").channels if not t.startswith("/")]
        p = subprocess.Popen(hotspot_cmd("replay", "play", str(out / "mission.mcap"), "--rate", "1000",
                                         "--prefix", "rp", "--connect", ep, "--topics", *topics),
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        _, err = p.communicate(timeout=120)
        assert p.returncode == 0, err.decode()[-2000:]
        assert done.wait(30), f"received {len(got)} of {want}"
        sub.undeclare()
    assert all(k.startswith(f"rp/hotspot/{s['mission']}/") for k in got)
    assert sum("/data/" in k for k in got) == 3 * 4
