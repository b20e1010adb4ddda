"""Shared fixtures. Missions write under pytest's tmp_path; the TrueGP cache goes to a per-session dir."""

import os
import sys

import pytest


@pytest.fixture(scope="session", autouse=True)
def _cache_dir(tmp_path_factory):
    os.environ.setdefault("HOTSPOT_CACHE", str(tmp_path_factory.mktemp("hotspot-cache")))
    yield


def hotspot_cmd(*args):
    """The CLI as a real subprocess (python -m agents.programs.cli), as users run it."""
    return [sys.executable, "-m", "agents.programs.cli", *args]
