"""Salvaging recordings: a well-formed copy of an unfinished file, and several files merged.

`recover(src, dst)` writes a finished, indexed copy of everything readable in `src` (a robot's
log after a SIGKILL, or any file whose end was lost): what `hotspot replay recover` runs.
`copy_into(log, src)` appends a recording to an open McapLog (the same, record for record:
channels, messages, metadata, attachments).
`merge(paths, dst)` merges recordings (robots' and recorder's) into one file. All three read
with the tolerant reader (logs/reader.py) and write through McapLog's raw channel and message
methods, so times, bytes and sequence numbers are kept.
"""

from __future__ import annotations

import heapq
import os
from pathlib import Path
from typing import Iterable

from logs.reader import ReadReport, Recording, RecordingError
from logs.writer import RECHUNK_BYTES, McapLog, copy_into  # noqa: F401 (copy_into: part of this API)


def _same_file(a, b) -> bool:
    """The same file: the same path, or another name of it (a hard or symbolic link)."""
    a, b = Path(a), Path(b)
    if a.resolve() == b.resolve():
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:  # b does not exist (yet): it cannot be a
        return False


def recover(src, dst) -> ReadReport:
    """Write to `dst` a well-formed, indexed copy of everything readable in `src`."""
    if _same_file(src, dst):
        raise RecordingError(f"recover needs a destination other than its source {src}")
    rec = Recording(src)
    with McapLog(dst, profile=rec.profile or "hotspot", rechunk=False, chunk_size=RECHUNK_BYTES) as log:
        return copy_into(log, src)


def merge(paths: Iterable, dst) -> list[ReadReport]:
    """Merge recordings into `dst`: channels deduplicated by topic and schema, messages in
    log-time order, then publish-time order (log time is mission time, publish time the wall
    clock: the order of one step's records across files), input order among equal times, every metadata record and attachment kept
    (identical ones once). Returns each input's ReadReport."""
    paths = [Path(p) for p in paths]
    if any(_same_file(p, dst) for p in paths):
        raise RecordingError(f"merge needs a destination other than its inputs: {dst}")
    recs = [Recording(p) for p in paths]  # every input checked before dst is touched

    def tagged(rec):
        for schema, channel, message in rec.records(None):
            yield (message.log_time, message.publish_time), schema, channel, message

    with McapLog(dst, rechunk=False, chunk_size=RECHUNK_BYTES) as log:
        seen = []
        for rec in recs:
            for meta in rec.metadata_records:
                if meta not in seen:  # the same record in several inputs is kept once
                    seen.append(meta)
                    log.metadata(*meta)
        kept = set()
        for rec in recs:
            for a in rec.attachment_records:
                if (a.name, a.data) not in kept:
                    kept.add((a.name, a.data))
                    log.attachment(a.name, a.data, a.media_type, a.log_time, a.create_time)
        ids: dict[tuple, int] = {}
        for _, schema, channel, message in heapq.merge(*(tagged(r) for r in recs), key=lambda x: x[0]):
            key = (channel.topic, channel.message_encoding, tuple(sorted(channel.metadata.items())),
                   None if schema is None else (schema.name, schema.encoding, schema.data))
            if key not in ids:
                ids[key] = log.raw_channel(channel.topic, channel.message_encoding, schema, channel.metadata)
            log.raw_message(ids[key], message.log_time, message.data, message.publish_time, message.sequence)
    return [r.report for r in recs]
