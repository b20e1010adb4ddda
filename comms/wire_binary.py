"""The compact binary envelope (version 2) for the messages that carry samples.

``data``, ``ack``, ``repair``, ``report`` and ``sync`` may be spoken in this form; ``event`` and ``hello``
are JSON only (comms/codec.py, version 1). A receiver tells the two apart by the first byte:
JSON text starts with ``{`` (or whitespace), a binary envelope with :data:`MAGIC`, which is not
ASCII. The bytes, all integers LEB128 varints (``u``: unsigned; ``z``: zigzag-signed), floats
IEEE-754 float64 little-endian (bit-exact, so the datasets are the same under both formats)::

    MAGIC(0xB7) VERSION(2) flags(bit 0: signed) type(1 data, 2 ack, 3 repair, 4 report, 5 sync)
    u8 len + mission (ASCII)  u sender  u inc  u ctr  u t
    body                                       [32-byte HMAC-SHA256, only when flags bit 0]

    data    u epoch, u8 final (0/1), f64 lon, f64 lat, f64 heading, SAMPLES
    ack     u epoch, f64 lon, f64 lat, HAVE
    repair  u epoch, u count, count x u robot id, SAMPLES
    report  u length + compact JSON object (every field but samples), SAMPLES
    sync    u epoch, HAVE, u count, count x u robot id (synced), u count, count x u robot id (to), SAMPLES
    HAVE    u count, count x (u 2 origin + r, u seq + 1, and if r = 1: u k, k x (u first - end - 2,
            u last - first)), where end is the seq before (the prefix's, then the run's last)
    SAMPLES u n, then n x (z d_origin, z d_seq, z d_t), then n x f64 lon, n x f64 lat, n x f64 value

The integers of a sample are deltas from the sample before (origin from 0, seq from the previous
seq + 1, t from the previous t; all from 0 for the first), so a robot's own consecutive samples
cost 3 bytes of integers plus 24 of floats. This module only frames bytes: :func:`parse` reads the
header, :func:`read_body` rebuilds the same Python dict that the JSON decoder builds, and
comms/codec.py runs the same checks (comms/validation.py) on it in the same order, so both formats are held to the
same rules with the same rejection reasons: a framing error in the envelope header is
``bad_envelope``, in the body ``bad_body``, a bad JSON part of a report ``not_json``, a NaN or
infinity ``non_finite`` (:class:`Malformed` carries the reason).

Signing: ``sig = HMAC-SHA256(key, b"hotspot-swarm/sig/v2\\0" + key_expr + b"\\0" + P)`` where ``P``
is every byte before the signature (flags included, so a signature cannot be stripped unnoticed),
sent raw (32 bytes) at the very end.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import struct

import operator
from dataclasses import dataclass

import numpy as np

from comms import spec

MAGIC = 0xB7
VERSION = 2
#: the types this format speaks, by their one-byte code
CODES = {"data": 1, "ack": 2, "repair": 3, "report": 4, "sync": 5}
TYPES_BY_CODE = {c: t for t, c in CODES.items()}
SIG_LEN = 32
_SIGNED = 0x01
_SIG_DOMAIN = b"hotspot-swarm/sig/v2\x00"
_F64 = struct.Struct("<d")
_F64x2 = struct.Struct("<dd")
_F64x3 = struct.Struct("<ddd")
_MAX_VARINT = 10  # bytes of a 64-bit varint
INT64_MAX = 2**63 - 1
#: the body fields of each type this format speaks (the spec's)
FIELDS = {t: frozenset(spec.NAMES[t]) for t in CODES}


class Malformed(Exception):
    """Bytes that cannot be a binary envelope: ``reason`` is one of comms/spec.py's REASONS."""

    def __init__(self, reason: str, detail: str):
        super().__init__(reason, detail)
        self.reason, self.detail = reason, detail


def _fail(reason: str, detail: str):
    raise Malformed(reason, detail)


def _tolist(o):
    # numpy scalars and arrays -> Python numbers and lists (json cannot write them itself)
    if hasattr(o, "tolist"):
        return o.tolist()
    raise TypeError(f"cannot encode {type(o).__name__} in a message")


def is_binary(raw: bytes) -> bool:
    """True if ``raw`` is (meant to be) a binary envelope: it starts with :data:`MAGIC`."""
    return len(raw) > 0 and raw[0] == MAGIC


# --------------------------------------------------------------------------- writing

