"""A small on-disk cache for expensive per-field results (fine-grid extrema, hotspots).

Every robot process of a mission loads the same field; without a cache each would repeat the
520 x 520 evaluation, the local refinements and the prominence sweep (~0.5 s of CPU each).
Entries are keyed by the field's digest, written atomically, and a corrupt or foreign entry
is ignored and rewritten. Location: the directory :func:`set_cache_dir` names (the programs set
it from $HOTSPOT_CACHE: agents/system/environment.py), else ~/.cache/hotspot-swarm/.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path


#: where entries go; None: default_dir()
_dir: Path | None = None


def default_dir() -> Path:
    return Path.home() / ".cache" / "hotspot-swarm"


def set_cache_dir(path) -> None:
    """The cache's directory from now on in this process (None: ~/.cache/hotspot-swarm/)."""
    global _dir
    _dir = Path(path) if path else None


def cache_dir() -> Path:
    return _dir if _dir is not None else default_dir()


def read(name: str) -> dict | None:
    try:
        d = json.loads((cache_dir() / name).read_text(encoding="utf-8"))
        return d if isinstance(d, dict) else None
    except (OSError, ValueError):
        return None


def write(name: str, record: dict) -> None:
    path = cache_dir() / name
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            json.dump(record, f)
        os.replace(tmp, path)
    except OSError:
        pass  # an unwritable cache only costs a recomputation next time
