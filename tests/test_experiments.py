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


def run_json(tmp_path, name, *args):
    p = subprocess.run(hotspot_cmd("experiment", *args, "--out", str(tmp_path / name), "--json"),
                       capture_output=True, timeout=600)
    assert p.returncode == 0, p.stderr.decode()[-3000:]
    return json.loads(p.stdout), json.loads((tmp_path / name / "trials.json").read_text())


def test_the_kernel_study_pairs_each_kernel_with_se_on_a_shipped_monthly_crop(tmp_path):
    base = ["table2", "--field", "chlorophyll:builtin-2015-08", "--trials", "2", "--budget", "15"]
    doc, trials = run_json(tmp_path, "k", *base, "--kernel", "se,matern32")
    assert list(doc["results"]) == ["BST (se)", "BST (matern32)", "TrueGP-MCTS (se)", "TrueGP-MCTS (matern32)"]
    # the family is each method under Matern against itself under SE, nothing else
    assert list(doc["paired"]) == ["BST (matern32) vs BST (se)", "TrueGP-MCTS (matern32) vs TrueGP-MCTS (se)"]
    assert "p_holm" in doc["paired"]["BST (matern32) vs BST (se)"]["distance_pct@1-15"]
    assert set(doc["paper"]) == {"BST (se)", "TrueGP-MCTS (se)"}  # the paper's GP is SE
    assert doc["basis"]["distance_pct@1-15"] == "mission average t = 1..15"
    assert {t["field"] for t in trials} == {"chlorophyll:builtin-2015-08"}
    # the kernel steers the path: a Matern trial is the same mission as a single-kernel run's
    one, one_trials = run_json(tmp_path, "m", *base, "--kernel", "matern32", "--methods", "TrueGP-MCTS",
                               "--trials", "1")
    a = next(t for t in trials if t["method"] == "TrueGP-MCTS (matern32)" and t["seed"] == 0)
    assert one_trials[0]["metrics"] == a["metrics"] and one_trials[0]["detect_times"] == a["detect_times"]
    s = next(t for t in trials if t["method"] == "TrueGP-MCTS (se)" and t["seed"] == 0)
    assert s["metrics"] != a["metrics"]
    # pooled over files by tools/pair_trials.py --kernel-study: the same pairs, per method
    import sys
    from pathlib import Path

    tool = Path(__file__).resolve().parents[1] / "tools" / "pair_trials.py"
    p = subprocess.run([sys.executable, str(tool), "--kernel-study", "--ref", "se", str(tmp_path / "k")],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr[-2000:]
    pooled = json.loads(p.stdout)["paired"]
    assert set(pooled) == set(doc["paired"])
    for pair, res in pooled.items():
        assert res["distance_pct@1-15"]["mean_diff"] == pytest.approx(doc["paired"][pair]["distance_pct@1-15"]["mean_diff"])


def test_a_bad_kernel_list_gives_one_line(tmp_path):
    p = subprocess.run(hotspot_cmd("experiment", "table2", "--kernel", "se,rbf", "--out", str(tmp_path)),
                       capture_output=True, timeout=60)
    err = p.stderr.decode().strip()
    assert p.returncode == 2 and len(err.splitlines()) == 1 and "--kernel" in err and "rbf" in err, err


def test_the_starts_row_runs_from_the_given_starts_with_their_floor(tmp_path):
    from field.floor import detection_floor
    from field.spec import load_field

    starts = [(-150.3, 14.2), (-149.3, 14.2), (-150.3, 15.2), (-149.3, 15.2)]
    doc, trials = run_json(tmp_path, "s", "table4", "--trials", "1", "--budget", "8", "--in-process",
                           "--starts=" + ";".join(f"{a},{b}" for a, b in starts))
    assert doc["floor_basis"]["starts"] == [list(p) for p in starts]
    want = detection_floor(starts, load_field("synthetic").hotspots(4), 1.0, 1.0)
    assert doc["floor"] == {str(k): v for k, v in want.items()} == {"1": 2, "2": 14, "3": 14, "4": 19}
    assert all(t["n_steps"] == 8 for t in trials)


def test_the_fault_study_compares_each_condition_with_the_fault_free_fleet():
    from agents.experiments.experiments import NO_FAULT, pairs_of
    from agents.experiments.stats import paired

    conds = [NO_FAULT] + [f"dropout {p:g}" for p in (0.1, 0.3, 0.5, 0.7, 0.9)] + [
        "burst", "partition 2+2", "blackout", "crash at half time"]
    fam = pairs_of("faults", conds)
    assert fam == [(c, NO_FAULT) for c in conds[1:]] and len(fam) == 9
    assert pairs_of("faults", conds[1:]) is None  # without the reference: every pair
    # 10 trials in which every fault costs time: a Holm-adjusted win in a family of 9 (in one of
    # all 45 pairs the same trials could not be: 45 x 2/1024 > 0.05)
    metrics = dict.fromkeys(("terminal_regret_pct", "avg_cumulative_regret_pct", "rmse_pct", "distance_pct"), 0.0)

    def trial(m, i, t4):
        return {"method": m, "trial": i, "n_steps": 130, "metrics": metrics, "curves": None,
                "detect_times": [5.0, 10.0, 20.0, t4]}

    trials = [trial(m, i, 50.0 + i + (k > 0) * (3.0 + k + 0.1 * i)) for k, m in enumerate(conds) for i in range(10)]
    doc = paired(trials, pairs=fam, resamples=200)
    assert list(doc) == [f"{c} vs {NO_FAULT}" for c in conds[1:]]
    cell = doc[f"crash at half time vs {NO_FAULT}"]["detect_time_4"]
    assert cell["wilcoxon_p"] == 2 / 1024 and cell["p_holm"] == 9 * 2 / 1024 and cell["win"]
    every = paired(trials, resamples=200)
    assert len(every) == 45 and not every[f"{NO_FAULT} vs crash at half time"]["detect_time_4"]["win"]
