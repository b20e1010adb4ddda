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
from comms.session import open_session
from logs import schemas
from logs.writer import McapLog


def record_main(a) -> int:
    keys.validate_mission_name(a.mission)
    stop = threading.Event()
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda *_: stop.set())
    counts: Counter = Counter()
    lock = threading.Lock()
    log = McapLog(a.out)
    log.channel("/mission/event", "hotspot.Event", schemas.EVENT)
    session = open_session(["tcp/127.0.0.1:0"], a.connect, a.zenoh_config)
    try:
        def on_sample(sample: zenoh.Sample) -> None:
            key = str(sample.key_expr)
            raw = sample.payload.to_bytes()
            parsed = keys.parse_key(key)
            with lock:
                if not log.closed:
                    log.write(key, raw, time.time_ns())
                    counts[parsed[1] if parsed else "other"] += 1

        def on_token(sample: zenoh.Sample) -> None:
            with lock:
                if not log.closed:
                    log.write("/mission/event", {"t": 0, "kind": "alive" if sample.kind == zenoh.SampleKind.PUT
                                                 else "gone", "key": str(sample.key_expr)}, time.time_ns())

        sub = session.declare_subscriber(keys.mission_wildcard(a.mission), on_sample)
        live = session.liveliness().declare_subscriber(keys.kind_wildcard(a.mission, "alive"), on_token,
                                                       history=True)
        token = session.liveliness().declare_token(keys.key(a.mission, "recorder/alive"))
        sys.stderr.write(f"recorder: recording hotspot/{a.mission}/** to {a.out}\n")
        while not stop.wait(0.5):
            with lock:
                log.flush()
        token.undeclare()
        sub.undeclare()
        live.undeclare()
    finally:
        session.close()
        with lock:
            log.close()
    sys.stdout.write(json.dumps({"recorded": sum(counts.values()), "by_kind": dict(counts), "file": a.out}) + "\n")
    sys.stdout.flush()
    return 0
