"""docs/results.md is generated from the committed result JSON, never copied by hand; the same
tables print on a terminal (`hotspot experiment show`), generic over the JSON's keys."""

import json
import subprocess
import sys
from pathlib import Path

from agents.results.results_tables import load, markdown, results_md, show_text, text

ROOT = Path(__file__).resolve().parents[1]


def test_docs_results_md_is_exactly_what_the_generator_makes():
    assert (ROOT / "docs" / "results.md").read_text(encoding="utf-8") == results_md(ROOT / "docs"), (
        "docs/results.md is stale: python -m agents.results.results_tables --write docs/results.md")


def test_every_committed_result_file_has_a_section():
    md = results_md(ROOT / "docs")
    for f in sorted((ROOT / "docs").glob("results-*.json")):
        assert f"`{f.name}`" in md


def _doc():
    return {"experiment": "tableX", "trials": 3, "seeds": [0, 1, 2],
            "results": {"A": {"terminal_regret_pct": {"mean": 1.0, "std": 0.5, "n": 3},
                              "terminal_regret_pct@1-130": {"mean": 4.0, "std": 1.0, "n": 3},
                              "detect_time_2": {"mean": 50.0, "std": 3.0, "n": 3, "n_censored": 1}},
                        "B": {"terminal_regret_pct": {"mean": 2.0, "std": 0.5, "n": 3},
                              "terminal_regret_pct@1-130": {"mean": 6.0, "std": 1.0, "n": 3},
                              "detect_time_2": {"mean": 70.0, "std": 3.0, "n": 3}}},
            "paired": {"A vs B": {"terminal_regret_pct": {"mean_diff": -1.0, "ci95": [-1.5, -0.5], "wilcoxon_p": 0.25,
                                                          "p_holm": 0.5, "n": 3},
                                  "detect_time_2": {"mean_diff": -20.0, "ci95": [-30.0, 5.0], "wilcoxon_p": 0.5,
                                                    "n": 3}}},
            "paper": {"A": {"terminal_regret_pct": {"mean": 1.1, "std": 0.4}}},
            "floor": {"1": 6, "2": 25}, "failures": []}


def test_tables_are_generic_over_new_keys_and_mark_wins():
    d = _doc()
    md = markdown(d)
    assert "terminal regret (%), mean over t = 1..130" in md  # a NAME@1-T metric gets a row
    assert "**-1.00 [-1.50, -0.50] p=0.25 p_holm=0.5**" in md  # a win, bold, with every p-value
    assert "-20.00 [-30.00, +5.00]" in md and "**-20.00" not in md  # the interval holds 0: no win
    assert "[1.10 ± 0.40]" in md and "(1c)" in md
    assert 'floor: {"1": 6, "2": 25}' in md  # an unknown top-level key is shown, not dropped
    t = text(d)
    assert "-1.00 [-1.50, -0.50] p=0.25 p_holm=0.5 *" in t and "A - B" in t
    # the provenance is one line naming the BLAS kernel the numbers were made on, not a JSON dump
    d["provenance"] = {"versions": {"numpy": "2.4.6"}, "numerics": {
        "blas": [{"internal_api": "openblas", "version": "0.3.31", "architecture": "Haswell"}],
        "numpy_simd": {"found": ["X86_V3"]}, "numba_cpu": "znver3", "cpu": "AMD EPYC", "machine": "x86_64"}}
    md = markdown(d)
    assert "- made on: openblas 0.3.31 (Haswell kernels); numpy SIMD X86_V3; numba CPU znver3" in md
    assert '"numerics"' not in md


def test_experiment_show_prints_any_result_file_and_refuses_what_is_not_one(tmp_path):
    f = ROOT / "docs" / "results-table4-syn.json"
    p = subprocess.run([sys.executable, "-m", "agents.cli", "experiment", "show", str(f)],
                       capture_output=True, text=True, cwd=ROOT)
    assert p.returncode == 0, p.stderr
    assert p.stdout == show_text(load(f)) + "\n"
    assert "No Partition - Voronoi" in p.stdout and " *" in p.stdout
    bad = tmp_path / "pic.png"
    bad.write_bytes(b"\x89PNG\r\n\x1a\n\x00\xff")
    other = tmp_path / "other.json"
    other.write_text(json.dumps({"config": {}}))
    for path in (bad, other, tmp_path / "missing.json"):
        p = subprocess.run([sys.executable, "-m", "agents.cli", "experiment", "show", str(path)],
                           capture_output=True, text=True, cwd=ROOT)
        assert p.returncode == 2 and p.stderr.startswith("hotspot: error: ") and len(p.stderr.splitlines()) == 1, p.stderr
