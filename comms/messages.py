"""The message model: versioned JSON envelopes, one schema per type, checked on receipt.

Every message on the wire is one UTF-8 JSON object (compact, keys sorted, ASCII only)::

    {"body": {...}, "ctr": 17, "inc": 0, "mission": "m-1a2b", "sender": 2, "t": 40,
     "type": "data", "v": 1, "sig": "<64 hex, only with a mission key>"}

``inc`` is the sender's incarnation (a restarted robot takes a higher one), ``ctr`` its message
counter within the incarnation, ``t`` its mission time. A sample inside a body is
``[origin, seq, t, lon, lat, value]``; ``(origin, seq)`` is its identity.

Signing: with a mission key, ``sig = HMAC-SHA256(key, b"hotspot-swarm/sig/v1\\0" +
key_expr + b"\\0" + C)`` in hex, where ``C`` is the canonical JSON of the envelope without ``sig``
(``sort_keys``, separators ``,`` ``:``, ASCII). The wire form is ``C`` with ``,"sig":"<hex>"``
appended as its last member, so the receiver verifies the bytes that crossed the wire without
re-serialising them. The MAC thus covers payload, key expression, incarnation and counter.

:func:`decode` never raises on any input bytes: it returns an :class:`Envelope` or a
:class:`Rejected` whose ``reason`` is one of :data:`REASONS`. Validation is hand-written (one
pass over the parsed JSON); :data:`SCHEMAS` states the same structure as JSON Schema (draft
2020-12) for the recorder's MCAP channels, and the tests check that both agree. See
``docs/messages.md`` for the reasons and the bounds each type is held to.
"""

from __future__ import annotations

import builtins
import copy
import hashlib
import hmac
import json
import math
import operator
import re
from dataclasses import dataclass
from typing import Any


from comms import wire_binary
from comms.keys import RUNNER_ID, parse_key, validate_mission_name
from field import samples

VERSION = 1
#: the envelope formats: JSON (version 1, every type) and binary (version 2, comms/wire_binary.py)
WIRES = ("binary", "json")
TYPES = ("data", "ack", "repair", "report", "event", "hello", "sync")
#: envelope version each type is currently spoken in
VERSIONS = {t: VERSION for t in TYPES}
#: types the mission runner (sender -1) may send; every other type comes from a robot
RUNNER_TYPES = frozenset({"event"})
EVENT_KINDS = ("drop", "late", "late_delivered", "partition", "blackout", "range", "repair", "barrier_timeout",
               "reject", "crash", "restart", "held_back")

MAX_BYTES = 4 * 1024 * 1024
MAX_SAMPLES = 100_000
MAX_LISTEN = 16
MAX_ENDPOINT_LEN = 256
INT64_MAX = 2**63 - 1
#: a coordinate may lie outside the box by this fraction of the box's larger side (float noise)
BOUNDS_TOL_REL = 1e-6

#: the rejection vocabulary (also the keys of summary.json's ``comms.rejected``)
REASONS = ("oversized", "not_json", "not_object", "bad_envelope", "unknown_type", "bad_version",
           "wrong_mission", "unknown_sender", "bad_body", "non_finite", "out_of_bounds",
           "bad_time", "unsigned", "bad_signature", "key_mismatch", "validator_error")

_ENVELOPE_FIELDS = frozenset({"type", "v", "mission", "sender", "inc", "ctr", "t", "body"})
_SIG = re.compile(r"[0-9a-f]{64}")
_DIGEST = re.compile(r"[0-9a-f]{1,128}")
_MISSION = re.compile(r"[A-Za-z0-9_-]{1,64}")
_SIG_DOMAIN = b"hotspot-swarm/sig/v1\x00"
_DETAIL_MAX = 160
_pytype = builtins.type  # encode() takes a parameter named type


# --------------------------------------------------------------------------- schemas

def _int(minimum: int, maximum: int = INT64_MAX) -> dict:
    return {"type": "integer", "minimum": minimum, "maximum": maximum}


_NUM = {"type": "number"}
_POS = {"type": "array", "prefixItems": [_NUM, _NUM], "items": False, "minItems": 2,
        "description": "[lon, lat]"}
_SAMPLE = {"type": "array", "prefixItems": [_int(0), _int(0), _int(0), _NUM, _NUM, _NUM],
           "items": False, "minItems": samples.WIDTH, "description": f"[{', '.join(samples.COLUMNS)}] (field/samples.py)"}
_SAMPLES = {"type": "array", "items": _SAMPLE, "maxItems": MAX_SAMPLES}
_EPOCH = _int(0)


def _obj(props: dict) -> dict:
    return {"type": "object", "properties": props, "required": sorted(props),
            "additionalProperties": False}


#: what a robot holds (comms/holdings.py): per origin [origin, highest contiguous seq held or -1],
#: followed, when it holds samples above that prefix, by the inclusive runs [first, last] of them
_HAVE = {"type": "array",
         "description": "[origin, highest contiguous seq held or -1, then first, last of each run held above it]",
         "items": {"type": "array", "prefixItems": [_int(0), _int(-1)], "items": _int(0), "minItems": 2}}

