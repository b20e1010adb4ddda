"""A mission read back from its MCAP files: what `hotspot replay report` rebuilds from.

`load_mission(path)` reads a mission directory (robot-*.mcap, mission.mcap) or one file: the
configuration and seed (/mission/config), the true field as the metrics use it (/mission/field:
truth on the grid, range, argmax, hotspots, TrueGP kernel), every robot's samples with their
true values (/robot/<id>/sample), paths (/robot/<id>/step), cells (/robot/<id>/surface), final
datasets (/robot/<id>/final) and comms events. `RecordedField` answers what the metrics ask of a
field from that record alone. The science itself is rebuilt by agents/results/report.py.
"""

from __future__ import annotations

from dataclasses import dataclass, field as dfield
from pathlib import Path

import numpy as np

from logs import grid_pb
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
        self.units = rec.get("units")  # recordings before the key: None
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
    surfaces: dict[int, list[dict]] = dfield(default_factory=dict)  # each with "mean"/"std" grids where recorded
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
            obj = grid_pb.load(m.schema_name, m.data)  # JSON, or a protobuf grid
            if obj is None:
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
                elif kind in ("mean", "std") and len(parts) == 4 and mr.surfaces.get(rid):
                    # written right after its surface record, under the same lock (logs/robotlog.py)
                    mr.surfaces[rid][-1].setdefault("grids", {})[kind] = obj
                elif kind == "event":
                    mr.events.setdefault(rid, []).append(obj)
                elif kind == "final":
                    mr.finals[rid] = obj
    if mr.config is None or mr.field is None:
        raise RecordingError(f"{path}: no /mission/config or /mission/field record (not a robot log?)")
    return mr