def _u(out: bytearray, x: int) -> None:
    if x < 0:
        raise ValueError(f"{x} cannot be written unsigned")
    while x >= 0x80:
        out.append((x & 0x7F) | 0x80)
        x >>= 7
    out.append(x)


def _z(out: bytearray, x: int) -> None:
    _u(out, (x << 1) if x >= 0 else ((-x) << 1) - 1)


def _int(x, where: str) -> int:
    try:
        v = operator.index(x)
    except TypeError:
        raise ValueError(f"{where} must be an integer, got {x!r:.40}") from None
    if isinstance(x, bool) or not -INT64_MAX - 1 <= v <= INT64_MAX:
        raise ValueError(f"{where} must be a 64-bit integer, got {x!r:.40}")
    return v


def _num(x, where: str) -> float:
    if isinstance(x, bool):
        raise ValueError(f"{where} must be a number, got {x!r:.40}")
    try:
        v = float(x)
    except (TypeError, ValueError):
        raise ValueError(f"{where} must be a number, got {x!r:.40}") from None
    if v != v or v in (float("inf"), float("-inf")):
        raise ValueError(f"{where} is not finite ({v})")
    return v


def _seq(x, where: str):
    """A list where the wire has one (a dict or a string is not one, though it iterates)."""
    if not isinstance(x, (list, tuple, np.ndarray)):
        raise ValueError(f"{where} must be a list, got {type(x).__name__}")
    return x


def _pos(p, where: str) -> bytes:
    _seq(p, where)
    try:
        x, y = p
    except (TypeError, ValueError):
        raise ValueError(f"{where} must be [lon, lat], got {p!r:.40}") from None
    return _F64x2.pack(_num(x, where), _num(y, where))


def _samples(out: bytearray, rows) -> None:
    rows = list(_seq(rows, "samples"))
    _u(out, len(rows))
    po, pq, pt = 0, -1, 0
    floats = np.empty((3, len(rows)), dtype="<f8")
    for i, r in enumerate(rows):
        _seq(r, f"samples[{i}]")
        try:
            o, q, t, x, y, v = r
        except (TypeError, ValueError):
            raise ValueError(f"samples[{i}] must be [origin, seq, t, lon, lat, value], got {r!r:.60}") from None
        o, q, t = _int(o, f"samples[{i}].origin"), _int(q, f"samples[{i}].seq"), _int(t, f"samples[{i}].t")
        _z(out, o - po)
        _z(out, q - (pq + 1))
        _z(out, t - pt)
        po, pq, pt = o, q, t
        floats[0, i], floats[1, i], floats[2, i] = (_num(x, f"samples[{i}].lon"), _num(y, f"samples[{i}].lat"),
                                                    _num(v, f"samples[{i}].value"))
    out += floats.tobytes()


