"""`MissionView`: a mission's telemetry (plain values) turned into Foxglove messages.

One builder for every way a mission is watched: the live server (logs/live.py), replay with
playback control (logs/playback.py) and the robots' own logs (logs/robotlog.py) all call these
methods, so a live view, a replayed view and a recording opened in Foxglove show the same
channels built by the same code. Messages are produced in Foxglove's JSON form (the field names
and enum numbers of the official JSON schemas, grid bytes as ``bytes``) and handed to a *sink*
with their log time; the sink decides the encoding (the live server converts to the SDK's
protobuf types, a recording writes JSON). The builder holds no clock, no socket and no file.

Channels (``*`` = once per surfacing; ``t`` = mission time, also the log time when the caller
stamps with mission time, as live and replay do: step t is t seconds):

========================  ======================  ==============================================
topic                     schema                  content
========================  ======================  ==============================================
/mission/scene            foxglove.SceneUpdate    field box, true hotspot and the next maxima,
                                                  the reported hotspot (at the end); at start, *
/mission/truth            foxglove.Grid           the true field on the grid (field ``truth``); at start, *
/mission/log              foxglove.Log            mission lines: start, surfacings, losses, result
/mission/result           hotspot.MissionResult   reported and true hotspot, metrics (at the end)
/fleet/posterior          foxglove.Grid           * the lowest-id reporting robot's posterior:
                                                  fields ``mean`` and ``std``, float32
/fleet/cells              foxglove.SceneUpdate    * the Voronoi cells and generators (same robot)
/fleet/links              hotspot.LinkDelivery    * per robot j: links i->j, cumulative and this surfacing
/fleet/comms              foxglove.SceneUpdate    * a line per link i->j coloured by this surfacing's outcome
/robot/<id>/scene         foxglove.SceneUpdate    every step (live: at most --live-rate per second, and
                                                  every surfacing's): arrow (position, heading), label
                                                  and the path since the last surfacing; * the whole path
/robot/<id>/location      foxglove.LocationFix    every step, as the scene (Map panel)
/robot/<id>/log           foxglove.Log            the robot's events and faults
========================  ======================  ==============================================

Frame ``lonlat``: x = longitude, y = latitude, in degrees (the 3D panel's display frame). The
"one posterior per surfacing" rule: the first report of a surfacing is published, and a later
one only from a lower robot id (so a fleet whose robot 0 is gone falls back to robot 1); a
report for a surfacing older than the newest one shown is dropped.
"""

from __future__ import annotations

import base64
import math
import time
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from comms.protocol import LinkStats
from logs.cells import voronoi_polygons

FRAME = "lonlat"
#: Foxglove enum values (official JSON schemas): LinePrimitive type, Log level, NumericType
LINE_STRIP, LINE_LOOP, LINE_LIST = 0, 1, 2
LEVELS = {"DEBUG": 1, "INFO": 2, "WARNING": 3, "ERROR": 4, "FATAL": 5}
FLOAT32 = 7
#: event kinds shown as warnings (a link lost or delayed data) and as errors
WARN_KINDS = {"drop", "partition", "blackout", "range", "late", "reject", "barrier_timeout"}
ERROR_KINDS = {"crash"}
_PALETTE = [(0.12, 0.47, 0.71), (1.0, 0.50, 0.05), (0.17, 0.63, 0.17), (0.84, 0.15, 0.16),
            (0.58, 0.40, 0.74), (0.55, 0.34, 0.29), (0.89, 0.47, 0.76), (0.50, 0.50, 0.50),
            (0.74, 0.74, 0.13), (0.09, 0.75, 0.81)]
_OUTCOME_COLOUR = {"delivered": (0.1, 0.8, 0.2, 1.0), "late": (1.0, 0.6, 0.0, 1.0),
                   "dropped": (0.9, 0.1, 0.1, 1.0)}
LINK_FIELDS = LinkStats.FIELDS  # the counters comms keeps per link (comms/protocol.py), named once

