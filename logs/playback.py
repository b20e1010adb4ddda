"""`hotspot replay play FILES --foxglove [HOST:]PORT`: recordings served to Foxglove with play,
pause, seek and speed (the SDK's playback control).

What is served: `logs.timeline.mission_timeline` of the files, i.e. the live view's channels
rebuilt from the records (same builder, same SDK types, mission time: step t is t seconds) and
every other recorded message once, as recorded (JSON with its recorded schema), envelopes on
the key they crossed Zenoh on. The server advertises ``PlaybackControl`` and ``Time`` with the
timeline's time range; the Foxglove app (or any client speaking the SDK's PlaybackControlRequest)
drives it:

* play / pause; speed is mission seconds per wall second (``--rate`` is the initial speed);
* seek to T: playback continues from the first message at or after T, and the state at T is
  sent first, stamped T: every 3D entity alive at T (SceneUpdates replayed up to T, deletions
  applied) and the newest message at or before T of every other non-log channel, so a viewer
  that jumps into the middle sees the field, the cells, the paths and the posterior at once;
* at the end the state becomes Ended (with ``--loop``, playback starts again from the start).

The player is one thread; control requests come on the SDK's thread and wake it through a
condition variable, so pausing, seeking or a new speed takes effect at once.
"""

from __future__ import annotations

import bisect
import dataclasses
import json
import signal
import sys
import threading
import time

import foxglove
from foxglove import Schema
from foxglove.websocket import Capability, PlaybackCommand, PlaybackState, PlaybackStatus, ServerListener

from comms.codec import peek
from logs import schemas
from logs.live import ServerSink, parse_endpoint, start_server, to_sdk
from logs.reader import RecordingError
from logs.timeline import Item, mission_timeline

MIN_SPEED, MAX_SPEED = 0.01, 1000.0


def _clamp(speed: float) -> float:
    return MIN_SPEED if not speed == speed else max(MIN_SPEED, min(float(speed), MAX_SPEED))  # NaN -> min


def as_foxglove(it: Item) -> Item:
    """A binary envelope (comms/wire_binary.py) as its JSON twin for a Foxglove viewer, which
    decodes only the well-known encodings: the same fields, on the same topic, with the JSON
    envelope's schema (`replay play` onto Zenoh republishes the recorded bytes themselves)."""
    if it.view or it.encoding != schemas.BINARY_ENCODING:
        return it
    env = peek(it.data)
    if env is None:
        return it
    schema = json.dumps(schemas.ENVELOPE_SCHEMA, sort_keys=True, separators=(",", ":")).encode()
    return dataclasses.replace(it, schema_name=schemas.ENVELOPE_NAME, encoding=schemas.JSON,
                               schema_encoding=schemas.JSONSCHEMA, schema=schema,
                               data=json.dumps(env, separators=(",", ":")).encode())


