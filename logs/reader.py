"""Reading recordings: finished files through mcap's indexed reader, anything else tolerantly.

`open_recording(path)` first scans the whole file record by record (`scan_records`): every
record is length-checked against the file, parsed exactly (a record whose fields do not fill its
declared length is broken), chunks are CRC-checked before any of their messages is used, and the
data-section and summary CRCs are checked. The scan stops cleanly at the first broken or
truncated record and says so in a `ReadReport`; what came before it is kept. A file is
``complete`` only if everything up to the closing magic checked out; then messages are read with
mcap's SeekingReader (chunk indexes, log-time order), otherwise from the scan, sorted by log time.

A file that is not MCAP at all (empty, unreadable, bad magic) raises `RecordingError` with a
one-line message. Nothing else escapes: a bad file never hangs (every step consumes bytes of a
file of known size, and no read is larger than the file) and never raises a traceback.
"""

from __future__ import annotations

import io
import os
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Iterator, NamedTuple

import lz4.frame
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import (Attachment, AttachmentIndex, Channel, Chunk, ChunkIndex, DataEnd, Footer,
                          Header, Message, MessageIndex, Metadata, MetadataIndex, Schema, Statistics,
                          SummaryOffset)

from field.errors import InputError

MAGIC = b"\x89MCAP0\r\n"
_MAX_CHUNK = 1 << 30  # no chunk this project writes comes near; a larger claim is corruption


class RecordingError(InputError):
    """The file is not a readable MCAP recording; the message is one line."""


@dataclass(frozen=True)
class ReadReport:
    """What a read found: ``complete`` (every byte checked out), messages read, bytes lost after
    the last good record, and the reason the read stopped early (None for a complete file)."""

    complete: bool
    messages: int
    lost_bytes: int
    error: str | None


class RecordedMessage(NamedTuple):
    topic: str
    schema_name: str
    log_time_ns: int
    data: bytes


class AttachmentInfo(NamedTuple):
    name: str
    media_type: str
    size: int
    log_time_ns: int


class _Broken(Exception):
    pass


class _Strict(ReadDataStream):
    """A ReadDataStream over one record's bytes that refuses short reads (mcap's returns them)."""

    def read(self, length: int) -> bytes:
        if length < 0:
            raise _Broken(f"negative field length {length}")
        data = super().read(length)
        if len(data) != length:
            raise _Broken("field runs past the end of its record")
        return data


_PARSERS = {
    Opcode.HEADER: Header.read, Opcode.SCHEMA: Schema.read, Opcode.CHANNEL: Channel.read,
    Opcode.CHUNK: Chunk.read, Opcode.MESSAGE_INDEX: MessageIndex.read,
    Opcode.CHUNK_INDEX: ChunkIndex.read, Opcode.ATTACHMENT: Attachment.read,
    Opcode.ATTACHMENT_INDEX: AttachmentIndex.read, Opcode.STATISTICS: Statistics.read,
    Opcode.METADATA: Metadata.read, Opcode.METADATA_INDEX: MetadataIndex.read,
    Opcode.SUMMARY_OFFSET: SummaryOffset.read, Opcode.DATA_END: DataEnd.read, Opcode.FOOTER: Footer.read,
}
_SUMMARY_OK = {Opcode.SCHEMA, Opcode.CHANNEL, Opcode.CHUNK_INDEX, Opcode.ATTACHMENT_INDEX,
               Opcode.STATISTICS, Opcode.METADATA_INDEX, Opcode.SUMMARY_OFFSET, Opcode.FOOTER}


def _name(op: int) -> str:
    try:
        return Opcode(op).name
    except ValueError:
        return f"opcode 0x{op:02x}"


_MESSAGE = struct.Struct("<HIQQ")
_CHUNK = struct.Struct("<QQQII")
#: records only the indexes use: their bytes are covered by the data-section or summary CRC, so
#: the scan checks their framing and CRC but does not parse their fields
_INDEXES = {Opcode.MESSAGE_INDEX, Opcode.CHUNK_INDEX, Opcode.ATTACHMENT_INDEX, Opcode.METADATA_INDEX,
            Opcode.STATISTICS, Opcode.SUMMARY_OFFSET}


