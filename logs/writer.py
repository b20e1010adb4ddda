"""`McapLog`: an MCAP file that a SIGKILL cannot corrupt past the last `flush()`.

Durability design (measured in docs/recording.md): the file is chunked, and every `flush()`
closes the chunk in progress and writes it, with its message indexes, to the operating system.
So a flushed file is always a sequence of whole records, each chunk protected by its own CRC:

* a process killed after `flush()` returns loses nothing flushed (the bytes are in the OS page
  cache, which outlives the process; ``durable='fsync'`` also survives a power cut);
* a process killed during a write leaves at most one partial record at the end, which the
  tolerant reader (logs/reader.py) cuts off and reports;
* a finished file (`close()`) is indexed and has a summary, so indexed readers (the npm
  @mcap/core ``McapIndexedReader``, mcap's SeekingReader) read it. An unchunked file would be
  just as crash-safe but indexed readers find no messages in it, and its messages carry no CRC.

Compression (``compression`` 'zstd', the default, 'lz4' or None) is per chunk, so it keeps all of
the above: every flushed chunk is compressed whole. A step's chunk is a few hundred bytes and gains
little; a surfacing's chunk (the posterior mean and std grids, most of a robot log) gains what its
float32 values allow. At a clean `close()` the file is re-chunked (``rechunk=True``): copied into
chunks of up to `RECHUNK_BYTES` under the same compression, then renamed over the original, so a
process killed during the copy leaves the original, crash-safe file as it was. Sizes before and
after: docs/notes/recording-compression.md. The data-section CRC (DataEnd record) is written, so a
whole finished file is CRC-covered.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np
import time as _time
from mcap.writer import CompressionType, Writer

from comms.wire_binary import MAGIC as _BINARY_MAGIC
from logs import schemas


LIBRARY = "hotspot-swarm logs/writer.py"
_COMPRESSION = {None: CompressionType.NONE, "": CompressionType.NONE, "none": CompressionType.NONE,
                "zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4}
#: the recordings' chunk compression unless told otherwise (`--compression none|lz4|zstd`)
DEFAULT_COMPRESSION = "zstd"
#: chunk size of a file re-chunked at its clean close
RECHUNK_BYTES = 4 * 1024 * 1024


def _jsonable(o: Any):
    """json.dumps ``default``: numpy scalars and arrays become Python numbers and lists."""
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, (set, frozenset, tuple)):
        return list(o)
    raise TypeError(f"{type(o).__name__} is not JSON serialisable")


def _finite(o: Any):
    """A copy of ``o`` with NaN and infinities replaced by None (JSON has no such numbers)."""
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {k: _finite(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_finite(v) for v in o]
    if isinstance(o, np.ndarray):
        return _finite(o.tolist())
    if isinstance(o, np.generic):
        return _finite(o.item())
    return o


def encode_json(obj: Any) -> bytes:
    """Compact UTF-8 JSON; numpy values converted, non-finite numbers written as null."""
    try:
        text = json.dumps(obj, separators=(",", ":"), allow_nan=False, default=_jsonable)
    except ValueError:  # NaN or infinity somewhere: rare, so only then walk the object
        text = json.dumps(_finite(obj), separators=(",", ":"), allow_nan=False, default=_jsonable)
    return text.encode()


class McapLog:
    """Append-only MCAP log: register channels, write messages, flush once per step, close.

    ``McapLog(path, profile='hotspot', compression='zstd', durable='flush', rechunk=True)``;
    ``compression`` 'zstd', 'lz4' or None / 'none' (per chunk); ``rechunk``: at a clean close, copy
    the file into large chunks (see the module docstring); ``durable`` 'flush' (flush() hands the bytes to the OS: survives
    SIGKILL) or 'fsync' (flush() also fsyncs: survives a power cut, costs a disk sync per step).
    Not thread-safe: a process writing from several threads holds one lock around its calls.
    """

    def __init__(self, path, profile: str = "hotspot", *, compression: str | None = DEFAULT_COMPRESSION,
                 durable: str = "flush", rechunk: bool = True, chunk_size: int = 1024 * 1024):
        if compression not in _COMPRESSION:
            raise ValueError(f"compression must be 'none', 'zstd' or 'lz4', got {compression!r}")
        if durable not in ("flush", "fsync"):
            raise ValueError(f"durable must be 'flush' or 'fsync', got {durable!r}")
        self.path = Path(path)
        self.durable = durable
        self.compression = None if compression in ("", "none") else compression
        self.profile = profile
        self.rechunk = rechunk
        self._file = open(self.path, "wb")
        # No summary offsets: the Python writer emits them for empty groups too, which
        # `pymcap-cli doctor` reports as errors; indexed readers do not need them.
        self._writer = Writer(self._file, compression=_COMPRESSION[compression], chunk_size=chunk_size,
                              enable_data_crcs=True, use_summary_offsets=False)
        self._writer.start(profile=profile, library=LIBRARY)
        self._schemas: dict[tuple[str, str, bytes], int] = {}
        self._channels: dict[tuple, int] = {}  # (topic, encoding, schema id, metadata) -> channel id
        self._by_topic: dict[str, int] = {}
        self._binary_by_topic: dict[str, int] = {}
        self._proto_by_topic: dict[str, int] = {}
        self._topic_schema: dict[str, str] = {}
        self._seq: dict[int, int] = {}
        self.closed = False
        self.messages = 0
        self._flush()  # the header is on disk before the first message

    # ------------------------------------------------------------------ channels
    def _schema_id(self, name: str, encoding: str, data: bytes) -> int:
        key = (name, encoding, data)
        if key not in self._schemas:
            self._schemas[key] = self._writer.register_schema(name=name, encoding=encoding, data=data)
        return self._schemas[key]

    def _channel_id(self, topic: str, message_encoding: str, schema_id: int,
                    metadata: dict[str, str] | None = None) -> int:
        key = (topic, message_encoding, schema_id, tuple(sorted((metadata or {}).items())))
        if key not in self._channels:
            self._channels[key] = self._writer.register_channel(
                topic=topic, message_encoding=message_encoding, schema_id=schema_id,
                metadata=dict(metadata or {}))
        return self._channels[key]

    def channel(self, topic: str, schema_name: str | None = None, schema: dict | None = None) -> int:
        """Register ``topic`` (once; later calls return the cached id) and return its channel id.

        Without ``schema_name``/``schema`` the schema comes from `logs.schemas.for_topic`.
        Re-registering a topic under a different schema name raises ValueError.
        """
        self._check_open()
        if schema_name is None and schema is None:
            schema_name, schema = schemas.for_topic(topic)
        elif schema_name is None or schema is None:
            raise ValueError("channel() needs both schema_name and schema, or neither")
        if topic in self._by_topic:
            if self._topic_schema[topic] != schema_name:
                raise ValueError(f"topic {topic!r} is registered with schema "
                                 f"{self._topic_schema[topic]!r}, not {schema_name!r}")
            return self._by_topic[topic]
        data = json.dumps(schema, sort_keys=True, separators=(",", ":")).encode()
        cid = self._channel_id(topic, schemas.JSON, self._schema_id(schema_name, schemas.JSONSCHEMA, data))
        self._by_topic[topic] = cid
        self._topic_schema[topic] = schema_name
        return cid

    def _binary_channel(self, topic: str) -> int:
        """The channel of binary envelopes on an envelope topic (beside its JSON one, if any):
        message encoding and schema name say the format (logs/schemas.py)."""
        cid = self._binary_by_topic.get(topic)
        if cid is None:
            self._check_open()
            if schemas.for_topic(topic)[0] != schemas.ENVELOPE_NAME:
                raise ValueError(f"binary bytes on {topic!r:.80}, which is not an envelope topic")
            sid = self._schema_id(schemas.BINARY_ENVELOPE_NAME, schemas.BINARY_SCHEMA_ENCODING,
                                  schemas.binary_envelope_schema())
            cid = self._binary_by_topic[topic] = self._channel_id(topic, schemas.BINARY_ENCODING, sid)
        return cid

    def _protobuf_channel(self, topic: str, schema_name: str, schema_data: bytes) -> int:
        """The protobuf channel of ``topic`` (schema: a FileDescriptorSet, encoding 'protobuf')."""
        cid = self._proto_by_topic.get(topic)
        if cid is None:
            self._check_open()
            if topic in self._by_topic:
                raise ValueError(f"topic {topic!r:.80} already has a JSON channel")
            sid = self._schema_id(schema_name, "protobuf", bytes(schema_data))
            cid = self._proto_by_topic[topic] = self._channel_id(topic, "protobuf", sid)
        return cid

    # ------------------------------------------------------------------ writing
    def write_protobuf(self, topic: str, schema_name: str, schema_data: bytes, data: bytes, log_time_ns: int,
                       publish_time_ns: int | None = None) -> None:
        """Write protobuf ``data`` (a message of ``schema_name``, whose FileDescriptorSet is
        ``schema_data``) on ``topic``; as `write`, nothing is durable before the next `flush()`."""
        cid = self._protobuf_channel(topic, schema_name, schema_data)
        seq = self._seq[cid] = (self._seq.get(cid, 0) + 1) % 2**32
        self._add(cid, int(log_time_ns), bytes(data),
                  int(log_time_ns if publish_time_ns is None else publish_time_ns), seq)

    def write(self, topic: str, obj, log_time_ns: int, publish_time_ns: int | None = None) -> None:
        """Write one message; ``obj`` is a JSON-able object (encoded compactly) or the exact bytes.

        An unregistered topic is registered with `logs.schemas.for_topic`. Nothing is durable
        before the next `flush()`.
        """
        raw = isinstance(obj, (bytes, bytearray, memoryview))
        if raw and len(obj) and obj[0] == _BINARY_MAGIC:
            cid = self._binary_channel(topic)
        else:
            cid = self._by_topic.get(topic)
            if cid is None:
                cid = self.channel(topic)
        data = bytes(obj) if raw else encode_json(obj)
        seq = self._seq[cid] = (self._seq.get(cid, 0) + 1) % 2**32  # per-channel counter, from 1
        self._add(cid, int(log_time_ns), data, int(log_time_ns if publish_time_ns is None else publish_time_ns), seq)

    def _add(self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0) -> None:
        self._check_open()
        if not 0 <= log_time < 2**64 or not 0 <= publish_time < 2**64:
            raise ValueError(f"log and publish times must be in [0, 2^64) ns, got {log_time}, {publish_time}")
        self._writer.add_message(channel_id=channel_id, log_time=log_time, data=data,
                                 publish_time=publish_time, sequence=sequence)
        self.messages += 1

    def metadata(self, name: str, data: dict[str, str]) -> None:
        """A Metadata record: ``name`` and a str -> str map (other values are str()-ed)."""
        self._check_open()
        self._writer.add_metadata(name=str(name), data={str(k): str(v) for k, v in data.items()})

    def raw_channel(self, topic: str, message_encoding: str, schema, metadata: dict | None = None) -> int:
        """A channel as another recording has it (`schema`: an mcap Schema record or None);
        returns its id here. For copying recordings (logs/salvage.py)."""
        self._check_open()
        sid = 0 if schema is None else self._schema_id(schema.name, schema.encoding, schema.data)
        return self._channel_id(topic, message_encoding, sid, metadata or {})

    def raw_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int) -> None:
        """A message as another recording has it: times, bytes and sequence kept."""
        self._check_open()
        self._add(channel_id, log_time, data, publish_time, sequence)
        self._seq[channel_id] = max(self._seq.get(channel_id, 0), sequence)  # write() continues the count

    def attachment(self, name: str, data: bytes, media_type: str = "application/octet-stream",
                   log_time_ns: int | None = None, create_time_ns: int | None = None) -> None:
        """An Attachment record (a file carried inside the recording, e.g. the field's source)."""
        self._check_open()
        now = _time.time_ns()
        self._writer.add_attachment(create_time=int(now if create_time_ns is None else create_time_ns),
                                    log_time=int(now if log_time_ns is None else log_time_ns), name=str(name),
                                    media_type=str(media_type), data=bytes(data))


    # ------------------------------------------------------------------ lifecycle
    def _flush(self) -> None:
        self._writer.flush()  # closes the chunk in progress, flushes the file object
        if self.durable == "fsync":
            os.fsync(self._file.fileno())

    def flush(self) -> None:
        """Make everything written so far durable (see the module docstring)."""
        self._check_open()
        self._flush()

    def close(self) -> None:
        """Write the summary and footer and close the file; a second call does nothing."""
        if self.closed:
            return
        self.closed = True
        try:
            self._writer.finish()
            self._file.flush()
            if self.durable == "fsync":
                os.fsync(self._file.fileno())
        finally:
            self._file.close()
        if self.rechunk and self.compression is not None:
            self._rechunk()

    def _rechunk(self) -> None:
        """Copy the finished file into chunks of up to RECHUNK_BYTES (the same records, times and
        bytes), then rename the copy over it: atomic, so the original stays until the copy is whole."""
        tmp = self.path.with_name(self.path.name + ".rechunk")
        try:
            with McapLog(tmp, self.profile, compression=self.compression, durable=self.durable, rechunk=False,
                         chunk_size=RECHUNK_BYTES) as log:
                copy_into(log, self.path)
            os.replace(tmp, self.path)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise

    def abandon(self) -> None:
        """Close the file without its summary and footer, as a killed process leaves it (an
        in-process robot's scheduled crash). What was flushed stays readable and recoverable."""
        if self.closed:
            return
        self.closed = True
        self._file.close()

    def _check_open(self) -> None:
        if self.closed:
            raise ValueError(f"McapLog {self.path} is closed")

    def __enter__(self) -> "McapLog":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"McapLog({str(self.path)!r}, messages={self.messages}, closed={self.closed})"


def copy_into(log: McapLog, src):
    """Append every readable record of recording `src` (finished or not) to `log`: channels with
    their topic, encodings, schema and metadata; messages with their times and bytes, in `src`'s
    file order; metadata records and attachments. Returns `src`'s ReadReport (logs/reader.py).
    Here, not in logs/salvage.py, because a clean close re-chunks through it."""
    from logs.reader import scan_records  # local: 9.5 ms of CPU in a robot's launcher, for a rewrite only

    ids: dict[int, int] = {}
    scan = scan_records(src)
    for kind, rec, schema in scan:
        if kind == "channel":
            ids[rec.id] = log.raw_channel(rec.topic, rec.message_encoding, schema, rec.metadata)
        elif kind == "message":
            log.raw_message(ids[rec.channel_id], rec.log_time, rec.data, rec.publish_time, rec.sequence)
        elif kind == "metadata":
            log.metadata(rec.name, rec.metadata)
        elif kind == "attachment":
            log.attachment(rec.name, rec.data, rec.media_type, rec.log_time, rec.create_time)
    return scan.report


__all__ = ["McapLog", "copy_into", "encode_json"]