class Player:
    """The timeline, a position in it and the play state; `serve()` runs the playback loop."""

    def __init__(self, items: list[Item], context, speed: float = 1.0, start_ns: int | None = None,
                 loop: bool = False):
        if not items:
            raise RecordingError("nothing to play")
        self.items = [as_foxglove(it) for it in items]
        self.times = [it.t_ns for it in items]
        self.start_ns, self.end_ns = self.times[0], self.times[-1]
        self.context = context
        self.cond = threading.Condition()
        self.speed = _clamp(speed)
        self.status = PlaybackStatus.Paused
        self.loop = loop
        self.index = 0
        self.position = self.start_ns if start_ns is None else max(self.start_ns, min(int(start_ns), self.end_ns))
        self.index = bisect.bisect_left(self.times, self.position)
        self.anchor = (time.monotonic(), self.position)  # (wall, mission ns) of the last (re)start
        self.server = None
        self.sink = None
        self.raw_channels: dict[str, foxglove.Channel] = {}
        # the state at the start position goes out when playback first starts (a snapshot sent
        # before any client is there would reach nobody); a seek sends its own at once
        self.pending_snapshot = False
        self.primed = self.index == 0
        self.stopped = False
        self.published = 0

    # ------------------------------------------------------------------ channels
    def attach(self, server) -> None:
        """Create every channel up front, so a viewer sees them all on connecting."""
        self.server = server
        self.sink = ServerSink(self.context, server)
        for it in self.items:
            if it.view:
                self.sink.channel(it.topic, it.schema_name)
            elif it.topic not in self.raw_channels:
                schema = Schema(name=it.schema_name, encoding=it.schema_encoding, data=it.schema) \
                    if it.schema_name else None
                self.raw_channels[it.topic] = foxglove.Channel(it.topic, schema=schema, message_encoding=it.encoding,
                                                               context=self.context)

    def _emit(self, it: Item, log_time_ns: int | None = None) -> None:
        t = it.t_ns if log_time_ns is None else log_time_ns
        if it.view:
            ch = self.sink.channel(it.topic, it.schema_name)
            if ch.has_sinks():
                ch.log(to_sdk(it.schema_name, it.data) if it.schema_name.startswith("foxglove.") else it.data,
                       log_time=t)
        else:
            ch = self.raw_channels[it.topic]
            if ch.has_sinks():
                ch.log(it.data, log_time=t)
        self.published += 1

    def snapshot(self, upto: int) -> list[Item]:
        """The state at ``items[:upto]`` (module docstring: entities alive, newest per channel)."""
        scenes: dict[str, dict[str, dict]] = {}
        newest: dict[str, Item] = {}
        for it in self.items[:upto]:
            if it.view and it.schema_name == "foxglove.SceneUpdate":
                ents = scenes.setdefault(it.topic, {})
                for d in it.data["deletions"]:
                    if d["type"] == 1:
                        ents.clear()
                    else:
                        ents.pop(d["id"], None)
                for e in it.data["entities"]:
                    ents[e["id"]] = e
            elif it.schema_name != "foxglove.Log":
                newest[it.topic] = it
        out = [Item(0, 0, topic, "foxglove.SceneUpdate", "", "", b"", {"deletions": [], "entities": list(e.values())},
                    view=True) for topic, e in scenes.items() if e]
        return out + list(newest.values())

    # ------------------------------------------------------------------ control (SDK thread)
    def _now_ns(self) -> int:
        wall, pos = self.anchor
        if self.status != PlaybackStatus.Playing:
            return pos
        return pos + int((time.monotonic() - wall) * 1e9 * self.speed)

    def control(self, req) -> PlaybackState:
        with self.cond:
            did_seek = req.seek_time is not None
            if self.status == PlaybackStatus.Playing:
                self.anchor = (time.monotonic(), self._now_ns())
            if did_seek:
                self.position = max(self.start_ns, min(int(req.seek_time), self.end_ns))
                self.index = bisect.bisect_left(self.times, self.position)
                self.anchor = (time.monotonic(), self.position)
                self.pending_snapshot = True
                if self.status == PlaybackStatus.Ended:
                    self.status = PlaybackStatus.Paused
            self.speed = _clamp(req.playback_speed)
            if req.playback_command == PlaybackCommand.Play and self.status != PlaybackStatus.Ended:
                if self.status != PlaybackStatus.Playing:
                    self.anchor = (time.monotonic(), self.anchor[1])
                if not self.primed:
                    self.pending_snapshot = True
                self.status = PlaybackStatus.Playing
            elif req.playback_command == PlaybackCommand.Pause and self.status == PlaybackStatus.Playing:
                self.anchor = (time.monotonic(), self._now_ns())
                self.status = PlaybackStatus.Paused
            self.cond.notify_all()
            return PlaybackState(status=self.status, current_time=self.anchor[1], playback_speed=self.speed,
                                 did_seek=did_seek, request_id=req.request_id)

    def stop(self) -> None:
        with self.cond:
            self.stopped = True
            self.cond.notify_all()

    # ------------------------------------------------------------------ the loop (player thread)
    def serve(self) -> None:
        """Play until `stop()`: publish what is due, wait (on the condition) for the next."""
        last_time = None
        while True:
            with self.cond:
                if self.stopped:
                    return
                if self.pending_snapshot:
                    self.pending_snapshot = False
                    self.primed = True
                    pos = self.position
                    for it in self.snapshot(self.index):
                        self._emit(it, pos)
                    self.server.broadcast_time(pos)
                if self.status != PlaybackStatus.Playing:
                    self.cond.wait()
                    continue
                if self.index >= len(self.items):
                    if self.loop:
                        self.index, self.anchor = 0, (time.monotonic(), self.start_ns)
                        continue
                    self.status = PlaybackStatus.Ended
                    self.anchor = (time.monotonic(), self.end_ns)
                    self.server.broadcast_playback_state(PlaybackState(
                        status=self.status, current_time=self.end_ns, playback_speed=self.speed, did_seek=False,
                        request_id=None))
                    continue
                now = self._now_ns()
                due = self.times[self.index]
                if due > now:  # pacing in mission time; a control request wakes us early
                    self.cond.wait(min(1.0, (due - now) / 1e9 / self.speed))
                    continue
                while self.index < len(self.items) and self.times[self.index] <= now:
                    self._emit(self.items[self.index])
                    self.index += 1
                if due != last_time:
                    last_time = due
                    self.server.broadcast_time(due)


class _Listener(ServerListener):
    def __init__(self, player: Player):
        self.player = player

    def on_playback_control_request(self, playback_control_request):
        return self.player.control(playback_control_request)


def serve_main(a) -> int:
    """The CLI's `replay play FILES --foxglove [HOST:]PORT`: serve until SIGINT or SIGTERM.
    `a`: a logs.replay.PlayOptions (not imported here: logs/replay.py imports this module)."""
    host, port = parse_endpoint(a.foxglove)
    if not a.rate > 0:
        raise ValueError(f"--rate must be > 0, got {a.rate}")
    items, info = mission_timeline(a.files)
    if a.topics:
        keep = set(a.topics)
        items = [it for it in items if it.topic in keep]
        if not items:
            raise RecordingError(f"no messages on {sorted(keep)} in these files")
    context = foxglove.Context()
    player = Player(items, context, speed=a.rate, start_ns=int(a.start_offset * 1e9) if a.start_offset else None,
                    loop=a.loop)
    server = start_server(host, port, name=f"hotspot replay {info.name if info else ''}".strip(), context=context,
                          listener=_Listener(player), capabilities=[Capability.PlaybackControl, Capability.Time],
                          playback_time_range=(player.start_ns, player.end_ns))
    player.attach(server)
    stop = threading.Event()
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda *_: (stop.set(), player.stop()))
    thread = threading.Thread(target=player.serve, name="replay-player", daemon=True)
    thread.start()
    n_view = sum(it.view for it in items)
    sys.stderr.write(f"replay: serving {len(items)} messages ({n_view} view, {len(items) - n_view} recorded) on "
                     f"{len({it.topic for it in items})} channels, mission time {player.start_ns / 1e9:g}.."
                     f"{player.end_ns / 1e9:g} s, at ws://{host}:{server.port} (Foxglove: Open connection, "
                     f"Foxglove WebSocket); paused until a client plays\n")
    sys.stderr.flush()
    stop.wait()
    player.stop()
    thread.join(timeout=5)
    server.stop()
    sys.stderr.write(f"replay: stopped after {player.published} messages\n")
    return 0


__all__ = ["Player", "serve_main"]