def _parse(op: int, body: bytes):
    """Parse one record body exactly: every declared byte must belong to a field."""
    if op == Opcode.MESSAGE:  # the hot paths, unpacked in one go
        if len(body) < 22:
            raise _Broken("message record shorter than its fixed fields")
        cid, seq, log_time, publish_time = _MESSAGE.unpack_from(body)
        return Message(channel_id=cid, log_time=log_time, data=body[22:], publish_time=publish_time, sequence=seq)
    if op == Opcode.CHUNK:
        if len(body) < 40:
            raise _Broken("chunk record shorter than its fixed fields")
        start, end, usize, crc, clen = _CHUNK.unpack_from(body)
        if 40 + clen > len(body):
            raise _Broken("chunk compression name runs past its record")
        (dlen,) = struct.unpack_from("<Q", body, 32 + clen)
        if 40 + clen + dlen != len(body):
            raise _Broken("chunk data length does not match its record")
        return Chunk(compression=body[32:32 + clen].decode(), data=body[40 + clen:], message_start_time=start,
                     message_end_time=end, uncompressed_crc=crc, uncompressed_size=usize)
    stream = _Strict(io.BytesIO(body))
    rec = _PARSERS[op](stream)
    if stream.count != len(body):
        raise _Broken(f"{len(body) - stream.count} unexplained bytes")
    return rec


def _chunk_records(chunk: Chunk) -> list[tuple[int, object]]:
    """The (opcode, record) list inside a chunk, after its CRC has been checked."""
    if chunk.uncompressed_size > _MAX_CHUNK:
        raise _Broken(f"chunk claims {chunk.uncompressed_size} bytes uncompressed")
    if chunk.compression == "":
        data = chunk.data
    elif chunk.compression == "zstd":
        data = zstandard.ZstdDecompressor().decompress(chunk.data, max_output_size=chunk.uncompressed_size)
    elif chunk.compression == "lz4":
        data = lz4.frame.decompress(chunk.data)
    else:
        raise _Broken(f"unsupported chunk compression {chunk.compression[:20]!r}")
    if len(data) != chunk.uncompressed_size:
        raise _Broken(f"chunk holds {len(data)} bytes, header says {chunk.uncompressed_size}")
    if chunk.uncompressed_crc != 0 and zlib.crc32(data) != chunk.uncompressed_crc:
        raise _Broken("chunk CRC mismatch")
    out, pos = [], 0
    while pos < len(data):
        if len(data) - pos < 9:
            raise _Broken("truncated record inside chunk")
        op, length = struct.unpack_from("<BQ", data, pos)
        if length > len(data) - pos - 9:
            raise _Broken(f"{_name(op)} record overruns its chunk")
        if op in (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE):
            out.append((op, _parse(op, data[pos + 9: pos + 9 + length])))
        elif op < 0x80:
            raise _Broken(f"{_name(op)} record not allowed in a chunk")
        pos += 9 + length
    return out


def _open(path) -> tuple[io.BufferedReader, int]:
    """Open a recording, checking it is MCAP at all; RecordingError otherwise."""
    p = Path(path)
    try:
        f = open(p, "rb")
    except OSError as e:
        raise RecordingError(f"{p}: cannot open: {e.strerror or e}") from None
    try:
        size = os.fstat(f.fileno()).st_size
        head = f.read(8)
    except OSError as e:
        f.close()
        raise RecordingError(f"{p}: cannot read: {e.strerror or e}") from None
    if size == 0:
        f.close()
        raise RecordingError(f"{p}: empty file, not an MCAP recording")
    if head != MAGIC:
        f.close()
        if len(head) < 8 and MAGIC.startswith(head):
            raise RecordingError(f"{p}: truncated inside the MCAP magic ({size} bytes)")
        raise RecordingError(f"{p}: not an MCAP file (bad magic)")
    return f, size


