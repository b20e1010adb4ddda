"""`LiveView`: a Foxglove WebSocket server showing a mission while it runs.

Built on the foxglove-sdk Python package (its server speaks the ``foxglove.sdk.v1`` WebSocket
subprotocol). ``LiveView(host, port, field_info)`` starts the server at once (a port in use
raises `LiveError`, a ValueError with one line, which the CLI turns into exit 2); its methods
take a mission's telemetry as plain values and are those of `logs.view.MissionView`
(``start``, ``pose``, ``surface``, ``posterior``, ``event``, ``log``, ``robot_lost``,
``final``), called from any thread (one lock serialises them). See logs/view.py for the channel
table and docs/live.md for where the telemetry comes from.

Encoding: the foxglove.* channels are the SDK's typed channels (protobuf, the schemas shipped
with the SDK), the project's own (hotspot.LinkDelivery, hotspot.MissionResult) JSON with a JSON
schema. Server time is mission time: step t is t seconds, as the messages' log times, and the
server announces it (``Time`` capability) before each message of a newer step. A message on a
channel no client subscribes to is dropped before it is converted, so a server nobody watches
costs the view's bookkeeping only, and the SDK drops the oldest queued message for a slow
client rather than ever blocking the caller.
"""

from __future__ import annotations

import re
import threading
import time

import foxglove
from foxglove.channels import GridChannel, LocationFixChannel, LogChannel, SceneUpdateChannel
from foxglove.messages import (ArrowPrimitive, Color, Duration, Grid, LinePrimitive, LinePrimitiveLineType,
                               LocationFix, LocationFixPositionCovarianceType, Log, LogLevel, PackedElementField,
                               PackedElementFieldNumericType, Point3, Pose, Quaternion, SceneEntity,
                               SceneEntityDeletion, SceneEntityDeletionType, SceneUpdate, SpherePrimitive,
                               TextPrimitive, Timestamp, Vector2, Vector3)
from foxglove.websocket import Capability, ServerListener

from field.errors import InputError
from logs.view import VIEW_SCHEMAS, FieldInfo, MissionView

DEFAULT_HOST, DEFAULT_PORT = "127.0.0.1", 8765


class LiveError(InputError):
    """The live server cannot start (bad endpoint, port in use); the message is one line."""


def parse_endpoint(text: str, default_host: str = DEFAULT_HOST) -> tuple[str, int]:
    """``[HOST:]PORT`` (``[::1]:8765`` for IPv6) -> (host, port); port 0 picks a free one."""
    s = str(text).strip()
    m = re.fullmatch(r"(?:\[([0-9A-Fa-f:.]+)\]:|([A-Za-z0-9_.-]+):)?([0-9]{1,5})", s)
    if not m or int(m.group(3)) > 65535:
        raise LiveError(f"expected [HOST:]PORT for the Foxglove server (e.g. 8765 or 127.0.0.1:8765), got {text!r}")
    return (m.group(1) or m.group(2) or default_host), int(m.group(3))


# ----------------------------------------------------------------------------- JSON form -> SDK
_LINE_TYPES = [LinePrimitiveLineType.LineStrip, LinePrimitiveLineType.LineLoop, LinePrimitiveLineType.LineList]
_LEVELS = [LogLevel.Unknown, LogLevel.Debug, LogLevel.Info, LogLevel.Warning, LogLevel.Error, LogLevel.Fatal]
_NUMERIC = [PackedElementFieldNumericType.Unknown, PackedElementFieldNumericType.Uint8,
            PackedElementFieldNumericType.Int8, PackedElementFieldNumericType.Uint16,
            PackedElementFieldNumericType.Int16, PackedElementFieldNumericType.Uint32,
            PackedElementFieldNumericType.Int32, PackedElementFieldNumericType.Float32,
            PackedElementFieldNumericType.Float64]
_COV = [LocationFixPositionCovarianceType.Unknown, LocationFixPositionCovarianceType.Approximated,
        LocationFixPositionCovarianceType.DiagonalKnown, LocationFixPositionCovarianceType.Known]
_DELETION = [SceneEntityDeletionType.MatchingId, SceneEntityDeletionType.All]


def _ts(d) -> Timestamp:
    return Timestamp(int(d["sec"]), int(d["nsec"]))


def _v3(d) -> Vector3:
    return Vector3(x=d["x"], y=d["y"], z=d["z"])


def _pose(d) -> Pose:
    q = d["orientation"]
    return Pose(position=_v3(d["position"]), orientation=Quaternion(x=q["x"], y=q["y"], z=q["z"], w=q["w"]))


def _color(d) -> Color:
    return Color(r=d["r"], g=d["g"], b=d["b"], a=d["a"])


def _line(d) -> LinePrimitive:
    return LinePrimitive(type=_LINE_TYPES[d["type"]], pose=_pose(d["pose"]), thickness=d["thickness"],
                         scale_invariant=d["scale_invariant"], points=[Point3(x=p["x"], y=p["y"], z=p["z"])
                                                                         for p in d["points"]],
                         color=_color(d["color"]))