_LINK_COUNTS = {"type": "object", "properties": {k: {"type": "integer"} for k in LINK_FIELDS}}
#: the view's own JSON schemas (the foxglove.* ones are Foxglove's)
VIEW_SCHEMAS = {
    "hotspot.LinkDelivery": {
        "title": "hotspot.LinkDelivery", "type": "object",
        "description": "Links i->j into robot j at one of its surfacings: `links` cumulative counts, "
                       "`surfacing` this surfacing's increments (sent, delivered, dropped, late, repaired, "
                       "bytes_offered, bytes_delivered, held_back).",
        "properties": {"t": {"type": "integer"}, "epoch": {"type": "integer"}, "robot": {"type": "integer"},
                       "links": {"type": "object", "additionalProperties": _LINK_COUNTS},
                       "surfacing": {"type": "object", "additionalProperties": _LINK_COUNTS}},
        "required": ["t", "epoch", "robot", "links", "surfacing"]},
    "hotspot.MissionResult": {
        "title": "hotspot.MissionResult", "type": "object",
        "description": "The mission's reported hotspot, the true one, and the metrics (percent).",
        "properties": {"t": {"type": "integer"}, "hotspot": {"type": "array", "items": {"type": "number"}},
                       "true_hotspot": {"type": "array", "items": {"type": "number"}},
                       "metrics": {"type": "object", "additionalProperties": {"type": "number"}}},
        "required": ["t", "hotspot", "true_hotspot"]},
}


class Sink(Protocol):
    """Where a view's messages go: ``publish(topic, schema_name, msg, log_time_ns)`` and
    ``time(t_ns)`` (the viewer's clock: the live server broadcasts it, others may ignore it).
    Optionally ``wants(topic) -> bool``: False when nobody would receive a message on ``topic``
    now (the live server: no client subscribed), so the view does not even build it; a sink
    without the method receives everything."""

    def publish(self, topic: str, schema_name: str, msg: dict, log_time_ns: int) -> None: ...

    def time(self, t_ns: int) -> None: ...


# ----------------------------------------------------------------------------- the rate limit
class Throttle:
    """``Throttle(hz, clock=time.monotonic)``: ``passes(key, keep)`` lets an event of ``key``
    through at most ``hz`` times a second of ``clock`` time (0: every one); a kept event always
    passes, and any passing event starts the key's next interval. The one rate limit of a live
    view's per-step poses, at the robot (logs/viz.py) and in the view (in-process missions)."""

    def __init__(self, hz: float, clock=None):
        self.period = 1.0 / float(hz) if hz > 0 else 0.0
        self.clock = clock or time.monotonic
        self._at: dict = {}

    def passes(self, key=None, keep: bool = False) -> bool:
        if not self.period:
            return True
        now = self.clock()
        if not keep and now - self._at.get(key, -math.inf) < self.period:
            return False
        self._at[key] = now
        return True


# ----------------------------------------------------------------------------- the field
@dataclass
class FieldInfo:
    """What the view draws of the field: ``name``, ``box`` {lon_min, lon_max, lat_min, lat_max},
    grid ``lon`` (W,) and ``lat`` (H,), ``truth`` (H, W) or None, ``hotspots`` (k, 2) with the
    global maximum first."""

    name: str
    box: dict
    lon: np.ndarray
    lat: np.ndarray
    truth: np.ndarray | None
    hotspots: np.ndarray

    @classmethod
    def from_field(cls, field, grid_n: int = 130) -> "FieldInfo":
        g = field.grid(grid_n)
        b = field.box
        return cls(field.name, {"lon_min": b.lon_min, "lon_max": b.lon_max, "lat_min": b.lat_min,
                                "lat_max": b.lat_max}, np.asarray(g.lon), np.asarray(g.lat),
                   np.asarray(field.truth(grid_n), float).reshape(g.lat.size, g.lon.size),
                   np.asarray(field.hotspots(4), float).reshape(-1, 2))

    @classmethod
    def from_record(cls, rec: dict) -> "FieldInfo":
        """From a recorded ``/mission/field`` record (logs/robotlog.py field_record)."""
        lon, lat = np.asarray(rec["lon"], float), np.asarray(rec["lat"], float)
        truth = rec.get("truth")
        return cls(str(rec.get("name", "")), dict(rec["box"]), lon, lat,
                   None if truth is None else np.asarray(truth, float).reshape(lat.size, lon.size),
                   np.asarray(rec.get("hotspots") or [rec["argmax"]], float).reshape(-1, 2))


