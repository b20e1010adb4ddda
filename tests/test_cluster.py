"""Experiments that outgrow one machine: a real Dask scheduler and two workers, each
its own process on loopback, run a small experiment that equals the local run; an experiment
killed mid-way resumes and equals an uninterrupted one; a failing trial is recorded and the
experiment exits 1 after writing."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from comms.session import free_tcp_port
from tests.conftest import hotspot_cmd

DASK = Path(sys.executable).parent / "dask"
needs_dask = pytest.mark.skipif(not DASK.exists(), reason="the [cluster] extra (dask, distributed) is not installed")


def experiment(tmp_path, name, *args, check=True):
    p = subprocess.run(hotspot_cmd("experiment", *args, "--out", str(tmp_path / name), "--json"),
                       capture_output=True, text=True, timeout=300)
    if check:
        assert p.returncode == 0, p.stderr[-3000:]
    return p


def science(doc):
    """results and paired, without the timings (which live apart)."""
    res = {m: {k: v for k, v in r.items() if k != "wall_s"} for m, r in doc["results"].items()}
    return res, doc["paired"], doc["fields"], doc["seeds"]


@pytest.fixture(scope="module")
def cluster():
    """`dask scheduler` and two `dask worker --nthreads 1`, as their own process groups."""
    port = free_tcp_port()
    addr = f"tcp://127.0.0.1:{port}"
    procs = [subprocess.Popen([str(DASK), "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)]
    try:
        for _ in range(2):
            procs.append(subprocess.Popen([str(DASK), "worker", addr, "--nthreads", "1", "--no-dashboard"],
                                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True))
        from distributed import Client

        with Client(addr, timeout=60) as c:
            c.wait_for_workers(2, timeout=120)
        yield addr
    finally:
        for p in procs:
            try:
                os.killpg(p.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            p.wait()


@needs_dask
def test_a_dask_cluster_runs_the_same_experiment_as_this_machine(cluster, tmp_path):
    small = ["table4", "--fields", "bumps:3-4", "--budget", "20", "--epoch-steps", "5"]
    local = json.loads(experiment(tmp_path, "local", *small, "--in-process").stdout)
    remote = json.loads(experiment(tmp_path, "remote", *small, "--in-process", "--scheduler", cluster).stdout)
    assert science(local) == science(remote)
    assert len(local["fields"]) == 2 and local["failures"] == remote["failures"] == []
    # one fleet of robot processes on a worker: a whole `hotspot run` in its process group
    fleet = ["table4", "--trials", "1", "--methods", "Voronoi", "--budget", "15", "--epoch-steps", "5"]
    a = json.loads(experiment(tmp_path, "fleet-local", *fleet).stdout)
    b = json.loads(experiment(tmp_path, "fleet-remote", *fleet, "--scheduler", cluster).stdout)
    assert science(a) == science(b) and a["results"]["Voronoi"]["terminal_regret_pct"]["n"] == 1


def test_an_experiment_killed_mid_way_resumes_and_equals_an_uninterrupted_one(tmp_path):
    args = ["table1", "--trials", "6", "--budget", "60"]
    ref = json.loads(experiment(tmp_path, "ref", *args).stdout)
    out = tmp_path / "killed"
    p = subprocess.Popen(hotspot_cmd("experiment", *args, "--out", str(out), "--json"), stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL, start_new_session=True)
    store = out / "trials.jsonl"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and p.poll() is None:
        if store.exists() and len(store.read_text().splitlines()) >= 3:
            break
        time.sleep(0.02)  # polling a file another process writes (no event to wait on)
    os.killpg(p.pid, signal.SIGKILL)
    p.wait()
    done = len(store.read_text().splitlines())
    assert 3 <= done < 12, "the experiment was not killed mid-way"
    r = subprocess.run(hotspot_cmd("experiment", *args, "--out", str(out), "--json", "--resume"), capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert f"resuming: {done} done, {12 - done} to run" in r.stderr
    assert science(json.loads(r.stdout)) == science(ref)
    # another experiment's file is refused
    bad = subprocess.run(hotspot_cmd("experiment", "table1", "--trials", "6", "--budget", "50", "--out", str(out),
                                     "--resume"), capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "is from another experiment" in bad.stderr and len(bad.stderr.splitlines()) == 1


def test_a_failing_trial_is_recorded_and_the_others_go_on(tmp_path):
    # a field that is zero everywhere: its TrueGP kernel cannot be fitted, in every trial
    grid = tmp_path / "zero.npz"
    lon, lat = np.linspace(-155.5, -129.5, 20), np.linspace(9.0, 35.0, 20)
    np.savez(grid, lon=lon, lat=lat, values=np.zeros((20, 20)))
    p = experiment(tmp_path, "fails", "table1", "--trials", "2", "--budget", "20", "--field", f"grid:{grid}",
                   check=False)
    assert p.returncode == 1, p.stderr[-2000:]
    doc = json.loads(p.stdout)
    assert [(f["method"], f["seed"]) for f in doc["failures"]] == [("BST", 0), ("BST", 1), ("TrueGP-MCTS", 0),
                                                                    ("TrueGP-MCTS", 1)]
    assert all("identically zero" in f["error"] for f in doc["failures"])
    assert json.loads((tmp_path / "fails" / "results.json").read_text())["failures"] == doc["failures"]
    assert "4 of 4 trials failed" in p.stderr


@needs_dask
def test_an_unreachable_scheduler_is_one_line_and_exit_2(tmp_path):
    p = experiment(tmp_path, "none", "table1", "--trials", "1", "--budget", "10", "--scheduler",
                   f"tcp://127.0.0.1:{free_tcp_port()}", check=False)
    assert p.returncode == 2 and "no Dask scheduler answered" in p.stderr.strip().splitlines()[-1]
    assert len([ln for ln in p.stderr.splitlines() if ln.startswith("hotspot:")]) == 1