def _have(out: bytearray, have) -> None:
    """[origin, seq, first, last, ...] per origin (comms/holdings.py): the runs held above the
    prefix as gaps and lengths, so a gap-free entry costs what a plain have-vector's does."""
    have = list(_seq(have, "have"))
    _u(out, len(have))
    for i, h in enumerate(have):
        h = list(_seq(h, f"have[{i}]"))
        if len(h) < 2 or len(h) % 2:
            raise ValueError(f"have[{i}] must be [origin, seq, first, last, ...], got {h!r:.40}")
        o, end, rs = _int(h[0], f"have[{i}].origin"), _int(h[1], f"have[{i}].seq"), h[2:]
        _u(out, 2 * o + (1 if rs else 0))
        _u(out, end + 1)
        if rs:
            _u(out, len(rs) // 2)
            for k in range(0, len(rs), 2):
                a, b = _int(rs[k], f"have[{i}] run start"), _int(rs[k + 1], f"have[{i}] run end")
                if a < end + 2 or b < a:
                    raise ValueError(f"have[{i}]: runs must ascend with gaps between, got {h!r:.60}")
                _u(out, a - end - 2)
                _u(out, b - a)
                end = b


def _ids(out: bytearray, ids, where: str) -> None:
    ids = list(_seq(ids, where))
    _u(out, len(ids))
    for i, r in enumerate(ids):
        _u(out, _int(r, f"{where}[{i}]"))


def _body(out: bytearray, type_: str, b: dict) -> None:
    if not isinstance(b, dict):
        raise ValueError(f"{type_} body must be a dict, got {type(b).__name__}")
    try:
        if type_ == "data":
            _u(out, _int(b["epoch"], "epoch"))
            f = b["final"]
            if not isinstance(f, (bool, np.bool_)):
                raise ValueError(f"final must be a boolean, got {f!r:.40}")
            out.append(1 if f else 0)
            out += _pos(b["pos"], "pos")
            out += _F64.pack(_num(b["heading"], "heading"))
            _samples(out, b["samples"])
        elif type_ == "ack":
            _u(out, _int(b["epoch"], "epoch"))
            out += _pos(b["pos"], "pos")
            _have(out, b["have"])
        elif type_ == "repair":
            _u(out, _int(b["epoch"], "epoch"))
            _ids(out, b["to"], "to")
            _samples(out, b["samples"])
        elif type_ == "sync":
            _u(out, _int(b["epoch"], "epoch"))
            _have(out, b["have"])
            _ids(out, b["synced"], "synced")
            _ids(out, b["to"], "to")
            _samples(out, b["samples"])
        else:  # report
            rest = {k: v for k, v in b.items() if k != "samples"}
            text = json.dumps(rest, sort_keys=True, separators=(",", ":"), allow_nan=False,
                              default=_tolist).encode()
            _u(out, len(text))
            out += text
            _samples(out, b.get("samples", []))
    except KeyError as e:
        raise ValueError(f"{type_} body lacks {e.args[0]!r}") from None
    except TypeError as e:  # a number where a list belongs, a list where a pair belongs, ...
        raise ValueError(f"{type_} body cannot be written: {e}") from None
    extra = set(b) - FIELDS.get(type_, set(b))
    if extra:
        raise ValueError(f"{type_} body: unexpected fields {sorted(map(str, extra))[:3]}")


def encode(type_: str, body: dict, *, mission: str, sender: int, inc: int, ctr: int, t: int,
           key: bytes | None, key_expr: str | None) -> bytes:
    """The binary wire bytes of one envelope (arguments already checked by comms.codec.encode)."""
    if type_ not in CODES:
        raise ValueError(f"{type_!r} messages are JSON only (binary speaks {sorted(CODES)})")
    if sender < 0:
        raise ValueError("a binary envelope's sender is a robot (>= 0)")
    out = bytearray((MAGIC, VERSION, _SIGNED if key is not None else 0, CODES[type_]))
    m = mission.encode("ascii")
    out.append(len(m))
    out += m
    for x in (sender, inc, ctr, t):
        _u(out, x)
    _body(out, type_, body)
    if key is not None:
        out += _mac(bytes(key), key_expr, bytes(out))
    return bytes(out)


def _mac(key: bytes, key_expr: str, signed: bytes) -> bytes:
    return hmac.new(key, _SIG_DOMAIN + key_expr.encode() + b"\x00" + signed, hashlib.sha256).digest()


# --------------------------------------------------------------------------- reading

class _Reader:
    """A cursor over the bytes; every overrun is a rejection of the given reason."""
    __slots__ = ("b", "i", "end", "reason")

    def __init__(self, b: bytes, start: int, end: int, reason: str):
        self.b, self.i, self.end, self.reason = b, start, end, reason

    def need(self, n: int, what: str) -> int:
        i = self.i
        if n < 0 or i + n > self.end:
            _fail(self.reason, f"truncated at byte {i}: {what} needs {n} bytes")
        self.i = i + n
        return i

    def u8(self, what: str) -> int:
        return self.b[self.need(1, what)]

    def u(self, what: str) -> int:
        b, i, end = self.b, self.i, self.end
        x = shift = 0
        for k in range(_MAX_VARINT):
            if i + k >= end:
                _fail(self.reason, f"truncated at byte {i + k}: {what}")
            c = b[i + k]
            x |= (c & 0x7F) << shift
            shift += 7
            if c < 0x80:
                if k > 0 and c == 0:
                    _fail(self.reason, f"{what}: overlong varint at byte {i}")
                self.i = i + k + 1
                return x
        _fail(self.reason, f"{what}: varint longer than {_MAX_VARINT} bytes at byte {i}")

    def z(self, what: str) -> int:
        x = self.u(what)
        return (x >> 1) if not x & 1 else -((x + 1) >> 1)

    def f64(self, n: int, what: str) -> list:
        i = self.need(8 * n, what)
        return np.frombuffer(self.b, dtype="<f8", count=n, offset=i).tolist()


def _read_samples(r: _Reader) -> tuple[list, list]:
    """The rows, and each row's wire bytes (its three varints and 24 bytes of floats)."""
    n = r.u("samples count")
    if 24 * n > r.end - r.i:
        _fail("bad_body", f"truncated: {n} samples need at least {24 * n} bytes, {r.end - r.i} left")
    ints, costs = [], []
    po, pq, pt = 0, -1, 0
    for _ in range(n):
        start = r.i
        o = po + r.z("sample origin")
        q = pq + 1 + r.z("sample seq")
        t = pt + r.z("sample t")
        ints.append((o, q, t))
        costs.append(r.i - start + 24)
        po, pq, pt = o, q, t
    xs, ys, vs = r.f64(n, "sample lon"), r.f64(n, "sample lat"), r.f64(n, "sample value")
    return [[o, q, t, x, y, v] for (o, q, t), x, y, v in zip(ints, xs, ys, vs)], costs


def _read_have(r: _Reader) -> list:
    n = r.u("have count")
    if n > r.end - r.i:
        _fail("bad_body", f"truncated: {n} have entries")
    out = []
    b, stop = r.b, r.end
    for _ in range(n):
        # the common entry, read inline: an origin without runs in one byte, its seq + 1 in one or
        # two (anything else, a malformed varint included, takes the general reader below)
        i = r.i
        if i + 1 < stop and b[i] < 0x80 and not b[i] & 1:
            c = b[i + 1]
            if c < 0x80:
                out.append([b[i] >> 1, c - 1])
                r.i = i + 2
                continue
            if i + 2 < stop and 0 < b[i + 2] < 0x80:
                out.append([b[i] >> 1, ((c & 0x7F) | (b[i + 2] << 7)) - 1])
                r.i = i + 3
                continue
        o2 = r.u("have origin")
        end = r.u("have seq") - 1
        entry = [o2 >> 1, end]
        if o2 & 1:
            k = r.u("have run count")
            if k == 0 or k > r.end - r.i:
                _fail("bad_body", f"have of origin {o2 >> 1}: {k} runs")
            for _ in range(k):
                a = end + 2 + r.u("have run gap")
                end = a + r.u("have run length")
                entry += [a, end]
        out.append(entry)
    return out


def _read_ids(r: _Reader, what: str) -> list:
    n = r.u(f"{what} count")
    if n > r.end - r.i:
        _fail("bad_body", f"truncated: {n} {what} ids")
    return [r.u(what) for _ in range(n)]


def _read_body(type_: str, r: _Reader, json_loads) -> dict:
    if type_ == "data":
        epoch = r.u("epoch")
        final = r.u8("final")
        if final > 1:
            _fail("bad_body", f"final must be a boolean (0 or 1), got {final}")
        pos = r.f64(2, "pos")
        heading = r.f64(1, "heading")[0]
        rows, _ = _read_samples(r)
        return {"epoch": epoch, "final": bool(final), "pos": pos, "heading": heading, "samples": rows}
    if type_ == "ack":
        epoch = r.u("epoch")
        pos = r.f64(2, "pos")
        return {"epoch": epoch, "have": _read_have(r), "pos": pos}
    if type_ == "repair":
        epoch = r.u("epoch")
        to = _read_ids(r, "to")
        rows, _ = _read_samples(r)
        return {"epoch": epoch, "samples": rows, "to": to}
    if type_ == "sync":
        epoch = r.u("epoch")
        have = _read_have(r)
        synced = _read_ids(r, "synced")
        to = _read_ids(r, "to")
        rows, _ = _read_samples(r)
        return {"epoch": epoch, "have": have, "synced": synced, "samples": rows, "to": to}
    # report
    n = r.u("report JSON length")
    i = r.need(n, "report JSON")
    rest = json_loads(r.b[i:i + n])
    if type(rest) is not dict:
        _fail("bad_body", f"report fields must be an object, got {type(rest).__name__}")
    if "samples" in rest:
        _fail("bad_body", "report fields: samples belong in the samples block")
    rows, _ = _read_samples(r)
    rest["samples"] = rows
    return rest


@dataclass(frozen=True)
class Header:
    """A binary envelope's header; the body lies in ``raw[body_at:end]`` (``end``: where the
    signature starts, or the end)."""
    version: int
    code: int
    signed: bool
    mission: str
    sender: int
    inc: int
    ctr: int
    t: int
    body_at: int
    end: int

    @property
    def type(self) -> str | None:
        return TYPES_BY_CODE.get(self.code)


def parse(raw: bytes) -> Header:
    """The header of a binary envelope; :class:`Malformed` (``bad_envelope``) if it is not one."""
    n = len(raw)
    if n < 4 or raw[0] != MAGIC:
        _fail("bad_envelope", f"{n} bytes: not a binary envelope header")
    flags = raw[2]
    if flags & ~_SIGNED:
        _fail("bad_envelope", f"unknown flags 0x{flags:02x}")
    signed = bool(flags & _SIGNED)
    end = n - SIG_LEN if signed else n
    if end < 4:
        _fail("bad_envelope", "signed but shorter than its signature")
    h = _Reader(raw, 4, end, "bad_envelope")
    mlen = h.u8("mission length")
    i = h.need(mlen, "mission")
    try:
        mission = raw[i:i + mlen].decode("ascii")
    except UnicodeDecodeError:
        _fail("bad_envelope", "mission is not ASCII")
    sender, inc, ctr, t = (h.u(w) for w in ("sender", "inc", "ctr", "t"))
    for name, x in (("sender", sender), ("inc", inc), ("ctr", ctr), ("t", t)):
        if x > INT64_MAX:
            _fail("bad_envelope", f"{name} does not fit in 64 bits")
    return Header(raw[1], raw[3], signed, mission, sender, inc, ctr, t, h.i, end)


def verify(raw: bytes, h: Header, key: bytes, key_expr: str) -> bool:
    """Does the signature at the end of ``raw`` verify under ``key`` and ``key_expr``?"""
    return h.signed and hmac.compare_digest(_mac(bytes(key), key_expr, raw[:h.end]), raw[h.end:])


def read_body(raw: bytes, h: Header, json_loads=None) -> dict:
    """The body as the JSON decoder would give it (unchecked); :class:`Malformed` (``bad_body``)
    if it is cut short or overlong. ``json_loads(bytes)`` parses a report's JSON part."""
    type_ = h.type
    if type_ is None:
        _fail("unknown_type", f"binary type code {h.code}")
    r = _Reader(raw, h.body_at, h.end, "bad_body")
    body = _read_body(type_, r, json_loads or (lambda b: json.loads(b)))
    if r.i != h.end:
        _fail("bad_body", f"{h.end - r.i} bytes after the {type_} body")
    return body


def header(raw: bytes) -> dict | None:
    """``{type, v, mission, sender, inc, ctr, t}`` of a binary envelope, or None if it is not one
    (a recording's reader orders messages by ``t`` without decoding their bodies)."""
    try:
        if not is_binary(raw) or len(raw) < 5:
            return None
        h = _Reader(raw, 4, len(raw), "bad_envelope")
        i = h.need(h.u8("mission length"), "mission")
        mission = raw[i:i + raw[4]].decode("ascii")
        sender, inc, ctr, t = (h.u(w) for w in ("sender", "inc", "ctr", "t"))
        return {"type": TYPES_BY_CODE.get(raw[3]), "v": raw[1], "mission": mission, "sender": sender,
                "inc": inc, "ctr": ctr, "t": t}
    except (Malformed, UnicodeDecodeError):
        return None


def sample_costs(raw: bytes) -> tuple[int, list[int]]:
    """``(fixed, costs)``: the wire bytes of a data, repair, report or sync envelope that are not its
    samples' own, and each sample's (three varints and 24 bytes of floats), in message order, so
    that ``fixed + sum(costs[:k])`` is what a receiver keeps of the first k samples."""
    signed = bool(raw[2] & _SIGNED)
    end = len(raw) - SIG_LEN if signed else len(raw)
    h = _Reader(raw, 4, end, "bad_envelope")
    h.need(h.u8("mission length"), "mission")
    for w in ("sender", "inc", "ctr", "t"):
        h.u(w)
    type_ = TYPES_BY_CODE[raw[3]]
    r = _Reader(raw, h.i, end, "bad_body")
    if type_ == "data":
        r.u("epoch")
        r.need(1 + 24, "final, pos, heading")
    elif type_ == "repair":
        r.u("epoch")
        for _ in range(r.u("to count")):
            r.u("to")
    elif type_ == "report":
        r.need(r.u("report JSON length"), "report JSON")
    elif type_ == "sync":
        r.u("epoch")
        _read_have(r)
        _read_ids(r, "synced")
        _read_ids(r, "to")
    else:
        return len(raw), []
    _, costs = _read_samples(r)
    return len(raw) - sum(costs), costs
