"""The message codec: envelopes to and from bytes, signed, checked on receipt into typed bodies.

Every message on the wire is one UTF-8 JSON object (compact, keys sorted, ASCII only)::

    {"body": {...}, "ctr": 17, "inc": 0, "mission": "m-1a2b", "sender": 2, "t": 40,
     "type": "data", "v": 1, "sig": "<64 hex, only with a mission key>"}

or the binary envelope of comms/wire_binary.py (version 2; data, ack, repair, report, sync).
``inc`` is the sender's incarnation (a restarted robot takes a higher one), ``ctr`` its message
counter within the incarnation, ``t`` its mission time. The bodies are comms/spec.py's.

Signing: with a mission key, ``sig = HMAC-SHA256(key, b"hotspot-swarm/sig/v1\\0" +
key_expr + b"\\0" + C)`` in hex, where ``C`` is the canonical JSON of the envelope without ``sig``
(``sort_keys``, separators ``,`` ``:``, ASCII). The wire form is ``C`` with ``,"sig":"<hex>"``
appended as its last member, so the receiver verifies the bytes that crossed the wire without
re-serialising them. The MAC thus covers payload, key expression, incarnation and counter.

:func:`decode` never raises on any input bytes: it returns an :class:`Envelope` whose body is its
type's frozen dataclass (comms/spec.py), or a :class:`Rejected` whose ``reason`` is one of
:data:`~comms.spec.REASONS` (the checks: comms/validation.py). See ``docs/messages.md``.
"""

from __future__ import annotations

import builtins
import hashlib
import hmac
import json
import operator
from dataclasses import dataclass
from typing import Any

from comms import wire_binary
from comms.keys import RUNNER_ID, validate_mission_name
from comms.spec import BODIES, MAX_BYTES, RUNNER_TYPES, TYPES, VERSIONS, WIRES, Body
from comms.validation import (Bounds, Ctx, Reject, check_body, check_envelope, check_key_and_time, fail,
                              short)

_SIG_DOMAIN = b"hotspot-swarm/sig/v1\x00"
_DETAIL_MAX = 160
_pytype = builtins.type  # encode() takes a parameter named type


@dataclass(frozen=True)
class Envelope:
    """A received message that passed every check; ``body`` is its type's dataclass
    (comms/spec.py), ``raw`` the bytes as they crossed the wire."""
    type: str
    v: int
    mission: str
    sender: int
    inc: int
    ctr: int
    t: int
    body: Body
    raw: bytes


@dataclass(frozen=True)
class Rejected:
    """A message that failed a check: ``reason`` is one of REASONS, ``detail`` says where."""
    reason: str
    detail: str


def _typed(type_: str, body: dict) -> Body:
    """A checked body dict as its dataclass (the values themselves: no copy of the samples)."""
    return BODIES[type_](**body)


# --------------------------------------------------------------------------- encode

def _mac(key: bytes, key_expr: str, canonical: bytes) -> str:
    return hmac.new(key, _SIG_DOMAIN + key_expr.encode() + b"\x00" + canonical, hashlib.sha256).hexdigest()


def _builtin(o: Any) -> Any:
    # numpy scalars and arrays -> Python numbers and lists (json cannot write them itself)
    if hasattr(o, "tolist"):
        return o.tolist()
    raise TypeError(f"cannot encode {type(o).__name__} in a message")


def _check_key_args(key: bytes | None, key_expr: str | None) -> None:
    if key is not None:
        if not isinstance(key, (bytes, bytearray)) or len(key) == 0:
            raise ValueError("a mission key must be non-empty bytes")
        if key_expr is None:
            raise ValueError("signing and verifying need the message's key_expr")
    if key_expr is not None and (not isinstance(key_expr, str) or "\x00" in key_expr):
        raise ValueError(f"key_expr must be a string without NUL, got {key_expr!r:.60}")