# ----------------------------------------------------------------------------- JSON-form pieces
def stamp(t_ns: int) -> dict:
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def _v3(x, y, z=0.0) -> dict:
    return {"x": float(x), "y": float(y), "z": float(z)}


def _pose(x, y, z=0.0, yaw=0.0) -> dict:
    return {"position": _v3(x, y, z),
            "orientation": {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2), "w": math.cos(yaw / 2)}}


def _rgba(c, a=1.0) -> dict:
    return {"r": float(c[0]), "g": float(c[1]), "b": float(c[2]), "a": float(c[3] if len(c) > 3 else a)}


def robot_colour(rid: int) -> tuple:
    return _PALETTE[int(rid) % len(_PALETTE)]


def entity(eid: str, t_ns: int, **prims) -> dict:
    """A foxglove.SceneEntity with every field the official schema requires."""
    e = {"timestamp": stamp(t_ns), "frame_id": FRAME, "id": eid, "lifetime": {"sec": 0, "nsec": 0},
         "frame_locked": False, "metadata": []}
    for k in ("arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts", "models"):
        e[k] = prims.get(k, [])
    return e


def scene(entities: list[dict], deletions: list[dict] | None = None) -> dict:
    return {"deletions": deletions or [], "entities": entities}


def line(points, colour, thickness=0.12, kind=LINE_STRIP, z=0.05) -> dict:
    return {"type": kind, "pose": _pose(0, 0), "thickness": thickness, "scale_invariant": False,
            "points": [_v3(x, y, z) for x, y in points], "color": _rgba(colour), "colors": [], "indices": []}


def sphere(x, y, size, colour, z=0.1) -> dict:
    return {"pose": _pose(x, y, z), "size": _v3(size, size, size), "color": _rgba(colour)}


def text(x, y, s, colour=(1, 1, 1), size=0.9, z=0.6) -> dict:
    return {"pose": _pose(x, y, z), "billboard": True, "font_size": size, "scale_invariant": False,
            "color": _rgba(colour), "text": str(s)}


def arrow(x, y, yaw, colour, z=0.1) -> dict:
    return {"pose": _pose(x, y, z, yaw), "shaft_length": 1.0, "shaft_diameter": 0.3, "head_length": 0.7,
            "head_diameter": 0.8, "color": _rgba(colour)}


def log_msg(message: str, t_ns: int, level: str = "INFO", name: str = "") -> dict:
    return {"timestamp": stamp(t_ns), "level": LEVELS.get(level, 0), "message": str(message), "name": name,
            "file": "", "line": 0}


def location(lon, lat, heading, t_ns: int, frame_id: str) -> dict:
    """foxglove.LocationFix; ``heading`` (math convention, radians from east, counter-clockwise)
    becomes Foxglove's (clockwise from north)."""
    fix = {"timestamp": stamp(t_ns), "frame_id": frame_id, "latitude": float(lat), "longitude": float(lon),
           "altitude": 0.0, "position_covariance": [0.0] * 9, "position_covariance_type": 0}
    if heading is not None:
        fix["heading"] = float((math.pi / 2 - float(heading)) % (2 * math.pi))
    return fix


def grid(lon, lat, fields: dict[str, np.ndarray], t_ns: int) -> dict:
    """foxglove.Grid of float32 ``fields`` {name: (H, W)}, interleaved per cell, cells centred on
    the (uniform) grid points; ``data`` as bytes."""
    lon, lat = np.asarray(lon, float), np.asarray(lat, float)
    names = list(fields)
    cube = np.stack([np.asarray(fields[n], dtype="<f4").reshape(lat.size, lon.size) for n in names], axis=-1)
    dx = (lon[-1] - lon[0]) / (lon.size - 1)
    dy = (lat[-1] - lat[0]) / (lat.size - 1)
    return {"timestamp": stamp(t_ns), "frame_id": FRAME, "pose": _pose(lon[0] - dx / 2, lat[0] - dy / 2, -0.01),
            "column_count": int(lon.size), "cell_size": {"x": float(dx), "y": float(dy)},
            "row_stride": int(lon.size * 4 * len(names)), "cell_stride": int(4 * len(names)),
            "fields": [{"name": n, "offset": 4 * k, "type": FLOAT32} for k, n in enumerate(names)],
            "data": np.ascontiguousarray(cube).tobytes()}


