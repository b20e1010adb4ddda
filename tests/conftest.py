"""Shared fixtures. Missions write under pytest's tmp_path; the TrueGP cache goes to a per-session dir."""

import os
import sys
from pathlib import Path

# One BLAS thread, as every hotspot entry point asks for (agents/system/environment.py), even in
# a test file that imports numpy before agents.
from agents.system.environment import from_environment  # noqa: E402

from_environment()

import pytest  # noqa: E402


@pytest.fixture(scope="session", autouse=True)
def _cache_dir(tmp_path_factory):
    os.environ.setdefault("HOTSPOT_CACHE", str(tmp_path_factory.mktemp("hotspot-cache")))
    from_environment()  # this process's cache directory; subprocesses read the variable
    yield


def hotspot_cmd(*args):
    """The CLI as a real subprocess (python -m agents.cli), as users run it."""
    return [sys.executable, "-m", "agents.cli", *args]


def proc_argv(pid) -> list[str]:
    """A process's command line as words: /proc/PID/cmdline is NUL-separated for an exec'd
    process and one string for a robot the launcher forked (it sets its title with
    setproctitle). OSError if the process has gone."""
    return Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace").replace("\0", " ").split()