BODY_SCHEMAS: dict[str, dict] = {
    "data": _obj({"epoch": _EPOCH, "final": {"type": "boolean"}, "pos": _POS,
                  "heading": _NUM, "samples": _SAMPLES}),
    "ack": _obj({"epoch": _EPOCH, "pos": _POS,
                 "have": _HAVE}),
    "repair": _obj({"epoch": _EPOCH, "samples": _SAMPLES,
                    "to": {"type": "array", "items": _int(0)}}),
    # the reconciliation after the final surfacing (comms/protocol.py): what the sender holds
    # now, and the peers it has heard holding exactly that
    "sync": _obj({"epoch": _EPOCH,
                  "have": _HAVE,
                  "synced": {"type": "array", "items": _int(0),
                             "description": "peers last heard holding what the sender holds"},
                  "samples": _SAMPLES,
                  "to": {"type": "array", "items": _int(0),
                         "description": "peers whose last sync lacked the samples"}}),
    "report": _obj({"samples_taken": _int(0), "dataset_size": _int(0),
                    "dataset_digest": {"type": "string", "pattern": "^[0-9a-f]{1,128}$"},
                    "hotspot": _POS, "final_t": _int(0), "alive": {"type": "boolean"},
                    "samples": _SAMPLES, "pid": _int(0), "inc": _int(0), "fits_not_converged": _int(0),
                    "cells": {"type": "object", "description": "the robot's last Voronoi generators and their ids"},
                    "hyper": _obj({"signal_std": {"type": "number", "exclusiveMinimum": 0},
                                   "lengthscales": {"type": "array", "items": {"type": "number", "exclusiveMinimum": 0},
                                                    "minItems": 2, "maxItems": 2},
                                   "noise_std": {"type": "number", "exclusiveMinimum": 0}}),
                    "comms": {"type": "object", "description": "the robot's comms counters and link table"},
                    "timing": {"type": "object", "description": "seconds spent per phase"}}),
    "event": _obj({"kind": {"enum": list(EVENT_KINDS)},
                   "link": {"anyOf": [{"type": "null"},
                                      {"type": "array", "prefixItems": [_int(0), _int(0)],
                                       "items": False, "minItems": 2}]},
                   "epoch": {"anyOf": [{"type": "null"}, _EPOCH]},
                   "detail": {"type": "object"}}),
    "hello": _obj({"robot": _int(0),
                   "listen": {"type": "array", "maxItems": MAX_LISTEN,
                              "items": {"type": "string", "minLength": 1,
                                        "maxLength": MAX_ENDPOINT_LEN}}}),
}


def _envelope_schema(type_: str | None) -> dict:
    props = {
        "type": {"enum": list(TYPES)} if type_ is None else {"const": type_},
        "v": _int(1) if type_ is None else {"const": VERSIONS[type_]},
        "mission": {"type": "string", "pattern": "^[A-Za-z0-9_-]{1,64}$"},
        "sender": _int(RUNNER_ID if type_ is None or type_ in RUNNER_TYPES else 0),
        "inc": _int(0), "ctr": _int(0), "t": _int(0),
        "body": {"type": "object"} if type_ is None else BODY_SCHEMAS[type_],
        "sig": {"type": "string", "pattern": "^[0-9a-f]{64}$"},
    }
    schema = {"$schema": "https://json-schema.org/draft/2020-12/schema",
              "title": f"hotspot-swarm {type_ or 'envelope'} v{VERSION}",
              "type": "object", "properties": props,
              "required": sorted(_ENVELOPE_FIELDS), "additionalProperties": False}
    return copy.deepcopy(schema)  # no dict shared between exported schemas


#: one schema per type, each describing the whole envelope as it is on the wire
SCHEMAS: dict[str, dict] = {t: _envelope_schema(t) for t in TYPES}
#: the envelope of any type (body unconstrained)
ENVELOPE_SCHEMA: dict = _envelope_schema(None)


# --------------------------------------------------------------------------- results

@dataclass(frozen=True)
class Envelope:
    """A received message that passed every check; ``raw`` is the bytes as they crossed the wire."""
    type: str
    v: int
    mission: str
    sender: int
    inc: int
    ctr: int
    t: int
    body: dict
    raw: bytes


@dataclass(frozen=True)
class Rejected:
    """A message that failed a check: ``reason`` is one of :data:`REASONS`, ``detail`` says where."""
    reason: str
    detail: str


_Reject = wire_binary.Malformed  # one exception for a rejection, whichever the format


def _fail(reason: str, detail: str):
    raise _Reject(reason, detail)


# --------------------------------------------------------------------------- validation

