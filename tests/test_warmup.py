"""agents/system/warmup.py: what a mission warms up before its robots start, and the preload thread."""

import subprocess
import sys
from pathlib import Path

from agents.plan.config import MissionConfig
from agents.system import warmup

ROOT = Path(__file__).resolve().parents[1]


def test_which_missions_use_the_compiled_kernels():
    cfg = MissionConfig(robots=4)
    assert warmup.uses_kernels(cfg) and warmup.uses_lloyd_kernel(cfg)  # the defaults: MCTS, Voronoi, Lloyd
    assert not warmup.uses_kernels(MissionConfig(robots=4, mcts_kernel="numpy"))
    assert not warmup.uses_lloyd_kernel(MissionConfig(robots=4, mcts_kernel="numpy"))
    assert warmup.uses_kernels(MissionConfig(robots=1)) and not warmup.uses_lloyd_kernel(MissionConfig(robots=1))
    assert not warmup.uses_lloyd_kernel(MissionConfig(robots=4, generators="positions"))


def test_no_kernels_no_warming_and_the_launchers_arguments():
    assert warmup.warm_cache(MissionConfig(robots=4, mcts_kernel="numpy")) is False
    plain = warmup.launcher_args(False)
    assert plain == [a for m in warmup.LAUNCHER_PRELOAD for a in ("--preload", m)]
    warm = warmup.launcher_args(True)
    assert warm[:len(plain)] == plain
    assert warm[len(plain):] == [a for s in warmup.KERNEL_INITS for a in ("--init", s)]
    for spec in warmup.KERNEL_INITS:  # each init names a function that exists
        mod, _, fn = spec.partition(":")
        assert callable(getattr(__import__(mod, fromlist=[fn]), fn))


def test_preload_imports_then_calls_and_keeps_a_failure_to_itself():
    code = ("import sys\nfrom agents.system import warmup\nseen = []\n"
            "warmup.preload(('colorsys',), then=lambda: seen.append(1)).join()\n"
            "warmup.preload(('no_such_module_here',), then=lambda: seen.append(2)).join()\n"
            "print('colorsys' in sys.modules, seen)\n")
    p = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    assert p.stdout.split() == ["True", "[1]"]


def test_a_robots_imports_are_not_the_launchers_own():
    """The launcher's module imports no robot code of its own (its preload does, in its process)."""
    code = "import sys, agents.system.launcher as l\nprint(any(m.startswith(('agents.planning', 'agents.gp', 'comms.protocol', 'numba')) for m in sys.modules))\n"
    p = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip() == "False"