def _as_int(x: Any, name: str, lo: int) -> int:
    try:
        v = operator.index(x)  # accepts numpy integers
    except TypeError:
        v = None
    if v is None or isinstance(x, bool) or not lo <= v <= 2**63 - 1:
        raise ValueError(f"{name} must be an integer in [{lo}, 2**63-1], got {x!r:.40}")
    return v


def encode(type: str, body: dict | Body, *, mission: str, sender: int, inc: int, ctr: int, t: int,
           key: bytes | None = None, key_expr: str | None = None, check: bool = True,
           wire: str = "json") -> bytes:
    """The wire bytes of one envelope; signed when ``key`` is given (then ``key_expr`` is required).

    ``body`` is the type's dataclass (comms/spec.py) or the same fields as a dict. ``wire="binary"``
    writes the types comms/wire_binary.py speaks (data, ack, repair, report, sync) in its compact
    version-2 form; every other type, and ``wire="json"``, is the JSON envelope. Raises ValueError
    on an unknown type, a bad envelope field, a non-finite number or (with ``check``) a body that
    :func:`decode` would refuse for its structure or its times (ids and bounds are the receiver's
    to check). numpy scalars and arrays are written as numbers and lists.
    """
    if type not in VERSIONS:
        raise ValueError(f"unknown message type {type!r}; expected one of {TYPES}")
    if wire not in WIRES:
        raise ValueError(f"unknown wire format {wire!r}; expected one of {WIRES}")
    if isinstance(body, Body):
        if body.type != type:
            raise ValueError(f"a {body.type} body cannot be sent as a {type!r} message")
        body = body.as_dict()
    validate_mission_name(mission)
    sender, inc, ctr, t = (_as_int(x, name, lo) for x, name, lo in (
        (sender, "sender", RUNNER_ID), (inc, "inc", 0), (ctr, "ctr", 0), (t, "t", 0)))
    if sender == RUNNER_ID and type not in RUNNER_TYPES:
        raise ValueError(f"sender -1 (the runner) may not send {type!r} messages")
    _check_key_args(key, key_expr)
    if wire == "binary" and type in wire_binary.CODES:
        raw = wire_binary.encode(type, body, mission=mission, sender=sender, inc=inc, ctr=ctr, t=t,
                                 key=key, key_expr=key_expr)
        if check:
            try:
                parsed = wire_binary.read_body(raw, wire_binary.parse(raw), _json_part)
                check_body(type, parsed, Ctx(None, None, t, None, sender, type))
            except Reject as r:
                raise ValueError(f"bad {type} body: {r.detail}") from None
        return raw
    env = {"type": type, "v": VERSIONS[type], "mission": mission, "sender": sender,
           "inc": inc, "ctr": ctr, "t": t, "body": body}
    canonical = json.dumps(env, sort_keys=True, separators=(",", ":"), allow_nan=False,
                           default=_builtin).encode()
    if check:
        parsed = json.loads(canonical)
        if _pytype(parsed["body"]) is not dict:
            raise ValueError(f"{type} body must be a dict, got {_pytype(body).__name__}")
        try:
            check_body(type, parsed["body"], Ctx(None, None, t, None, sender, type))
        except Reject as r:
            raise ValueError(f"bad {type} body: {r.detail}") from None
    if key is None:
        return canonical
    return canonical[:-1] + b',"sig":"' + _mac(bytes(key), key_expr, canonical).encode() + b'"}'


# --------------------------------------------------------------------------- decode

def _reject_constant(token: str):
    raise Reject("non_finite", f"JSON token {token}")


def _unique_pairs(pairs: list) -> dict:
    d = dict(pairs)
    if len(d) != len(pairs):
        seen = set()
        dup = next(k for k, _ in pairs if k in seen or seen.add(k))
        raise Reject("not_json", f"duplicate key {short(dup)}")
    return d


_DECODER = json.JSONDecoder(parse_constant=_reject_constant, object_pairs_hook=_unique_pairs)


