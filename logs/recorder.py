"""`hotspot record`: write everything that crosses a mission's key space to one MCAP file.

Like `ros2 bag record`: a peer session subscribes to `hotspot/<mission>/**` and writes each
payload, byte for byte, on a channel named by its key expression (schema: the wire envelope).
Liveliness changes are recorded too, as events. The recorder declares its own liveliness token
`hotspot/<m>/recorder/alive` only after its subscriber exists, so a mission that waits for that
token never publishes before it is heard. SIGINT or SIGTERM closes the file cleanly; the last
line on stdout is a JSON object with how many messages were recorded, per kind.
"""

from __future__ import annotations

import json
import signal
import sys
import threading
import time
from collections import Counter

import zenoh

from comms import keys
from comms.session import DEFAULT_LISTEN, open_session
from logs import schemas
from logs.writer import McapLog


class MissionRecording:
    """mission.mcap: every payload under the mission's key space, byte for byte, on a channel
    named by its key expression, and liveliness changes as /mission/event records. Written by
    the recorder process (from Zenoh) and by in-process missions (from the in-memory network).
    Thread-safe: Zenoh calls back from its own threads."""

    def __init__(self, path):
        self.counts: Counter = Counter()
        self.lock = threading.Lock()
        self.log = McapLog(path)
        self.log.channel("/mission/event", "hotspot.Event", schemas.EVENT)

    def message(self, key_expr: str, raw: bytes) -> None:
        parsed = keys.parse_key(key_expr)
        with self.lock:
            if not self.log.closed:
                self.log.write(key_expr, raw, time.time_ns())
                self.counts[parsed[1] if parsed else "other"] += 1

    def alive(self, key_expr: str, present: bool) -> None:
        with self.lock:
            if not self.log.closed:
                self.log.write("/mission/event", {"t": 0, "kind": "alive" if present else "gone", "key": key_expr},
                               time.time_ns())

    def flush(self) -> None:
        with self.lock:
            if not self.log.closed:
                self.log.flush()

    def close(self) -> dict:
        """Finish the file; returns what was recorded (the recorder prints it)."""
        with self.lock:
            self.log.close()
        return {"recorded": sum(self.counts.values()), "by_kind": dict(self.counts), "file": str(self.log.path)}


def record_main(a) -> int:
    keys.validate_mission_name(a.mission)
    stop = threading.Event()
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda *_: stop.set())
    rec = MissionRecording(a.out)
    session = open_session([DEFAULT_LISTEN], a.connect, a.zenoh_config)
    try:
        sub = session.declare_subscriber(
            keys.mission_wildcard(a.mission), lambda s: rec.message(str(s.key_expr), s.payload.to_bytes()))
        live = session.liveliness().declare_subscriber(
            keys.kind_wildcard(a.mission, "alive"),
            lambda s: rec.alive(str(s.key_expr), s.kind == zenoh.SampleKind.PUT), history=True)
        token = session.liveliness().declare_token(keys.key(a.mission, "recorder/alive"))
        sys.stderr.write(f"recorder: recording hotspot/{a.mission}/** to {a.out}\n")
        while not stop.wait(0.5):
            rec.flush()
        token.undeclare()
        sub.undeclare()
        live.undeclare()
    finally:
        session.close()
        result = rec.close()
    sys.stdout.write(json.dumps(result) + "\n")
    sys.stdout.flush()
    return 0
