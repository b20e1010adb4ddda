"""Is the compiled MCTS search already in numba's on-disk cache? Answered without importing numba.

`hotspot run` compiles the search once, before it spawns its robots, so that a fresh checkout
compiles once instead of once per robot (agents/planning/mcts.py `warm_kernel`). With a warm cache
that call only imports numba and loads the cached search, about 0.35 s of CPU plus 0.5 s of
interpreter teardown at the runner's exit, on the fleet's critical path (the robots start after
it). `cached()` reads numba's cache index files instead (a few milliseconds): the index of each
cached function (`<module>.<function>-<line>.py<XY>.nbi` in the module's `__pycache__`, or under
`NUMBA_CACHE_DIR`) starts with the numba version that wrote it, then the source stamp (the
sha256 of the module's source, numba >= 0.61) and the compiled overloads. The cache is taken as
warm when, for every cached function of the module, an index of this numba version holds this
source's stamp and at least one overload. Anything unexpected answers False (the runner then
warms as before), so a wrong answer can only cost a compile in the robots, never a wrong result:
numba itself validates what it loads.
"""

from __future__ import annotations

import hashlib
import io
import os
import pickle
import sys
from pathlib import Path

#: the module holding the compiled search, and its cached functions
KERNEL_MODULE = Path(__file__).resolve().parents[1] / "planning" / "mcts_kernel.py"
FUNCTIONS = ("search", "pairwise_sum")
#: the compiled Lloyd iteration (agents/planning/partition.py) and its cached function
LLOYD_MODULE = KERNEL_MODULE.with_name("lloyd_kernel.py")
LLOYD_FUNCTIONS = ("cell_sums",)


class _Stub:
    """Stands for any class named in the index's pickle (numba types): never resolved."""

    def __init__(self, *a, **k):
        pass

    def __setstate__(self, state):
        pass

    def __call__(self, *a, **k):
        return _Stub()


class _Unpickler(pickle.Unpickler):
    def find_class(self, module, name):
        return _Stub


def _cache_dirs(src: Path) -> list[Path]:
    dirs = []
    env = os.environ.get("NUMBA_CACHE_DIR")
    if env:
        sub = src.parent
        dirs.append(Path(env) / f"{sub.name}_{hashlib.sha1(str(sub).encode()).hexdigest()}")
    dirs.append(src.parent / "__pycache__")
    return dirs


def cached(src: Path = KERNEL_MODULE, functions=FUNCTIONS) -> bool:
    try:
        ver = _numba_version()
        stamp = hashlib.sha256(src.read_bytes()).digest()
    except Exception:
        return False
    tag = f"py{sys.version_info[0]}{sys.version_info[1]}"
    for d in _cache_dirs(src):
        if all(_fresh(d, src.stem, fn, tag, ver, stamp) for fn in functions):
            return True
    return False


def _numba_version() -> str:
    """numba.__version__ (versioneer's `_version.py` beside its `__init__`), without importing it."""
    import importlib.util
    import json
    import re

    spec = importlib.util.find_spec("numba")
    text = (Path(spec.origin).parent / "_version.py").read_text()
    return json.loads(re.search(r"version_json = '\'\'(.*?)'\'\'", text, re.S).group(1))["version"]


def _fresh(d: Path, stem: str, fn: str, tag: str, ver: str, stamp: bytes) -> bool:
    try:
        for idx in d.glob(f"{stem}.{fn}-*.{tag}.nbi"):
            with open(idx, "rb") as f:
                if pickle.load(f) != ver:
                    continue
                data = f.read()
            got = _Unpickler(io.BytesIO(data)).load()
            if isinstance(got, tuple) and len(got) == 2 and got[0] == stamp and got[1]:
                return True
    except Exception:
        return False
    return False
