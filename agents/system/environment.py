"""What the programs take from and give to the process environment; nothing below them reads it.

The rooms below the programs (comms/, logs/, field/, the brain) read no environment variable:
what they need is an argument or a configuration entry. The entry points (the CLI first of all,
the Python API, an experiment trial on a cluster worker) call :func:`from_environment` once:

- one BLAS thread (``OPENBLAS_NUM_THREADS`` and its siblings default to 1, inherited by every
  child process): every robot is its own process, so a multithreaded BLAS in each of them
  oversubscribes the machine (measured on 2 cores under load: Cholesky of 350 x 350 took 311 ms
  with OpenBLAS's default threads, 1.5 ms with one). The variables only act before numpy
  loads; :func:`one_blas_thread` limits an already loaded BLAS too (threadpoolctl);
- ``HOTSPOT_CACHE``: the on-disk cache's directory (field/cache.py), else ~/.cache/hotspot-swarm/;
- the variables that decide floating-point code paths, for the recordings' provenance
  (logs/provenance.py `NUMERICS_ENV`);
- Zenoh's receive runtime (:func:`size_zenoh_runtime`, ``ZENOH_RUNTIME``): see comms/session.py
  for why each process asks for one RX worker per possible peer.
"""

from __future__ import annotations

import contextlib
import os

#: the variables that set the BLAS and OpenMP thread counts (read when numpy loads)
BLAS_THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
#: the directory of the on-disk cache (field/cache.py), when set
CACHE_VAR = "HOTSPOT_CACHE"

#: the fewest RX runtime workers a process asks Zenoh for (Zenoh's own default is 2); enough for a
#: process that does not know the fleet's size (recorder, router) to lose up to 7 peers at once
RX_WORKERS_MIN = 8
#: where we note the `ZENOH_RUNTIME` value we set, to tell it from one the user set
_OURS_ENV = "HOTSPOT_ZENOH_RUNTIME"
_rx_workers = 0


def from_environment() -> None:
    """Apply the environment to this process (module docstring): one BLAS thread unless the
    user set a count, and the cache directory. Idempotent."""
    for var in BLAS_THREAD_VARS:
        os.environ.setdefault(var, "1")
    from field import cache
    from logs import provenance

    env = os.environ.get(CACHE_VAR)
    cache.set_cache_dir(env or None)
    provenance.set_numerics_env(os.environ)  # what a recording's provenance names


@contextlib.contextmanager
def one_blas_thread():
    """One BLAS thread within the block, whatever loaded numpy first (threadpoolctl): the Python
    API's and an experiment trial's guarantee, where the variables may have come too late."""
    from_environment()  # the variables, for a numpy loaded inside the block
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        yield


def size_zenoh_runtime(peers: int | None = None) -> None:
    """Ask Zenoh for an RX runtime with a worker per possible peer (comms/session.py's docstring):
    a dead peer's lingering close then holds one worker, never all of them. `peers`: how many
    other processes this one may have transports to (None: unknown, :data:`RX_WORKERS_MIN`).
    Zenoh reads ``ZENOH_RUNTIME`` once, when its runtime starts (the first transport), so this is
    called before a process's first session; a value the user set is left alone, ours inherited
    by a child process is replaced by the child's own."""
    global _rx_workers
    current = os.environ.get("ZENOH_RUNTIME")
    if current is not None and current != os.environ.get(_OURS_ENV):
        return  # the user's own runtime settings
    _rx_workers = max(_rx_workers, RX_WORKERS_MIN, peers or 0)  # only grows: Zenoh reads it once
    value = f"(rx: (worker_threads: {_rx_workers}))"
    os.environ["ZENOH_RUNTIME"] = os.environ[_OURS_ENV] = value
