"""agents/system/numba_cache.py: the runner's check that the compiled search is cached."""

import hashlib
import pickle
from pathlib import Path

from agents.system import numba_cache


def _index(d, stem, fn, version, stamp, overloads):
    d.mkdir(parents=True, exist_ok=True)
    tag = numba_cache.sys.version_info
    with open(d / f"{stem}.{fn}-12.py{tag[0]}{tag[1]}.nbi", "wb") as f:
        pickle.dump(version, f, protocol=-1)
        f.write(pickle.dumps((stamp, overloads), protocol=-1))


def test_fresh_index_of_every_function(tmp_path, monkeypatch):
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    src = tmp_path / "kern.py"
    src.write_text("x = 1\n")
    stamp = hashlib.sha256(src.read_bytes()).digest()
    ver = numba_cache._numba_version()
    pyc = tmp_path / "__pycache__"
    assert not numba_cache.cached(src, ("a", "b"))
    _index(pyc, "kern", "a", ver, stamp, {("sig",): "data"})
    assert not numba_cache.cached(src, ("a", "b"))  # b is not cached
    _index(pyc, "kern", "b", ver, stamp, {("sig",): "data"})
    assert numba_cache.cached(src, ("a", "b"))
    src.write_text("x = 2\n")  # the source changed: the stamps are stale
    assert not numba_cache.cached(src, ("a", "b"))


def test_other_version_or_empty_index(tmp_path, monkeypatch):
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    src = tmp_path / "kern.py"
    src.write_text("x = 1\n")
    stamp = hashlib.sha256(src.read_bytes()).digest()
    _index(tmp_path / "__pycache__", "kern", "a", "0.0.1", stamp, {("sig",): "data"})
    assert not numba_cache.cached(src, ("a",))
    _index(tmp_path / "__pycache__", "kern", "a", numba_cache._numba_version(), stamp, {})
    assert not numba_cache.cached(src, ("a",))
    (tmp_path / "__pycache__" / "kern.a-12.py311.nbi").write_bytes(b"garbage")
    assert not numba_cache.cached(src, ("a",))


def test_real_kernel_after_warming():
    from agents.planning.mcts import warm_kernel

    if warm_kernel():
        assert numba_cache.cached()


def test_numba_loads_the_search_without_cffi_and_cffi_still_imports():
    """agents/__init__.py hides cffi from numba's cffi support only: a fresh process that loads the
    compiled search never imports pycparser, and cffi itself still imports afterwards."""
    import subprocess
    import sys

    code = ("import sys, agents\n"
            "from agents.planning.mcts import warm_kernel\n"
            "warm_kernel()\n"
            "from numba.core.typing import cffi_utils\n"
            "assert 'pycparser' not in sys.modules and not cffi_utils.SUPPORTED\n"
            "import cffi\n"
            "assert cffi.FFI is not None\n"
            "print('ok')\n")
    p = subprocess.run([sys.executable, "-c", code], cwd=Path(__file__).resolve().parents[1],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0 and p.stdout.strip() == "ok", p.stderr
