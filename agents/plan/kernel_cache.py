"""TrueGP hyperparameters of a field, fitted once (agents/gp/truegp.py) and cached.

Results are cached in-process (by field digest and n) and on disk as JSON in ``cache_dir``, else
field/cache.py's directory (``$HOTSPOT_CACHE``, else ``~/.cache/hotspot-swarm/``): every robot process of a mission, and every
trial of an experiment on the same field, then reuses one fit. Files are written atomically (temp
file + os.replace); an unreadable or inconsistent file is ignored and rewritten; a cache
directory that cannot be written is not an error (the fit is just not kept).
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import re
import tempfile
from pathlib import Path

from agents.gp.hyper import Hyper
from agents.gp.truegp import FIT_VERSION, fit_field_hyper
from field import cache as field_cache

__all__ = ["true_hyper", "fitted", "prime", "cache_path"]

_MEMO: dict[tuple, tuple[float, tuple[float, float], float]] = {}


def _key(digest: str, n: int, kernel: str) -> tuple:
    return (digest, int(n)) if kernel == "se" else (digest, int(n), kernel)


def _cache_dir(cache_dir) -> Path:
    if cache_dir is not None:
        return Path(cache_dir)
    return field_cache.cache_dir()  # one cache directory (agents/system/environment.py sets it)


def cache_path(digest: str, n: int = 30, cache_dir=None, kernel: str = "se") -> Path:
    """Where the fit of a field with this digest (and kernel, when not SE) is cached."""
    safe = digest if re.fullmatch(r"[A-Za-z0-9_.-]{1,80}", digest) else \
        hashlib.sha256(digest.encode()).hexdigest()[:32]
    k = "" if kernel == "se" else f"-{kernel}"
    return _cache_dir(cache_dir) / f"true_hyper-v{FIT_VERSION}{k}-{safe}-n{int(n)}.json"


def _read(path: Path, digest: str, n: int, kernel: str = "se"):
    try:
        d = json.loads(path.read_text(encoding="utf-8"))
        if (d.get("version") != FIT_VERSION or d.get("digest") != digest or d.get("n") != n
                or d.get("kernel", "se") != kernel):
            return None
        h = Hyper(d["signal_std"], tuple(d["lengthscales"]), d["fit_noise_std"])
        return h.signal_std, h.lengthscales, h.noise_std
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return None


def _write(path: Path, record: dict) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as f:
                json.dump(record, f, indent=1)
            os.replace(tmp, path)
        except BaseException:
            try:
                os.unlink(tmp)
            except OSError:
                pass
            raise
    except OSError:
        pass  # a cache we cannot write only costs a refit next time


def _record(digest, n, kernel, s, ls, w, lml) -> dict:
    rec = {"version": FIT_VERSION, "digest": digest, "n": int(n), "signal_std": s, "lengthscales": list(ls),
           "fit_noise_std": w, "lml": lml}
    if kernel != "se":
        rec["kernel"] = kernel
    return rec


def fitted(field, n: int = 30, kernel: str = "se") -> tuple[float, tuple[float, float], float]:
    """The fit behind `true_hyper` (signal std, lengthscales, fit noise std), as a task carries it."""
    true_hyper(field, 1.0, n, kernel=kernel)
    return _MEMO[_key(str(field.digest()), n, kernel)]


def prime(field, fit, n: int = 30, cache_dir=None, kernel: str = "se") -> None:
    """Take a fit computed elsewhere (an experiment's client, for its workers): this process,
    and the robot processes it starts (through the disk cache), use it instead of fitting."""
    digest = str(field.digest())
    s, ls, w = float(fit[0]), (float(fit[1][0]), float(fit[1][1])), float(fit[2])
    _MEMO[_key(digest, n, kernel)] = (s, ls, w)
    path = cache_path(digest, n, cache_dir, kernel)
    if _read(path, digest, int(n), kernel) is None:
        _write(path, _record(digest, n, kernel, s, ls, w, None))


def true_hyper(field, noise_std: float, n: int = 30, cache_dir=None, kernel: str = "se") -> Hyper:
    """TrueGP hyperparameters of ``field``: the kernel (SE by default, or product Matern)
    fitted by maximum marginal likelihood on its noise-free n x n grid (noise variance floored
    at 1e-5), returned with the sensor's ``noise_std`` as the likelihood noise.

    field: any object with ``box`` (lon_min, lon_max, lat_min, lat_max, diagonal),
    ``values(pts) -> float[N]`` and ``digest() -> str``."""
    noise_std = float(noise_std)
    if not (math.isfinite(noise_std) and noise_std > 0):
        raise ValueError(f"true_hyper: noise_std must be positive and finite, got {noise_std}")
    n = int(n)
    digest = str(field.digest())
    key = _key(digest, n, kernel)
    fit = _MEMO.get(key)
    if fit is None:
        path = cache_path(digest, n, cache_dir, kernel)
        fit = _read(path, digest, n, kernel)
        if fit is None:
            s, ls, w, lml = fit_field_hyper(field, n, kernel)
            fit = (s, ls, w)
            _write(path, _record(digest, n, kernel, s, ls, w, lml))
        _MEMO[key] = fit
    s, ls, _ = fit
    return Hyper(s, ls, noise_std, kernel)
