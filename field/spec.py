"""Field specs, the strings users type: `synthetic`, `chlorophyll:PATH` (NEO CSV), `grid:PATH.npz`.

`load_field(spec)` returns the field, cached per spec (and, for files, per resolved path, size and
modification time, so an edited file is reloaded). Every bad spec or unreadable or malformed file
raises `FieldSpecError` (field/errors.py), a ValueError with a one-line message naming the file and the problem.
"""
from __future__ import annotations

import os
from pathlib import Path

from field.errors import FieldSpecError


SPEC_FORMS = "synthetic, chlorophyll:PATH (NASA NEO CSV) or grid:PATH.npz"

_CACHE: dict = {}


def load_field(spec: str):
    """The Field a spec names (see the module docstring). Raises FieldSpecError."""
    if not isinstance(spec, str):
        raise FieldSpecError(f"a field spec must be a string ({SPEC_FORMS}), got {spec!r}")
    s = spec.strip()
    kind, sep, arg = s.partition(":")
    kind = kind.strip().lower()
    if kind == "synthetic" and not sep:
        key = ("synthetic",)
        if key not in _CACHE:
            from field.synthetic import SyntheticField
            _CACHE[key] = SyntheticField()
        return _CACHE[key]
    if kind not in ("chlorophyll", "grid") or not sep:
        raise FieldSpecError(f"unknown field spec {spec!r}; expected {SPEC_FORMS}")
    if not arg:
        raise FieldSpecError(f"field spec {spec!r} names no file; expected {kind}:PATH")
    path = Path(os.path.expanduser(arg))
    try:
        st = path.stat()
    except OSError:
        raise FieldSpecError(f"{path}: no such file (from field spec {spec!r})") from None
    if not path.is_file():
        raise FieldSpecError(f"{path}: not a regular file (from field spec {spec!r})")
    key = (kind, str(path.resolve()), st.st_size, st.st_mtime_ns)
    if key not in _CACHE:
        # imported here: loading a file is the only case that needs the interpolation code
        from field.interpolated import load_neo_csv, load_npz
        _CACHE[key] = load_neo_csv(path) if kind == "chlorophyll" else load_npz(path)
    return _CACHE[key]
