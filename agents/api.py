"""The Python API, for notebooks and scripts: the CLI's work with typed results and no argparse.

    from agents import api
    res = api.run_mission(robots=2, budget=30, seed=1, in_process=True, out="runs/nb")
    run = api.open_run(res.out)            # or any mission directory / MCAP file
    run.samples(), run.paths(), run.posterior(), run.events()
    study = api.run_experiment("table1", trials=2, budget=30, in_process=True)

`run_mission` builds the same `MissionConfig` as `hotspot run` (every keyword is a
configuration key, docs/configuration.md) and runs it through the same runner: in this process
over the in-memory network (`in_process=True`, any platform) or as robot processes over Zenoh
(Linux). `open_run` reads what a mission wrote (summary.json and the MCAP files) with the
readers `hotspot replay` uses. Tables come back as pandas DataFrames when pandas is installed
(the `export` extra), otherwise (or with `as_frame=False`) as dicts of numpy arrays; the
posterior as an xarray Dataset (dims time, lat, lon) or a dict of arrays likewise.
"""

from __future__ import annotations

import contextlib
import io
import json
from dataclasses import dataclass, field as dfield
from pathlib import Path
from typing import Any

import numpy as np

from agents.system.environment import one_blas_thread, size_zenoh_runtime

__all__ = ["MissionResult", "ExperimentResult", "Run", "run_mission", "run_experiment", "open_run"]


# ---------------------------------------------------------------------- results
@dataclass(frozen=True)
class MissionResult:
    """What `hotspot run` wrote: its exit code, output directory and summary.json."""

    exit_code: int
    out: Path
    summary: dict
    text: str = ""  # what the CLI would have printed on stdout

    @property
    def hotspot(self) -> tuple[float, float] | None:
        h = self.summary.get("hotspot")
        return None if h is None else (float(h[0]), float(h[1]))

    @property
    def true_hotspot(self) -> tuple[float, float]:
        h = self.summary["true_hotspot"]
        return float(h[0]), float(h[1])

    @property
    def metrics(self) -> dict[str, float]:
        return dict(self.summary.get("metrics") or {})

    @property
    def detect_times(self) -> list[int | None]:
        return list(self.summary.get("detect_times") or [])

    def open(self) -> "Run":
        return open_run(self.out)


@dataclass(frozen=True)
class ExperimentResult:
    """An experiment's JSON (the BRIEF's `experiment --json`), with its parts as attributes."""

    experiment: str
    trials: int
    seeds: list[int]
    results: dict
    paired: dict
    paper: dict
    failures: list
    out: Path
    doc: dict = dfield(repr=False, default_factory=dict)

    def table(self) -> str:
        """The tables `hotspot experiment show` prints."""
        from agents.results.results_tables import show_text

        return show_text(self.doc)


# ---------------------------------------------------------------------- running
def run_mission(*, in_process: bool = True, out=None, force: bool = False, faults: dict | str | Path | None = None,
                **config: Any) -> MissionResult:
    """Run one mission; `config` holds MissionConfig keys (robots, field, planner, gp, partition,
    budget, epoch_steps, seed, starts, ...), `faults` a faults-file dict or a TOML path. Bad
    input raises the same errors the CLI turns into exit 2 (ConfigError, FieldSpecError, ...)."""
    from agents.plan.config import MissionConfig
    from agents.plan.options import RunOptions
    from agents.mission.runner import run_mission as _run

    if faults is not None:
        from comms.faults import faults_from_dict, load_faults_toml

        fc = load_faults_toml(str(faults)) if isinstance(faults, (str, Path)) else faults_from_dict(faults)
        config["faults"] = fc  # parsed once: MissionConfig takes the FaultConfig as it is
    cfg = MissionConfig(**config).validated()
    out = Path(out) if out is not None else Path("runs") / cfg.mission
    opts = RunOptions(out=str(out), force=force, in_process=in_process)
    if not in_process:
        size_zenoh_runtime(cfg.robots + 1)  # as the CLI does: this process's peers, the robots and the recorder
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf), one_blas_thread():
        code = _run(cfg, opts)
    summary = json.loads((out / "summary.json").read_text())
    return MissionResult(exit_code=int(code), out=out, summary=summary, text=buf.getvalue())


