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


def test_fast_wilcoxon_equals_scipys():
    """stats.wilcoxon_p (vectorised exact permutation test for tied or zero differences) gives
    scipy.stats.wilcoxon's p-value exactly, ties, zeros, tiny and larger samples alike."""
    import numpy as np
    from scipy import stats as sps

    from agents.programs.stats import wilcoxon_p

    rng = np.random.default_rng(1)
    cases = [np.array([0.0, 1.0, 1.0, -2.0]), np.array([3.0]), np.array([0.0, 0.0, 5.0]), np.arange(1.0, 11.0),
             np.array([1.0, -1.0] * 7)]
    for _ in range(16):  # scipy's own path (the reference) costs ~0.3 s a tied case
        n = int(rng.integers(1, 16))
        cases.append(np.round(rng.normal(size=n) * 3, int(rng.integers(0, 2))))
    for d in cases:
        if np.all(d == 0):
            continue
        a = wilcoxon_p(d)
        b = float(sps.wilcoxon(d, zero_method="wilcox", alternative="two-sided").pvalue)
        assert a == b or (np.isnan(a) and np.isnan(b)), (d, a, b)