class scan_records:
    """Sequential, validating scan of a recording: iterate for ``(kind, record, schema)`` tuples.

    ``kind`` is 'header', 'schema', 'channel' (``schema`` is the channel's Schema or None),
    'message', 'metadata' or 'attachment', in file order; a chunk's records come out only once
    the whole chunk has checked out. After the iteration, ``.report`` is the `ReadReport`. Raises RecordingError
    at construction for a file that is not MCAP.
    """

    def __init__(self, path):
        self.path = Path(path)
        _open(self.path)[0].close()
        self.report: ReadReport | None = None

    def __iter__(self):
        f, size = _open(self.path)
        with f:
            yield from self._run(f, size)

    def _run(self, f, size: int):
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        pos = good = 8
        data_crc, summary_crc = zlib.crc32(MAGIC), 0
        in_summary = complete = False
        messages, error = 0, None
        while True:
            hdr = f.read(9)
            if not hdr:
                error = "no footer: the recording is unfinished"
                break
            if len(hdr) < 9:
                error = f"truncated record header at offset {pos}"
                break
            op, length = struct.unpack("<BQ", hdr)
            if length > size - pos - 9:
                error = f"truncated {_name(op)} record at offset {pos}"
                break
            body = f.read(length)
            out = []
            try:
                if len(body) != length:
                    raise _Broken("file shrank while reading")
                if op not in _PARSERS and op != Opcode.MESSAGE:
                    if op < 0x80:
                        raise _Broken("unknown record type")
                    rec = None  # private opcode: skipped, as the spec says
                else:
                    if pos == 8 and op != Opcode.HEADER:
                        raise _Broken("the first record is not a Header")
                    if op == Opcode.HEADER and pos != 8:
                        raise _Broken("a second Header")
                    if in_summary and op not in _SUMMARY_OK:
                        raise _Broken("record not allowed in the summary section")
                    rec = None if op in _INDEXES else _parse(op, body)
                items = _chunk_records(rec) if op == Opcode.CHUNK else [(op, rec)]
                new_schemas, new_channels = dict(schemas), dict(channels)
                for iop, r in items:
                    if iop == Opcode.SCHEMA:
                        if r.id == 0 or new_schemas.get(r.id, r) != r:
                            raise _Broken(f"bad or conflicting schema id {r.id}")
                        if r.id not in new_schemas:
                            new_schemas[r.id] = r
                            out.append(("schema", r, None))
                    elif iop == Opcode.CHANNEL:
                        if r.schema_id != 0 and r.schema_id not in new_schemas:
                            raise _Broken(f"channel {r.id} refers to unknown schema {r.schema_id}")
                        if new_channels.get(r.id, r) != r:
                            raise _Broken(f"conflicting channel id {r.id}")
                        if r.id not in new_channels:
                            new_channels[r.id] = r
                            out.append(("channel", r, new_schemas.get(r.schema_id)))
                    elif iop == Opcode.MESSAGE:
                        if r.channel_id not in new_channels:
                            raise _Broken(f"message on unknown channel {r.channel_id}")
                        out.append(("message", r, None))
                    elif iop == Opcode.METADATA:
                        out.append(("metadata", r, None))
                    elif iop == Opcode.ATTACHMENT:
                        out.append(("attachment", r, None))
                    elif iop == Opcode.HEADER:
                        out.append(("header", r, None))
                    elif iop == Opcode.DATA_END:
                        if r.data_section_crc != 0 and r.data_section_crc != data_crc:
                            raise _Broken("data section CRC mismatch")
                    elif iop == Opcode.FOOTER:
                        if not in_summary:
                            raise _Broken("footer without a DataEnd record")
                        if r.summary_crc != 0 and zlib.crc32(hdr + body[:16], summary_crc) != r.summary_crc:
                            raise _Broken("summary CRC mismatch")
            except Exception as e:  # a broken record, whatever the parser tripped on
                error = f"bad {_name(op)} record at offset {pos}: {e}"
                break
            schemas, channels = new_schemas, new_channels
            for item in out:
                messages += item[0] == "message"
                yield item
            if op == Opcode.DATA_END:
                in_summary = True
            elif in_summary:
                summary_crc = zlib.crc32(body, zlib.crc32(hdr, summary_crc))
            else:
                data_crc = zlib.crc32(body, zlib.crc32(hdr, data_crc))
            pos = good = pos + 9 + length
            if op == Opcode.FOOTER:
                if f.read(8) != MAGIC:
                    error = "bad or missing magic after the footer"
                else:
                    good += 8
                    error = None if good == size else f"{size - good} bytes after the closing magic"
                    complete = error is None
                break
        self.report = ReadReport(complete=complete, messages=messages, lost_bytes=size - good, error=error)


