"""What every recording says about where it came from: MCAP Metadata records and the field's
source as an Attachment, so `mcap info`, Foxglove and `hotspot replay info` show them without
reading a single message.

Metadata records (all values strings, as MCAP requires):

==================  ==================================================================
name                keys
==================  ==================================================================
hotspot.versions    ``hotspot-swarm``, ``eclipse-zenoh``, ``mcap``, ``numpy``, ``scipy``,
                    ``numba``, ``python``
hotspot.process     ``role`` (robot, recorder, runner), ``host``, ``pid``, ``argv``, ``robot``
hotspot.mission     ``mission``, ``robots``, ``seed``, ``field``, ``config`` (the whole
                    configuration as JSON)
hotspot.field       ``spec``, ``name``, ``digest`` (field.base digest of the truth on the
                    130 x 130 grid), ``source`` (the data file, or ``spec``)
hotspot.numerics    what decides the last bits of the floating-point results (``numerics()``):
                    ``blas`` (threadpoolctl's report: library, version, the kernel it
                    selected, threads, as JSON), ``numpy_blas`` (numpy's build
                    configuration), ``numpy_simd`` (numpy's baseline and the dispatched SIMD
                    levels this processor runs, as JSON), ``machine``, ``cpu`` (model name),
                    ``numba_cpu`` (the CPU numba compiles for), ``env`` (OPENBLAS_CORETYPE,
                    NPY_DISABLE_CPU_FEATURES, ... where set, as JSON)
hotspot.recording   recorder files: ``filtered`` (true/false), ``topics``, ``exclude``,
                    ``complete_mission`` (false when a filter dropped anything it could)
==================  ==================================================================

Attachment (the recorder's ``mission.mcap``): ``field-source/<file name>`` with the bytes of the
data file the field was read from (``chlorophyll:PATH``, ``grid:PATH.npz``), or
``field-source/spec.txt`` holding the spec itself for a field computed from its spec alone
(``synthetic``, seeded families).
"""

from __future__ import annotations

import json
import os
import platform
import socket
import sys
import time
from functools import lru_cache
from importlib import metadata as importlib_metadata
from pathlib import Path

_MEDIA = {".csv": "text/csv", ".npz": "application/x-npz", ".tif": "image/tiff", ".tiff": "image/tiff",
          ".txt": "text/plain", ".json": "application/json"}


def _version(dist: str) -> str:
    try:
        return importlib_metadata.version(dist)
    except importlib_metadata.PackageNotFoundError:
        return "not installed"


def versions() -> dict[str, str]:
    """The versions a recording names (a copy: callers may change it)."""
    return dict(_versions())


@lru_cache(maxsize=1)
def _versions() -> dict[str, str]:
    # looked up once per process: reading the installed packages' metadata costs ~12 ms a time,
    # paid by every robot log of every in-process trial otherwise
    return {"hotspot-swarm": _version("hotspot-swarm"), "eclipse-zenoh": _version("eclipse-zenoh"),
            "mcap": _version("mcap"), "numpy": _version("numpy"), "scipy": _version("scipy"),
            "numba": _version("numba"), "python": sys.version.split()[0]}


#: environment variables that change which floating-point code paths run
NUMERICS_ENV = ("OPENBLAS_CORETYPE", "OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "NPY_DISABLE_CPU_FEATURES",
                "NPY_ENABLE_CPU_FEATURES", "NUMBA_CPU_NAME", "GLIBC_TUNABLES")
#: their values in this process, as its entry point gave them (set_numerics_env): this module
#: reads no environment (agents/system/environment.py reads it for every entry point)
_numerics_env: dict[str, str] = {}


