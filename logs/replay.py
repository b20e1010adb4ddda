"""`hotspot replay info | play | recover`: look into, re-publish and salvage recordings.

(`replay report`, which rebuilds a mission's science, is agents/results/report.py.)
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from logs.reader import RecordingError


@dataclass(frozen=True)
class PlayOptions:
    """`hotspot replay play`: what to play, how fast, and where."""

    files: tuple[str, ...]
    rate: float = 1.0  # speed factor: one mission step is one second
    start_offset: float = 0.0  # mission time (steps) to start at
    topics: tuple[str, ...] | None = None  # only these channels (exact topic names)
    loop: bool = False
    foxglove: str | None = None  # [HOST:]PORT: serve to Foxglove instead of publishing over Zenoh
    connect: tuple[str, ...] = ()
    listen: str | None = None
    prefix: str = "replay"


# ---------------------------------------------------------------------- play
def play_main(a: PlayOptions) -> int:
    """Re-publish recorded messages in mission-time order over Zenoh at `rate` times mission speed
    (one mission step is one second, the live view's time base), under `prefix` (default 'replay'), so nothing live is touched. Several files (a
    mission directory) are merged and every message goes out once (logs/timeline.py). With
    ``--foxglove [HOST:]PORT`` the recordings are served to Foxglove instead (logs/playback.py)."""
    if a.foxglove:
        from logs.playback import serve_main

        return serve_main(a)
    from comms.session import DEFAULT_LISTEN, open_session
    from logs.timeline import raw_timeline

    topics = set(a.topics) if a.topics else None
    msgs = [m for m in raw_timeline(a.files) if topics is None or m.topic in topics]
    if not msgs:
        raise RecordingError(f"{' '.join(map(str, a.files))}: no messages to play"
                             + (f" on {sorted(topics)}" if topics else ""))
    prefix = a.prefix.strip("/")
    listen = [a.listen] if a.listen else [DEFAULT_LISTEN]
    with open_session(listen, list(a.connect) or None) as s:
        while True:
            t0 = time.monotonic()
            sent = 0
            for m in msgs:
                t = m.t_ns / 1e9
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


# ---------------------------------------------------------------------- info, recover
def info_main(file, as_json: bool = False) -> int:
    """`hotspot replay info FILE|DIR [--json]`."""
    from logs.info import format_info, info

    path = Path(file)
    if path.is_dir():  # a mission directory: each of its recordings, the recorder's first
        files = sorted(path.glob("*.mcap"), key=lambda f: (f.name != "mission.mcap", f.name))
        if not files:
            raise RecordingError(f"{path}: no MCAP files in this directory")
        ds = {f.name: info(f) for f in files}
        sys.stdout.write((json.dumps(ds, indent=2) if as_json
                          else "\n".join(f"== {n}\n{format_info(d)}" for n, d in ds.items())) + "\n")
        return 0
    d = info(file)
    sys.stdout.write((json.dumps(d, indent=2) if as_json else format_info(d)) + "\n")
    return 0


def recover_main(file, out) -> int:
    """`hotspot replay recover FILE --out COPY`."""
    from logs.salvage import recover

    r = recover(file, out)
    print(f"recovered {r.messages} messages to {out}" + ("" if r.complete else f"; lost: {r.error}, "
                                                        f"{r.lost_bytes} bytes"))
    return 0