def decode(raw: bytes, *, mission: str, robots: int, bounds: Any, t_max: int,
           key_expr: str | None = None, key: bytes | None = None,
           max_bytes: int = MAX_BYTES, strict: bool = False) -> Envelope | Rejected:
    """Check one received message; return the :class:`Envelope` or why it was :class:`Rejected`.

    Checks, in this order: size, UTF-8 JSON (no NaN/Infinity, no duplicate keys), an object,
    envelope fields, signature (with ``key``: present, then valid), type, version, mission,
    sender in ``0..robots-1`` (``-1`` for RUNNER_TYPES), ``key_expr`` agreeing with type
    and sender, ``0 <= t <= t_max``, then the body against its spec, the box ``bounds``
    (lon_min, lon_max, lat_min, lat_max) and the times. Never raises on ``raw``; raises ValueError
    only for bad arguments (``robots < 1``, a key without ``key_expr``, ...). ``strict``: a bug in
    the validator raises instead of becoming a ``validator_error`` rejection (the decoder's tests).
    """
    validate_mission_name(mission)
    if _pytype(robots) is not int or robots < 1:
        raise ValueError(f"robots must be a positive integer, got {robots!r:.40}")
    if _pytype(t_max) is not int or t_max < 0:
        raise ValueError(f"t_max must be a non-negative integer, got {t_max!r:.40}")
    _check_key_args(key, key_expr)
    box = Bounds(bounds)
    try:
        return _decode(raw, mission, key_expr, robots, box, t_max, key, max_bytes)
    except Reject as r:
        return Rejected(r.reason, r.detail[:_DETAIL_MAX])
    except Exception as e:  # noqa: BLE001 - the decoder's promise: no input bytes ever raise
        # Every expected failure is a Reject; anything else is a bug in the checks. The robot
        # counts and records it (and lives on); strict (the decoder's tests) raises it.
        if strict:
            raise
        return Rejected("validator_error", f"{_pytype(e).__name__}: {e}"[:_DETAIL_MAX])


def _decode(raw, mission, key_expr, robots, box, t_max, key, max_bytes) -> Envelope:
    if not isinstance(raw, bytes):
        raw = bytes(raw)
    if len(raw) > max_bytes:
        fail("oversized", f"{len(raw)} bytes > {max_bytes}")
    if wire_binary.is_binary(raw):
        return _decode_binary(raw, mission, key_expr, robots, box, t_max, key)
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        fail("not_json", f"bad UTF-8 at byte {e.start}")
    try:
        obj = _DECODER.decode(text)
    except Reject:
        raise
    except (ValueError, RecursionError) as e:
        fail("not_json", str(e) if not isinstance(e, RecursionError) else "nested too deeply")
    if _pytype(obj) is not dict:
        fail("not_object", f"top-level JSON is a {_pytype(obj).__name__}")
    check_envelope(obj)
    if key is not None:
        if "sig" not in obj:
            fail("unsigned", "no sig with a mission key in force")
        suffix = b',"sig":"' + obj["sig"].encode() + b'"}'
        if not raw.endswith(suffix):
            fail("bad_signature", "sig is not the envelope's last member")
        signed = raw[:-len(suffix)] + b"}"
        if not hmac.compare_digest(_mac(bytes(key), key_expr, signed), obj["sig"]):
            fail("bad_signature", "HMAC does not verify")
    type_, sender, t = obj["type"], obj["sender"], obj["t"]
    if type_ not in VERSIONS:
        fail("unknown_type", f"type {short(type_)}")
    if obj["v"] != VERSIONS[type_]:
        fail("bad_version", f"{type_} v{obj['v']} (speaks v{VERSIONS[type_]})")
    if obj["mission"] != mission:
        fail("wrong_mission", f"mission {short(obj['mission'])}")
    if not (0 <= sender < robots or (sender == RUNNER_ID and type_ in RUNNER_TYPES)):
        fail("unknown_sender", f"sender {sender} of a {type_} (mission has robots 0..{robots - 1})")
    check_key_and_time(key_expr, mission, type_, sender, t, t_max)
    body = obj["body"]
    check_body(type_, body, Ctx(robots, box, t, t_max, sender, type_))
    return Envelope(type_, obj["v"], obj["mission"], sender, obj["inc"], obj["ctr"], t, _typed(type_, body), raw)