class _Bounds:
    """Box-like ``(lon_min, lon_max, lat_min, lat_max)`` widened by the tolerance."""
    __slots__ = ("x0", "x1", "y0", "y1")

    def __init__(self, box: Any):
        if all(hasattr(box, a) for a in ("lon_min", "lon_max", "lat_min", "lat_max")):
            vals = (box.lon_min, box.lon_max, box.lat_min, box.lat_max)
        else:
            try:
                vals = tuple(box)
            except TypeError:
                raise ValueError(f"bounds must be Box-like or (lon_min, lon_max, lat_min, lat_max), got {box!r:.60}") from None
        if len(vals) != 4:
            raise ValueError(f"bounds need 4 values (lon_min, lon_max, lat_min, lat_max), got {len(vals)}")
        x0, x1, y0, y1 = (float(v) for v in vals)
        if not all(math.isfinite(v) for v in (x0, x1, y0, y1)) or x0 > x1 or y0 > y1:
            raise ValueError(f"bounds must be finite with min <= max, got {vals}")
        tol = BOUNDS_TOL_REL * max(x1 - x0, y1 - y0, 1e-300)
        self.x0, self.x1, self.y0, self.y1 = x0 - tol, x1 + tol, y0 - tol, y1 + tol


class _Ctx:
    """What a body is checked against; ``None`` fields skip that check (used by :func:`encode`)."""
    __slots__ = ("robots", "bounds", "t", "t_max", "sender")

    def __init__(self, robots, bounds, t, t_max, sender):
        self.robots, self.bounds, self.t, self.t_max, self.sender = robots, bounds, t, t_max, sender


def _short(x: Any) -> str:
    s = repr(x)
    return s if len(s) <= 40 else s[:37] + "..."


def _check_int(x: Any, where: str, lo: int, hi: int = INT64_MAX) -> int:
    if type(x) is not int:
        _non_finite_or(x, where, "bad_body", "an integer")
    if not lo <= x <= hi:
        _fail("bad_body", f"{where} must be in [{lo}, {hi}], got {_short(x)}")
    return x


def _non_finite_or(x: Any, where: str, reason: str, what: str):
    if type(x) is float and not math.isfinite(x):
        _fail("non_finite", f"{where} is {x}")
    _fail(reason, f"{where} must be {what}, got {_short(x)}")


def _check_num(x: Any, where: str) -> float:
    if type(x) is float:
        if not math.isfinite(x):
            _fail("non_finite", f"{where} is {x}")
        return x
    if type(x) is int:
        return x
    _fail("bad_body", f"{where} must be a number, got {_short(x)}")


def _check_pos(p: Any, where: str, ctx: _Ctx) -> None:
    if type(p) is not list or len(p) != 2:
        _fail("bad_body", f"{where} must be [lon, lat], got {_short(p)}")
    x = _check_num(p[0], where + "[0]")
    y = _check_num(p[1], where + "[1]")
    b = ctx.bounds
    if b is not None and not (b.x0 <= x <= b.x1 and b.y0 <= y <= b.y1):
        _fail("out_of_bounds", f"{where} ({x}, {y}) is outside the mission box")


def _check_robot(r: Any, where: str, ctx: _Ctx) -> None:
    _check_int(r, where, 0)
    if ctx.robots is not None and r >= ctx.robots:
        _fail("out_of_bounds", f"{where} {r} is not a robot of the mission (0..{ctx.robots - 1})")


def _check_epoch(e: Any, where: str, ctx: _Ctx) -> None:
    _check_int(e, where, 0)
    # at most one surfacing per step, plus the first and the final one
    if ctx.t_max is not None and e > ctx.t_max + 1:
        _fail("bad_time", f"{where} {e} exceeds the mission's possible surfacings ({ctx.t_max + 1})")


def _check_samples(s: Any, where: str, ctx: _Ctx) -> None:
    if type(s) is not list:
        _fail("bad_body", f"{where} must be a list, got {_short(s)}")
    if len(s) > MAX_SAMPLES:
        _fail("bad_body", f"{where} holds {len(s)} samples, more than {MAX_SAMPLES}")
    isfinite = math.isfinite
    b, nr, tmax = ctx.bounds, ctx.robots, ctx.t
    for i, smp in enumerate(s):
        # fast path for well-formed samples; anything odd is re-examined field by field below
        if type(smp) is list and len(smp) == 6:
            o, q, t, x, y, v = smp
            if (type(o) is int and type(q) is int and type(t) is int
                    and (type(x) is float or type(x) is int)
                    and (type(y) is float or type(y) is int)
                    and (type(v) is float or type(v) is int)
                    and 0 <= o <= INT64_MAX and 0 <= q <= INT64_MAX and 0 <= t <= INT64_MAX
                    and isfinite(x) and isfinite(y) and isfinite(v)
                    and (nr is None or o < nr)
                    and (tmax is None or t <= tmax)
                    and (b is None or (b.x0 <= x <= b.x1 and b.y0 <= y <= b.y1))):
                continue
        _explain_sample(smp, f"{where}[{i}]", ctx)


