"""The Python API (README's example, run as written) and `hotspot export`: the files read back with
pandas and xarray agree with summary.json and with the MCAP files themselves."""

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from agents.robot import digest_of
from conftest import hotspot_cmd

ROOT = Path(__file__).resolve().parents[1]
pd = pytest.importorskip("pandas")
xr = pytest.importorskip("xarray")


def readme_api_example() -> str:
    text = (ROOT / "README.md").read_text()
    block = text.split("## Python API", 1)[1]
    return re.search(r"```python\n(.*?)```", block, re.S).group(1)


@pytest.fixture(scope="module")
def api_run(tmp_path_factory):
    """The README's API example, executed as it is written, in a scratch directory."""
    cwd = tmp_path_factory.mktemp("api")
    here = os.getcwd()
    os.chdir(cwd)
    try:
        ns = {}
        exec(compile(readme_api_example(), "README.md (Python API)", "exec"), ns)
    finally:
        os.chdir(here)
    return cwd, ns


def test_the_readme_api_example_runs_and_returns_typed_results(api_run):
    cwd, ns = api_run
    from agents import api

    res, run, study = ns["res"], ns["run"], ns["study"]
    assert isinstance(res, api.MissionResult) and isinstance(run, api.Run) and isinstance(study, api.ExperimentResult)
    summary = json.loads((cwd / "runs" / "nb" / "summary.json").read_text())
    assert res.exit_code == 0 and res.summary == summary and res.hotspot == tuple(summary["hotspot"])
    samples, paths, post = ns["samples"], ns["paths"], ns["post"]
    assert isinstance(samples, pd.DataFrame) and list(samples.columns[:7]) == [
        "robot", "origin", "seq", "t", "lon", "lat", "value"]
    assert len(samples) == sum(r["samples_taken"] for r in summary["robots"]) == 2 * 30
    assert len(paths) == 2 * 30 and set(paths["robot"]) == {0, 1}
    assert post["mean"].dims == ("time", "lat", "lon")
    assert isinstance(ns["events"], pd.DataFrame)
    assert set(study.results) == {"BST", "TrueGP-MCTS"} and study.trials == 2 and not study.failures
    assert "BST - TrueGP-MCTS" in study.table()
    arrays = run.samples(as_frame=False)  # without pandas: the same columns as numpy arrays
    assert isinstance(arrays["seq"], np.ndarray) and np.array_equal(arrays["seq"], samples["seq"].to_numpy())


def test_export_round_trip_against_summary_and_mcap(api_run, tmp_path):
    cwd, _ = api_run
    mission = cwd / "runs" / "nb"
    p = subprocess.run(hotspot_cmd("export", str(mission), "--out", str(tmp_path / "x")), capture_output=True,
                       text=True, cwd=ROOT)
    assert p.returncode == 0, p.stderr
    summary = json.loads((mission / "summary.json").read_text())
    csv = pd.read_csv(tmp_path / "x" / "samples.csv")
    pq = pd.read_parquet(tmp_path / "x" / "samples.parquet")
    assert list(pq.columns) == list(csv.columns) and len(pq) == len(csv)
    assert np.array_equal(pq[["origin", "seq", "t"]].to_numpy(), csv[["origin", "seq", "t"]].to_numpy())
    assert np.array_equal(pq[["lon", "lat", "value"]].to_numpy(), csv[["lon", "lat", "value"]].to_numpy())
    # the exported samples are the fleet's dataset, value for value: the robots' own digest
    rows = {(int(r.origin), int(r.seq)): (int(r.t), r.lon, r.lat, r.value) for r in pq.itertuples()}
    assert {digest_of(rows)} == {r["dataset_digest"] for r in summary["robots"]}
    paths = pd.read_csv(tmp_path / "x" / "paths.csv")
    last = paths[paths.t == paths.t.max()].sort_values("robot")
    final = pq[pq.t == pq.t.max()].sort_values("robot")
    assert np.array_equal(last[["lon", "lat"]].to_numpy(), final[["lon", "lat"]].to_numpy())
    ds = xr.open_dataset(tmp_path / "x" / "posterior.nc")
    assert ds["mean"].dims == ("time", "lat", "lon") and ds.attrs["Conventions"] == "CF-1.8"
    assert ds["lat"].attrs["units"] == "degrees_north" and ds["lon"].attrs["units"] == "degrees_east"
    assert ds["time"].attrs["units"] == "steps" and ds["mean"].attrs["units"] == "1"
    assert list(ds["time"].values) == [0, 10, 20, 30]
    # against the MCAP file itself: robot 0's last recorded posterior grid, decoded independently
    from logs.reader import read_messages

    from logs import grid_pb

    grids = [grid_pb.decode(m.data) for m in read_messages(mission / "robot-0.mcap", "/robot/0/std")]
    import base64

    raw = np.frombuffer(base64.b64decode(grids[-1]["data"]), "<f4").reshape(130, 130)
    assert np.array_equal(ds["std"].values[-1], raw.astype(np.float64))
    assert float(ds["std"].values[-1].mean()) < float(ds["std"].values[0].mean())  # it learned


def test_export_without_the_extra_exits_2_with_the_install_line(api_run, tmp_path):
    cwd, _ = api_run
    fake = tmp_path / "nopandas" / "pandas"
    fake.mkdir(parents=True)
    (fake / "__init__.py").write_text("raise ModuleNotFoundError(\"No module named 'pandas'\", name='pandas')\n")
    env = dict(os.environ, PYTHONPATH=f"{tmp_path / 'nopandas'}{os.pathsep}{ROOT}")
    p = subprocess.run([sys.executable, "-m", "agents.cli", "export", str(cwd / "runs" / "nb"), "--out",
                        str(tmp_path / "x")], capture_output=True, text=True, cwd=ROOT, env=env)
    assert p.returncode == 2, p.stderr
    assert p.stderr.startswith("hotspot: error: ") and "pip install 'hotspot-swarm[export]'" in p.stderr
    assert len(p.stderr.splitlines()) == 1


def test_replay_report_draws_the_run_figure_and_info_reads_a_directory(api_run, tmp_path):
    cwd, _ = api_run
    mission = cwd / "runs" / "nb"
    p = subprocess.run(hotspot_cmd("replay", "report", str(mission), "--out", str(tmp_path / "rep")),
                       capture_output=True, text=True, cwd=ROOT)
    assert p.returncode == 0, p.stderr
    assert (tmp_path / "rep" / "mission.png").read_bytes() == (mission / "mission.png").read_bytes()
    p = subprocess.run(hotspot_cmd("replay", "info", str(mission), "--json"), capture_output=True, text=True, cwd=ROOT)
    assert p.returncode == 0, p.stderr
    d = json.loads(p.stdout)
    assert set(d) == {"mission.mcap", "robot-0.mcap", "robot-1.mcap"}