def level_of(kind: str) -> str:
    return "ERROR" if kind in ERROR_KINDS else "WARNING" if kind in WARN_KINDS else "INFO"


def event_text(rid: int, t: int, kind: str, peer=None, detail=None) -> str:
    where = f" on link {peer}->{rid}" if peer is not None else ""
    d = detail or {}
    why = d.get("reason") or ""
    extra = ", ".join(f"{k}={d[k]}" for k in ("samples", "count", "delay") if k in d)
    tail = "; ".join(s for s in (why, extra) if s)
    return f"robot {rid} t={t}: {kind}{where}" + (f" ({tail})" if tail else "")


def robot_scene(rid: int, lon, lat, heading, trail, t_ns: int) -> dict:
    """SceneUpdate of one robot after a step: an arrow at its position pointing along its
    heading, its label, and ``trail`` (its path since its last surfacing, (lon, lat) pairs)."""
    c = robot_colour(rid)
    ents = [entity(f"robot{rid}", t_ns, arrows=[arrow(lon, lat, heading, c)],
                   texts=[text(lon, lat + 1.0, f"robot {rid}", c)])]
    if len(trail) >= 2:
        ents.append(entity(f"robot{rid}/trail", t_ns, lines=[line(trail, c)]))
    return scene(ents)


def path_scene(rid: int, path, t_ns: int) -> dict:
    """SceneUpdate at a surfacing: the robot's whole path so far replaces its trail."""
    return scene([entity(f"robot{rid}/path", t_ns, lines=[line(path, robot_colour(rid))])],
                 [{"timestamp": stamp(t_ns), "type": 0, "id": f"robot{rid}/trail"}])


def as_json(msg):
    """A view message with its ``bytes`` (grid data) as base64 text: Foxglove's JSON form."""
    if isinstance(msg, dict):
        return {k: as_json(v) for k, v in msg.items()}
    if isinstance(msg, list):
        return [as_json(v) for v in msg]
    if isinstance(msg, (bytes, bytearray)):
        return base64.b64encode(msg).decode()
    return msg