def _explain_sample(smp: Any, where: str, ctx: _Ctx) -> None:
    if type(smp) is not list or len(smp) != 6:
        _fail("bad_body", f"{where} must be [{', '.join(samples.COLUMNS)}], got {_short(smp)}")
    o, q, t, x, y, v = smp
    _check_int(o, where + ".origin", 0)
    _check_int(q, where + ".seq", 0)
    _check_int(t, where + ".t", 0)
    for val, name in ((x, ".lon"), (y, ".lat"), (v, ".value")):
        _check_num(val, where + name)
    _check_robot(o, where + ".origin", ctx)
    if ctx.t is not None and t > ctx.t:
        _fail("bad_time", f"{where}.t {t} is later than the message's t {ctx.t}")
    _check_pos([x, y], where, ctx)
    _fail("bad_body", f"{where} rejected")  # unreachable unless the fast path and this disagree


def _check_fields(body: dict, where: str, fields: frozenset) -> None:
    keys = body.keys()
    if keys != fields:
        missing, extra = sorted(fields - keys), sorted(keys - fields)
        _fail("bad_body", f"{where}: missing {missing}, unexpected {[_short(k) for k in extra[:3]]}"
              if missing else f"{where}: unexpected fields {[_short(k) for k in extra[:3]]}")


def _check_finite_deep(x: Any, where: str) -> None:
    stack = [x]
    while stack:
        y = stack.pop()
        if type(y) is float:
            if not math.isfinite(y):
                _fail("non_finite", f"{where} holds {y}")
        elif type(y) is list:
            stack.extend(y)
        elif type(y) is dict:
            stack.extend(y.values())


def _body_data(b: dict, ctx: _Ctx) -> None:
    _check_fields(b, "data body", _FIELDS["data"])
    _check_epoch(b["epoch"], "epoch", ctx)
    if type(b["final"]) is not bool:
        _fail("bad_body", f"final must be a boolean, got {_short(b['final'])}")
    _check_pos(b["pos"], "pos", ctx)
    _check_num(b["heading"], "heading")
    _check_samples(b["samples"], "samples", ctx)


def _body_ack(b: dict, ctx: _Ctx) -> None:
    _check_fields(b, "ack body", _FIELDS["ack"])
    _check_epoch(b["epoch"], "epoch", ctx)
    _check_pos(b["pos"], "pos", ctx)
    _check_have(b["have"], ctx)


def _body_sync(b: dict, ctx: _Ctx) -> None:
    _check_fields(b, "sync body", _FIELDS["sync"])
    _check_epoch(b["epoch"], "epoch", ctx)
    _check_have(b["have"], ctx)
    _check_robots(b["synced"], "synced", ctx)
    _check_robots(b["to"], "to", ctx)
    _check_samples(b["samples"], "samples", ctx)


def _check_robots(ids: Any, name: str, ctx: _Ctx) -> None:
    """A list of robot ids of this mission (a sync's `synced`, a repair's or a sync's `to`)."""
    if type(ids) is not list:
        _fail("bad_body", f"{name} must be a list, got {_short(ids)}")
    for i, r in enumerate(ids):
        _check_robot(r, f"{name}[{i}]", ctx)


def _check_have(have: Any, ctx: _Ctx) -> None:
    if type(have) is not list:
        _fail("bad_body", f"have must be a list, got {_short(have)}")
    seen = set()
    for i, h in enumerate(have):
        if type(h) is not list or len(h) < 2 or len(h) % 2:
            _fail("bad_body", f"have[{i}] must be [origin, seq, first, last, ...], got {_short(h)}")
        _check_int(h[0], f"have[{i}].origin", 0)
        end = _check_int(h[1], f"have[{i}].seq", -1)
        _check_robot(h[0], f"have[{i}].origin", ctx)
        if h[0] in seen:
            _fail("bad_body", f"have[{i}]: origin {h[0]} listed twice")
        seen.add(h[0])
        for k in range(2, len(h), 2):  # runs held above the prefix: ascending, gaps between
            a = _check_int(h[k], f"have[{i}][{k}]", end + 2)
            end = _check_int(h[k + 1], f"have[{i}][{k + 1}]", a)


def _body_repair(b: dict, ctx: _Ctx) -> None:
    _check_fields(b, "repair body", _FIELDS["repair"])
    _check_epoch(b["epoch"], "epoch", ctx)
    _check_robots(b["to"], "to", ctx)
    _check_samples(b["samples"], "samples", ctx)


def _body_report(b: dict, ctx: _Ctx) -> None:
    _check_fields(b, "report body", _FIELDS["report"])
    _check_int(b["samples_taken"], "samples_taken", 0)
    _check_int(b["dataset_size"], "dataset_size", 0)
    d = b["dataset_digest"]
    if type(d) is not str or _DIGEST.fullmatch(d) is None:
        _fail("bad_body", f"dataset_digest must be 1-128 lowercase hex digits, got {_short(d)}")
    _check_pos(b["hotspot"], "hotspot", ctx)
    ft = _check_int(b["final_t"], "final_t", 0)
    if ctx.t is not None and ft > ctx.t:
        _fail("bad_time", f"final_t {ft} is later than the message's t {ctx.t}")
    if type(b["alive"]) is not bool:
        _fail("bad_body", f"alive must be a boolean, got {_short(b['alive'])}")
    _check_samples(b["samples"], "samples", ctx)
    _check_int(b["pid"], "pid", 0)
    _check_int(b["inc"], "inc", 0)
    _check_int(b["fits_not_converged"], "fits_not_converged", 0)
    _check_cells(b["cells"], "cells", ctx)
    _check_hyper(b["hyper"], "hyper")
    for name in ("comms", "timing"):
        if type(b[name]) is not dict:
            _fail("bad_body", f"{name} must be an object, got {_short(b[name])}")
        _check_finite_deep(b[name], name)


