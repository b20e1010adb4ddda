"""logs/mission_files.py: a mission directory's file names, spelled once (BRIEF: the output directory)."""

import ast
from pathlib import Path

from logs import mission_files as mf

ROOT = Path(__file__).resolve().parents[1]
#: modules whose code may still spell a name: none but the one place
SPELLED_AT = {"logs/mission_files.py"}
#: code that spells a name of its own for now, each with why
PENDING: dict[str, str] = {}  # files allowed to spell a name for now, each with why (none)


def test_the_names_are_the_briefs():
    # the user's contract: these exact names (BRIEF: the output directory)
    assert (mf.SUMMARY, mf.CONFIG, mf.MISSION_RECORDING, mf.MISSION_PNG, mf.LINKS_PNG) == (
        "summary.json", "config.json", "mission.mcap", "mission.png", "links.png")
    assert mf.robot_log(3) == "robot-3.mcap"
    assert mf.robot_log(3, 0) == "robot-3.inc0.mcap"
    assert mf.kept_incarnation("robot-3.inc12.mcap") == 12
    for other in ("robot-3.mcap", "mission.mcap", "robot-3.inc.mcap", "robot-x.inc1.mcap", "xrobot-3.inc1.mcap"):
        assert mf.kept_incarnation(other) is None


def test_kept_logs_in_incarnation_order_and_recordings(tmp_path):
    for name in ("robot-1.inc10.mcap", "robot-1.inc2.mcap", "robot-1.mcap", "robot-0.mcap", "mission.mcap",
                 "robot-1.incX.mcap", "summary.json"):
        (tmp_path / name).write_bytes(b"")
    assert [p.name for p in mf.kept_logs(tmp_path, 1)] == ["robot-1.inc2.mcap", "robot-1.inc10.mcap"]
    assert mf.kept_logs(tmp_path, 0) == []
    got = [p.name for p in mf.recordings(tmp_path)]
    assert got[-1] == "mission.mcap" and "summary.json" not in got
    assert set(got) == {"robot-0.mcap", "robot-1.mcap", "robot-1.inc2.mcap", "robot-1.inc10.mcap",
                        "robot-1.incX.mcap", "mission.mcap"}
    assert mf.recordings(tmp_path / "nothing") == []


def _docstrings(tree) -> set[int]:
    ids = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and node.body:
            first = node.body[0]
            if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant):
                ids.add(id(first.value))
    return ids


def _spellings(path: Path) -> list[str]:
    """Where the code of `path` spells a mission file's name: a string that is one of the names,
    or an f-string `robot-{...}.mcap` (docstrings, comments and longer messages aside)."""
    tree = ast.parse(path.read_text(), str(path))
    names = {mf.SUMMARY, mf.CONFIG, mf.FAULTS, mf.MISSION_RECORDING, mf.MISSION_PNG, mf.LINKS_PNG, mf.REPORT,
             mf.ROBOT_LOGS}
    docs = _docstrings(tree)
    hits = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in docs:
            v = node.value
            if v in names or (v.startswith("robot-") and v.endswith(".mcap")):
                hits.append(f"line {node.lineno}: {v!r}")
        elif isinstance(node, ast.JoinedStr):
            parts = [p.value for p in node.values if isinstance(p, ast.Constant)]
            if parts and parts[0].startswith("robot-") and parts[-1].endswith(".mcap"):
                hits.append(f"line {node.lineno}: f-string robot-...mcap")
    return hits


def test_the_code_spells_no_name_but_in_the_one_place():
    bad = []
    for room in ("agents", "comms", "field", "logs", "tools", "benchmarks"):
        for p in sorted((ROOT / room).rglob("*.py")):
            rel = p.relative_to(ROOT).as_posix()
            if "node_modules" in p.parts or rel in SPELLED_AT or rel in PENDING:
                continue
            bad += [f"{rel} {h}" for h in _spellings(p)]
    assert not bad, "spell mission file names with logs/mission_files.py:\n" + "\n".join(bad)


def test_the_checker_sees_a_spelling(tmp_path):
    p = tmp_path / "m.py"
    p.write_text('"""summary.json in a docstring is fine."""\nA = "summary.json"\nB = f"robot-{3}.mcap"\n'
                 'C = "wrote summary.json"\n')
    assert [h.split(":")[0] for h in _spellings(p)] == ["line 2", "line 3"]
