"""Field specs, the strings users type.

| spec | field |
|---|---|
| `synthetic` | the paper's 4-maxima field, reconstructed (field/synthetic.py) |
| `chlorophyll:PATH` | a NASA NEO chlorophyll file: float GeoTIFF, palette GeoTIFF or CSV (field/chlorophyll.py) |
| `chlorophyll:builtin` | the shipped crop of a real 8-day file (field/data/README.md) |
| `chlorophyll:builtin-YYYY-MM` | the shipped crops of four real monthly files: 2015-08, 2015-11, 2016-02, 2016-03 |
| `grid:PATH.npz` | a user's grid: arrays lon (W), lat (H), values (H x W) (field/interpolated.py) |
| `gp:SEED[,lengthscale=L]` | a seeded draw of a zero-mean SE-kernel GP (field/random_fields.py) |
| `bumps:SEED[,k=K]` | K >= 4 seeded random Gaussian bumps (field/random_fields.py) |

`load_field(spec)` returns the field, cached per spec within the process (random families per
canonical parameters, so `gp:3` and `gp:3,lengthscale=5` are one object; files per resolved path,
size and modification time, so an edited file is reloaded). Every bad spec or unreadable or
malformed file raises `FieldSpecError` (field/errors.py), a ValueError with a one-line message
naming the spec or the file. A file literally named `builtin` (or `builtin-2015-08`, ...) is
`chlorophyll:./builtin`.
"""
from __future__ import annotations

import math
import os
import re
from pathlib import Path

from field.errors import FieldSpecError

SPEC_FORMS = ("synthetic, chlorophyll:PATH (NASA NEO GeoTIFF or CSV), chlorophyll:builtin[-YYYY-MM], "
              "grid:PATH.npz, gp:SEED[,lengthscale=L] or bumps:SEED[,k=K]")

_CACHE: dict = {}
_SEED = re.compile(r"[0-9]{1,19}")


def _family_args(spec: str, kind: str, arg: str) -> tuple[int, dict[str, str]]:
    """SEED and the key=value options of `gp:`/`bumps:` specs (syntax only)."""
    seed_s, *opts = [p.strip() for p in arg.split(",")]
    if not seed_s:
        raise FieldSpecError(f"field spec {spec!r} names no seed; expected {kind}:SEED with SEED "
                             f"a non-negative integer")
    if not _SEED.fullmatch(seed_s):
        raise FieldSpecError(f"field spec {spec!r}: SEED must be a non-negative integer, got "
                             f"{seed_s!r}")
    options: dict[str, str] = {}
    for o in opts:
        key, eq, val = (x.strip() for x in o.partition("="))
        if not key or not eq or not val:
            raise FieldSpecError(f"field spec {spec!r}: option {o!r} must be NAME=VALUE")
        if key in options:
            raise FieldSpecError(f"field spec {spec!r}: option {key!r} given twice")
        options[key] = val
    return int(seed_s), options


def _gp(spec: str, arg: str):
    from field.random_fields import DEFAULT_LENGTHSCALE, LENGTHSCALE_RANGE, GPField

    seed, opts = _family_args(spec, "gp", arg)
    unknown = sorted(set(opts) - {"lengthscale"})
    if unknown:
        raise FieldSpecError(f"field spec {spec!r}: unknown option {unknown[0]!r}; gp takes "
                             f"lengthscale=L")
    lo, hi = LENGTHSCALE_RANGE
    ls = DEFAULT_LENGTHSCALE
    if "lengthscale" in opts:
        try:
            ls = float(opts["lengthscale"])
        except ValueError:
            ls = math.nan
        if not (math.isfinite(ls) and lo <= ls <= hi):
            raise FieldSpecError(f"field spec {spec!r}: lengthscale must be a number of degrees "
                                 f"in [{lo:g}, {hi:g}], got {opts['lengthscale']!r}")
    key = ("gp", seed, ls)
    if key not in _CACHE:
        _CACHE[key] = GPField(seed, ls)
    return _CACHE[key]


def _bumps(spec: str, arg: str):
    from field.random_fields import DEFAULT_K, K_RANGE, BumpsField

    seed, opts = _family_args(spec, "bumps", arg)
    unknown = sorted(set(opts) - {"k"})
    if unknown:
        raise FieldSpecError(f"field spec {spec!r}: unknown option {unknown[0]!r}; bumps takes "
                             f"k=K")
    lo, hi = K_RANGE
    k = DEFAULT_K
    if "k" in opts:
        k = int(opts["k"]) if re.fullmatch(r"[0-9]{1,3}", opts["k"]) else -1
        if not lo <= k <= hi:
            raise FieldSpecError(f"field spec {spec!r}: k must be an integer in [{lo}, {hi}] "
                                 f"(at least four hotspots), got {opts['k']!r}")
    key = ("bumps", seed, k)
    if key not in _CACHE:
        _CACHE[key] = BumpsField(seed, k)
    return _CACHE[key]


def load_field(spec: str):
    """The Field a spec names (see the module docstring). Raises FieldSpecError."""
    if not isinstance(spec, str):
        raise FieldSpecError(f"a field spec must be a string ({SPEC_FORMS}), got {spec!r}")
    s = spec.strip()
    kind, sep, arg = s.partition(":")
    kind, arg = kind.strip().lower(), arg.strip()
    if kind == "synthetic" and not sep:
        key = ("synthetic",)
        if key not in _CACHE:
            from field.synthetic import SyntheticField
            _CACHE[key] = SyntheticField()
        return _CACHE[key]
    if kind == "gp" and sep:
        return _gp(spec, arg)
    if kind == "bumps" and sep:
        return _bumps(spec, arg)
    if kind not in ("chlorophyll", "grid") or not sep:
        raise FieldSpecError(f"unknown field spec {spec!r}; expected {SPEC_FORMS}")
    if not arg:
        raise FieldSpecError(f"field spec {spec!r} names no file; expected {kind}:PATH")
    name = None
    if kind == "chlorophyll":
        from field.chlorophyll import BUILTIN_FILES, builtin_path
    if kind == "chlorophyll" and arg in BUILTIN_FILES:
        path, name = builtin_path(arg), f"chlorophyll:{arg}"
    else:
        path = Path(os.path.expanduser(arg))
    try:
        st = path.stat()
    except OSError:
        raise FieldSpecError(f"{path}: no such file (from field spec {spec!r})") from None
    if not path.is_file():
        raise FieldSpecError(f"{path}: not a regular file (from field spec {spec!r})")
    key = (kind, str(path.resolve()), st.st_size, st.st_mtime_ns, name)
    if key not in _CACHE:
        if kind == "chlorophyll":
            from field.chlorophyll import load_chlorophyll
            _CACHE[key] = load_chlorophyll(path, name=name)
        else:
            from field.interpolated import load_npz
            _CACHE[key] = load_npz(path)
    return _CACHE[key]