def run_experiment(name: str, *, trials: int | None = None, seed: int = 0, in_process: bool = True,
                   jobs: int = 1, out=None, methods: list[str] | None = None, fields: str | None = None,
                   field: str | None = None, budget: int | None = None, epoch_steps: int | None = None,
                   resume: bool = False, scheduler: str | None = None) -> ExperimentResult:
    """Run `hotspot experiment NAME` and return its JSON as an ExperimentResult."""
    from agents.experiments.experiments import experiment_main
    from agents.plan.options import ExperimentOptions

    out = Path(out) if out is not None else Path("runs") / f"experiment-{name}"
    opts = ExperimentOptions(name=name, trials=trials, methods=methods, jobs=jobs, fields=fields, resume=resume,
                              scheduler=scheduler, seed=seed, field=field, budget=budget, epoch_steps=epoch_steps,
                              in_process=in_process, out=str(out))
    with contextlib.redirect_stdout(io.StringIO()), one_blas_thread():
        experiment_main(opts)
    doc = json.loads((out / "results.json").read_text())
    return ExperimentResult(experiment=doc["experiment"], trials=doc["trials"], seeds=doc["seeds"],
                            results=doc["results"], paired=doc.get("paired", {}), paper=doc.get("paper", {}),
                            failures=doc.get("failures", []), out=out, doc=doc)


# ---------------------------------------------------------------------- reading
def _frame(cols: dict[str, np.ndarray], as_frame: bool | None):
    if as_frame is False:
        return cols
    try:
        import pandas as pd
    except ImportError:
        if as_frame:
            raise ImportError("pandas is not installed: pip install 'hotspot-swarm[export]'") from None
        return cols
    return pd.DataFrame(cols)


@dataclass
class Run:
    """A mission as its files hold it (a directory from `hotspot run`, or MCAP files alone)."""

    path: Path
    summary: dict | None
    _record: Any = dfield(repr=False, default=None)

    @property
    def record(self):
        """The recordings read back (logs/mission_record.MissionRecord)."""
        if self._record is None:
            from logs.mission_record import load_mission

            self._record = load_mission(self.path)
        return self._record

    @property
    def config(self) -> dict:
        return dict(self.record.config)

    def samples(self, as_frame: bool | None = None):
        """Every sample the fleet took: robot (who measured it), origin, seq, t (mission step),
        lon, lat, value (the noisy measurement), true_value (the field there)."""
        from agents.results.export import sample_columns

        return _frame(sample_columns(self.record), as_frame)

    def paths(self, as_frame: bool | None = None):
        """Each robot's position after each step: robot, t, lon, lat, heading."""
        from agents.results.export import path_columns

        return _frame(path_columns(self.record), as_frame)

    def events(self, as_frame: bool | None = None):
        """Each robot's events (faults, rejections, surfacings' outcomes): robot, t, kind, epoch, peer, detail."""
        from agents.results.export import event_columns

        return _frame(event_columns(self.record), as_frame)

    def posterior(self, as_dataset: bool | None = None):
        """The fleet's posterior mean and std at each surfacing (the lowest-id robot that recorded
        it): an xarray Dataset (time, lat, lon) or a dict of arrays."""
        from agents.results.export import posterior_arrays, posterior_dataset

        arrays = posterior_arrays(self.record)
        if as_dataset is False:
            return arrays
        try:
            import xarray  # noqa: F401
        except ImportError:
            if as_dataset:
                raise ImportError("xarray is not installed: pip install 'hotspot-swarm[export]'") from None
            return arrays
        return posterior_dataset(arrays, self.record)


def open_run(path) -> Run:
    """A mission directory (summary.json beside the MCAP files) or one MCAP file."""
    path = Path(path)
    if not path.exists():
        from logs.reader import RecordingError

        raise RecordingError(f"{path}: no such file or directory")
    s = path / "summary.json" if path.is_dir() else None
    summary = json.loads(s.read_text()) if s is not None and s.exists() else None
    return Run(path=path, summary=summary)
