"""Shared fixtures. Missions write under pytest's tmp_path; the TrueGP cache goes to a per-session dir."""

import os
import sys
from pathlib import Path

# One BLAS thread, as every hotspot process asks for (agents/__init__.py), even in a test file
# that imports numpy before agents.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import pytest

import comms.messages

# A bug in the decoder must fail the test that finds it, not hide as a counted rejection.
comms.messages.RAISE_VALIDATOR_ERRORS = True


@pytest.fixture(scope="session", autouse=True)
def _cache_dir(tmp_path_factory):
    os.environ.setdefault("HOTSPOT_CACHE", str(tmp_path_factory.mktemp("hotspot-cache")))
    yield


def hotspot_cmd(*args):
    """The CLI as a real subprocess (python -m agents.programs.cli), as users run it."""
    return [sys.executable, "-m", "agents.programs.cli", *args]


def proc_argv(pid) -> list[str]:
    """A process's command line as words: /proc/PID/cmdline is NUL-separated for an exec'd
    process and one string for a robot the launcher forked (it sets its title with
    setproctitle). OSError if the process has gone."""
    return Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace").replace("\0", " ").split()
