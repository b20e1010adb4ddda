"""Where an experiment's trials run: here (one at a time, or a spawn pool of `--jobs`), or on a
Dask distributed cluster (`--scheduler tcp://HOST:PORT`, the optional extra `[cluster]`).

Every runner yields ``(task, result, error)`` as trials finish, in any order; the experiment
sorts them itself, so where and in what order trials ran never changes the numbers.

On a cluster each trial is one task (`agents.experiments.trials.run_trial`, the task dict carries
the configuration and the TrueGP kernel). A fleet of robot processes runs as a process group
that dies with its worker (trials.py), so run workers with one thread each
(`dask worker tcp://HOST:PORT --nthreads 1`) to run one fleet at a time per worker process. A
worker that is lost mid-trial has its task retried by the scheduler (`retries`); the experiment
counts each trial once, by its key.
"""

from __future__ import annotations

import multiprocessing as mp

from agents.plan.config import ConfigError
from agents.experiments.trials import run_trial

#: how often the scheduler retries a task whose worker was lost
RETRIES = 2
#: seconds to reach the scheduler
CONNECT_TIMEOUT_S = 5


def _safe(task: dict):
    """run_trial, with a failure returned rather than raised (for the pool)."""
    try:
        return task, run_trial(task), None
    except Exception as e:  # noqa: BLE001 - a failing trial is recorded, the others go on
        return task, None, f"{type(e).__name__}: {e}"


def run_local(tasks: list[dict], jobs: int = 1):
    if jobs > 1:
        with mp.get_context("spawn").Pool(jobs) as pool:
            yield from pool.imap_unordered(_safe, tasks)
    else:
        for t in tasks:
            yield _safe(t)


def connect(address: str):
    """A Dask client of the scheduler at `address`; ConfigError (exit 2) if the extra is missing
    or nothing answers there."""
    try:
        from distributed import Client
    except ImportError:
        raise ConfigError("--scheduler needs Dask: pip install 'hotspot-swarm[cluster]' "
                          "(or: pip install 'dask[distributed]')") from None
    if not address.startswith(("tcp://", "tls://", "inproc://", "ws://", "wss://")):
        raise ConfigError(f"--scheduler: expected tcp://HOST:PORT, got {address!r}")
    try:
        return Client(address, timeout=CONNECT_TIMEOUT_S)
    except (OSError, TimeoutError) as e:
        raise ConfigError(f"--scheduler: no Dask scheduler answered at {address} within {CONNECT_TIMEOUT_S} s "
                          f"({type(e).__name__})") from None


def run_cluster(tasks: list[dict], client):
    from distributed import as_completed

    from agents.experiments.trials import trial_key

    futures = {client.submit(run_trial, t, key=f"trial-{trial_key(t)}", retries=RETRIES, pure=False): t
               for t in tasks}
    for fut in as_completed(futures):
        task = futures[fut]
        if fut.status == "finished":
            yield task, fut.result(), None
        else:
            e = fut.exception()
            yield task, None, f"{type(e).__name__}: {e}"