# ----------------------------------------------------------------------------- the view
class MissionView:
    """Telemetry in, Foxglove messages out (see the module docstring for the channels).

    ``MissionView(sink, field_info, stamp=lambda t: t * 10**9)``: ``stamp`` maps mission time to
    the messages' log and header time (mission time for live and replay). Not thread-safe: the
    caller serialises calls (logs/live.py holds a lock).
    """

    def __init__(self, sink: Sink, field_info: FieldInfo, stamp_ns=None, pose_hz: float = 0.0, keep_pose=None,
                 clock=None):
        self.sink = sink
        # a live view's rate limit on the per-step messages (/robot/<id>/scene and /location):
        # at most `pose_hz` per robot per second of `clock` (wall) time, the steps `keep_pose(t)`
        # always (surfacings, the last step); 0: every step (replay, recordings)
        self._pose_rate = Throttle(pose_hz, clock)
        self.keep_pose = keep_pose
        self._wants = getattr(sink, "wants", None)
        self.field = field_info
        self.stamp_ns = stamp_ns or (lambda t: int(round(float(t) * 1e9)))
        self.paths: dict[int, list[tuple[float, float]]] = {}
        self.trail_from: dict[int, int] = {}  # index in paths[rid] where the current trail starts
        self.poses: dict[int, tuple[float, float, float]] = {}
        self.links: dict[str, dict[str, int]] = {}
        self.lost: set[int] = set()
        self._posterior_at: tuple[int, int] | None = None  # (epoch, rid) last shown
        self._cells_at: tuple[int, int] | None = None
        self._epoch_seen = -1
        self.reported: tuple[float, float] | None = None
        self.t = 0
        self._time_said = -1  # the newest mission time announced to the sink
        self._truth: dict | None = None  # the truth Grid, built once

    # ------------------------------------------------------------------ helpers
    def wants(self, topic: str) -> bool:
        """Would a message on ``topic`` reach anyone now? (Lazy building: a live server nobody
        watches costs the view's bookkeeping only, not the messages.)"""
        return self._wants is None or self._wants(topic)

    def _pub(self, topic: str, schema: str, msg: dict, t) -> None:
        if self.t > self._time_said:  # the viewer's clock moves with what it is shown, not every step
            self._time_said = self.t
            self.sink.time(self.stamp_ns(self.t))
        self.sink.publish(topic, schema, msg, self.stamp_ns(t))

    def _advance(self, t) -> None:
        if t > self.t:
            self.t = t

    @staticmethod
    def _newer(at, epoch: int, rid: int) -> bool:
        """The "one per surfacing, lowest id" rule (module docstring)."""
        return at is None or epoch > at[0] or (epoch == at[0] and rid < at[1])

    # ------------------------------------------------------------------ the field
    def start(self, t: int = 0) -> None:
        """Draw the field (box, hotspots, truth) and say the mission started."""
        self._field(t)
        f = self.field
        self.log(t, f"mission started: field {f.name}, box lon {f.box['lon_min']:g}..{f.box['lon_max']:g}, "
                    f"lat {f.box['lat_min']:g}..{f.box['lat_max']:g}")

    def _field(self, t) -> None:
        ts = self.stamp_ns(t)
        if self.wants("/mission/scene"):
            self._field_scene(t, ts)
        if self.field.truth is not None and self.wants("/mission/truth"):
            self._pub("/mission/truth", "foxglove.Grid", self._truth_grid(ts), t)

    def _field_scene(self, t, ts) -> None:
        b = self.field.box
        corners = [(b["lon_min"], b["lat_min"]), (b["lon_max"], b["lat_min"]), (b["lon_max"], b["lat_max"]),
                   (b["lon_min"], b["lat_max"])]
        ents = [entity("box", ts, lines=[line(corners, (1, 1, 1, 1), 0.15, LINE_LOOP)])]
        hs = self.field.hotspots
        if len(hs):
            ents.append(entity("true_hotspot", ts, spheres=[sphere(hs[0][0], hs[0][1], 1.0, (1, 1, 1, 1))],
                               texts=[text(hs[0][0], hs[0][1] + 1.2, "true hotspot")]))
            ents.append(entity("maxima", ts, spheres=[sphere(x, y, 0.6, (0.8, 0.8, 0.8, 0.8)) for x, y in hs[1:]],
                               texts=[text(x, y + 1.0, f"max {k}", size=0.7) for k, (x, y) in enumerate(hs[1:], 2)]))
        if self.reported is not None:
            ents.append(self._reported_entity(ts))
        self._pub("/mission/scene", "foxglove.SceneUpdate", scene(ents), t)

    def _truth_grid(self, ts) -> dict:
        """The truth Grid: its bytes are built once (the field does not change), the stamp per call."""
        if self._truth is None:
            self._truth = grid(self.field.lon, self.field.lat, {"truth": self.field.truth}, 0)
        return dict(self._truth, timestamp=stamp(ts))

    def _reported_entity(self, ts) -> dict:
        x, y = self.reported
        return entity("reported_hotspot", ts, spheres=[sphere(x, y, 1.0, (1, 0.1, 0.1, 1), z=0.2)],
                      texts=[text(x, y - 1.2, "reported", (1, 0.3, 0.3))])

    # ------------------------------------------------------------------ robots
    def pose(self, rid: int, t: int, lon: float, lat: float, heading: float, trail=()) -> None:
        """A robot's position and heading after step t (also extends its path); ``trail``: the
        (lon, lat) of its steps since its previous pose that were not sent (logs/viz.py)."""
        rid = int(rid)
        if rid not in self.paths and self.wants(f"/robot/{rid}/log"):  # a robot's first step: say so on its log
            self.sink.publish(f"/robot/{rid}/log", "foxglove.Log", log_msg(
                f"robot {rid} t={t}: first step, at ({float(lon):.2f}, {float(lat):.2f})", self.stamp_ns(t), "INFO",
                f"robot{rid}"), self.stamp_ns(t))
        path = self.paths.setdefault(rid, [])
        path.extend((float(x), float(y)) for x, y in trail)
        path.append((float(lon), float(lat)))
        self.poses[rid] = (float(lon), float(lat), float(heading))
        self._advance(t)
        if not self._pose_rate.passes(rid, self.keep_pose is not None and self.keep_pose(t)):
            return  # its path keeps the point: the next scene's trail and the surfacing's path show it
        ts = self.stamp_ns(t)
        if self.wants(f"/robot/{rid}/scene"):
            self._pub(f"/robot/{rid}/scene", "foxglove.SceneUpdate",
                      robot_scene(rid, lon, lat, heading, path[self.trail_from.get(rid, 0):], ts), t)
        if self.wants(f"/robot/{rid}/location"):
            self._pub(f"/robot/{rid}/location", "foxglove.LocationFix",
                      location(lon, lat, heading, ts, f"robot{rid}"), t)

    def surface(self, rid: int, t: int, epoch: int, generators=None, ids=None, links=None) -> None:
        """Robot ``rid`` surfaced: consolidate its path; show its cells (``generators`` (k, 2) with
        the robot ids ``ids`` they belong to, lowest-id rule) and its incoming ``links``
        {"i->rid": {sent, delivered, dropped, late, repaired}} (cumulative, as comms counts them)."""
        rid, epoch = int(rid), int(epoch)
        self._advance(t)
        ts = self.stamp_ns(t)
        if epoch > self._epoch_seen:  # a new surfacing: redraw the field for viewers who just joined
            self._epoch_seen = epoch
            self._field(t)
        path = self.paths.get(rid, [])
        if len(path) >= 2:
            if self.wants(f"/robot/{rid}/scene"):
                self._pub(f"/robot/{rid}/scene", "foxglove.SceneUpdate", path_scene(rid, path, ts), t)
            self.trail_from[rid] = len(path) - 1
        if generators is not None and len(generators) and self._newer(self._cells_at, epoch, rid):
            self._cells_at = (epoch, rid)
            self._cells(t, epoch, rid, np.asarray(generators, float).reshape(-1, 2),
                        list(ids) if ids is not None else list(range(len(generators))))
        if links:
            self._links(t, epoch, rid, links)

    def _cells(self, t, epoch, rid, gens, ids) -> None:
        ts = self.stamp_ns(t)
        if not self.wants("/fleet/cells"):
            self.log(t, f"surfacing {epoch}: cells from robot {rid}'s view, generators of robots {ids}")
            return
        ents = []
        for poly, g, owner in zip(voronoi_polygons(gens, self.field.box), gens, ids):
            c = robot_colour(owner)
            prims = {"spheres": [sphere(g[0], g[1], 0.5, (*c, 1.0))], "texts": [text(g[0], g[1] - 0.9, f"cell {owner}", c, 0.7)]}
            if len(poly) >= 3:
                prims["lines"] = [line(poly, (*c, 1.0), 0.1, LINE_LOOP, z=0.03)]
            ents.append(entity(f"cell{owner}", ts, **prims))
        self._pub("/fleet/cells", "foxglove.SceneUpdate",
                  scene(ents, [{"timestamp": stamp(ts), "type": 1, "id": ""}]), t)  # replace all cells
        self.log(t, f"surfacing {epoch}: cells from robot {rid}'s view, generators of robots {ids}")

    def _links(self, t, epoch, rid, links: dict) -> None:
        ts = self.stamp_ns(t)
        now, delta = {}, {}
        for name, counts in sorted(links.items()):
            cur = {k: int(counts.get(k, 0)) for k in LINK_FIELDS}
            prev = self.links.get(name, dict.fromkeys(LINK_FIELDS, 0))
            now[name] = cur
            delta[name] = {k: cur[k] - prev[k] for k in LINK_FIELDS}
            self.links[name] = cur
        if self.wants("/fleet/links"):
            self._pub("/fleet/links", "hotspot.LinkDelivery",
                      {"t": int(t), "epoch": epoch, "robot": rid, "links": now, "surfacing": delta}, t)
        if not self.wants("/fleet/comms"):
            return
        ents = []
        for name, d in delta.items():
            try:
                i, j = (int(v) for v in name.split("->"))
            except ValueError:
                continue
            if d["sent"] <= 0 or i not in self.poses or j not in self.poses:
                continue  # nothing arrived on this link at this surfacing (or unknown ends)
            outcome = "dropped" if d["dropped"] > 0 else "late" if d["late"] > 0 else "delivered"
            a, b = self.poses[i][:2], self.poses[j][:2]
            ents.append(entity(f"link{name}", ts, lines=[line([a, b], _OUTCOME_COLOUR[outcome], 0.08, z=0.08)],
                               texts=[text((a[0] + 2 * b[0]) / 3, (a[1] + 2 * b[1]) / 3, f"{name} {outcome}",
                                           _OUTCOME_COLOUR[outcome], 0.6)]))
        if ents:
            self._pub("/fleet/comms", "foxglove.SceneUpdate", scene(ents), t)

    def posterior(self, rid: int, t: int, epoch: int, mean, std) -> bool:
        """The posterior mean and std (H, W or H*W) of robot ``rid`` at surfacing ``epoch``;
        shown under the one-per-surfacing rule. Returns whether it was published."""
        rid, epoch = int(rid), int(epoch)
        if not self._newer(self._posterior_at, epoch, rid):
            return False
        self._posterior_at = (epoch, rid)
        self._advance(t)
        if not self.wants("/fleet/posterior"):
            return True  # shown to nobody: the rule's bookkeeping only
        self._pub("/fleet/posterior", "foxglove.Grid", grid(self.field.lon, self.field.lat,
                                                            {"mean": mean, "std": std}, self.stamp_ns(t)), t)
        return True

    # ------------------------------------------------------------------ events and the end
    def event(self, rid: int, t: int, kind: str, peer=None, detail=None) -> None:
        """A robot's comms, fault or lifecycle event (the kinds of hotspot.Event)."""
        self._advance(t)
        if not self.wants(f"/robot/{int(rid)}/log"):
            return
        self._pub(f"/robot/{int(rid)}/log", "foxglove.Log",
                  log_msg(event_text(rid, t, kind, peer, detail), self.stamp_ns(t), level_of(kind), f"robot{rid}"), t)

    def log(self, t: int, message: str, level: str = "INFO") -> None:
        if not self.wants("/mission/log"):
            return
        self._pub("/mission/log", "foxglove.Log", log_msg(message, self.stamp_ns(t), level, "mission"), t)

    def robot_lost(self, rid: int, t: int) -> None:
        """Robot ``rid`` left the fleet (its process died or its token went away)."""
        if rid in self.lost:
            return
        self.lost.add(rid)
        self.log(t, f"robot {rid} lost at t={t}", "ERROR")

    def final(self, t: int, hotspot, true_hotspot=None, metrics: dict | None = None) -> None:
        """The mission's result: draws the reported hotspot and publishes /mission/result."""
        self._advance(t)
        self.reported = (float(hotspot[0]), float(hotspot[1]))
        th = true_hotspot if true_hotspot is not None else (self.field.hotspots[0] if len(self.field.hotspots) else None)
        self._field(t)
        res = {"t": int(t), "hotspot": list(self.reported),
               "true_hotspot": [] if th is None else [float(th[0]), float(th[1])]}
        if metrics:
            res["metrics"] = {k: float(v) for k, v in metrics.items() if isinstance(v, (int, float))}
        if self.wants("/mission/result"):
            self._pub("/mission/result", "hotspot.MissionResult", res, t)
        extra = "".join(f", {k} {v:.2f}" for k, v in (res.get("metrics") or {}).items())
        self.log(t, f"mission finished at t={t}: reported hotspot ({self.reported[0]:.2f}, {self.reported[1]:.2f})"
                    + extra)