def _check_cells(c: Any, where: str, ctx: _Ctx) -> None:
    """{generators: [[lon, lat], ...] or null, ids: [robot id, ...]} (as many ids as generators)."""
    if type(c) is not dict or set(c) != {"generators", "ids"}:
        _fail("bad_body", f"{where} must be {{generators, ids}}, got {_short(c)}")
    ids, gens = c["ids"], c["generators"]
    if type(ids) is not list:
        _fail("bad_body", f"{where}.ids must be a list, got {_short(ids)}")
    for i, r in enumerate(ids):
        _check_robot(r, f"{where}.ids[{i}]", ctx)
    if gens is not None:
        if type(gens) is not list or len(gens) != len(ids):
            _fail("bad_body", f"{where}.generators must be null or one [lon, lat] per id, got {_short(gens)}")
        for i, g in enumerate(gens):
            _check_pos(g, f"{where}.generators[{i}]", ctx)


def _check_hyper(h: Any, where: str) -> None:
    """The kernel hyperparameters a robot used last: positive finite numbers, and the kernel's
    name where it is not the SE kernel ("matern32", "matern52")."""
    base = {"signal_std", "lengthscales", "noise_std"}
    if type(h) is not dict or not (set(h) == base or set(h) == base | {"kernel"}):
        _fail("bad_body", f"{where} must be {{signal_std, lengthscales, noise_std[, kernel]}}, got {_short(h)}")
    if "kernel" in h and h["kernel"] not in ("matern32", "matern52"):
        _fail("bad_body", f"{where}.kernel must be matern32 or matern52 (absent for SE), got {_short(h['kernel'])}")
    ls = h["lengthscales"]
    if type(ls) is not list or len(ls) != 2:
        _fail("bad_body", f"{where}.lengthscales must be 2 numbers, got {_short(ls)}")
    for name, v in (("signal_std", h["signal_std"]), ("lengthscales[0]", ls[0]), ("lengthscales[1]", ls[1]),
                    ("noise_std", h["noise_std"])):
        x = _check_num(v, f"{where}.{name}")
        if not x > 0:
            _fail("bad_body", f"{where}.{name} must be positive, got {_short(v)}")


def _body_event(b: dict, ctx: _Ctx) -> None:
    _check_fields(b, "event body", _FIELDS["event"])
    if type(b["kind"]) is not str or b["kind"] not in _EVENT_KIND_SET:
        _fail("bad_body", f"event kind must be one of {EVENT_KINDS}, got {_short(b['kind'])}")
    link = b["link"]
    if link is not None:
        if type(link) is not list or len(link) != 2:
            _fail("bad_body", f"link must be [i, j] or null, got {_short(link)}")
        _check_robot(link[0], "link[0]", ctx)
        _check_robot(link[1], "link[1]", ctx)
    if b["epoch"] is not None:
        _check_epoch(b["epoch"], "epoch", ctx)
    if type(b["detail"]) is not dict:
        _fail("bad_body", f"detail must be an object, got {_short(b['detail'])}")
    _check_finite_deep(b["detail"], "detail")


def _body_hello(b: dict, ctx: _Ctx) -> None:
    _check_fields(b, "hello body", _FIELDS["hello"])
    _check_robot(b["robot"], "robot", ctx)
    if ctx.sender is not None and b["robot"] != ctx.sender:
        _fail("bad_body", f"hello robot {b['robot']} is not its sender {ctx.sender}")
    ls = b["listen"]
    if type(ls) is not list or len(ls) > MAX_LISTEN:
        _fail("bad_body", f"listen must be a list of at most {MAX_LISTEN} endpoints, got {_short(ls)}")
    for i, e in enumerate(ls):
        if type(e) is not str or not 1 <= len(e) <= MAX_ENDPOINT_LEN:
            _fail("bad_body", f"listen[{i}] must be a string of 1-{MAX_ENDPOINT_LEN} characters")


_FIELDS = {t: frozenset(BODY_SCHEMAS[t]["properties"]) for t in TYPES}
_EVENT_KIND_SET = frozenset(EVENT_KINDS)
_BODY_CHECKS = {"data": _body_data, "ack": _body_ack, "repair": _body_repair,
                "report": _body_report, "event": _body_event, "hello": _body_hello, "sync": _body_sync}


