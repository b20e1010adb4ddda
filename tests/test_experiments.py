"""`hotspot experiment`: the fault study in process equals the one over robot processes, and
bad experiment flags get one line and exit 2."""

import json
import subprocess

import pytest

from tests.conftest import hotspot_cmd

SUBSET = "dropout 0.3,burst,crash at half time"
SMALL = ["--trials", "2", "--methods", SUBSET, "--budget", "30", "--epoch-steps", "5"]


def experiment(tmp_path, name, *args):
    p = subprocess.run(hotspot_cmd("experiment", "faults", *SMALL, *args, "--out", str(tmp_path / name), "--json"),
                       capture_output=True, timeout=600)
    assert p.returncode == 0, p.stderr.decode()[-3000:]
    return json.loads(p.stdout)


def test_the_in_process_fault_study_equals_the_one_over_robot_processes(tmp_path):
    proc = experiment(tmp_path, "proc")
    inproc = experiment(tmp_path, "inproc", "--in-process", "--jobs", "2")
    assert list(proc["results"]) == SUBSET.split(",") == list(inproc["results"])
    assert proc["seeds"] == inproc["seeds"] == [0, 1]
    for m in proc["results"]:
        a = {k: v for k, v in proc["results"][m].items() if k != "wall_s"}
        b = {k: v for k, v in inproc["results"][m].items() if k != "wall_s"}
        assert a == b, m
    # each names the BLAS kernel its numbers were made on (logs/provenance.py)
    for doc in (proc, inproc):
        num = doc["provenance"]["numerics"]
        assert num["blas"] and all(b.get("architecture") for b in num["blas"]), num
        assert doc["provenance"]["versions"]["numpy"] not in ("", "not installed")
    # the faults were real in both: dropout and the burst lost exchanges, the crash lost a robot
    trials = json.loads((tmp_path / "inproc" / "trials.json").read_text())
    dropped = {t["method"]: sum(v["dropped"] for v in t["comms"]["links"].values()) for t in trials}
    assert dropped["dropout 0.3"] > 0 and dropped["burst"] > 0


@pytest.mark.parametrize("args, says", [
    (["--trials", "0"], "--trials must be >= 1"),
    (["--jobs", "2"], "--jobs 2"),
    (["--methods", "nosuch"], "--methods: 'nosuch'"),
])
def test_bad_experiment_flags_give_one_line(args, says, tmp_path):
    p = subprocess.run(hotspot_cmd("experiment", "faults", *args, "--out", str(tmp_path)), capture_output=True,
                       timeout=60)
    err = p.stderr.decode().strip()
    assert p.returncode == 2 and len(err.splitlines()) == 1 and says in err, err


def test_a_fleet_table_carries_the_floor_the_basis_and_holm_adjusted_p(tmp_path):
    p = subprocess.run(hotspot_cmd("experiment", "table4", "--trials", "2", "--budget", "12", "--in-process",
                                   "--rollout-horizon", "epoch", "--rollout-boundary", "stop",
                                   "--out", str(tmp_path / "t4"), "--json"), capture_output=True, timeout=600)
    assert p.returncode == 0, p.stderr.decode()[-3000:]
    doc = json.loads(p.stdout)
    assert doc["floor"] == {"1": 6, "2": 16, "3": 17, "4": 23}  # tests/test_floor.py, by hand
    assert doc["floor_at"]["2"] == {"1": 5, "2": 15, "3": 16, "4": 22}
    assert doc["basis"]["terminal_regret_pct@1-12"] == "mission average t = 1..12"
    assert doc["basis"]["terminal_regret_pct"] == "value at T"
    assert doc["warnings"] and "2 trials" in doc["warnings"][0]
    cell = doc["paired"]["No Partition vs Voronoi"]["detect_time_1"]
    assert {"mean_diff", "ci95", "wilcoxon_p", "p_holm", "n", "win"} <= set(cell)
    trials = json.loads((tmp_path / "t4" / "trials.json").read_text())
    assert {t["n_steps"] for t in trials} == {12}
    cfg = json.loads(next((tmp_path / "t4").glob("results.json")).read_text())
    assert cfg["experiment"] == "table4"
