"""The pictures: `replay report` draws exactly what `run` drew (mission.png, and links.png for a
fleet with faults), and study curves carry the 95 % interval of the mean."""

import subprocess

import numpy as np

from agents.programs.experiments import mean_interval
from conftest import hotspot_cmd


def test_report_draws_the_run_figures_and_a_faulty_fleet_gets_a_link_heat_map(tmp_path):
    out = tmp_path / "m"
    p = subprocess.run(hotspot_cmd("run", "--in-process", "--robots", "3", "--budget", "20", "--epoch-steps", "5",
                                   "--dropout", "0.4", "--seed", "5", "--out", str(out)), capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    p = subprocess.run(hotspot_cmd("replay", "report", str(out), "--out", str(tmp_path / "rep")), capture_output=True,
                       text=True)
    assert p.returncode == 0, p.stderr
    for name in ("mission.png", "links.png"):
        assert (tmp_path / "rep" / name).read_bytes() == (out / name).read_bytes(), name


def test_the_band_is_the_interval_of_the_mean_and_stays_inside_the_trials_values():
    rng = np.random.default_rng(1)
    c = np.abs(rng.normal(0.0, 5.0, size=(6, 40)))  # regret-like: never below 0, a wide spread
    lo, hi = mean_interval(c)
    m = c.mean(0)
    assert np.all(lo <= m) and np.all(m <= hi)
    assert np.all(lo >= c.min(0)) and np.all(hi <= c.max(0))  # never below 0, never above the worst trial
    assert np.all(hi - lo < c.max(0) - c.min(0))  # narrower than the trials' own range
    assert np.array_equal(mean_interval(c)[0], lo)  # seeded