def _check_envelope(obj: dict) -> None:
    """Shape and types of the envelope fields (reason ``bad_envelope``)."""
    keys = obj.keys()
    if not _ENVELOPE_FIELDS <= keys or len(keys) - len(_ENVELOPE_FIELDS) > ("sig" in keys):
        missing = sorted(_ENVELOPE_FIELDS - keys)
        extra = sorted(k for k in keys - _ENVELOPE_FIELDS if k != "sig")
        _fail("bad_envelope", f"missing {missing}" if missing
              else f"unexpected fields {[_short(k) for k in extra[:3]]}")
    for name in ("type", "mission"):
        if type(obj[name]) is not str:
            _fail("bad_envelope", f"{name} must be a string, got {_short(obj[name])}")
    for name in ("v", "sender", "inc", "ctr", "t"):
        x = obj[name]
        if type(x) is not int:
            _non_finite_or(x, name, "bad_envelope", "an integer")
        if not -INT64_MAX <= x <= INT64_MAX:
            _fail("bad_envelope", f"{name} does not fit in 64 bits")
    for name in ("inc", "ctr"):
        if obj[name] < 0:
            _fail("bad_envelope", f"{name} must be >= 0, got {obj[name]}")
    if type(obj["body"]) is not dict:
        _fail("bad_envelope", f"body must be an object, got {_short(obj['body'])}")
    if "sig" in obj and (type(obj["sig"]) is not str or _SIG.fullmatch(obj["sig"]) is None):
        _fail("bad_envelope", f"sig must be 64 lowercase hex digits, got {_short(obj['sig'])}")


# --------------------------------------------------------------------------- encode / decode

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
    if v is None or isinstance(x, bool) or not lo <= v <= INT64_MAX:
        raise ValueError(f"{name} must be an integer in [{lo}, 2**63-1], got {x!r:.40}")
    return v


def encode(type: str, body: dict, *, mission: str, sender: int, inc: int, ctr: int, t: int,
           key: bytes | None = None, key_expr: str | None = None, check: bool = True,
           wire: str = "json") -> bytes:
    """The wire bytes of one envelope; signed when ``key`` is given (then ``key_expr`` is required).

    ``wire="binary"`` writes the types comms/wire_binary.py speaks (data, ack, repair, report) in
    its compact version-2 form; every other type, and ``wire="json"``, is the JSON envelope.
    Raises ValueError on an unknown type, a bad envelope field, a non-finite number or (with
    ``check``) a body that :func:`decode` would refuse for its structure or its times (ids and
    bounds are the receiver's to check). numpy scalars and arrays are written as numbers and lists.
    """
    if type not in VERSIONS:
        raise ValueError(f"unknown message type {type!r}; expected one of {TYPES}")
    if wire not in WIRES:
        raise ValueError(f"unknown wire format {wire!r}; expected one of {WIRES}")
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
                _BODY_CHECKS[type](parsed, _Ctx(None, None, t, None, sender))
            except _Reject as r:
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
            _BODY_CHECKS[type](parsed["body"], _Ctx(None, None, t, None, sender))
        except _Reject as r:
            raise ValueError(f"bad {type} body: {r.detail}") from None
    if key is None:
        return canonical
    return canonical[:-1] + b',"sig":"' + _mac(bytes(key), key_expr, canonical).encode() + b'"}'


def _reject_constant(token: str):
    raise _Reject("non_finite", f"JSON token {token}")


def _unique_pairs(pairs: list) -> dict:
    d = dict(pairs)
    if len(d) != len(pairs):
        seen = set()
        dup = next(k for k, _ in pairs if k in seen or seen.add(k))
        raise _Reject("not_json", f"duplicate key {_short(dup)}")
    return d


_DECODER = json.JSONDecoder(parse_constant=_reject_constant, object_pairs_hook=_unique_pairs)