def _entity(e) -> SceneEntity:
    return SceneEntity(
        timestamp=_ts(e["timestamp"]), frame_id=e["frame_id"], id=e["id"],
        lifetime=Duration(int(e["lifetime"]["sec"]), int(e["lifetime"]["nsec"])), frame_locked=e["frame_locked"],
        arrows=[ArrowPrimitive(pose=_pose(a["pose"]), shaft_length=a["shaft_length"],
                               shaft_diameter=a["shaft_diameter"], head_length=a["head_length"],
                               head_diameter=a["head_diameter"], color=_color(a["color"])) for a in e["arrows"]],
        spheres=[SpherePrimitive(pose=_pose(s["pose"]), size=_v3(s["size"]), color=_color(s["color"]))
                 for s in e["spheres"]],
        lines=[_line(ln) for ln in e["lines"]],
        texts=[TextPrimitive(pose=_pose(t["pose"]), billboard=t["billboard"], font_size=t["font_size"],
                             scale_invariant=t["scale_invariant"], color=_color(t["color"]), text=t["text"])
               for t in e["texts"]])


def to_sdk(schema_name: str, m: dict):
    """The SDK message object for a view message in Foxglove's JSON form (logs/view.py)."""
    if schema_name == "foxglove.SceneUpdate":
        return SceneUpdate(deletions=[SceneEntityDeletion(timestamp=_ts(d["timestamp"]), type=_DELETION[d["type"]],
                                                          id=d["id"]) for d in m["deletions"]],
                           entities=[_entity(e) for e in m["entities"]])
    if schema_name == "foxglove.Grid":
        c = m["cell_size"]
        return Grid(timestamp=_ts(m["timestamp"]), frame_id=m["frame_id"], pose=_pose(m["pose"]),
                    column_count=m["column_count"], cell_size=Vector2(x=c["x"], y=c["y"]),
                    row_stride=m["row_stride"], cell_stride=m["cell_stride"],
                    fields=[PackedElementField(name=f["name"], offset=f["offset"], type=_NUMERIC[f["type"]])
                            for f in m["fields"]], data=bytes(m["data"]))
    if schema_name == "foxglove.LocationFix":
        return LocationFix(timestamp=_ts(m["timestamp"]), frame_id=m["frame_id"], latitude=m["latitude"],
                           longitude=m["longitude"], altitude=m["altitude"],
                           position_covariance=list(m["position_covariance"]),
                           position_covariance_type=_COV[m["position_covariance_type"]], heading=m.get("heading"))
    if schema_name == "foxglove.Log":
        return Log(timestamp=_ts(m["timestamp"]), level=_LEVELS[m["level"]], message=m["message"], name=m["name"],
                   file=m["file"], line=m["line"])
    raise ValueError(f"no SDK type for {schema_name!r}")


_TYPED = {"foxglove.SceneUpdate": SceneUpdateChannel, "foxglove.Grid": GridChannel,
          "foxglove.LocationFix": LocationFixChannel, "foxglove.Log": LogChannel}


# ----------------------------------------------------------------------------- the server
class _Subscriptions(ServerListener):
    """Counts subscriptions, so a caller can wait for a viewer instead of sleeping."""

    def __init__(self):
        self.cond = threading.Condition()
        self.topics: set[str] = set()
        self.count = 0

    def on_subscribe(self, client, channel) -> None:
        with self.cond:
            self.topics.add(channel.topic)
            self.count += 1
            self.cond.notify_all()

    def on_unsubscribe(self, client, channel) -> None:
        with self.cond:
            self.count -= 1
            self.cond.notify_all()


def start_server(host: str, port: int, *, name: str, context, listener=None, capabilities=(),
                 playback_time_range=None):
    """foxglove.start_server with the failure as a one-line LiveError."""
    try:
        return foxglove.start_server(name=name, host=host, port=port, context=context, server_listener=listener,
                                     capabilities=list(capabilities), playback_time_range=playback_time_range)
    except Exception as e:  # the SDK raises RuntimeError("FoxgloveError: Failed to bind port: ...")
        msg = " ".join(str(e).split()).replace("FoxgloveError: ", "")
        raise LiveError(f"cannot serve Foxglove on {host}:{port}: {msg}") from None


class ServerSink:
    """A view sink publishing on a foxglove-sdk server's context (one channel per topic)."""

    def __init__(self, context, server):
        self.context, self.server = context, server
        self.channels: dict[str, object] = {}
        self.published = 0

    def channel(self, topic: str, schema_name: str):
        ch = self.channels.get(topic)
        if ch is None:
            if schema_name in _TYPED:
                ch = _TYPED[schema_name](topic, context=self.context)
            else:
                ch = foxglove.Channel(topic, schema=VIEW_SCHEMAS[schema_name], context=self.context)
            self.channels[topic] = ch
        return ch

    def wants(self, topic: str) -> bool:
        """Does any client subscribe to ``topic`` now? (A topic without a channel yet: True, so
        the message is built and `publish` creates and advertises its channel.)"""
        ch = self.channels.get(topic)
        return ch is None or ch.has_sinks()

    def publish(self, topic: str, schema_name: str, msg: dict, log_time_ns: int) -> None:
        ch = self.channel(topic, schema_name)
        if not ch.has_sinks():  # nobody watches this channel: skip the conversion
            return
        ch.log(to_sdk(schema_name, msg) if schema_name in _TYPED else msg, log_time=int(log_time_ns))
        self.published += 1

    def time(self, t_ns: int) -> None:
        self.server.broadcast_time(int(t_ns))


