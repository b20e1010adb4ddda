"""A mission's recordings as one timeline in mission time, every message once, plus its view.

`raw_timeline(paths)` reads robot logs and the recorder's file and returns their messages in
mission-time order (a record's own ``t``; a record without one, such as a posterior grid, takes
the ``t`` of the record before it in its file), each message **once**: an envelope appears in
up to three files (the sender's ``/robot/i/tx/<kind>``, each receiver's ``/robot/j/rx/<kind>``,
the recorder's ``hotspot/<m>/<kind>/i``), always as the same bytes, so envelopes are keyed by
their bytes and served on the wire key ``hotspot/<mission>/<kind>/<sender>``; any other record
is keyed by (topic, bytes) (``/mission/config`` and ``/mission/field`` are in every robot log).
Recorded Foxglove views that the live view rebuilds (``/robot/<id>/location``, ``scene``,
``log``, ``/mission/log``) and live telemetry (``.../viz/...`` keys) are left out: the view built
by `view_timeline` from the same records replaces them, so replay shows exactly what live shows.

`view_timeline(records)` feeds `logs.view.MissionView` from the records (poses from steps,
cells and links from surfaces, the lowest-id robot's posterior per surfacing, events, the
result from the robots' finals) and returns its messages.
"""

from __future__ import annotations

import base64
import json
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from comms import wire_binary
from logs import grid_pb, schemas
from logs.mission_files import MISSION_RECORDING, ROBOT_LOGS, recordings
from logs.reader import RecordingError, open_recording
from logs.view import FieldInfo, MissionView

_ENVELOPE_TOPIC = re.compile(r"/robot/(0|[1-9][0-9]*)/(tx|rx)/[A-Za-z0-9_-]+")
#: recorded topics the view replaces, and telemetry keys
_SUPERSEDED = re.compile(r"/robot/(0|[1-9][0-9]*)/(location|scene|log)|/mission/(log|scene|truth|result)|/fleet/.*"
                         r"|[^/].*/viz/.*")


@dataclass
class Item:
    """One message of a timeline: mission time (ns), the wall clock of its write (ns: the
    publish time, or the log time of a file whose log times are the wall clock; the order within a
    step), topic, schema name, message encoding, schema encoding and bytes (raw records), and
    the message: bytes for a raw record, a dict in Foxglove's JSON form for a view message."""

    t_ns: int
    wall_ns: int
    topic: str
    schema_name: str
    encoding: str
    schema_encoding: str
    schema: bytes
    data: object
    view: bool = False


def mission_files(paths) -> list[Path]:
    """Expand directories to their ``robot-*.mcap`` (restarted robots' ``robot-<id>.inc*.mcap``
    included) and ``mission.mcap``; RecordingError for a path that does not exist."""
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            found = recordings(p)
            if not found:
                raise RecordingError(f"{p}: no {ROBOT_LOGS} or {MISSION_RECORDING} in this directory")
            out += found
        elif p.exists():
            out.append(p)
        else:
            raise RecordingError(f"{p}: no such file or directory")
    return list(dict.fromkeys(out))


def _json(data: bytes):
    try:
        return json.loads(data)
    except (ValueError, UnicodeDecodeError):
        return None


def _t(obj) -> int | None:
    t = obj.get("t") if isinstance(obj, dict) else None
    return int(t) if isinstance(t, (int, float)) and not isinstance(t, bool) and t >= 0 else None


def _wire_topic(obj, topic: str) -> str:
    """The key an envelope crossed Zenoh on, from its own fields (else its recorded topic)."""
    if isinstance(obj, dict):
        m, kind, sender = obj.get("mission"), obj.get("type"), obj.get("sender")
        if isinstance(m, str) and re.fullmatch(r"[A-Za-z0-9_-]{1,64}", m) and isinstance(kind, str) \
                and re.fullmatch(r"[A-Za-z0-9_]+", kind) and type(sender) is int:
            return f"hotspot/{m}/{kind}/{sender}"
    return topic


def raw_timeline(paths) -> list[Item]:
    """Every recorded message once, in mission-time order (see the module docstring)."""
    items: list[Item] = []
    seen: set = set()
    for f in mission_files(paths):
        rec = open_recording(f)
        last_t = 0
        for schema, channel, message in rec.records(None):
            data = bytes(message.data)
            obj = (_json(data) if channel.message_encoding == "json"
                   else wire_binary.header(data) if channel.message_encoding == schemas.BINARY_ENCODING else None)
            t = _t(obj)
            last_t = t if t is not None else last_t
            topic = channel.topic
            if _SUPERSEDED.fullmatch(topic):
                continue
            envelope = topic[:1] != "/" or _ENVELOPE_TOPIC.fullmatch(topic) is not None
            key = ("env", data) if envelope else (topic, data)
            if key in seen:
                continue
            seen.add(key)
            if envelope and topic[:1] == "/":
                topic = _wire_topic(obj, topic)
            # publish time: the wall clock of the write (log time is the mission's in files
            # written since log times follow it; both are the wall clock in older files)
            items.append(Item(last_t * 10**9, message.publish_time, topic, schema.name if schema else "",
                              channel.message_encoding, schema.encoding if schema else "",
                              schema.data if schema else b"", data))
    items.sort(key=lambda it: (it.t_ns, it.wall_ns))
    return items


