"""The pictures: `replay report` draws exactly what `run` drew (mission.png, and links.png for a
fleet with faults), and study curves carry the 95 % interval of the mean."""

import subprocess

import numpy as np

from agents.experiments.experiments import mean_interval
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


_DRAW = """
import sys, numpy as np
if sys.argv[1] == "usual":
    import matplotlib.figure  # imported as usual: the hook then stays out
from agents.results import mission_plot
import matplotlib.artist as artist
lon, lat = np.linspace(0, 4, 30), np.linspace(10, 13, 20)
truth = np.add.outer(np.sin(lat), np.cos(lon))
mission_plot.plot_mission(sys.argv[2], lon, lat, truth, truth * 0.9, std=np.abs(truth) * 0.1,
                          paths=[np.array([[0.5, 10.5], [1.0, 11.0], [1.5, 11.2]])],
                          generators=[[1.0, 11.0], [3.0, 12.0]], box=(0, 4, 10, 13), hotspot=[1.0, 11.0],
                          true_hotspot=[0.0, 11.5], curves={"rmse_pct": [3.0, 2.0, 1.0]}, detect_times=[2, None],
                          title="t")
mission_plot.plot_links(sys.argv[2] + ".links.png", {"0->1": {"sent": 4, "delivered": 3, "dropped": 1, "late": 0}}, 2)
doc = (artist.Artist.__dict__["_update_set_signature_and_docstring"].__func__.__doc__ or "")
print("restored" if "signature of the set function" in doc else "hooked")
from matplotlib.lines import Line2D
print("documented" if "linewidth" in (Line2D.set.__doc__ or "") else "bare")
"""


def test_matplotlib_imported_without_the_set_docs_draws_the_same_bytes(tmp_path):
    """mission.png and links.png drawn after the hooked import (mission_plot._figure_and_canvas)
    are the same bytes as after the usual import; matplotlib's own method is put back."""
    import sys

    outs = {}
    for mode in ("hooked", "usual"):
        png = tmp_path / f"{mode}.png"
        p = subprocess.run([sys.executable, "-c", _DRAW, mode, str(png)], capture_output=True, text=True)
        assert p.returncode == 0, p.stderr
        outs[mode] = (png.read_bytes(), (tmp_path / f"{mode}.png.links.png").read_bytes(), p.stdout.split())
    assert outs["hooked"][:2] == outs["usual"][:2]
    assert outs["hooked"][2] == ["restored", "bare"]  # the hook was used, then put back
    assert outs["usual"][2] == ["restored", "documented"]
