"""The house's rooms import one way (docs/DESIGN.md), every import counted, those inside
functions too, and no module imports itself back through others.

- the brain (agents/robot.py, agents/gp/, agents/planning/): numpy, scipy, field/ and itself (and
  numba, which compiles the MCTS search written in numpy's terms);
- field/ (the world): none of agents/, comms/, logs/;
- comms/ (the wire): nothing of agents/ or logs/;
- logs/ (the record): comms/ and field/, never agents/ (and, for provenance only, the libraries
  whose versions and kernels it names);
- the programs' rooms, lowest first: agents/plan/ (what a mission is to be), agents/system/ (the
  operating system: children, launcher, resources, environment), agents/results/ (outcome,
  summary, report, plots), agents/mission/ (the supervisor, its two drivers, the robot node),
  agents/experiments/ (trials, statistics, cluster, the paper's numbers), agents/cli/ (one module
  per verb); each imports only the rooms below it, the four above and third-party libraries;
  agents/api.py (the Python API) any program room.

Two rules beside the rooms' imports:
- argparse stays at the edge: only the CLI (agents/cli/) and the two programs that are processes
  of their own with their own command line (the launcher, the results tables' generator) import
  it; every other module takes typed options (agents/plan/options.py);
- the environment is the operating system's: only agents/system/ (and the CLI) read or write
  os.environ; comms/, logs/, field/, the brain and the other program rooms never do
  (agents/system/environment.py does it for them, provenance's numerics variables included).
"""