class LiveView:
    """The live Foxglove server of one mission (see the module docstring).

    ``LiveView(host, port, field_info, name=None, pose_hz=0, keep_pose=None)``; ``field_info`` a
    `logs.view.FieldInfo` (``FieldInfo.from_field(field, grid_n)``); ``pose_hz``: the robots'
    per-step messages at most that often per robot (wall time), the steps ``keep_pose(t)`` always
    (logs/view.py `MissionView`). ``port`` 0 picks a free port (``.port`` says which). `close()`
    stops the server; usable as a context manager.
    """

    def __init__(self, host: str, port: int, field_info: FieldInfo, name: str | None = None, pose_hz: float = 0.0,
                 keep_pose=None):
        self.host = host
        self.context = foxglove.Context()  # our own: nothing else logged in this process reaches viewers
        self.subs = _Subscriptions()
        self.server = start_server(host, port, name=name or "hotspot-swarm", context=self.context,
                                   listener=self.subs, capabilities=[Capability.Time])
        self.port = self.server.port
        self.sink = ServerSink(self.context, self.server)
        self.view = MissionView(self.sink, field_info, pose_hz=pose_hz, keep_pose=keep_pose)
        self.lock = threading.Lock()
        self.closed = False
        self.cpu_s = 0.0  # CPU time of the calls into the view (building, converting, sending)
        # the channels exist from the start, so a viewer sees (and can subscribe to) them at once
        for topic, schema in (("/mission/scene", "foxglove.SceneUpdate"), ("/mission/truth", "foxglove.Grid"),
                              ("/mission/log", "foxglove.Log"), ("/mission/result", "hotspot.MissionResult"),
                              ("/fleet/posterior", "foxglove.Grid"), ("/fleet/cells", "foxglove.SceneUpdate"),
                              ("/fleet/links", "hotspot.LinkDelivery"), ("/fleet/comms", "foxglove.SceneUpdate")):
            self.sink.channel(topic, schema)

    def add_robots(self, ids) -> None:
        """Advertise the per-robot channels of robots ``ids`` before their first message."""
        with self.lock:
            for rid in ids:
                for kind, schema in (("scene", "foxglove.SceneUpdate"), ("location", "foxglove.LocationFix"),
                                     ("log", "foxglove.Log")):
                    self.sink.channel(f"/robot/{int(rid)}/{kind}", schema)

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def wait_for_subscriptions(self, n: int, timeout: float) -> bool:
        """Block until at least ``n`` channel subscriptions exist (a viewer is listening)."""
        with self.subs.cond:
            return self.subs.cond.wait_for(lambda: self.subs.count >= n, timeout)

    def _call(self, name: str, *args, **kw):
        with self.lock:
            if self.closed:
                return None
            c0 = time.thread_time()
            try:
                return getattr(self.view, name)(*args, **kw)
            finally:
                self.cpu_s += time.thread_time() - c0

    def stats(self) -> dict:
        """What the server did so far: its URL, messages published to clients, the view's CPU."""
        with self.lock:
            return {"url": self.url, "published": self.sink.published, "view_cpu_s": round(self.cpu_s, 4)}

    def start(self, t: int = 0) -> None:
        self._call("start", t)

    def pose(self, rid, t, lon, lat, heading, trail=()) -> None:
        self._call("pose", rid, t, lon, lat, heading, trail)

    def surface(self, rid, t, epoch, generators=None, ids=None, links=None) -> None:
        self._call("surface", rid, t, epoch, generators, ids, links)

    def posterior(self, rid, t, epoch, mean, std) -> bool:
        return bool(self._call("posterior", rid, t, epoch, mean, std))

    def event(self, rid, t, kind, peer=None, detail=None) -> None:
        self._call("event", rid, t, kind, peer, detail)

    def log(self, t, message, level="INFO") -> None:
        self._call("log", t, message, level)

    def robot_lost(self, rid, t) -> None:
        self._call("robot_lost", rid, t)

    def final(self, t, hotspot, true_hotspot=None, metrics=None) -> None:
        self._call("final", t, hotspot, true_hotspot, metrics)

    def close(self, linger: float = 0.0) -> None:
        """Stop the server. With ``linger``, first give connected viewers up to that many seconds
        to take what is queued for them (the SDK has no flush): it stops as soon as none is
        subscribed any more, or when the time is up."""
        with self.lock:
            if self.closed:
                return
            self.closed = True
        if linger > 0:
            with self.subs.cond:
                self.subs.cond.wait_for(lambda: self.subs.count <= 0, linger)
        self.server.stop()

    def __enter__(self) -> "LiveView":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