def decode(raw: bytes, *, mission: str, robots: int, bounds: Any, t_max: int,
           key_expr: str | None = None, key: bytes | None = None,
           max_bytes: int = MAX_BYTES, strict: bool = False) -> Envelope | Rejected:
    """Check one received message; return the :class:`Envelope` or why it was :class:`Rejected`.

    Checks, in this order: size, UTF-8 JSON (no NaN/Infinity, no duplicate keys), an object,
    envelope fields, signature (with ``key``: present, then valid), type, version, mission,
    sender in ``0..robots-1`` (``-1`` for :data:`RUNNER_TYPES`), ``key_expr`` agreeing with type
    and sender, ``0 <= t <= t_max``, then the body against its schema, the box ``bounds``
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
    box = _Bounds(bounds)
    try:
        return _decode(raw, mission, key_expr, robots, box, t_max, key, max_bytes)
    except _Reject as r:
        return Rejected(r.reason, r.detail[:_DETAIL_MAX])
    except Exception as e:  # noqa: BLE001 - the decoder's promise: no input bytes ever raise
        # Every expected failure is a _Reject; anything else is a bug in this module. The robot
        # counts and records it (and lives on); strict (the decoder's tests) raises it.
        if strict:
            raise
        return Rejected("validator_error", f"{_pytype(e).__name__}: {e}"[:_DETAIL_MAX])


def _decode(raw, mission, key_expr, robots, box, t_max, key, max_bytes) -> Envelope:
    if not isinstance(raw, bytes):
        raw = bytes(raw)
    if len(raw) > max_bytes:
        _fail("oversized", f"{len(raw)} bytes > {max_bytes}")
    if wire_binary.is_binary(raw):
        return _decode_binary(raw, mission, key_expr, robots, box, t_max, key)
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        _fail("not_json", f"bad UTF-8 at byte {e.start}")
    try:
        obj = _DECODER.decode(text)
    except _Reject:
        raise
    except (ValueError, RecursionError) as e:
        _fail("not_json", str(e) if not isinstance(e, RecursionError) else "nested too deeply")
    if _pytype(obj) is not dict:
        _fail("not_object", f"top-level JSON is a {_pytype(obj).__name__}")
    _check_envelope(obj)
    if key is not None:
        if "sig" not in obj:
            _fail("unsigned", "no sig with a mission key in force")
        suffix = b',"sig":"' + obj["sig"].encode() + b'"}'
        if not raw.endswith(suffix):
            _fail("bad_signature", "sig is not the envelope's last member")
        signed = raw[:-len(suffix)] + b"}"
        if not hmac.compare_digest(_mac(bytes(key), key_expr, signed), obj["sig"]):
            _fail("bad_signature", "HMAC does not verify")
    type_, sender, t = obj["type"], obj["sender"], obj["t"]
    if type_ not in VERSIONS:
        _fail("unknown_type", f"type {_short(type_)}")
    if obj["v"] != VERSIONS[type_]:
        _fail("bad_version", f"{type_} v{obj['v']} (speaks v{VERSIONS[type_]})")
    if obj["mission"] != mission:
        _fail("wrong_mission", f"mission {_short(obj['mission'])}")
    if not (0 <= sender < robots or (sender == RUNNER_ID and type_ in RUNNER_TYPES)):
        _fail("unknown_sender", f"sender {sender} of a {type_} (mission has robots 0..{robots - 1})")
    _check_key_and_time(key_expr, mission, type_, sender, t, t_max)
    _BODY_CHECKS[type_](obj["body"], _Ctx(robots, box, t, t_max, sender))
    return Envelope(type_, obj["v"], obj["mission"], sender, obj["inc"], obj["ctr"], t,
                    obj["body"], raw)


def _json_part(b: bytes) -> Any:
    """A JSON part inside a binary envelope (a report's fields), parsed as strictly as an envelope."""
    try:
        return _DECODER.decode(b.decode("utf-8"))
    except _Reject:
        raise
    except UnicodeDecodeError as e:
        _fail("not_json", f"report fields: bad UTF-8 at byte {e.start}")
    except (ValueError, RecursionError) as e:
        _fail("not_json", f"report fields: {e}" if not isinstance(e, RecursionError) else "nested too deeply")


def _decode_binary(raw, mission, key_expr, robots, box, t_max, key) -> Envelope:
    """A binary envelope (comms/wire_binary.py), checked in the JSON envelope's order: header
    (``bad_envelope``), signature, type, version, mission, sender, key expression, time, body."""
    h = wire_binary.parse(raw)
    if key is not None:
        if not h.signed:
            _fail("unsigned", "no sig with a mission key in force")
        if not wire_binary.verify(raw, h, key, key_expr):
            _fail("bad_signature", "HMAC does not verify")
    type_ = h.type
    if type_ is None:
        _fail("unknown_type", f"binary type code {h.code}")
    if h.version != wire_binary.VERSION:
        _fail("bad_version", f"{type_} binary v{h.version} (speaks v{wire_binary.VERSION})")
    if h.mission != mission:
        _fail("wrong_mission", f"mission {_short(h.mission)}")
    sender, t = h.sender, h.t
    if not 0 <= sender < robots:
        _fail("unknown_sender", f"sender {sender} of a {type_} (mission has robots 0..{robots - 1})")
    _check_key_and_time(key_expr, mission, type_, sender, t, t_max)
    body = wire_binary.read_body(raw, h, _json_part)
    _BODY_CHECKS[type_](body, _Ctx(robots, box, t, t_max, sender))
    return Envelope(type_, h.version, h.mission, sender, h.inc, h.ctr, t, body, raw)


# --------------------------------------------------------------------------- replay guard

class ReplayGuard:
    """Rejects replayed and stale messages per sender from ``(inc, ctr)``.

    A sender's state is its newest incarnation and, within it, the highest counter seen plus a
    bitmap of the ``window`` counters below it (RFC 4303's anti-replay window): a counter already
    seen, or older than the window, is ``'replayed'``; an older incarnation is
    ``'stale_incarnation'``; a newer incarnation resets the state. The window lets messages that
    Zenoh reorders across key expressions (it orders per key only) through exactly once;
    ``window=0`` accepts only strictly increasing counters.
    """

    def __init__(self, window: int = 256):
        if _pytype(window) is not int or window < 0:
            raise ValueError(f"window must be a non-negative integer, got {window!r:.40}")
        self.window = window
        self._state: dict[int, tuple[int, int, int]] = {}  # sender -> (inc, highest ctr, bitmap)

    def check(self, env: Envelope) -> str | None:
        """``None`` (and remember ``env``) if it is fresh, else ``'replayed'`` or ``'stale_incarnation'``."""
        s, inc, ctr = env.sender, env.inc, env.ctr
        cur = self._state.get(s)
        if cur is None or inc > cur[0]:
            self._state[s] = (inc, ctr, 1)
            return None
        cinc, top, bits = cur
        if inc < cinc:
            return "stale_incarnation"
        if ctr > top:
            bits = ((bits << (ctr - top)) | 1) & ((1 << (self.window + 1)) - 1) if ctr - top <= self.window else 1
            self._state[s] = (inc, ctr, bits)
            return None
        age = top - ctr
        if age > self.window or (bits >> age) & 1:
            return "replayed"
        self._state[s] = (inc, top, bits | (1 << age))
        return None

    def incarnation(self, sender: int) -> int | None:
        """The newest incarnation seen from ``sender``, or ``None``."""
        cur = self._state.get(sender)
        return None if cur is None else cur[0]


# --------------------------------------------------------------------------- sizes

def wire_format(raw: bytes) -> str:
    """``'binary'`` or ``'json'``: the format of an envelope's bytes (by its first byte)."""
    return "binary" if wire_binary.is_binary(raw) else "json"


def sample_costs(env: Envelope) -> tuple[int, list[int]]:
    """``(fixed, costs)`` of an accepted envelope: the wire bytes that are not its samples', and
    each sample's, in message order, so that ``fixed + sum(costs[:k])`` is the size of the message
    cut after its first k samples (a byte budget keeps such a prefix). In JSON a sample costs its
    text and the comma before it (none before the first); an ack has no samples."""
    raw = env.raw
    if wire_binary.is_binary(raw):
        return wire_binary.sample_costs(raw)
    rows = env.body.get("samples") if env.type in ("data", "repair", "report", "sync") else None
    if not rows:
        return len(raw), []
    dumps = json.dumps
    costs = [len(dumps(r, separators=(",", ":"))) + 1 for r in rows]
    costs[0] -= 1
    return len(raw) - sum(costs), costs



#: a number whose JSON text is as long as any float's (the sign, 17 digits, the point, e-100)
_LONGEST_FLOAT = -1.2345678901234567e-100
#: counters an ack may be ahead of the data before it (the events published in between)
_CTR_SLACK = 1000


def ack_bound(data: Envelope, n_robots: int, have: list | None = None) -> int:
    """An upper bound on the wire bytes of the ack that follows ``data`` from the same sender at the
    same surfacing, in the same format, signed alike: every origin listed with a seq up to the
    data's ``t`` (a robot takes at most one sample a step; -1 written as long as 10) and no run above it, a position as long
    as a float can be, the counter up to :data:`_CTR_SLACK` ahead. A byte budget leaves this much
    room for the ack. With `have` (a have list with runs, comms/holdings.py): the same bound for
    an ack listing that (the protocol lists only the runs that keep its ack within the first)."""
    raw = data.raw
    binary = wire_binary.is_binary(raw)
    body = {"epoch": data.body["epoch"], "pos": [_LONGEST_FLOAT, _LONGEST_FLOAT],
            "have": [[o, max(data.t, 10)] for o in range(n_robots)] if have is None else have}  # "-1" is as long as "10"
    size = len(encode("ack", body, mission=data.mission, sender=data.sender, inc=data.inc,
                      ctr=data.ctr + _CTR_SLACK, t=data.t, check=False, wire=wire_format(raw)))
    if binary:
        return size + (wire_binary.SIG_LEN if raw[2] & 1 else 0)
    return size + (len(',"sig":""') + 64 if raw.endswith(b'"}') and b',"sig":"' in raw[-80:] else 0)


def peek(raw: bytes) -> dict | None:
    """The fields of an envelope of either format, ``{type, v, mission, sender, inc, ctr, t, body}``,
    without any check beyond its framing (for reading recordings; a receiver uses :func:`decode`);
    None for bytes that are not an envelope."""
    raw = bytes(raw)
    if wire_binary.is_binary(raw):
        try:
            h = wire_binary.parse(raw)
            body = wire_binary.read_body(raw, h, _json_part)
        except _Reject:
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
    if d is None or not isinstance(d.get("body"), dict):
        return None
    return Envelope(d["type"], d["v"], d["mission"], d["sender"], d["inc"], d["ctr"], d["t"], d["body"], bytes(raw))


def _check_key_and_time(key_expr, mission: str, type_: str, sender: int, t: int, t_max: int) -> None:
    """The envelope's key (if it arrived on one) is its own mission's, type's and sender's, and
    its mission time is within the budget: the same checks for both envelope formats."""
    if key_expr is not None:
        parsed = parse_key(key_expr)
        if parsed is None:
            _fail("key_mismatch", f"key {_short(key_expr)} is outside the key space")
        if parsed != (mission, type_, sender):
            _fail("key_mismatch", f"{type_} from {sender} on key {_short(key_expr)}")
    if not 0 <= t <= t_max:
        _fail("bad_time", f"t {t} outside [0, {t_max}]")
