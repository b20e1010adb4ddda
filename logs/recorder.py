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
import os
import re
import signal
import sys
import threading
import time
from collections import Counter

import zenoh

from comms import keys, wire_binary
from comms.session import DEFAULT_LISTEN, open_session
from logs import provenance, schemas
from logs.writer import McapLog

CONFIG_WAIT_S = 10.0
#: once its runner has gone, the recorder finishes its file and exits within this
RUNNER_GONE_EXIT_S = 20.0


#: the largest mission time taken from a payload as its log time (a mission's budget is far below)
MAX_T = 10**6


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


def _field_metadata(rec: "MissionRecording", session, mission: str) -> None:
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
            rec.mission_metadata(cfg, fld)
            return
    except Exception as e:  # metadata never stops a recording
        sys.stderr.write(f"recorder: no mission metadata: {e}\n")


class MissionRecording:
    """mission.mcap: every payload under the mission's key space that the filter keeps, byte for
    byte, on a channel named by its key expression, liveliness changes as /mission/event records,
    and the metadata of logs/provenance.py. Written by the recorder process (from Zenoh) and by
    in-process missions (from the in-memory network). Thread-safe: Zenoh calls back from its own
    threads."""

    def __init__(self, path, role: str = "recorder", topics: str | None = None, exclude: str | None = None,
                 compression: str = "zstd"):
        self.keep = key_filter(compile_filter(topics, "--topics"), compile_filter(exclude, "--exclude"))
        filtered = topics is not None or exclude is not None
        self.counts: Counter = Counter()
        self.skipped: Counter = Counter()
        self.lock = threading.Lock()
        self.log = McapLog(path, compression=compression)
        self.t = 0  # the highest mission time an envelope carried so far
        provenance.write(self.log, role)
        self.log.metadata("hotspot.recording", {
            "filtered": str(filtered).lower(), "topics": topics or "", "exclude": exclude or "",
            "complete_mission": str(not filtered).lower(),
            "note": ("only keys passing --topics/--exclude were recorded: NOT every byte of the mission" if filtered
                     else "every payload that crossed the mission's key space")})
        self.log.channel("/mission/event", "hotspot.Event", schemas.EVENT)

    def _mission_ns(self, raw: bytes) -> int:
        """The log time of a payload: the mission time its envelope carries (step t is t seconds,
        as in the robots' logs), else the highest one seen so far (a payload without one, or one
        that does not decode); the wall clock is its publish time. Called under the lock."""
        head = wire_binary.header(raw)
        if head is None and raw[:1] == b"{":
            try:
                head = json.loads(raw)
            except (ValueError, UnicodeDecodeError):
                head = None
        t = head.get("t") if isinstance(head, dict) else None
        if type(t) is int and 0 <= t <= MAX_T:
            self.t = max(self.t, t)
            return t * 10**9
        return self.t * 10**9

    def message(self, key_expr: str, raw: bytes) -> None:
        if not self.keep(key_expr):
            with self.lock:
                self.skipped["messages"] += 1
            return
        parsed = keys.parse_key(key_expr)
        with self.lock:
            if not self.log.closed:
                self.log.write(key_expr, raw, self._mission_ns(raw), time.time_ns())
                self.counts[parsed[1] if parsed else "other"] += 1

    def alive(self, key_expr: str, present: bool) -> None:
        if not self.keep(key_expr):
            with self.lock:
                self.skipped["events"] += 1
            return
        with self.lock:
            if not self.log.closed:
                self.log.write("/mission/event", {"t": 0, "kind": "alive" if present else "gone", "key": key_expr},
                               self.t * 10**9, time.time_ns())

    def mission_metadata(self, cfg: dict, fld) -> None:
        """The mission and field metadata and the field's source attachment."""
        with self.lock:
            if not self.log.closed:
                self.log.metadata("hotspot.mission", provenance.mission(cfg))
                self.log.metadata("hotspot.field", provenance.field(cfg.get("field", ""), fld))
                provenance.attach_field(self.log, cfg.get("field", ""))

    def flush(self) -> None:
        with self.lock:
            if not self.log.closed:
                self.log.flush()

    def close(self) -> dict:
        """Finish the file; returns what was recorded (the recorder prints it)."""
        with self.lock:
            self.log.close()
        return {"recorded": sum(self.counts.values()), "by_kind": dict(self.counts), "file": str(self.log.path),
                "filtered_out": dict(self.skipped)}


def record_main(mission: str, out, connect: list[str], zenoh_config: str | None = None,
                topics: str | None = None, exclude: str | None = None, compression: str = "zstd",
                watch_fd: int | None = None) -> int:
    """The recorder process (`hotspot record`): every key of hotspot/<mission>/** into the MCAP
    file `out`, those matching `topics` and not `exclude` (regular expressions) if given.
    Supervised by a runner (`watch_fd`, its pipe), it also stops when the runner's process goes
    (agents/system/children.py), finishing its file first."""
    from comms.lifeline import quiet_std_streams, watch_parent

    keys.validate_mission_name(mission)
    stop = threading.Event()
    gone = threading.Event()
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda *_: stop.set())
    watch = watch_fd
    if watch is not None:
        quiet_std_streams()

    def runner_gone():
        gone.set()
        stop.set()
        # finish the file, but never outlive the runner by more than this, whatever blocks
        t = threading.Timer(RUNNER_GONE_EXIT_S, os._exit, (1,))
        t.daemon = True
        t.start()

    watch_parent(watch, runner_gone)
    rec = MissionRecording(out, topics=topics, exclude=exclude, compression=compression)
    try:
        session = open_session([DEFAULT_LISTEN], connect, zenoh_config)
    except BaseException:
        rec.close()
        raise
    try:
        sub = session.declare_subscriber(
            keys.mission_wildcard(mission), lambda s: rec.message(str(s.key_expr), s.payload.to_bytes()))
        live = session.liveliness().declare_subscriber(
            keys.kind_wildcard(mission, "alive"),
            lambda s: rec.alive(str(s.key_expr), s.kind == zenoh.SampleKind.PUT), history=True)
        token = session.liveliness().declare_token(keys.key(mission, "recorder/alive"))
        sys.stderr.write(f"recorder: recording hotspot/{mission}/** to {out}"
                         + (" (filtered)" if topics or exclude else "")
                         + "\n")
        threading.Thread(target=_field_metadata, args=(rec, session, mission), daemon=True).start()
        while not stop.wait(0.5):
            rec.flush()
        if gone.is_set():
            sys.stderr.write("recorder: the mission runner has gone; finishing the file\n")
        token.undeclare()
        sub.undeclare()
        live.undeclare()
    finally:
        rec.flush()
        session.close()
        result = rec.close()
    sys.stdout.write(json.dumps(result) + "\n")
    sys.stdout.flush()
    return 1 if gone.is_set() else 0
