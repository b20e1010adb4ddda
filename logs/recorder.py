"""`hotspot record`: write everything that crosses a mission's key space to one MCAP file.

Like `ros2 bag record`: a peer session subscribes to `hotspot/<mission>/**` and writes each
payload, byte for byte, on a channel named by its key expression (schema: the wire envelope).
Liveliness changes are recorded too, as events. The recorder declares its own liveliness token
`hotspot/<m>/recorder/alive` only after its subscriber exists, so a mission that waits for that
token never publishes before it is heard. SIGINT or SIGTERM closes the file cleanly; the last
line on stdout is a JSON object with how many messages were recorded, per kind, and how many
keys the filters left out.

Filters, as `ros2 bag record --regex / --exclude`: ``--topics REGEX`` keeps only keys in which
REGEX is found (Python `re.search`), ``--exclude REGEX`` drops keys in which it is found; a
liveliness event is filtered by its token's key. A bad expression is refused before anything
starts. The file's ``hotspot.recording`` metadata says whether it was filtered, so a filtered
file never passes for "every byte of the mission".

Metadata (logs/provenance.py): versions and process at once; the mission configuration and the
field (spec, digest) as soon as the mission's runner answers the configuration query, with the
field's source (data file or spec) as an attachment.
"""

from __future__ import annotations

import json
import re
import signal
import sys
import threading
import time
from collections import Counter

import zenoh

from comms import keys
from comms.session import open_session
from logs import provenance, schemas
from logs.writer import McapLog

CONFIG_WAIT_S = 10.0


def compile_filter(pattern: str | None, flag: str) -> re.Pattern | None:
    """The compiled ``--topics`` / ``--exclude`` expression; ValueError (one line) if it is bad."""
    if pattern is None:
        return None
    try:
        return re.compile(pattern)
    except re.error as e:
        raise ValueError(f"{flag}: bad regular expression {pattern!r}: {e}") from None


def key_filter(topics: re.Pattern | None, exclude: re.Pattern | None):
    """keep(key) -> bool for the two filters."""
    def keep(key: str) -> bool:
        return (topics is None or topics.search(key) is not None) and (exclude is None or exclude.search(key) is None)
    return keep


def _field_metadata(log, lock, session, mission: str) -> None:
    """Ask the runner for the configuration; write the mission and field metadata and the
    field's source attachment (nothing if no runner answers: a recorder of a hand-started fleet)."""
    try:
        for reply in session.get(keys.key(mission, "config"), timeout=CONFIG_WAIT_S):
            if reply.ok is None:
                continue
            cfg = json.loads(reply.ok.payload.to_bytes())
            fld = None
            try:
                from field.spec import load_field

                fld = load_field(cfg.get("field", ""))
            except Exception:  # a field this machine cannot load: the spec is still recorded
                pass
            with lock:
                if not log.closed:
                    log.metadata("hotspot.mission", provenance.mission(cfg))
                    log.metadata("hotspot.field", provenance.field(cfg.get("field", ""), fld))
                    provenance.attach_field(log, cfg.get("field", ""))
            return
    except Exception as e:  # metadata never stops a recording
        sys.stderr.write(f"recorder: no mission metadata: {e}\n")


def record_main(a) -> int:
    keys.validate_mission_name(a.mission)
    keep = key_filter(compile_filter(getattr(a, "topics", None), "--topics"),
                      compile_filter(getattr(a, "exclude", None), "--exclude"))
    filtered = getattr(a, "topics", None) is not None or getattr(a, "exclude", None) is not None
    stop = threading.Event()
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda *_: stop.set())
    counts: Counter = Counter()
    lock = threading.Lock()
    log = McapLog(a.out)
    provenance.write(log, "recorder")
    log.metadata("hotspot.recording", {
        "filtered": str(filtered).lower(), "topics": getattr(a, "topics", None) or "",
        "exclude": getattr(a, "exclude", None) or "", "complete_mission": str(not filtered).lower(),
        "note": ("only keys passing --topics/--exclude were recorded: NOT every byte of the mission" if filtered
                 else "every payload that crossed the mission's key space")})
    skipped: Counter = Counter()
    log.channel("/mission/event", "hotspot.Event", schemas.EVENT)
    session = open_session(["tcp/127.0.0.1:0"], a.connect, a.zenoh_config)
    try:
        def on_sample(sample: zenoh.Sample) -> None:
            key = str(sample.key_expr)
            if not keep(key):
                with lock:
                    skipped["messages"] += 1
                return
            raw = sample.payload.to_bytes()
            parsed = keys.parse_key(key)
            with lock:
                if not log.closed:
                    log.write(key, raw, time.time_ns())
                    counts[parsed[1] if parsed else "other"] += 1

        def on_token(sample: zenoh.Sample) -> None:
            if not keep(str(sample.key_expr)):
                with lock:
                    skipped["events"] += 1
                return
            with lock:
                if not log.closed:
                    log.write("/mission/event", {"t": 0, "kind": "alive" if sample.kind == zenoh.SampleKind.PUT
                                                 else "gone", "key": str(sample.key_expr)}, time.time_ns())

        sub = session.declare_subscriber(keys.mission_wildcard(a.mission), on_sample)
        live = session.liveliness().declare_subscriber(keys.kind_wildcard(a.mission, "alive"), on_token,
                                                       history=True)
        token = session.liveliness().declare_token(keys.key(a.mission, "recorder/alive"))
        sys.stderr.write(f"recorder: recording hotspot/{a.mission}/** to {a.out}"
                         + (" (filtered)" if filtered else "") + "\n")
        threading.Thread(target=_field_metadata, args=(log, lock, session, a.mission), daemon=True).start()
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
    sys.stdout.write(json.dumps({"recorded": sum(counts.values()), "by_kind": dict(counts), "file": a.out,
                                 "filtered_out": dict(skipped)}) + "\n")
    sys.stdout.flush()
    return 0
