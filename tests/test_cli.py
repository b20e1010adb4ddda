"""The command line: bad input of any kind exits 2 with one line on stderr, never a traceback."""

import json
import subprocess

import pytest

from tests.conftest import hotspot_cmd


def run(*args, timeout=120):
    return subprocess.run(hotspot_cmd(*args), capture_output=True, timeout=timeout)


@pytest.mark.parametrize("args, needle", [
    (["run", "--budget", "-5"], "budget"),
    (["run", "--robots", "0"], "robots"),
    (["run", "--field", "nosuch"], "field"),
    (["run", "--field", "chlorophyll:/no/such/file.csv"], "file.csv"),
    (["run", "--field", "grid:/no/such.npz"], "such.npz"),
    (["run", "--dropout", "1.5"], "probability"),
    (["run", "--epoch-steps", "0"], "epoch"),
    (["run", "--robots", "3", "--starts", "-149,16;-148,16"], "starts"),
    (["run", "--starts", "banana"], "starts"),
    (["run", "--planner", "astar"], "planner"),
    (["run", "--mission", "bad/name*"], "mission"),
    (["run", "--crash", "x"], "ID@T"),
    (["experiment", "table9"], "table9"),
    (["experiment", "table2", "--fields", "gp:0-1", "--field", "synthetic"], "--fields and --field"),
    (["experiment", "table4", "--fields", "gp:0-4", "--trials", "3"], "disagrees"),
    (["experiment", "table4", "--fields", "gauss:0-4"], "--fields expects"),
    (["experiment", "table4", "--scheduler", "tcp://127.0.0.1:9", "--jobs", "2"], "--jobs and --scheduler"),
    (["run", "--rollout-horizon", "forever"], "rollout-horizon"),
    (["run", "--rollout-boundary", "bounce"], "rollout-boundary"),
    (["run", "--kernel", "rbf"], "kernel"),
    (["experiment", "rollouts", "--rollout-horizon", "epoch"], "every rollout reading"),
    (["experiment", "table4", "--starts", "-149,16", "--in-process"], "starts"),
    (["replay", "info", "/no/such.mcap"], "such.mcap"),
    (["field", "show", "bogus", "--out", "/tmp/x.png"], "bogus"),
])
def test_bad_input_exits_2_with_one_line(args, needle):
    p = run(*args)
    err = p.stderr.decode()
    assert p.returncode == 2, err
    assert "Traceback" not in err
    lines = [l for l in err.strip().splitlines() if l.strip()]
    assert len(lines) == 1, err
    assert needle.lower() in lines[0].lower(), lines[0]


def test_bad_neo_shape_exits_2(tmp_path):
    f = tmp_path / "neo.csv"
    f.write_text("\n".join(",".join(["0.1"] * 7) for _ in range(5)))
    p = run("run", "--robots", "1", "--field", f"chlorophyll:{f}", "--in-process")
    assert p.returncode == 2 and "Traceback" not in p.stderr.decode()
    assert len(p.stderr.decode().strip().splitlines()) == 1


def test_in_process_single_robot_json(tmp_path):
    p = run("run", "--robots", "1", "--budget", "20", "--iterations", "10", "--in-process", "--json",
            "--out", str(tmp_path / "r"))
    assert p.returncode == 0, p.stderr.decode()
    s = json.loads(p.stdout)
    for k in ("config", "mission", "hotspot", "true_hotspot", "metrics", "detect_times", "robots", "comms"):
        assert k in s
    assert "terminal_regret_pct@1-20" in s["metrics"]  # the mission average beside the value at T
    assert (tmp_path / "r" / "summary.json").exists()
    assert (tmp_path / "r" / "mission.png").exists()


def test_help_lists_commands():
    p = run("--help")
    assert p.returncode == 0
    for c in ("run", "robot", "record", "replay", "experiment", "field"):
        assert c in p.stdout.decode()
