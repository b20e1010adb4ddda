"""Start-up warm-up: what a mission's processes import, load or compile ahead of their need, and when.

Every such decision is here; the CLI, the launcher, the runner and the mission picture call it
(measurements: docs/notes/fleet-speed-and-scale.md, docs/performance.md).

- **The compiled kernels, once, before any robot starts.** A mission of robot processes whose
  planner is the compiled MCTS search (`--mcts-kernel` not numpy) needs it in numba's on-disk
  cache, and a Lloyd fleet (Voronoi, more than one robot, `--generators lloyd`) the compiled
  Lloyd iteration too. On a fresh checkout the runner compiles them (`warm_cache`), the one
  place a mission does, so that no robot compiles mid-mission; a warm cache is recognised from
  numba's index files without importing numba (agents/system/numba_cache.py), which would cost
  the runner about 0.35 s of CPU plus 0.5 s of interpreter teardown on the fleet's critical path.
- **A robot's imports, once per mission.** The launcher (agents/system/launcher.py) imports
  `LAUNCHER_PRELOAD` (the CLI and the robot process, hence the brain, Zenoh and the logs) and
  calls `launcher_inits(warm)` (loading the compiled kernels from numba's cache) before its first
  fork; every robot it forks shares those pages instead of paying 0.7-0.9 s of CPU each. The CLI
  starts the launcher before it imports the runner (agents/cli/run.py), so that the launcher's
  imports overlap the runner's own.
- **The summary's and the picture's imports while the robots fly.** Once the fleet is up, the
  runner imports scipy.optimize (the final fit) and matplotlib's figure (mission.png) on a
  daemon thread (`preload_summary`): 0.3-0.6 s and about 0.5 s of CPU that would otherwise come
  after the mission, when the other core is idle.
- **matplotlib's figure without its artists' set() documentation** (`figure_and_canvas`): the
  first import of matplotlib's figure and Agg canvas in a process, 0.2-0.3 s of CPU cheaper.
"""

from __future__ import annotations

import importlib
import sys
import threading

from agents.system.numba_cache import LLOYD_FUNCTIONS, LLOYD_MODULE, cached

#: what the launcher imports before its first fork (a robot's code; setproctitle is optional)
LAUNCHER_PRELOAD = ("agents.cli.main", "agents.mission.robot_process", "setproctitle")
#: what it calls then, for a mission with the compiled kernels: load them from numba's cache
KERNEL_INITS = ("agents.planning.mcts:warm_kernel", "agents.planning.partition:warm_lloyd")
#: what the runner's summary needs besides matplotlib (the final hyperparameter fit)
SUMMARY_MODULES = ("scipy.optimize",)


def uses_kernels(cfg) -> bool:
    """Does the mission plan with the compiled MCTS search?"""
    return cfg.planner == "mcts" and cfg.mcts_kernel != "numpy"


def uses_lloyd_kernel(cfg) -> bool:
    """Does the mission also move its Voronoi generators with the compiled Lloyd iteration?"""
    return uses_kernels(cfg) and cfg.partition == "voronoi" and cfg.robots > 1 and cfg.generators == "lloyd"


def warm_cache(cfg) -> bool:
    """Compile the mission's kernels into numba's on-disk cache where it is cold (a fresh
    checkout); a warm cache is only read from its index files. Returns whether the mission uses
    the compiled kernels (the launcher then loads them before its first fork)."""
    if not uses_kernels(cfg):
        return False
    if not cached():
        # local: 10 ms of CPU the CLI would pay before it starts the launcher (agents/cli/run.py)
        from agents.planning.mcts import warm_kernel

        warm_kernel()
    if uses_lloyd_kernel(cfg) and not cached(LLOYD_MODULE, LLOYD_FUNCTIONS):
        from agents.planning.partition import warm_lloyd  # local: likewise

        warm_lloyd()
    return True


def launcher_args(warm: bool) -> list[str]:
    """The launcher's command-line arguments for what it does before its first fork."""
    args = []
    for mod in LAUNCHER_PRELOAD:
        args += ["--preload", mod]
    if warm:
        for spec in KERNEL_INITS:
            args += ["--init", spec]
    return args


def preload(modules=(), then=None) -> threading.Thread:
    """Import `modules` (names), then call `then`, on a daemon thread; returns the thread. An
    import in progress is waited for by any other import of the same module, never run twice;
    a failure is left for the code that needs the module to report."""
    def load():
        try:
            for name in modules:
                importlib.import_module(name)
            if then is not None:
                then()
        except Exception:  # noqa: BLE001 - the importer that needs it says what is wrong
            pass

    t = threading.Thread(target=load, name="preload", daemon=True)
    t.start()
    return t


def preload_summary() -> threading.Thread:
    """The runner, once its fleet is up: the final fit's and mission.png's imports while the robots fly."""
    return preload(SUMMARY_MODULES, then=figure_and_canvas)


_MPL_LOCK = threading.Lock()


def figure_and_canvas():
    """matplotlib's Figure and Agg canvas, the first import in a process made without building
    the documentation of every artist class's generated ``set()``.

    At import, each of matplotlib's ~100 Artist subclasses builds its ``set()`` method's
    signature and docstring by inspecting every setter's docstring (``Artist.__init_subclass__``
    -> ``_update_set_signature_and_docstring`` -> ``kwdoc``): 0.2-0.3 s of CPU of the 0.5-0.7 s
    that importing the figure costs, for text a plotting process never reads. For that one import
    the hook only marks ``set()`` as generated (which ``__init_subclass__`` checks) and is then
    put back, so classes defined later are as usual; ``set()`` itself takes the same keywords
    (it never reads its signature), and the pictures are the same bytes (tests/test_pictures.py).
    Where matplotlib already is imported, or its internals differ from what this expects, it is
    imported as usual."""
    # local: matplotlib's figure and canvas cost 0.4-0.6 s of CPU; only a process that draws pays it
    with _MPL_LOCK:
        if "matplotlib.figure" not in sys.modules:
            try:
                import matplotlib.artist as artist

                hook = artist.Artist.__dict__.get("_update_set_signature_and_docstring")
            except Exception:  # noqa: BLE001 - the usual import below reports a broken matplotlib
                hook = None
            if isinstance(hook, classmethod):
                def mark_generated(cls):
                    cls.set._autogenerated_signature = True

                artist.Artist._update_set_signature_and_docstring = classmethod(mark_generated)
                try:
                    import matplotlib.backends.backend_agg  # noqa: F401
                    import matplotlib.figure  # noqa: F401
                finally:
                    artist.Artist._update_set_signature_and_docstring = hook
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    return Figure, FigureCanvasAgg