class CaptureSink:
    """A view sink that keeps the messages (for replay) instead of sending them."""

    def __init__(self):
        self.items: list[Item] = []
        self.wall_ns = 0

    def publish(self, topic: str, schema_name: str, msg: dict, log_time_ns: int) -> None:
        self.items.append(Item(int(log_time_ns), self.wall_ns, topic, schema_name, "", "", b"", msg, view=True))

    def time(self, t_ns: int) -> None:
        pass


def _grid_values(rec: dict) -> np.ndarray | None:
    """The first field of a recorded JSON foxglove.Grid (float32 or float64) as (H, W)."""
    try:
        f = rec["fields"][0]
        dtype = {7: "<f4", 8: "<f8"}[f["type"]]
        a = np.frombuffer(base64.b64decode(rec["data"]), dtype=dtype)
        w = int(rec["column_count"])
        return a.reshape(-1, w)
    except (KeyError, IndexError, ValueError, TypeError):
        return None


def view_timeline(items: list[Item]) -> tuple[list[Item], FieldInfo]:
    """The view's messages built from a raw timeline, and the field drawn (RecordingError if
    the records hold no ``/mission/field``)."""
    parsed = []
    field_rec = None
    for it in items:
        if not it.topic.startswith("/") or it.encoding not in ("json", grid_pb.ENCODING):
            continue
        obj = _json(it.data) if it.encoding == "json" else grid_pb.load(it.schema_name, it.data)
        if not isinstance(obj, dict):
            continue
        if it.topic == "/mission/field" and field_rec is None:
            field_rec = obj
        parsed.append((it, obj))
    if field_rec is None:
        raise RecordingError("no /mission/field record in these files (not a mission's robot logs?)")
    info = FieldInfo.from_record(field_rec)
    sink = CaptureSink()
    view = MissionView(sink, info)

    calls = []  # (t_ns, wall_ns, method, args)
    last_epoch: dict[int, int] = {}
    grids: dict[tuple[int, int], dict] = {}  # (epoch, rid) -> {t, wall, mean, std}
    finals: dict[int, tuple] = {}
    mission_final = None
    for it, obj in parsed:
        parts = it.topic.split("/")
        if it.topic == "/mission/final":
            mission_final = (it, obj)
            continue
        if len(parts) < 4 or parts[1] != "robot" or not parts[2].isdigit():
            continue
        rid, kind = int(parts[2]), parts[3]
        t = _t(obj) if _t(obj) is not None else it.t_ns // 10**9
        if kind == "step" and isinstance(obj.get("pos"), list):
            calls.append((it.t_ns, it.wall_ns, "pose", (rid, t, obj["pos"][0], obj["pos"][1], obj.get("heading", 0.0))))
        elif kind == "surface":
            epoch = int(obj.get("epoch", 0))
            last_epoch[rid] = epoch
            ids = sorted(int(k) for k in (obj.get("positions") or {}))
            links = (obj.get("exchange") or {}).get("links") or {}
            calls.append((it.t_ns, it.wall_ns, "surface", [rid, t, epoch, obj.get("generators") or None, ids, links]))
        elif kind in ("mean", "std") and rid in last_epoch:
            g = grids.setdefault((last_epoch[rid], rid), {"t_ns": it.t_ns, "wall": it.wall_ns, "t": it.t_ns // 10**9})
            g[kind] = _grid_values(obj)
        elif kind == "event" and isinstance(obj.get("kind"), str):
            calls.append((it.t_ns, it.wall_ns, "event", (rid, t, obj["kind"], obj.get("peer"), obj.get("detail"))))
            if obj["kind"] == "crash":
                calls.append((it.t_ns, it.wall_ns, "robot_lost", (rid, t)))
        elif kind == "final" and isinstance(obj.get("hotspot"), list):
            finals[rid] = (it, obj)
    # one set of cells per surfacing: the lowest-id robot's that has generators
    cells_from: dict[int, int] = {}
    for c in calls:
        if c[2] == "surface" and c[3][3]:
            cells_from[c[3][2]] = min(c[3][0], cells_from.get(c[3][2], c[3][0]))
    for c in calls:
        if c[2] == "surface" and cells_from.get(c[3][2]) != c[3][0]:
            c[3][3] = None
    lowest: dict[int, int] = {}
    for epoch, rid in grids:
        lowest[epoch] = min(rid, lowest.get(epoch, rid))
    for epoch, rid in sorted(lowest.items()):
        g = grids[(epoch, rid)]
        mean = g.get("mean")
        if mean is None:
            continue
        std = g.get("std")
        std = np.full_like(mean, np.nan) if std is None or std.shape != mean.shape else std
        calls.append((g["t_ns"], g["wall"], "posterior", (rid, g["t"], epoch, mean, std)))
    if mission_final is not None or finals:
        it, obj = mission_final or finals[min(finals)]
        t = _t(obj) if _t(obj) is not None else it.t_ns // 10**9
        calls.append((it.t_ns, it.wall_ns, "final", (t, obj["hotspot"], None, obj.get("metrics"))))
    calls.sort(key=lambda c: (c[0], c[1]))
    view.start(0)
    for t_ns, wall, method, args in calls:
        sink.wall_ns = wall
        getattr(view, method)(*args)
    return sink.items, info


def mission_timeline(paths) -> tuple[list[Item], FieldInfo | None]:
    """Raw records (once each) and the view, merged in mission-time order. Without a
    ``/mission/field`` (e.g. the recorder's file alone) only the raw records."""
    raw = raw_timeline(paths)
    try:
        view, info = view_timeline(raw)
    except RecordingError:
        return raw, None
    merged = sorted(raw + view, key=lambda it: (it.t_ns, it.wall_ns))
    return merged, info
