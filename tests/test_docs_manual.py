"""The README is a manual: short, its two commands as CI runs them, every link alive, and no
file in the repository speaks of working sessions or cites issue numbers."""

import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

def test_readme_is_short_and_its_commands_are_what_ci_runs():
    text = (ROOT / "README.md").read_text()
    assert len(text.splitlines()) <= 250
    first, second = re.search(r"```bash\n(.*?)\n(.*?)\n```", text, re.S).groups()
    assert "npm" not in first and "hotspot run" in first and "[export]" in first.replace("'", "").replace(".", "")
    ci = (ROOT / ".ci" / "run").read_text()
    test_cmd = "python -m pytest tests -n 2 --dist loadfile --durations=15"
    assert second.endswith(test_cmd) and f"\n{test_cmd}\n" in ci
    assert "npm ci" in second and "npm ci" in ci
    extras = re.search(r"-e '\.\[([a-z,]+)\]'", ci).group(1).split(",")
    assert set(extras) >= {"dev", "cluster", "export"}
    assert set(re.search(r"-e '\.\[([a-z,]+)\]' && python", second).group(1).split(",")) == set(extras)


def test_every_relative_link_in_the_docs_resolves():
    bad = []
    for md in [ROOT / "README.md", ROOT / "CHANGELOG.md", *(ROOT / "docs").rglob("*.md")]:
        for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", md.read_text()):
            if re.match(r"[a-z]+:", target):
                continue
            if not (md.parent / target).exists():
                bad.append(f"{md.relative_to(ROOT)} -> {target}")
    assert not bad, bad


def test_no_file_speaks_of_sessions_or_issue_numbers():
    p = subprocess.run(["git", "grep", "-nliE", r"thi[s] session|las[t] session|previou[s] session|"  # [s]: this file does not match itself
                        r"earlie[r] session|sto[p] note|issue[ -]?[0-9]"], capture_output=True, text=True, cwd=ROOT)
    hits = set(p.stdout.split())
    assert not hits, sorted(hits)


def test_nothing_the_package_runs_imports_scikit_learn():
    """scikit-learn is a test and benchmark dependency (the dev extra), not a run-time one."""
    import tomllib

    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert not any(d.startswith("scikit-learn") for d in meta["dependencies"])
    assert any(d.startswith("scikit-learn") for d in meta["optional-dependencies"]["dev"])
    for room in ("agents", "comms", "field", "logs"):
        for f in (ROOT / room).rglob("*.py"):
            assert not re.search(r"^\s*(from|import)\s+sklearn", f.read_text(), re.M), f


def test_the_readme_faults_file_is_a_valid_faults_file(tmp_path):
    from comms.faults import load_faults_toml

    text = (ROOT / "README.md").read_text()
    body = re.search(r"cat > faults.toml <<'EOF'\n(.*?)\nEOF\n", text, re.S).group(1)
    (tmp_path / "faults.toml").write_text(body)
    fc = load_faults_toml(tmp_path / "faults.toml")
    fc.check_robots(4)
    assert fc.dropout == 0.3 and fc.crash == {1: 65} and len(fc.partitions) == 1
