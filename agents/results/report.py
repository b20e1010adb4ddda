"""`hotspot replay report`: a mission's science rebuilt from its MCAP files alone.

It runs the very functions the live run ran (agents/results/outcome.py) on the very numbers
the robots recorded (logs/mission_record.py), so its metrics equal summary.json's exactly.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from agents.gp.hyper import Hyper
from agents.plan.config import MissionConfig
from agents.results.outcome import METRIC_KEYS, held_times, mission_science, pooled_curve
from agents.results.summary import mission_averages
from field import samples
from logs.info import info
from logs.mission_record import MissionRecord, RecordedField, load_mission
from logs.reader import RecordingError


def rebuild(mr: MissionRecord) -> dict:
    """The live run's science result, from the recordings alone."""
    cfg = MissionConfig.from_dict(mr.config)
    fld = RecordedField(mr.field)
    if not mr.finals:
        raise RecordingError("no robot's final record: the mission did not finish (try the robots' own logs)")
    base_id = min(mr.finals)
    base = mr.finals[base_id]
    rows = samples.as_rows(base["samples"])
    try:
        tv = np.array([mr.samples[(int(o), int(s))]["true_value"] for o, s in rows[:, :2]])
    except KeyError as e:
        raise RecordingError(f"sample {e} of the final dataset has no sample record (a robot log is missing)") \
            from None
    # as the live run (agents/results/summary.py): what the reporting robot used, no oracle
    last = Hyper.from_dict(base["hyper"])
    res = mission_science(fld, rows, tv, last, last.noise_std, cfg.grid_n, cfg.detect_radius)
    used = last
    if cfg.gp != "true":
        used = {int(s["t"]): Hyper.from_dict(s["hyper"]) for s in mr.steps.get(base_id, [])} or last
    held = None
    if cfg.robots > 1:  # as the live run: the combined GP as the reporting robot held it
        held = held_times(rows, cfg.n_steps, cfg.epoch_steps, mr.surfaces.get(base_id, []) if cfg.faults else None)
    res["curves"] = pooled_curve(fld, rows, tv, used, cfg.n_steps, cfg.grid_n, held)
    res["curves_basis"] = (f"combined GP held by robot {base_id} after each surfacing" if held is not None
                           else "the robot's own GP at each mission time")
    res["metrics"].update(mission_averages(res["curves"]))
    res["robots"] = [{"id": rid, "alive": True, "samples_taken": f.get("samples_taken"),
                      "dataset_size": f.get("dataset_size"), "dataset_digest": f.get("dataset_digest"),
                      "hotspot": f.get("hotspot")} for rid, f in sorted(mr.finals.items())]
    dead = sorted(set(range(cfg.robots)) - set(mr.finals))
    res["robots"] += [{"id": rid, "alive": False} for rid in dead]
    res["mission"] = cfg.mission
    res["config"] = mr.config
    res["incomplete_files"] = mr.incomplete
    return res


def report_main(path, out=None, as_json: bool = False) -> int:
    """`hotspot replay report PATH [--out DIR] [--json]`."""
    path = Path(path)
    mr = load_mission(path)
    res = rebuild(mr)
    links = {}
    for f in mr.files:
        if f.name.startswith("robot-"):
            links.update(info(f).get("links", {}))
    res["comms"] = {"links": dict(sorted(links.items()))}
    out = Path(out) if out else (path if path.is_dir() else path.parent) / "report"
    out.mkdir(parents=True, exist_ok=True)
    _plots(mr, res, out)
    (out / "report.json").write_text(json.dumps(res, indent=2) + "\n")
    if as_json:
        sys.stdout.write(json.dumps(res, indent=2) + "\n")
    else:
        m = res["metrics"]
        print(f"mission {res['mission']}: hotspot ({res['hotspot'][0]:.2f}, {res['hotspot'][1]:.2f})")
        for k, v in m.items():
            print(f"  {k:28s} {v:10.4f}")
        print(f"  detect times {res['detect_times']}")
        for w in mr.incomplete:
            print(f"  incomplete: {w}")
        print(f"  wrote {out}/report.json, mission.png")
    return 0


def _plots(mr: MissionRecord, res: dict, out: Path) -> None:
    """mission.png, exactly as `hotspot run` draws it (agents/results/mission_plot.py), from the
    same numbers rebuilt from the recordings: the reporting robot's final dataset and last cells,
    the final fit, the curves, the paths (its start, then its samples by sequence)."""
    from agents.results.mission_plot import mission_png
    from agents.plan.setups import default_starts

    cfg = MissionConfig.from_dict(mr.config)
    fld = RecordedField(mr.field)
    base_id = min(mr.finals)
    last = (mr.surfaces.get(base_id) or [{}])[-1]
    gens = last.get("generators") or None
    report = {"samples": mr.finals[base_id]["samples"],
              "cells": {"generators": gens, "ids": sorted(int(k) for k in (last.get("positions") or {}))}}
    rows = samples.as_rows(report["samples"])
    starts = default_starts(cfg, fld.box)
    paths = []
    for rid in range(cfg.robots):
        sel = rows[rows[:, samples.ORIGIN] == rid]
        sel = sel[np.argsort(sel[:, samples.SEQ])]
        paths.append([list(starts[rid])] + sel[:, samples.XY].tolist())
    mission_png(out / "mission.png", cfg, fld, report, dict(res, paths=paths))