def set_numerics_env(env) -> None:
    """Record the numerics variables of `env` (a mapping, the process's environment) for
    :func:`numerics`."""
    global _numerics_env
    _numerics_env = {k: str(env[k]) for k in NUMERICS_ENV if k in env}


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.partition(":")[2].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def numerics() -> dict:
    """What decides the last bits of a result here (docs/fields.md, "Reproducible across
    machines"): the BLAS/LAPACK libraries loaded and the kernel each selected for this processor
    (threadpoolctl; OpenBLAS picks by processor at run time), numpy's BLAS build and SIMD levels,
    the processor, the CPU numba compiles for, and the environment variables that override these.
    JSON-able. The BLAS libraries are those loaded at the call (scipy's own OpenBLAS appears once
    scipy.linalg is imported); threadpoolctl takes ~2 ms a call, the rest is looked up once."""
    import numpy  # noqa: F401  (loaded, so that its OpenBLAS is named)

    try:
        from threadpoolctl import threadpool_info

        blas = [{k: str(i.get(k)) for k in ("internal_api", "version", "architecture", "num_threads",
                                            "threading_layer", "prefix") if i.get(k) is not None}
                | {"file": Path(str(i.get("filepath", ""))).name} for i in threadpool_info()
                if i.get("user_api") == "blas"]
    except Exception as e:  # threadpoolctl missing or failing: say so rather than fail a run
        blas = [{"error": f"threadpoolctl: {type(e).__name__}: {e}"}]
    numba_cpu = "numba not loaded"
    if "numba" in sys.modules:  # only where already loaded: its import costs ~0.5 s
        try:
            import llvmlite.binding as ll
            from numba.core import config as numba_config

            numba_cpu = str(numba_config.CPU_NAME or ll.get_host_cpu_name())
        except Exception as e:
            numba_cpu = f"unknown ({type(e).__name__})"
    env = dict(_numerics_env)
    return {"blas": blas} | json.loads(json.dumps(_numerics_static())) | {"numba_cpu": numba_cpu, "env": env}


@lru_cache(maxsize=1)
def _numerics_static() -> dict:
    import numpy as np

    try:
        cfg = np.show_config(mode="dicts")
        b = cfg["Build Dependencies"]["blas"]
        numpy_blas = f"{b.get('name')} {b.get('version')}"
        simd = {k: cfg["SIMD Extensions"].get(k) for k in ("baseline", "found")}
    except Exception as e:  # numpy < 1.26 has no mode="dicts"
        numpy_blas, simd = f"unknown ({type(e).__name__})", {}
    return {"numpy_blas": numpy_blas, "numpy_simd": simd, "machine": platform.machine(),
            "cpu": _cpu_model()}


def numerics_record() -> dict[str, str]:
    """numerics() as an MCAP Metadata record (string values)."""
    return {k: v if isinstance(v, str) else json.dumps(v, sort_keys=True) for k, v in numerics().items()}


def process(role: str, robot: int | None = None) -> dict[str, str]:
    d = {"role": role, "host": socket.gethostname(), "pid": str(os.getpid()), "argv": " ".join(sys.argv)[:2000]}
    if robot is not None:
        d["robot"] = str(robot)
    return d


def mission(cfg: dict) -> dict[str, str]:
    """From the configuration as a dict (MissionConfig.to_json, or its asdict)."""
    return {"mission": str(cfg.get("mission", "")), "robots": str(cfg.get("robots", "")),
            "seed": str(cfg.get("seed", "")), "field": str(cfg.get("field", "")),
            "wire": str(cfg.get("wire", "json")),
            "config": json.dumps(cfg, sort_keys=True, default=str)}


def source_file(spec: str) -> Path | None:
    """The data file a field spec reads (``KIND:PATH`` naming an existing file), else None."""
    kind, sep, arg = str(spec).partition(":")
    if not sep or not arg:
        return None
    p = Path(os.path.expanduser(arg.split(",")[0]))
    return p if p.is_file() else None


def field(spec: str, fld=None) -> dict[str, str]:
    src = source_file(spec)
    d = {"spec": str(spec), "source": str(src) if src else "spec"}
    if fld is not None:
        d["name"] = str(fld.name)
        d["digest"] = str(fld.digest())
    return d


def field_attachment(spec: str) -> tuple[str, str, bytes]:
    """(name, media type, bytes) of the field's source (module docstring)."""
    src = source_file(spec)
    if src is None:
        return "field-source/spec.txt", "text/plain", (str(spec) + "\n").encode()
    return f"field-source/{src.name}", _MEDIA.get(src.suffix.lower(), "application/octet-stream"), src.read_bytes()


def write(log, role: str, cfg: dict | None = None, fld=None, robot: int | None = None) -> None:
    """The standard metadata records into ``log`` (a logs.writer.McapLog)."""
    log.metadata("hotspot.versions", versions())
    log.metadata("hotspot.process", process(role, robot))
    log.metadata("hotspot.numerics", numerics_record())
    if cfg is not None:
        log.metadata("hotspot.mission", mission(cfg))
        log.metadata("hotspot.field", field(cfg.get("field", ""), fld))


def attach_field(log, spec: str) -> None:
    name, media, data = field_attachment(spec)
    log.attachment(name, data, media, time.time_ns())
