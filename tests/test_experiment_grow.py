"""A study grows: `experiment --resume` with more --trials runs only the new trials, and the
result equals a study run with that many trials from the start (through the Python API, which
runs the CLI's experiment code without argparse)."""

from agents import api


def _science(r):  # wall times differ run to run; everything else is the science
    return ({m: {k: v for k, v in x.items() if k != "wall_s"} for m, x in r.results.items()},
            {p: {k: v for k, v in x.items() if k != "wall_s"} for p, x in r.paired.items()})


def test_resume_with_more_trials_runs_only_the_new_ones(tmp_path, capsys):
    kw = dict(budget=8, seed=4, in_process=True)
    api.run_experiment("table1", trials=1, out=tmp_path / "grown", **kw)
    capsys.readouterr()
    grown = api.run_experiment("table1", trials=2, out=tmp_path / "grown", resume=True, **kw)
    assert "resuming: 2 done, 2 to run" in capsys.readouterr().err
    fresh = api.run_experiment("table1", trials=2, out=tmp_path / "fresh", **kw)
    assert grown.seeds == fresh.seeds == [4, 5]
    assert _science(grown) == _science(fresh)
    assert all(v["n"] == 2 for m in grown.results.values() for k, v in m.items() if k != "wall_s")
