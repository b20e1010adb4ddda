"""The house's rooms import one way (docs/DESIGN.md), every import counted, those inside
functions too, and no module imports itself back through others.

- the brain (agents/robot.py, agents/gp/, agents/planning/): numpy, scipy, field/ and itself (and
  numba, which compiles the MCTS search written in numpy's terms);
- field/ (the world): none of agents/, comms/, logs/;
- comms/ (the wire): nothing of agents/ or logs/;
- logs/ (the record): comms/ and field/, never agents/ (and, for provenance only, the libraries
  whose versions and kernels it names);
- agents/programs/: anything.
"""

import ast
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


def room_of(mod: str) -> str:
    if mod == "agents.robot" or mod.startswith(("agents.gp", "agents.planning")):
        return "brain"
    if mod.startswith("agents.programs"):
        return "programs"
    return mod.split(".")[0]


ALLOWED = {
    "brain": {"brain", "field", "numpy", "scipy", "numba"},  # numba: the compiled MCTS search
    "field": {"field", "numpy", "scipy", "matplotlib", "tifffile"},
    "comms": {"comms", "field", "numpy", "zenoh"},
    # threadpoolctl, numba, llvmlite: provenance names the numerical stack a recording was made on
    "logs": {"logs", "comms", "field", "numpy", "mcap", "zenoh", "matplotlib", "lz4", "zstandard", "foxglove",
             "threadpoolctl", "numba", "llvmlite"},
}


def test_every_room_imports_only_what_it_may():
    mods = project_modules()
    bad = []
    for mod, path in sorted(mods.items()):
        room = room_of(mod)
        if room in ("programs", "agents"):
            continue  # agents/__init__ and the programs may import anything
        for imp in sorted(imports(path)):
            top = imp.split(".")[0]
            if top in STDLIB:
                continue
            target = room_of(imp) if top in ROOMS else top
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
    p = ROOT / "agents" / "programs" / "cli.py"
    assert "agents.programs.runner" in imports(p)  # imported inside a function there
