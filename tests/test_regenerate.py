"""tools/regenerate.py: the committed list parses, and a tiny list regenerates, resumes, checks."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))

import regenerate  # noqa: E402

TINY = """# a one-trial, three-step experiment and its figure
== tiny: hotspot experiment table1 --trials 1 --budget 3 --seed 0 --methods BST
   figure: curves.png -> img/tiny-curves.png
"""
# and a pairing of its trials (with themselves: every difference is 0)
PAIRED = TINY + """== tiny-pairs: pair_trials --ref a a=@tiny b=@tiny
   json: docs/paired-tiny.json
"""


def _run(*args):
    return subprocess.run([sys.executable, str(ROOT / "tools" / "regenerate.py"), *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)


def test_committed_list_names_every_committed_result():
    entries = regenerate.parse_list((ROOT / "docs" / "results-commands.txt").read_text())
    made = {e.json for e in entries if e.json}
    committed = {f"docs/{p.name}" for p in (ROOT / "docs").glob("results-*.json")}
    committed |= {f"docs/{p.name}" for p in (ROOT / "docs").glob("paired-*.json")}
    assert committed == made
    figures = {v for e in entries for v in e.figures.values()}
    assert {"docs/img/table1-curves.png", "docs/img/faults.png", "docs/img/mission.png"} <= figures
    for e in entries:
        assert all((ROOT / f).exists() for f in e.figures.values())


def test_argv_swaps_jobs_for_a_scheduler_and_resumes(tmp_path):
    (e,) = regenerate.parse_list(TINY)
    argv = e.argv(tmp_path / "tiny", None, "tcp://127.0.0.1:8786")
    assert "--jobs" not in argv and argv[-3:] == ["--scheduler", "tcp://127.0.0.1:8786", "--resume"]
    argv = e.argv(tmp_path / "tiny", 1, None)
    assert argv.count("--jobs") == 1 and argv[argv.index("--jobs") + 1] == "1"
    assert argv[argv.index("--out") + 1] == str(tmp_path / "tiny")


@pytest.mark.parametrize("text", ["figure: a -> b\n", "== x hotspot run\n", "== x: python run\n",
                                  "== x: hotspot run\n   colour: red\n",
                                  "== p: pair_trials --ref a a=@later\n   json: p.json\n== later: hotspot run\n",
                                  "== x: hotspot run\n== p: pair_trials --ref a a=@x\n"])
def test_bad_list_is_one_line_exit_2(tmp_path, text):
    lst = tmp_path / "list.txt"
    lst.write_text(text)
    p = _run("--list", str(lst), "--dry-run")
    assert p.returncode == 2 and "Traceback" not in p.stderr and len(p.stderr.strip().splitlines()) == 1


def test_check_ignores_wall_times_only():
    a = {"results": {"M": {"x": {"mean": 1.0}, "wall_s": {"mean": 3.0}}}, "wall_s": 9.0, "seeds": [0, 1]}
    b = {"results": {"M": {"x": {"mean": 1.0}, "wall_s": {"mean": 4.0}}}, "wall_s": 2.0, "seeds": [0, 1]}
    assert regenerate.first_difference(regenerate.strip_walls(a), regenerate.strip_walls(b)) is None
    b["results"]["M"]["x"]["mean"] = 1.5
    assert regenerate.first_difference(regenerate.strip_walls(a), regenerate.strip_walls(b)) == \
        ".results.M.x.mean (1.0 vs 1.5)"
    assert "length" in regenerate.first_difference({"seeds": [0]}, {"seeds": [0, 1]})


def test_tiny_list_regenerates_resumes_and_checks(tmp_path):
    lst, work, dest = tmp_path / "list.txt", tmp_path / "work", tmp_path / "dest"
    lst.write_text(PAIRED)
    common = ("--list", str(lst), "--work", str(work), "--dest", str(dest))
    p = _run(*common, "--dry-run")
    assert p.returncode == 0 and "tiny: hotspot experiment table1" in p.stdout and not dest.exists()

    p = _run(*common, "--entries", "2")  # two at once: the pairing still waits for what it reads
    assert p.returncode == 0, p.stderr
    assert p.stderr.index("tiny: installed") < p.stderr.index("[2/2] tiny-pairs")
    doc = json.loads((dest / "docs" / "results-tiny.json").read_text())
    assert doc["experiment"] == "table1" and doc["trials"] == 1 and list(doc["results"]) == ["BST"]
    assert (dest / "img" / "tiny-curves.png").stat().st_size > 0
    assert "baseline" in p.stdout and "2 of 2 entries regenerated" in p.stdout
    assert "[1/2] tiny" in p.stderr and "[2/2] tiny-pairs" in p.stderr
    pairs = json.loads((dest / "docs" / "paired-tiny.json").read_text())
    assert pairs["n_by_label"] == {"a": 1, "b": 1}
    assert pairs["paired"]["b vs a"]["terminal_regret_pct"]["mean_diff"] == 0.0

    p = _run(*common)  # done, with the same command: nothing runs again
    assert p.returncode == 0 and "0 to run (2 done)" in p.stderr

    p = _run(*common, "--only", "tiny-pairs", "--work", str(tmp_path / "empty"))  # its source not run there
    assert p.returncode == 1 and "regenerate it first" in p.stderr and "Traceback" not in p.stderr

    # the installed JSON altered, the entry forgotten: it runs again, resuming from its stored
    # trial (none reruns), and --check finds the difference and keeps the committed file
    doc["results"]["BST"]["terminal_regret_pct"]["mean"] += 1.0
    (dest / "docs" / "results-tiny.json").write_text(json.dumps(doc))
    (work / "state.json").unlink()
    p = _run(*common, "--check")
    assert p.returncode == 1 and "DIFFERS" in p.stderr and "terminal_regret_pct" in p.stderr
    assert "tiny-pairs: identical" in p.stderr  # the pairing reran after its source, to the same JSON
    assert "resuming: 1 done, 0 to run" in p.stderr
    assert json.loads((dest / "docs" / "results-tiny.json").read_text()) == doc