def _json_part(b: bytes) -> Any:
    """A JSON part inside a binary envelope (a report's fields), parsed as strictly as an envelope."""
    try:
        return _DECODER.decode(b.decode("utf-8"))
    except Reject:
        raise
    except UnicodeDecodeError as e:
        fail("not_json", f"report fields: bad UTF-8 at byte {e.start}")
    except (ValueError, RecursionError) as e:
        fail("not_json", f"report fields: {e}" if not isinstance(e, RecursionError) else "nested too deeply")


def _decode_binary(raw, mission, key_expr, robots, box, t_max, key) -> Envelope:
    """A binary envelope (comms/wire_binary.py), checked in the JSON envelope's order: header
    (``bad_envelope``), signature, type, version, mission, sender, key expression, time, body."""
    h = wire_binary.parse(raw)
    if key is not None:
        if not h.signed:
            fail("unsigned", "no sig with a mission key in force")
        if not wire_binary.verify(raw, h, key, key_expr):
            fail("bad_signature", "HMAC does not verify")
    type_ = h.type
    if type_ is None:
        fail("unknown_type", f"binary type code {h.code}")
    if h.version != wire_binary.VERSION:
        fail("bad_version", f"{type_} binary v{h.version} (speaks v{wire_binary.VERSION})")
    if h.mission != mission:
        fail("wrong_mission", f"mission {short(h.mission)}")
    sender, t = h.sender, h.t
    if not 0 <= sender < robots:
        fail("unknown_sender", f"sender {sender} of a {type_} (mission has robots 0..{robots - 1})")
    check_key_and_time(key_expr, mission, type_, sender, t, t_max)
    body = wire_binary.read_body(raw, h, _json_part)
    check_body(type_, body, Ctx(robots, box, t, t_max, sender, type_))
    return Envelope(type_, h.version, h.mission, sender, h.inc, h.ctr, t, _typed(type_, body), raw)


# --------------------------------------------------------------------------- unchecked reading

def wire_format(raw: bytes) -> str:
    """``'binary'`` or ``'json'``: the format of an envelope's bytes (by its first byte)."""
    return "binary" if wire_binary.is_binary(raw) else "json"


def peek(raw: bytes) -> dict | None:
    """The fields of an envelope of either format, ``{type, v, mission, sender, inc, ctr, t, body}``,
    without any check beyond its framing (for reading recordings; a receiver uses :func:`decode`);
    None for bytes that are not an envelope."""
    raw = bytes(raw)
    if wire_binary.is_binary(raw):
        try:
            h = wire_binary.parse(raw)
            body = wire_binary.read_body(raw, h, _json_part)
        except Reject:
            return None
        return {"type": h.type, "v": h.version, "mission": h.mission, "sender": h.sender, "inc": h.inc,
                "ctr": h.ctr, "t": h.t, "body": body}
    try:
        obj = json.loads(raw)
    except (ValueError, UnicodeDecodeError, RecursionError):
        return None
    return obj if isinstance(obj, dict) else None


def envelope_of(raw: bytes) -> Envelope | None:
    """An :class:`Envelope` of bytes this robot itself encoded (unchecked: :func:`peek`), for sizing."""
    d = peek(raw)
    if d is None or d.get("type") not in BODIES or not isinstance(d.get("body"), dict):
        return None
    try:
        body = _typed(d["type"], d["body"])
    except TypeError:  # not the type's fields
        return None
    return Envelope(d["type"], d["v"], d["mission"], d["sender"], d["inc"], d["ctr"], d["t"], body, bytes(raw))
