"""Narrow links end to end: the binary wire loses nothing and halves the bytes; a byte budget is
the same fault in process and with processes, holds samples back, and loses none of them."""

import json
import subprocess

import pytest

from comms.codec import peek
from logs.info import info
from logs.reader import read_messages
from tests.conftest import hotspot_cmd
from tests.test_faults_e2e import FLEET, N, assert_equal_worlds, assert_no_loss, run_mission, science

#: 2 of a surfacing's 5 new samples fit on a link (binary: data ~50 bytes of its own, ack ~50, 27 a sample)
BUDGET_TOML = '[bandwidth]\nbytes = 160\nlinks = { "0->1" = 120, "2->3" = 4096 }\n'


@pytest.fixture(scope="module")
def tmp(tmp_path_factory):
    return tmp_path_factory.mktemp("narrow")


@pytest.mark.parametrize("seed", [3, 4, 5])
def test_a_budget_is_the_same_in_process_and_with_processes_and_loses_nothing(tmp, seed):
    s, out = run_mission(tmp, f"bw{seed}", faults=BUDGET_TOML, seed=seed)
    si, outi = run_mission(tmp, f"bw{seed}", faults=BUDGET_TOML, seed=seed, in_process=True)
    assert_equal_worlds(s, si)  # science, every link counter (bytes and held back included), bytes sent
    assert assert_no_loss(s, out) == assert_no_loss(si, outi)  # the unbudgeted final surfacing carries the rest
    links = s["comms"]["links"]
    assert sum(v["held_back"] for v in links.values()) > 0
    assert links["2->3"]["held_back"] == 0  # its override admits everything
    for k, v in links.items():
        assert v["bytes_delivered"] <= v["bytes_offered"]
    assert all(r["undelivered"] == {} for r in s["robots"])
    if seed == 3:
        # what was held back is recorded: an event per link and surfacing, on the wire and in the log
        ev = [json.loads(m.data) for m in read_messages(out / "robot-1.mcap", "/robot/1/event")]
        held = [e for e in ev if e["kind"] == "held_back"]
        assert held and sum(e["detail"]["samples"] for e in held if e["detail"]["kind"] == "data") > 0
        # the recording says its format and holds exactly the bytes that crossed the wire
        d = info(out / "mission.mcap")
        assert d["wire"]["binary"] > 0 and d["metadata"]["hotspot.mission"]["wire"] == "binary"
        n_events = sum(c["count"] for t, c in d["channels"].items() if "/event/" in t)
        assert d["wire"].get("json", 0) == n_events  # events (and hellos) are JSON in either format
        tx = [m.data for m in read_messages(out / "robot-0.mcap", "/robot/0/tx/data")]
        assert tx and all(peek(raw)["body"]["epoch"] >= 1 for raw in tx)
        wire = [m.data for m in read_messages(out / "mission.mcap", "hotspot/m-bw3/data/0")]
        assert wire == tx
        # replay rebuilds every receiver's byte counters from its log, as summary.json has them
        for j in range(N):
            got = info(out / f"robot-{j}.mcap")["links"]
            want = {k: v for k, v in links.items() if k.endswith(f"->{j}")}
            assert {k: {f: got[k][f] for f in v} for k, v in want.items()} == want


def test_a_budget_kept_after_the_mission_names_what_never_arrived(tmp):
    f = tmp / "after.toml"
    f.write_text("[bandwidth]\nbytes = 120\nafter = true\n")
    p = subprocess.run(hotspot_cmd("run", *FLEET, "--seed", "3", "--in-process", "--send-order", "newest",
                                   "--faults", str(f), "--out", str(tmp / "after"), "--json"),
                       capture_output=True, timeout=300)
    assert p.returncode == 1, p.stderr.decode()[-2000:]  # the survivors disagree: the lifecycle's rule
    assert b"datasets differ" in p.stderr
    s = json.loads(p.stdout)
    assert not s["agreement"]["agree"]
    missing = {r["id"]: r["undelivered"] for r in s["robots"]}
    assert all(missing.values())
    for r in s["robots"]:  # the agreement's count of the survivors' own samples it lacks, by name
        assert sum(b - a + 1 for runs in r["undelivered"].values() for a, b in runs) == \
            s["agreement"]["lacking"][str(r["id"])]
    # a robot lacks exactly the others' samples it does not hold: counts agree with the dataset
    for r in s["robots"]:
        n_missing = sum(b - a + 1 for runs in r["undelivered"].values() for a, b in runs)
        assert r["dataset_size"] + n_missing == s["dataset"]["size"]
        assert str(r["id"]) not in r["undelivered"]  # its own samples it always holds


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4])
def test_binary_and_json_give_the_same_datasets_and_science(tmp, seed):
    same = ("--mission", f"m-w{seed}")  # one mission, two formats
    b, _ = run_mission(tmp, f"wb{seed}", "--wire", "binary", *same, seed=seed, in_process=True)
    j, _ = run_mission(tmp, f"wj{seed}", "--wire", "json", *same, seed=seed, in_process=True)
    assert science(b) == science(j)  # the digests are of float64 values: bit for bit
    assert len({r["dataset_digest"] for r in b["robots"]}) == 1
    if seed == 0:
        assert b["comms"]["bytes_sent"] <= 0.6 * j["comms"]["bytes_sent"]
        assert N == len(b["robots"])
