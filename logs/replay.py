"""`hotspot replay info | play | recover`: look into, re-publish and salvage recordings.

(`replay report`, which rebuilds a mission's science, is agents/programs/report.py.)
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from logs.reader import RecordingError, open_recording


# ---------------------------------------------------------------------- play
def _mission_time(data: bytes) -> float | None:
    try:
        obj = json.loads(data)
    except (ValueError, UnicodeDecodeError):
        return None
    t = obj.get("t") if isinstance(obj, dict) else None
    return float(t) if isinstance(t, (int, float)) and not isinstance(t, bool) else None


def play_main(a) -> int:
    """Re-publish recorded messages in order over Zenoh, `rate` mission-time units per second,
    under `prefix` (default 'replay'), so nothing live is touched."""
    from comms.session import DEFAULT_LISTEN, open_session

    if not a.rate > 0:
        raise ValueError(f"--rate must be > 0, got {a.rate}")
    rec = open_recording(a.file)
    topics = set(a.topics) if a.topics else None
    msgs = [m for m in rec.messages() if topics is None or m.topic in topics]
    if not msgs:
        raise RecordingError(f"{a.file}: no messages to play" + (f" on {sorted(topics)}" if topics else ""))
    times = []
    last = 0.0
    for m in msgs:  # mission time of each message; records without one keep the previous
        t = _mission_time(m.data)
        last = t if t is not None else last
        times.append(last)
    prefix = a.prefix.strip("/")
    listen = [a.listen] if a.listen else [DEFAULT_LISTEN]
    with open_session(listen, a.connect or None) as s:
        while True:
            t0 = time.monotonic()
            sent = 0
            for m, t in zip(msgs, times):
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
    if a.replay_cmd == "play":
        return play_main(a)
    if a.replay_cmd == "recover":
        from logs.salvage import recover

        r = recover(a.file, a.out)
        print(f"recovered {r.messages} messages to {a.out}" + ("" if r.complete else f"; lost: {r.error}, "
                                                              f"{r.lost_bytes} bytes"))
        return 0
    return 1
