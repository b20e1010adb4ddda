"""One error base with its exit code, one table of exit codes, and docs/errors.md agreeing with both.

Every error type the project defines derives from field.errors.HotspotError (bar the internal
ones listed in INTERNAL, which never leave the module that raises them), bad input is an
InputError (exit 2), an environment failure an EnvironmentFailure (exit 1); docs/errors.md's
first table lists exactly the codes of EXIT_CODES, and it names every error type in the section
of its exit code.
"""

import ast
import importlib
import re
import subprocess
import sys
from pathlib import Path

from field.errors import EXIT_CODES, EnvironmentFailure, HotspotError, InputError, exit_code

ROOT = Path(__file__).resolve().parents[1]
ROOMS = ("agents", "comms", "field", "logs")
DOC = (ROOT / "docs" / "errors.md").read_text()

#: exception types that never leave their module (caught where they are raised), and why
INTERNAL = {
    "CutShort": "the second signal's handler unwinding the runner's summary (agents/system/children.py)",
    "LauncherGone": "caught by the runner, which then execs the robot (agents/system/children.py)",
    "Malformed": "a binary envelope's parse failure, returned as a rejection (comms/wire_binary.py)",
    "_Broken": "a broken MCAP record, turned into a RecordingError or a tolerated tail (logs/reader.py)",
}
BUILTIN_BASES = {"Exception", "ValueError", "RuntimeError", "OSError", "KeyError", "TypeError"}


def _error_classes() -> dict[str, str]:
    """{class name: module} of every exception type defined in the rooms (by its bases' names)."""
    found: dict[str, str] = {}
    defs = []
    for room in ROOMS:
        for p in sorted((ROOT / room).rglob("*.py")):
            mod = ".".join(p.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")
            for node in ast.walk(ast.parse(p.read_text(), str(p))):
                if isinstance(node, ast.ClassDef):
                    bases = {b.id if isinstance(b, ast.Name) else getattr(b, "attr", "") for b in node.bases}
                    defs.append((node.name, mod, bases))
    grew = True
    while grew:  # subclasses of subclasses
        grew = False
        for name, mod, bases in defs:
            if name not in found and bases & (BUILTIN_BASES | set(found)):
                found[name] = mod
                grew = True
    return found


def test_every_error_type_derives_from_the_base():
    classes = _error_classes()
    assert {"ConfigError", "FaultConfigError", "FieldSpecError", "RecordingError", "StartFailed"} <= set(classes)
    bad = []
    for name, mod in sorted(classes.items()):
        if name in INTERNAL:
            continue
        cls = getattr(importlib.import_module(mod), name)
        if not issubclass(cls, HotspotError):
            bad.append(f"{mod}.{name}")
        elif cls.exit_code not in {c for c, _ in EXIT_CODES.values()}:
            bad.append(f"{mod}.{name}: exit code {cls.exit_code} is not in EXIT_CODES")
    assert not bad, "not a HotspotError (or internal, with its reason in INTERNAL): " + ", ".join(bad)


def test_bad_input_is_a_value_error_with_exit_2_and_environment_failures_exit_1():
    assert issubclass(InputError, ValueError) and InputError.exit_code == exit_code("bad_input") == 2
    assert EnvironmentFailure.exit_code == exit_code("failure") == 1
    from agents.system.children import NameInUse, StartFailed, StartRefused
    from comms.errors import KeyFileError, MissionUnreachable

    assert {c.exit_code for c in (NameInUse, StartRefused, KeyFileError)} == {2}
    assert {c.exit_code for c in (StartFailed, MissionUnreachable)} == {1}


def test_the_first_table_of_docs_errors_is_exit_codes():
    table = DOC.split("\n## ", 1)[0]
    codes = {int(m) for m in re.findall(r"^\| (\d+) \|", table, re.M)}
    assert codes == {c for c, _ in EXIT_CODES.values()}


def _section(title_start: str) -> str:
    parts = [p for p in DOC.split("\n## ") if p.startswith(title_start)]
    assert len(parts) == 1, title_start
    return parts[0]


def test_docs_errors_names_every_error_type_under_its_exit_code():
    bad_input, environment = _section("Bad input (exit 2)"), _section("Environment failures (exit 1")
    missing = []
    for name, mod in sorted(_error_classes().items()):
        if name in INTERNAL:
            continue
        cls = getattr(importlib.import_module(mod), name)
        if cls in (HotspotError, InputError, EnvironmentFailure):
            continue
        where = bad_input if issubclass(cls, InputError) else environment
        if f"`{name}`" not in where:
            missing.append(f"{name} (exit {cls.exit_code})")
    assert not missing, "docs/errors.md does not name: " + ", ".join(missing)


def test_the_cli_maps_the_base_to_its_exit_code():
    """A bad input (exit 2, `hotspot: error: ...`), an environment failure (exit 1, a plain line)."""
    run = lambda *a: subprocess.run([sys.executable, "-m", "agents.cli", *a], capture_output=True,  # noqa: E731
                                    text=True, timeout=120, cwd=ROOT)
    p = run("run", "--robots", "0", "--in-process")
    assert p.returncode == 2 and p.stderr.startswith("hotspot: error: robots must be"), p.stderr
    p = run("replay", "info", str(ROOT / "docs" / "errors.md"))
    assert p.returncode == 2 and p.stderr.startswith("hotspot: error: "), p.stderr
