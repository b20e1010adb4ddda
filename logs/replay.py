"""`hotspot replay info | play | report | recover`: look into, re-publish and analyse recordings.

`report` rebuilds a mission offline from its MCAP files alone: the configuration and seed
(/mission/config), the true field as the metrics use it (/mission/field: truth on the grid,
range, argmax, hotspots, TrueGP kernel), every robot's samples with their true values
(/robot/<id>/sample), paths (/robot/<id>/step), cells (/robot/<id>/surface), final datasets
(/robot/<id>/final) and comms events. It then runs the very functions the live run ran
(agents/programs/outcome.py) on the very same numbers, so its metrics equal summary.json's exactly.
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass, field as dfield
from pathlib import Path

import numpy as np

from logs.reader import RecordingError, open_recording


# ---------------------------------------------------------------------- a field from a recording
class RecordedField:
    """The true field as recorded: exactly what the metrics read (truth on the grid, range,
    argmax, hotspots). `values` answers for grid points only, which is all the metrics ask
    (x_hat is always a grid point; sample truths come from the robots' sample records)."""

    def __init__(self, rec: dict):
        from field.box import Box
        from field.grid import Grid

        b = rec["box"]
        self.name = rec["name"]
        self.box = Box(b["lon_min"], b["lon_max"], b["lat_min"], b["lat_max"])
        self._grid = Grid(np.asarray(rec["lon"], float), np.asarray(rec["lat"], float))
        self._truth = np.asarray(rec["truth"], float)
        self.f_max, self.f_min = float(rec["f_max"]), float(rec["f_min"])
        self.range = self.f_max - self.f_min
        self.argmax = np.asarray(rec["argmax"], float)
        self._hotspots = np.asarray(rec["hotspots"], float)
        self.true_hyper = rec.get("true_hyper")
        self._index = {(float(x), float(y)): i for i, (x, y) in enumerate(self._grid.points)}

    def grid(self, n: int = 130):
        if n != self._grid.lon.size:
            raise RecordingError(f"the recording holds a {self._grid.lon.size}-point grid, not {n}")
        return self._grid

    def truth(self, n: int = 130):
        self.grid(n)
        return self._truth

    def hotspots(self, k: int = 4):
        return self._hotspots[:k]

    def values(self, pts):
        pts = np.asarray(pts, float).reshape(-1, 2)
        try:
            return np.array([self._truth[self._index[(float(x), float(y))]] for x, y in pts])
        except KeyError:
            raise RecordingError("the recorded field answers only at its grid points") from None


# ---------------------------------------------------------------------- loading
@dataclass
class MissionRecord:
    files: list[Path]
    config: dict | None = None
    field: dict | None = None
    steps: dict[int, list[dict]] = dfield(default_factory=dict)
    samples: dict[tuple[int, int], dict] = dfield(default_factory=dict)
    surfaces: dict[int, list[dict]] = dfield(default_factory=dict)
    events: dict[int, list[dict]] = dfield(default_factory=dict)
    finals: dict[int, dict] = dfield(default_factory=dict)
    incomplete: list[str] = dfield(default_factory=list)


def _files(path: Path) -> list[Path]:
    if path.is_dir():
        files = sorted(path.glob("robot-*.mcap")) + sorted(path.glob("mission.mcap"))
        if not files:
            raise RecordingError(f"{path}: no robot-*.mcap or mission.mcap in this directory")
        return files
    if not path.exists():
        raise RecordingError(f"{path}: no such file or directory")
    return [path]


def load_mission(path) -> MissionRecord:
    path = Path(path)
    mr = MissionRecord(_files(path))
    for f in mr.files:
        rec = open_recording(f)
        if not rec.report.complete:
            mr.incomplete.append(f"{f.name}: {rec.report.error} ({rec.report.lost_bytes} bytes lost)")
        for m in rec.messages():
            topic = m.topic
            if not topic.startswith("/"):
                continue
            try:
                obj = json.loads(m.data)
            except (ValueError, UnicodeDecodeError):
                continue
            parts = topic.split("/")
            if topic == "/mission/config":
                mr.config = mr.config or obj
            elif topic == "/mission/field":
                mr.field = mr.field or obj
            elif parts[1] == "robot" and len(parts) >= 4:
                rid, kind = int(parts[2]), parts[3]
                if kind == "step":
                    mr.steps.setdefault(rid, []).append(obj)
                elif kind == "sample":
                    mr.samples[(int(obj["origin"]), int(obj["seq"]))] = obj
                elif kind == "surface":
                    mr.surfaces.setdefault(rid, []).append(obj)
                elif kind == "event":
                    mr.events.setdefault(rid, []).append(obj)
                elif kind == "final":
                    mr.finals[rid] = obj
    if mr.config is None or mr.field is None:
        raise RecordingError(f"{path}: no /mission/config or /mission/field record (not a robot log?)")
    return mr


# ---------------------------------------------------------------------- report
def rebuild(mr: MissionRecord) -> dict:
    """The live run's science result, from the recordings alone."""
    from agents.programs.config import MissionConfig
    from agents.gp.hyper import Hyper
    from agents.programs.outcome import mission_outcome, pooled_curve

    cfg = MissionConfig.from_dict(mr.config)
    fld = RecordedField(mr.field)
    if not mr.finals:
        raise RecordingError("no robot's final record: the mission did not finish (try the robots' own logs)")
    base = mr.finals[min(mr.finals)]
    rows = np.asarray(base["samples"], float).reshape(-1, 6)
    try:
        tv = np.array([mr.samples[(int(o), int(s))]["true_value"] for o, s in rows[:, :2]])
    except KeyError as e:
        raise RecordingError(f"sample {e} of the final dataset has no sample record (a robot log is missing)") \
            from None
    th = Hyper.from_dict(mr.field["true_hyper"])
    noise = th.noise_std
    res = mission_outcome(fld, rows, tv, th, noise, cfg.grid_n, cfg.detect_radius)
    res["curves"] = pooled_curve(fld, rows, tv, th, cfg.n_steps, cfg.grid_n)
    res["robots"] = [{"id": rid, "alive": True, "samples_taken": f.get("samples_taken"),
                      "dataset_size": f.get("dataset_size"), "dataset_digest": f.get("dataset_digest"),
                      "hotspot": f.get("hotspot")} for rid, f in sorted(mr.finals.items())]
    dead = sorted(set(range(cfg.robots)) - set(mr.finals))
    res["robots"] += [{"id": rid, "alive": False} for rid in dead]
    res["mission"] = cfg.mission
    res["config"] = mr.config
    res["incomplete_files"] = mr.incomplete
    return res


def report_main(a) -> int:
    from logs.info import info

    path = Path(a.path)
    mr = load_mission(path)
    res = rebuild(mr)
    links = {}
    for f in mr.files:
        if f.name.startswith("robot-"):
            links.update(info(f).get("links", {}))
    res["comms"] = {"links": dict(sorted(links.items()))}
    out = Path(a.out) if a.out else (path if path.is_dir() else path.parent) / "report"
    out.mkdir(parents=True, exist_ok=True)
    _plots(mr, res, out)
    (out / "report.json").write_text(json.dumps(res, indent=2) + "\n")
    if a.json:
        sys.stdout.write(json.dumps(res, indent=2) + "\n")
    else:
        m = res["metrics"]
        print(f"mission {res['mission']}: hotspot ({res['hotspot'][0]:.2f}, {res['hotspot'][1]:.2f})")
        for k, v in m.items():
            print(f"  {k:28s} {v:10.4f}")
        print(f"  detect times {res['detect_times']}")
        for w in mr.incomplete:
            print(f"  incomplete: {w}")
        print(f"  wrote {out}/report.json, paths.png, curves.png")
    return 0


def _plots(mr: MissionRecord, res: dict, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from agents.programs.outcome import METRIC_KEYS
    from agents.planning.partition import voronoi_labels

    fr = mr.field
    lon, lat = np.asarray(fr["lon"]), np.asarray(fr["lat"])
    truth = np.asarray(fr["truth"]).reshape(lat.size, lon.size)
    # Paths, and the cells each robot computed at the middle surfacing.
    fig, axes = plt.subplots(1, 2, figsize=(13, 5.5))
    for ax, title in zip(axes, ("paths over the true field", "cells at mid-mission (robot 0's view)")):
        ax.imshow(truth, origin="lower", extent=[lon[0], lon[-1], lat[0], lat[-1]], cmap="viridis")
        ax.set_title(title)
        ax.set_xlabel("lon")
        ax.set_ylabel("lat")
    for rid, steps in sorted(mr.steps.items()):
        p = np.array([s["pos"] for s in steps])
        axes[0].plot(p[:, 0], p[:, 1], "-", lw=1.2, label=f"robot {rid}")
    axes[0].plot(*res["hotspot"], "r*", ms=14, label="reported")
    axes[0].legend(fontsize=7)
    surf = mr.surfaces.get(0, [])
    if len(surf) > 1 and surf[len(surf) // 2].get("generators"):
        s = surf[len(surf) // 2]
        g = np.asarray(s["generators"])
        pts = np.column_stack([np.tile(lon, lat.size), np.repeat(lat, lon.size)])
        lab = voronoi_labels(pts, g).reshape(lat.size, lon.size)
        axes[1].contour(lon, lat, lab, levels=np.arange(len(g)) + 0.5, colors="w", linewidths=1)
        axes[1].plot(g[:, 0], g[:, 1], "wx", ms=9)
        axes[1].set_title(f"cells robot 0 computed at t = {s['t']}")
    fig.tight_layout()
    fig.savefig(out / "paths.png", dpi=90)
    plt.close(fig)
    fig, axes = plt.subplots(1, 4, figsize=(18, 4))
    for ax, k in zip(axes, METRIC_KEYS):
        c = res["curves"][k]
        ax.plot(np.arange(1, len(c) + 1), c)
        ax.set_title(k)
        ax.set_xlabel("mission time")
    fig.tight_layout()
    fig.savefig(out / "curves.png", dpi=90)
    plt.close(fig)


# ---------------------------------------------------------------------- play
def play_main(a) -> int:
    """Re-publish recorded messages in mission-time order over Zenoh, `rate` mission-time units
    per second, under `prefix` (default 'replay'), so nothing live is touched. Several files (a
    mission directory) are merged and every message goes out once (logs/timeline.py). With
    ``--foxglove [HOST:]PORT`` the recordings are served to Foxglove instead (logs/playback.py)."""
    if getattr(a, "foxglove", None):
        from logs.playback import serve_main

        return serve_main(a)
    from comms.session import open_session
    from logs.timeline import raw_timeline

    if not a.rate > 0:
        raise ValueError(f"--rate must be > 0, got {a.rate}")
    topics = set(a.topics) if a.topics else None
    msgs = [m for m in raw_timeline(a.files) if topics is None or m.topic in topics]
    if not msgs:
        raise RecordingError(f"{' '.join(map(str, a.files))}: no messages to play"
                             + (f" on {sorted(topics)}" if topics else ""))
    prefix = a.prefix.strip("/")
    listen = [a.listen] if a.listen else ["tcp/127.0.0.1:0"]
    with open_session(listen, a.connect or None) as s:
        while True:
            t0 = time.monotonic()
            sent = 0
            for m in msgs:
                t = m.t_ns / 1e9
                if t < a.start_offset:
                    continue
                due = t0 + (t - a.start_offset) / a.rate
                delay = due - time.monotonic()
                if delay > 0:
                    time.sleep(delay)  # pacing playback in mission time
                s.put(f"{prefix}/{m.topic.strip('/')}" if prefix else m.topic.strip("/"), m.data)
                sent += 1
            sys.stderr.write(f"replay: published {sent} messages under {prefix or '(no prefix)'}/\n")
            if not a.loop:
                break
    return 0


# ---------------------------------------------------------------------- dispatch
def replay_main(a) -> int:
    if a.replay_cmd == "info":
        from logs.info import format_info, info

        d = info(a.file)
        sys.stdout.write((json.dumps(d, indent=2) if a.json else format_info(d)) + "\n")
        return 0
    if a.replay_cmd == "report":
        return report_main(a)
    if a.replay_cmd == "play":
        return play_main(a)
    if a.replay_cmd == "recover":
        from logs.reader import recover

        r = recover(a.file, a.out)
        print(f"recovered {r.messages} messages to {a.out}" + ("" if r.complete else f"; lost: {r.error}, "
                                                              f"{r.lost_bytes} bytes"))
        return 0
    return 1