class Recording:
    """An opened recording: ``report``, ``channels`` {topic: (schema_name, count)}, ``metadata``
    {name: {key: value}} (a repeated name: last wins), ``attachments`` [AttachmentInfo (name,
    media_type, size, log_time_ns)], ``start_ns``/``end_ns`` (None without messages),
    ``profile``, ``library``; `messages()` iterates in log-time order."""

    def __init__(self, path):
        self.path = Path(path)
        scan = scan_records(self.path)
        counts: dict[str, list] = {}
        topic_of: dict[int, str] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        self.metadata_records: list[tuple[str, dict[str, str]]] = []
        self.attachments: list[AttachmentInfo] = []
        self.attachment_records: list[Attachment] = []
        self.profile = self.library = ""
        self.start_ns = self.end_ns = None
        schema_of: dict[int, str] = {}
        #: messages per schema name, over every channel (a topic may have a JSON and a binary one)
        self.schema_counts: dict[str, int] = {}
        for kind, rec, schema in scan:
            if kind == "message":
                counts[topic_of[rec.channel_id]][1] += 1
                sn = schema_of.get(rec.channel_id, "")
                self.schema_counts[sn] = self.schema_counts.get(sn, 0) + 1
                t = rec.log_time
                self.start_ns = t if self.start_ns is None else min(self.start_ns, t)
                self.end_ns = t if self.end_ns is None else max(self.end_ns, t)
            elif kind == "channel":
                topic_of[rec.id] = rec.topic
                schema_of[rec.id] = schema.name if schema else ""
                counts.setdefault(rec.topic, [schema.name if schema else "", 0])
            elif kind == "metadata":
                self.metadata[rec.name] = dict(rec.metadata)
                self.metadata_records.append((rec.name, dict(rec.metadata)))
            elif kind == "attachment":
                self.attachments.append(AttachmentInfo(rec.name, rec.media_type, len(rec.data), rec.log_time))
                self.attachment_records.append(rec)
            elif kind == "header":
                self.profile, self.library = rec.profile, rec.library
        self.report: ReadReport = scan.report
        self.channels: dict[str, tuple[str, int]] = {t: (s, n) for t, (s, n) in counts.items()}

    @property
    def duration_s(self) -> float:
        return 0.0 if self.start_ns is None else (self.end_ns - self.start_ns) / 1e9

    def records(self, topics) -> Iterator[tuple[Schema | None, Channel, Message]]:
        """(schema, channel, message) in log-time order (file order among equal times)."""
        if self.report.complete:
            try:
                with open(self.path, "rb") as f:
                    for schema, channel, message in make_reader(f, validate_crcs=True).iter_messages(
                            topics=topics, log_time_order=True):
                        yield schema, channel, message
            except Exception as e:  # the scan checked every byte: only a file changed under us
                raise RecordingError(f"{self.path}: changed while reading: {e}") from None
            return
        chans: dict[int, tuple[Schema | None, Channel]] = {}
        found = []
        for kind, rec, schema in scan_records(self.path):
            if kind == "channel":
                chans[rec.id] = (schema, rec)
            elif kind == "message":
                schema, channel = chans[rec.channel_id]
                if topics is None or channel.topic in topics:
                    found.append((schema, channel, rec))
        found.sort(key=lambda r: r[2].log_time)  # stable: file order among equal times
        yield from found

    def messages(self, topics: Iterable[str] | str | None = None) -> Iterator[RecordedMessage]:
        """Messages (optionally only ``topics``) as (topic, schema_name, log_time_ns, data)."""
        topics = _topics(topics)
        for schema, channel, message in self.records(topics):
            yield RecordedMessage(channel.topic, schema.name if schema else "", message.log_time, message.data)

    def __repr__(self) -> str:
        return f"Recording({str(self.path)!r}, {self.report})"


def _topics(topics) -> list[str] | None:
    if topics is None:
        return None
    topics = [topics] if isinstance(topics, str) else list(topics)
    if not all(isinstance(t, str) for t in topics):
        raise ValueError("topics must be strings")
    return topics


def open_recording(path) -> Recording:
    """Open and check a recording (finished or not); RecordingError if it is not MCAP at all."""
    return Recording(path)


def read_messages(path, topics: Iterable[str] | str | None = None) -> Iterator[RecordedMessage]:
    """(topic, schema_name, log_time_ns, data) of every readable message, in log-time order.

    Tolerant: an unfinished or damaged file yields what precedes the damage; use
    ``open_recording(path).report`` to learn what was lost.
    """
    return open_recording(path).messages(topics)