import ast
import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ROOMS = ("agents", "comms", "field", "logs")
STDLIB = set(sys.stdlib_module_names) | {"__future__"}


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imports(path: Path) -> set[str]:
    """Every module `path` imports, at any depth of its code (absolute names)."""
    tree = ast.parse(path.read_text(), str(path))
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolve against this module's package
                base = module_name(path).split(".")
                base = base[: len(base) - node.level + (1 if path.name == "__init__.py" else 0)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module
            out.add(mod)
            # `from pkg import mod` imports pkg.mod when it is a module of ours
            for a in node.names:
                cand = f"{mod}.{a.name}"
                if (ROOT / Path(*cand.split("."))).with_suffix(".py").exists() or (ROOT / Path(*cand.split("."))).is_dir():
                    out.add(cand)
    return out


def project_modules() -> dict[str, Path]:
    mods = {}
    for room in ROOMS:
        for p in (ROOT / room).rglob("*.py"):
            mods[module_name(p)] = p
    return mods


#: the rooms of the programs (agents/<room>/), lowest first: a room imports only rooms below it
#: (and the brain, comms/, field/, logs/); the CLI and the Python API are the two edges
PROGRAM_ROOMS = ("plan", "system", "results", "mission", "experiments", "cli")


def room_of(mod: str) -> str:
    if mod == "agents.robot" or mod.startswith(("agents.gp", "agents.planning")):
        return "brain"
    parts = mod.split(".")
    if parts[0] == "agents" and len(parts) > 1 and parts[1] in PROGRAM_ROOMS + ("api",):
        return parts[1]
    return parts[0]


#: what each program room may use besides the stdlib: the rooms below it, the four houses, and
#: third-party libraries (the programs are where the libraries meet)
_BELOW = {r: set(PROGRAM_ROOMS[:i + 1]) for i, r in enumerate(PROGRAM_ROOMS)}
_HOUSES = {"brain", "field", "comms", "logs"}
ALLOWED = {
    "brain": {"brain", "field", "numpy", "scipy", "numba"},  # numba: the compiled MCTS search
    "field": {"field", "numpy", "scipy", "matplotlib", "tifffile"},
    "comms": {"comms", "field", "numpy", "zenoh"},
    # threadpoolctl, numba, llvmlite: provenance names the numerical stack a recording was made on
    "logs": {"logs", "comms", "field", "numpy", "mcap", "zenoh", "matplotlib", "lz4", "zstandard", "foxglove",
             "threadpoolctl", "numba", "llvmlite"},
    **{r: _BELOW[r] | _HOUSES | {"third-party"} for r in PROGRAM_ROOMS},
    "api": set(PROGRAM_ROOMS) | _HOUSES | {"third-party"},
}


def test_every_room_imports_only_what_it_may():
    mods = project_modules()
    bad = []
    for mod, path in sorted(mods.items()):
        room = room_of(mod)
        if room == "agents":
            continue  # agents/__init__: the version, nothing else
        for imp in sorted(imports(path)):
            top = imp.split(".")[0]
            if top in STDLIB:
                continue
            target = room_of(imp) if top in ROOMS else top
            if target == "agents":
                continue  # `from agents import __version__`
            if room in PROGRAM_ROOMS + ("api",) and top not in ROOMS:
                target = "third-party"
            if target not in ALLOWED[room]:
                bad.append(f"{mod} ({room}) imports {imp} ({target})")
    assert not bad, "\n".join(bad)


def test_no_import_cycles():
    mods = project_modules()
    graph = {m: {i for i in imports(p) if i in mods and i != m} for m, p in mods.items()}
    # a module's package __init__ is imported first, not a cycle
    for m in graph:
        graph[m] = {i for i in graph[m] if not m.startswith(i + ".")}
    index, low, stack, on, cycles = {}, {}, [], set(), []

    def strong(v, counter=[0]):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                strong(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            strong(v)
    assert not cycles, f"import cycles: {cycles}"


def test_the_checker_sees_imports_inside_functions(tmp_path):
    p = ROOT / "agents" / "cli" / "run.py"
    assert "agents.mission.runner" in imports(p)  # imported inside a function there


#: the modules that parse a command line: the CLI, and the two programs that run as processes of
#: their own with their own (internal) command line
ARGPARSE_OK = {"agents.cli", "agents.system.launcher", "agents.results.results_tables"}
#: modules below the programs allowed to read the environment, each with why (none)
ENVIRON_OK: dict[str, str] = {}


def test_no_argparse_below_the_cli():
    bad = []
    for mod, path in sorted(project_modules().items()):
        if mod in ARGPARSE_OK or mod.startswith("agents.cli."):
            continue
        tree = ast.parse(path.read_text(), str(path))
        names = {n.id for n in ast.walk(tree) if isinstance(n, ast.Name)}
        if "argparse" in {i.split(".")[0] for i in imports(path)} or "Namespace" in names:
            bad.append(mod)
    assert not bad, f"argparse below the CLI (take typed options: agents/plan/options.py): {bad}"


def _reads_environment(path: Path) -> list[str]:
    """Where `path` touches the process environment: os.environ, os.getenv, os.putenv,
    os.unsetenv, or any of them imported by name."""
    tree = ast.parse(path.read_text(), str(path))
    hits = []
    names = {"environ", "getenv", "putenv", "unsetenv", "environb", "getenvb"}
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and node.attr in names and isinstance(node.value, ast.Name) \
                and node.value.id == "os":
            hits.append(f"line {node.lineno}: os.{node.attr}")
        elif isinstance(node, ast.ImportFrom) and node.module == "os" and {a.name for a in node.names} & names:
            hits.append(f"line {node.lineno}: from os import ...")
    return hits


def test_only_the_operating_system_room_reads_the_environment():
    bad = []
    for mod, path in sorted(project_modules().items()):
        if room_of(mod) in ("system", "cli", "agents") or mod in ENVIRON_OK:
            continue
        bad += [f"{mod} {hit}" for hit in _reads_environment(path)]
    assert not bad, "the environment is the operating-system room's (agents/system/):\n" + "\n".join(bad)


def test_importing_the_package_changes_no_environment_variable():
    import subprocess

    code = ("import os; before = dict(os.environ); import agents, agents.robot, comms.protocol, logs.recorder, "
            "field.spec; print(dict(os.environ) == before)")
    env = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS",
                                                            "MKL_NUM_THREADS", "HOTSPOT_CACHE")}
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, env=env, timeout=120)
    assert p.returncode == 0, p.stderr[-2000:]
    assert p.stdout.strip() == "True"


def test_the_environment_checker_sees_a_read(tmp_path):
    p = tmp_path / "m.py"
    p.write_text("import os\nfrom os import getenv\nx = os.environ.get('A')\n")
    assert len(_reads_environment(p)) == 2
