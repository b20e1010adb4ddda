"""Shared fixtures. Missions write under pytest's tmp_path; the TrueGP cache goes to a per-session dir."""

import os
import sys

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
