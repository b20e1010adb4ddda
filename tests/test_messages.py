"""The key space, the message model (the spec, the codec's encode/decode and signing, the
generated schemas, typed bodies) and the replay guard."""

import json
import math
import re
from functools import partial

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from comms import keys, spec, validation, wire_binary
from comms.codec import Envelope, Rejected, decode, encode
from comms.replay_guard import ReplayGuard
from comms.schemas import BODY_SCHEMAS, ENVELOPE_SCHEMA, SCHEMAS
from comms.spec import BODIES, REASONS, TYPES

# A bug in the decoder fails the test that finds it (strict), not hides as a counted rejection.
decode = partial(decode, strict=True)

try:  # a dev dependency; without it only the schema-agreement checks are skipped
    import jsonschema
except ImportError:  # pragma: no cover
    jsonschema = None
needs_jsonschema = pytest.mark.skipif(jsonschema is None, reason="jsonschema not installed")

MISSION = "m-test_1"
N = 4
BOX = (-155.5, -129.5, 9.0, 35.0)
T_MAX = 130
KEY = b"a mission key of some length"
CFG = dict(mission=MISSION, robots=N, bounds=BOX, t_max=T_MAX)
FAST = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _validator(schema):
    jsonschema.Draft202012Validator.check_schema(schema)
    return jsonschema.Draft202012Validator(schema)


if jsonschema is not None:
    VALIDATORS = {t: _validator(SCHEMAS[t]) for t in TYPES}
    BODY_VALIDATORS = {t: _validator(BODY_SCHEMAS[t]) for t in TYPES}
    ENVELOPE_VALIDATOR = _validator(ENVELOPE_SCHEMA)


# --------------------------------------------------------------------------- keys

@pytest.mark.parametrize("kind", keys.ID_KINDS)
def test_id_keys_round_trip(kind):
    for rid in (0, 1, 17):
        k = keys.key(MISSION, kind, rid)
        assert k == f"hotspot/{MISSION}/{kind}/{rid}"
        assert keys.parse_key(k) == (MISSION, kind, rid)
    assert keys.parse_key(keys.kind_wildcard(MISSION, kind)) is None


@pytest.mark.parametrize("kind", keys.SINGLE_KINDS)
def test_single_keys_round_trip(kind):
    k = keys.key(MISSION, kind)
    assert k == f"hotspot/{MISSION}/{kind}"
    assert keys.parse_key(k) == (MISSION, kind, None)
    with pytest.raises(ValueError):
        keys.key(MISSION, kind, 0)


def test_runner_id_only_for_events():
    assert keys.parse_key(keys.key(MISSION, "event", -1)) == (MISSION, "event", -1)
    with pytest.raises(ValueError):
        keys.key(MISSION, "data", -1)
    assert keys.parse_key(f"hotspot/{MISSION}/data/-1") is None


@pytest.mark.parametrize("k", [
    "hotspot", "hotspot/", f"hotspot/{MISSION}", f"hotspot/{MISSION}/data", f"hotspot/{MISSION}/data/01",
    f"hotspot/{MISSION}/data/+1", f"hotspot/{MISSION}/data/1/x", f"hotspot/{MISSION}/nope/1",
    f"hotspot/{MISSION}/data/*", f"hotspot/{MISSION}/**", f"other/{MISSION}/data/1",
    f"hotspot/bad*name/data/1", f"hotspot/{MISSION}/recorder", f"hotspot/{MISSION}/config/x",
    f"hotspot/{MISSION}/data/-2", "", 7, None, b"hotspot/m/data/1",
])
def test_parse_key_rejects_foreign_keys(k):
    assert keys.parse_key(k) is None


def test_mission_wildcard_and_root():
    assert keys.mission_wildcard(MISSION) == f"hotspot/{MISSION}/**"
    k = keys.key(MISSION, "ack", 2, root="replay/hotspot")
    assert k == f"replay/hotspot/{MISSION}/ack/2"
    assert keys.parse_key(k, root="replay/hotspot") == (MISSION, "ack", 2)
    assert keys.parse_key(k) is None
    with pytest.raises(ValueError):
        keys.key(MISSION, "ack", 2, root="re*play")


@given(st.text(max_size=70))
@settings(max_examples=200, deadline=None)
def test_mission_name_validation(name):
    ok = re.fullmatch(r"[A-Za-z0-9_-]{1,64}", name) is not None
    if ok:
        assert keys.validate_mission_name(name) == name
    else:
        with pytest.raises(ValueError):
            keys.validate_mission_name(name)


@pytest.mark.parametrize("name", ["", "a" * 65, "a/b", "a*", "a$", "a b", "a\n", "é", None, 3])
def test_bad_mission_names(name):
    with pytest.raises(ValueError):
        keys.validate_mission_name(name)
    with pytest.raises(ValueError):
        keys.mission_wildcard(name)


# --------------------------------------------------------------------------- valid messages

def _floats(lo, hi):
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


@st.composite
def samples(draw, t):
    n = draw(st.integers(0, 12))
    return [[draw(st.integers(0, N - 1)), draw(st.integers(0, 10**6)), draw(st.integers(0, t)),
             draw(_floats(BOX[0], BOX[1])), draw(_floats(BOX[2], BOX[3])),
             draw(st.floats(allow_nan=False, allow_infinity=False))] for _ in range(n)]


pos = st.tuples(_floats(BOX[0], BOX[1]), _floats(BOX[2], BOX[3])).map(list)
epoch = st.integers(0, T_MAX + 1)
json_leaf = (st.none() | st.booleans() | st.integers(-2**63, 2**63 - 1)
             | st.floats(allow_nan=False, allow_infinity=False) | st.text(max_size=8))
json_value = st.recursive(json_leaf, lambda c: st.lists(c, max_size=4)
                          | st.dictionaries(st.text(max_size=6), c, max_size=4), max_leaves=12)


@st.composite
def haves(draw):
    """A have list: per origin [origin, prefix], then in some entries runs held above it."""
    out = []
    for o in draw(st.lists(st.integers(0, N - 1), unique=True, max_size=N)):
        end = draw(st.integers(-1, 10**6))
        entry = [o, end]
        for _ in range(draw(st.integers(0, 3))):
            a = end + 2 + draw(st.integers(0, 10**3))
            end = a + draw(st.integers(0, 10**3))
            entry += [a, end]
        out.append(entry)
    return out


@st.composite
def bodies(draw, type_, t, sender):
    if type_ == "data":
        return {"epoch": draw(epoch), "final": draw(st.booleans()), "pos": draw(pos),
                "heading": draw(_floats(-10, 10)), "samples": draw(samples(t))}
    if type_ == "ack":
        return {"epoch": draw(epoch), "pos": draw(pos), "have": draw(haves())}
    if type_ == "repair":
        return {"epoch": draw(epoch), "samples": draw(samples(t)),
                "to": draw(st.lists(st.integers(0, N - 1), max_size=N))}
    if type_ == "report":
        return {"samples_taken": draw(st.integers(0, 10**6)), "dataset_size": draw(st.integers(0, 10**6)),
                "dataset_digest": draw(st.text("0123456789abcdef", min_size=1, max_size=64)),
                "hotspot": draw(pos), "final_t": draw(st.integers(0, t)), "alive": draw(st.booleans()),
                "samples": draw(samples(t)), "pid": draw(st.integers(0, 2**22)), "inc": draw(st.integers(0, 5)),
                "fits_not_converged": draw(st.integers(0, 10)), "cells": {"generators": None, "ids": [0, 1]},
                "hyper": {"signal_std": draw(_floats(1e-3, 10)), "lengthscales": [draw(_floats(1e-2, 50)), 5.0],
                          "noise_std": draw(_floats(1e-3, 1)),
                          **({"kernel": draw(st.sampled_from(spec.KERNELS))} if draw(st.booleans()) else {})},
                "comms": {"messages_sent": draw(st.integers(0, 100))}, "timing": {"plan_s": draw(_floats(0, 10))}}
    if type_ == "event":
        link = draw(st.none() | st.tuples(st.integers(0, N - 1), st.integers(0, N - 1)).map(list))
        return {"kind": draw(st.sampled_from(spec.EVENT_KINDS)), "link": link,
                "epoch": draw(st.none() | epoch),
                "detail": draw(st.dictionaries(st.text(max_size=6), json_value, max_size=4))}
    if type_ == "sync":
        return {"epoch": draw(epoch), "have": draw(haves()),
                "synced": draw(st.lists(st.integers(0, N - 1), max_size=N)), "samples": draw(samples(t)),
                "to": draw(st.lists(st.integers(0, N - 1), max_size=N))}
    assert type_ == "hello"
    return {"robot": sender, "listen": draw(st.lists(st.text(min_size=1, max_size=30), max_size=4))}


def _enc(env, body, **kw):
    return encode(env["type"], body, **{k: v for k, v in env.items() if k != "type"}, **kw)


@st.composite
def messages_(draw, signed=None):
    type_ = draw(st.sampled_from(TYPES))
    sender = draw(st.integers(-1 if type_ in spec.RUNNER_TYPES else 0, N - 1))
    if type_ == "hello":
        sender = max(sender, 0)
    t = draw(st.integers(0, T_MAX))
    env = dict(type=type_, mission=MISSION, sender=sender, inc=draw(st.integers(0, 2**63 - 1)),
               ctr=draw(st.integers(0, 2**63 - 1)), t=t)
    body = draw(bodies(type_, t, sender))
    sign = draw(st.booleans()) if signed is None else signed
    kx = keys.key(MISSION, type_, sender)
    raw = _enc(env, body, key=KEY if sign else None, key_expr=kx if sign else None)
    return env, body, raw, kx, sign


@given(messages_())
@FAST
def test_valid_messages_round_trip(m):
    env, body, raw, kx, signed = m
    got = decode(raw, **CFG, key_expr=kx, key=KEY if signed else None)
    assert isinstance(got, Envelope), got
    assert (got.type, got.v, got.mission, got.sender, got.inc, got.ctr, got.t) == (
        env["type"], 1, MISSION, env["sender"], env["inc"], env["ctr"], env["t"])
    assert type(got.body) is BODIES[env["type"]] and got.body.as_dict() == body
    assert json.dumps(got.body.as_dict(), sort_keys=True) == json.dumps(body, sort_keys=True)
    assert got.raw == raw
    # the typed body encodes to the same bytes as its dict
    assert _enc(env, got.body, key=KEY if signed else None, key_expr=kx if signed else None) == raw
    # a signed message still decodes where no key is in force
    assert isinstance(decode(raw, **CFG), Envelope)


@needs_jsonschema
@given(messages_())
@FAST
def test_valid_messages_match_schemas(m):
    env, body, raw, kx, signed = m
    wire = json.loads(raw)
    VALIDATORS[env["type"]].validate(wire)
    BODY_VALIDATORS[env["type"]].validate(wire["body"])
    ENVELOPE_VALIDATOR.validate(wire)


def test_schemas_are_plain_json():
    for schema in list(SCHEMAS.values()) + [ENVELOPE_SCHEMA]:
        assert json.loads(json.dumps(schema)) == schema
        assert schema["$schema"].endswith("2020-12/schema")
    assert SCHEMAS["event"]["properties"]["sender"]["minimum"] == -1
    assert SCHEMAS["data"]["properties"]["sender"]["minimum"] == 0


def test_wire_is_compact_sorted_ascii():
    raw = encode("event", {"kind": "reject", "link": None, "epoch": None, "detail": {"why": "é"}},
                 mission=MISSION, sender=-1, inc=0, ctr=0, t=0)
    assert raw.isascii() and b" " not in raw
    obj = json.loads(raw)
    assert list(obj) == sorted(obj)


# --------------------------------------------------------------------------- hostile input

def _check_result(r):
    assert isinstance(r, (Envelope, Rejected))
    if isinstance(r, Rejected):
        assert r.reason in REASONS
        assert isinstance(r.detail, str) and "\n" not in r.detail
    return r


@given(st.binary(max_size=300))
@FAST
def test_decode_arbitrary_bytes(raw):
    r = _check_result(decode(raw, **CFG))
    assert isinstance(r, Rejected)


@given(json_value)
@FAST
def test_decode_arbitrary_json(v):
    _check_result(decode(json.dumps(v).encode(), **CFG))
    _check_result(decode(json.dumps(v).encode(), **CFG, key=KEY, key_expr=keys.key(MISSION, "data", 0)))


def _paths(x, prefix=()):
    yield prefix
    if isinstance(x, dict):
        for k, v in x.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(x, list):
        for i, v in enumerate(x):
            yield from _paths(v, prefix + (i,))


def _replace(x, path, new):
    if not path:
        return new
    y = dict(x) if isinstance(x, dict) else list(x)
    y[path[0]] = _replace(x[path[0]], path[1:], new)
    return y


@needs_jsonschema
@given(messages_(signed=False), st.data())
@FAST
def test_mutated_values_agree_with_schema(m, data):
    """Replace one value anywhere in a valid envelope: never raises, and decode's verdict on
    structure agrees with the JSON schema (accepted => schema-valid; schema-invalid => rejected)."""
    env, body, raw, kx, _ = m
    obj = json.loads(raw)
    path = data.draw(st.sampled_from(list(_paths(obj))))
    new = data.draw(json_value | st.sampled_from([float("nan"), float("inf"), -float("inf"), 1e308 * 10]))
    mutated = _replace(obj, path, new)
    wire = json.dumps(mutated, allow_nan=True).encode()
    r = _check_result(decode(wire, **CFG))
    schema_ok = isinstance(mutated, dict) and isinstance(mutated.get("type"), str) and \
        mutated["type"] in SCHEMAS and \
        VALIDATORS[mutated["type"]].is_valid(json.loads(wire, parse_constant=lambda s: None))
    if isinstance(r, Envelope):
        assert schema_ok
        assert all(not (type(v) is float and not math.isfinite(v)) for v in _leaves(mutated))
    elif not schema_ok:
        assert r.reason in ("not_object", "bad_envelope", "unknown_type", "bad_version", "wrong_mission",
                            "unknown_sender", "bad_body", "non_finite", "bad_time")


def _leaves(x):
    if isinstance(x, dict):
        for v in x.values():
            yield from _leaves(v)
    elif isinstance(x, list):
        for v in x:
            yield from _leaves(v)
    else:
        yield x


def mutate(raw: bytes, data) -> bytes:
    """raw with one byte flipped, a tail cut, a few bytes inserted or one deleted (drawn)."""
    op = data.draw(st.sampled_from(["flip", "truncate", "insert", "delete"]))
    i = data.draw(st.integers(0, len(raw) - 1))
    if op == "flip":
        return raw[:i] + bytes([raw[i] ^ data.draw(st.integers(1, 255))]) + raw[i + 1:]
    if op == "truncate":
        return raw[:i]
    if op == "insert":
        return raw[:i] + data.draw(st.binary(min_size=1, max_size=4)) + raw[i:]
    return raw[:i] + raw[i + 1:]


@given(messages_(), st.data())
@FAST
def test_mutated_bytes_never_raise(m, data):
    env, body, raw, kx, signed = m
    mutated = mutate(raw, data)
    r = _check_result(decode(mutated, **CFG, key=KEY if signed else None, key_expr=kx if signed else None))
    if signed:
        assert isinstance(r, Rejected)


@given(messages_(signed=True), st.data())
@FAST
def test_signature_covers_every_byte_key_and_key_expr(m, data):
    assert_signature_covers(m, data)


def assert_signature_covers(m, data, **wire) -> None:
    """A signed message (in the format `wire` names, JSON by default): any byte changed, another
    key, another key expression or the same body unsigned is rejected, the reason named."""
    env, body, raw, kx, _ = m
    assert isinstance(decode(raw, **CFG, key=KEY, key_expr=kx), Envelope)
    i = data.draw(st.integers(0, len(raw) - 1))
    b = data.draw(st.integers(0, 255).filter(lambda b: b != raw[i]))
    assert isinstance(decode(raw[:i] + bytes([b]) + raw[i + 1:], **CFG, key=KEY, key_expr=kx), Rejected)
    r = decode(raw, **CFG, key=KEY + b"x", key_expr=kx)
    assert isinstance(r, Rejected) and r.reason == "bad_signature"
    other = keys.key(MISSION, "report" if env["type"] != "report" else "data", max(env["sender"], 0))
    r = decode(raw, **CFG, key=KEY, key_expr=other)
    assert isinstance(r, Rejected) and r.reason == "bad_signature"
    unsigned = _enc(env, body, **wire)
    r = decode(unsigned, **CFG, key=KEY, key_expr=kx)
    assert isinstance(r, Rejected) and r.reason == "unsigned"


# --------------------------------------------------------------------------- each reason

def _env(**over):
    e = {"type": "data", "v": 1, "mission": MISSION, "sender": 1, "inc": 0, "ctr": 3, "t": 20,
         "body": {"epoch": 2, "final": False, "pos": [-140.0, 20.0], "heading": 0.0,
                  "samples": [[1, 0, 1, -140.0, 20.0, 0.5], [1, 1, 2, -140.5, 20.0, 0.25]]}}
    e.update(over)
    return e


def _body(**over):
    b = dict(_env()["body"])
    b.update(over)
    return b


def _raw(obj):
    return json.dumps(obj, allow_nan=True).encode() if not isinstance(obj, bytes) else obj


def _without(d, k):
    d = dict(d)
    del d[k]
    return d


CASES = [
    ("oversized", b"{" + b" " * (spec.MAX_BYTES) + b"}", {}),
    ("not_json", b"\xff\xfe{}", {}),
    ("not_json", b'{"a": 1', {}),
    ("not_json", _raw(_env())[:-1] + b',"t":20}', {}),  # duplicate key
    ("not_json", b"\xef\xbb\xbf" + _raw(_env()), {}),  # BOM
    ("not_object", b"[1, 2]", {}),
    ("not_object", b'"data"', {}),
    ("bad_envelope", _without(_env(), "ctr"), {}),
    ("bad_envelope", _env(extra=1), {}),
    ("bad_envelope", _env(inc="1"), {}),
    ("bad_envelope", _env(sender=True), {}),
    ("bad_envelope", _env(ctr=-1), {}),
    ("bad_envelope", _env(t=2**64), {}),
    ("bad_envelope", _env(body=[]), {}),
    ("bad_envelope", _env(sig="XYZ"), {}),
    ("unknown_type", _env(type="steer"), {}),
    ("bad_version", _env(v=2), {}),
    ("wrong_mission", _env(mission="other"), {}),
    ("unknown_sender", _env(sender=N), {}),
    ("unknown_sender", _env(sender=-1), {}),
    ("bad_body", _env(body=_without(_body(), "heading")), {}),
    ("bad_body", _env(body=_body(extra=0)), {}),
    ("bad_body", _env(body=_body(final=1)), {}),
    ("bad_body", _env(body=_body(epoch=1.0)), {}),
    ("bad_body", _env(body=_body(samples=[[1, 0.0, 1, -140.0, 20.0, 0.5]])), {}),
    ("bad_body", _env(body=_body(samples=[[1, 0, 1, -140.0, 20.0]])), {}),
    ("bad_body", _env(body=_body(samples=[[1, -1, 1, -140.0, 20.0, 0.5]])), {}),
    ("bad_body", _env(body=_body(pos=[-140.0, "20"])), {}),
    ("bad_body", _env(type="ack", body={"epoch": 0, "pos": [-140.0, 20.0], "have": [[0, 1], [0, 2]]}), {}),
    # runs held above the prefix: in pairs, ascending, a gap of one seq at least before each
    ("bad_body", _env(type="ack", body={"epoch": 0, "pos": [-140.0, 20.0], "have": [[0, 1, 4]]}), {}),
    ("bad_body", _env(type="ack", body={"epoch": 0, "pos": [-140.0, 20.0], "have": [[0, 1, 2, 5]]}), {}),
    ("bad_body", _env(type="ack", body={"epoch": 0, "pos": [-140.0, 20.0], "have": [[0, 1, 5, 4]]}), {}),
    ("bad_body", _env(type="ack", body={"epoch": 0, "pos": [-140.0, 20.0], "have": [[0, 1, 3, 5, 6, 8]]}), {}),
    ("bad_body", _env(type="ack", body={"epoch": 0, "pos": [-140.0, 20.0], "have": [[0, 1, 3.0, 5]]}), {}),
    ("bad_body", _env(type="hello", body={"robot": 2, "listen": []}), {}),
    ("bad_body", _env(type="event", body={"kind": "steer", "link": None, "epoch": None, "detail": {}}), {}),
    ("non_finite", _raw(_env()).replace(b"0.25", b"NaN"), {}),
    ("non_finite", _raw(_env()).replace(b"0.25", b"-Infinity"), {}),
    ("non_finite", _raw(_env()).replace(b"0.25", b"1e999"), {}),
    ("non_finite", _env(type="event", body={"kind": "drop", "link": None, "epoch": None,
                                            "detail": {"x": [1, {"y": float("inf")}]}}), {}),
    ("out_of_bounds", _env(body=_body(pos=[-100.0, 20.0])), {}),
    ("out_of_bounds", _env(body=_body(samples=[[1, 0, 1, -140.0, 40.0, 0.5]])), {}),
    ("out_of_bounds", _env(body=_body(samples=[[N, 0, 1, -140.0, 20.0, 0.5]])), {}),
    ("out_of_bounds", _env(type="repair", body={"epoch": 1, "samples": [], "to": [0, 9]}), {}),
    ("out_of_bounds", _env(type="event", body={"kind": "drop", "link": [0, 9], "epoch": 1, "detail": {}}), {}),
    ("bad_time", _env(t=T_MAX + 1), {}),
    ("bad_time", _env(t=-1), {}),
    ("bad_time", _env(body=_body(samples=[[1, 0, 21, -140.0, 20.0, 0.5]])), {}),
    ("bad_time", _env(body=_body(epoch=T_MAX + 2)), {}),
    ("bad_time", _env(type="report", body={"samples_taken": 1, "dataset_size": 1, "dataset_digest": "ab",
                                           "hotspot": [-140.0, 20.0], "final_t": 21, "alive": True,
                                           "samples": [], "pid": 1, "inc": 0, "comms": {}, "timing": {},
                                           "fits_not_converged": 0, "cells": {"generators": None, "ids": []},
                                           "hyper": {"signal_std": 0.2, "lengthscales": [5.0, 5.0],
                                                     "noise_std": 0.01}}), {}),
    ("unsigned", _env(), {"key": KEY, "key_expr": keys.key(MISSION, "data", 1)}),
    ("bad_signature", _env(sig="0" * 64), {"key": KEY, "key_expr": keys.key(MISSION, "data", 1)}),
    ("key_mismatch", _env(), {"key_expr": keys.key(MISSION, "data", 2)}),
    ("key_mismatch", _env(), {"key_expr": keys.key(MISSION, "ack", 1)}),
    ("key_mismatch", _env(), {"key_expr": keys.key("other", "data", 1)}),
    ("key_mismatch", _env(), {"key_expr": "somewhere/else"}),
]


@pytest.mark.parametrize("reason,obj,kw", CASES, ids=[f"{c[0]}-{i}" for i, c in enumerate(CASES)])
def test_each_rejection_reason(reason, obj, kw):
    r = decode(_raw(obj), **CFG, **kw)
    assert isinstance(r, Rejected) and r.reason == reason, r


def test_a_validator_bug_is_a_counted_rejection_in_a_robot_and_an_error_when_strict(monkeypatch):
    from comms import codec

    def broken(kind, x, where, ctx):
        raise KeyError("a bug")
    monkeypatch.setitem(validation.PLANS, "data", (("epoch", broken, None),))
    with pytest.raises(KeyError):  # strict: the decoder's tests
        decode(_raw(_env()), **CFG)
    r = codec.decode(_raw(_env()), **CFG)  # a robot's decoder
    assert isinstance(r, Rejected) and r.reason == "validator_error" and "KeyError" in r.detail


def test_every_reason_is_exercised_and_baseline_is_valid():
    assert {c[0] for c in CASES} | {"validator_error"} == set(REASONS)
    assert isinstance(decode(_raw(_env()), **CFG), Envelope)
    runner_event = _env(type="event", sender=-1, body={"kind": "crash", "link": None, "epoch": 3, "detail": {}})
    assert isinstance(decode(_raw(runner_event), **CFG, key_expr=keys.key(MISSION, "event", -1)), Envelope)


def test_bounds_tolerance_and_box_like():
    class Box:
        lon_min, lon_max, lat_min, lat_max = BOX
    edge = _env(body=_body(pos=[BOX[1] + 1e-9, BOX[2] - 1e-9]))
    assert isinstance(decode(_raw(edge), **{**CFG, "bounds": Box()}), Envelope)
    beyond = _env(body=_body(pos=[BOX[1] + 1e-3, 20.0]))
    assert decode(_raw(beyond), **CFG).reason == "out_of_bounds"


def test_decode_argument_errors_raise():
    raw = _raw(_env())
    with pytest.raises(ValueError):
        decode(raw, **{**CFG, "robots": 0})
    with pytest.raises(ValueError):
        decode(raw, **CFG, key=KEY)  # a key without the key expression it binds
    with pytest.raises(ValueError):
        decode(raw, **{**CFG, "bounds": (1, 0, 0, 1)})


def test_encode_refuses_bad_messages():
    ok = _body()
    common = dict(mission=MISSION, sender=0, inc=0, ctr=0, t=20)
    with pytest.raises(ValueError):
        encode("data", _body(heading=float("nan")), **common)
    with pytest.raises(ValueError):
        encode("data", _without(ok, "heading"), **common)
    with pytest.raises(ValueError):
        encode("data", _body(samples=[[0, 0, 21, -140.0, 20.0, 0.1]]), **common)  # sample after t
    with pytest.raises(ValueError):
        encode("steer", ok, **common)
    with pytest.raises(ValueError):
        encode("data", ok, **{**common, "sender": -1})
    with pytest.raises(ValueError):
        encode("data", ok, **{**common, "mission": "a/b"})
    with pytest.raises(ValueError):
        encode("data", ok, **common, key=KEY)


def test_encode_accepts_numpy_values():
    s = [[np.int64(0), np.int64(3), np.int64(5), np.float64(-140.0), np.float64(20.0), np.float64(0.1)],
         [1, 4, 6, -141.0, 21.0, 0.2]]
    b = {"epoch": np.int64(1), "final": False, "pos": np.array([-140.0, 20.0]),
         "heading": np.float64(0.5), "samples": s}
    r = decode(encode("data", b, mission=MISSION, sender=np.int64(0), inc=0, ctr=0, t=6), **CFG)
    assert isinstance(r, Envelope)
    assert r.body.samples == [[0, 3, 5, -140.0, 20.0, 0.1], [1, 4, 6, -141.0, 21.0, 0.2]]


# --------------------------------------------------------------------------- replay guard

def _e(sender, inc, ctr):
    return Envelope("data", 1, MISSION, sender, inc, ctr, 0, {}, b"")


def test_replay_guard_basics():
    g = ReplayGuard(window=0)
    assert g.check(_e(0, 0, 5)) is None
    assert g.check(_e(0, 0, 5)) == "replayed"
    assert g.check(_e(0, 0, 4)) == "replayed"
    assert g.check(_e(1, 0, 0)) is None  # senders are independent
    assert g.check(_e(0, 1, 0)) is None  # a new incarnation resets the counter
    assert g.incarnation(0) == 1
    assert g.check(_e(0, 0, 99)) == "stale_incarnation"
    assert g.check(_e(0, 1, 0)) == "replayed"


def test_replay_guard_window_accepts_reordering_once():
    g = ReplayGuard(window=8)
    assert g.check(_e(0, 0, 10)) is None
    assert g.check(_e(0, 0, 7)) is None      # late but never seen: accepted
    assert g.check(_e(0, 0, 7)) == "replayed"
    assert g.check(_e(0, 0, 2)) is None      # exactly window below the top
    assert g.check(_e(0, 0, 1)) == "replayed"  # older than the window
    assert g.check(_e(0, 0, 30)) is None
    assert g.check(_e(0, 0, 10)) == "replayed"


@given(st.lists(st.tuples(st.integers(0, 2), st.integers(0, 3), st.integers(0, 40)), max_size=60),
       st.integers(0, 10))
@settings(max_examples=200, deadline=None)
def test_replay_guard_properties(seq, window):
    g = ReplayGuard(window=window)
    accepted, newest = set(), {}
    for s, inc, ctr in seq:
        r = g.check(_e(s, inc, ctr))
        assert r in (None, "replayed", "stale_incarnation")
        if r is None:
            assert (s, inc, ctr) not in accepted  # nothing is accepted twice
            assert inc >= newest.get(s, inc)       # nor from an incarnation older than one seen
            accepted.add((s, inc, ctr))
            newest[s] = max(newest.get(s, inc), inc)
        elif r == "stale_incarnation":
            assert inc < newest[s]
        if window == 0 and r is None:
            top = max((c for (s2, i2, c) in accepted if s2 == s and i2 == inc), default=-1)
            assert ctr == top  # strictly increasing


# --------------------------------------------------------------------------- the one spec

_S = [[0, 0, 1, -140.25, 20.5, 0.125], [0, 1, 2, -140.5, 20.75, -0.0], [1, 7, 2, -141.0, 21.0, 1e-300]]
GOLDEN_BODIES = {
    "data": {"epoch": 2, "final": False, "pos": [-140.123456789, 20.987654321], "heading": 0.785398, "samples": _S},
    "ack": {"epoch": 2, "pos": [-140.1, 20.2], "have": [[0, 1], [1, -1, 3, 5, 9, 9]]},
    "repair": {"epoch": 3, "to": [1, 0], "samples": _S[:2]},
    "sync": {"epoch": 5, "have": [[0, 4]], "synced": [1], "to": [], "samples": _S[2:]},
    "report": {"samples_taken": 3, "dataset_size": 5, "dataset_digest": "ab12", "hotspot": [-140.0, 20.0],
               "final_t": 4, "alive": True, "samples": _S, "pid": 123, "inc": 1, "fits_not_converged": 0,
               "cells": {"generators": [[-140.0, 20.0], [-141.0, 21.0]], "ids": [0, 1]},
               "hyper": {"signal_std": 0.2, "lengthscales": [5.0, 4.5], "noise_std": 0.01, "kernel": "matern52"},
               "comms": {"messages_sent": 3, "links": {"0->1": {"sent": 1}}}, "timing": {"plan_s": 0.5}},
    "event": {"kind": "drop", "link": [0, 1], "epoch": 2, "detail": {"reason": "dropout", "x": [1.5, None]}},
    "hello": {"robot": 1, "listen": ["tcp/127.0.0.1:7447"]},
}
#: SHA-256 of the bytes of GOLDEN_BODIES, every type in both formats, unsigned and signed, as the
#: wire has been written since the binary envelope's version 2: the format is fixed, and signatures,
#: recordings and fingerprints depend on it
GOLDEN_SHA256 = "18b3437d5b837c7a626a2d803080dc931008c0b14d2b3d6f70a1eea234f0b24b"


def _golden(typed: bool) -> str:
    import hashlib

    h = hashlib.sha256()
    for t, b in GOLDEN_BODIES.items():
        body = BODIES[t](**b) if typed else b
        for wire in ("json", "binary"):
            for key in (None, b"k" * 16):
                h.update(encode(t, body, mission="m-golden", sender=1, inc=2, ctr=17, t=5, wire=wire, key=key,
                                key_expr=keys.key("m-golden", t, 1) if key else None))
    return h.hexdigest()


def test_the_wire_bytes_are_the_fixed_format_from_dicts_and_typed_bodies():
    assert _golden(typed=False) == GOLDEN_SHA256
    assert _golden(typed=True) == GOLDEN_SHA256


def test_decoded_bodies_are_frozen_dataclasses_of_their_type():
    import dataclasses

    for t, b in GOLDEN_BODIES.items():
        sender = 1
        for wire in ("json", "binary"):
            raw = encode(t, b, mission=MISSION, sender=sender, inc=0, ctr=0, t=5, wire=wire)
            got = decode(raw, **CFG)
            assert isinstance(got, Envelope) and type(got.body) is BODIES[t] and got.body.type == t
            assert got.body.as_dict() == b
            with pytest.raises(dataclasses.FrozenInstanceError):
                setattr(got.body, spec.NAMES[t][0], None)
    assert not hasattr(BODIES["data"](**GOLDEN_BODIES["data"]), "__dict__")  # slots: a body is small
    with pytest.raises(ValueError):  # a body of another type
        encode("ack", BODIES["data"](**GOLDEN_BODIES["data"]), mission=MISSION, sender=0, inc=0, ctr=0, t=5)


def test_the_spec_is_the_one_statement_of_the_fields():
    for t in TYPES:
        names = spec.NAMES[t]
        assert tuple(BODY_SCHEMAS[t]["properties"]) == names  # the schemas are generated from it
        assert SCHEMAS[t]["properties"]["body"] == BODY_SCHEMAS[t]
        assert tuple(f for f, _, _ in validation.PLANS[t]) == names  # so are the checks
        if t in wire_binary.CODES:
            assert wire_binary.FIELDS[t] == frozenset(names)  # and the binary format's fields
    assert set(validation.CHECKERS) == {type(k) for fs in spec.FIELDS.values() for _, k in fs}


@needs_jsonschema
def test_the_envelope_schema_holds_each_body_to_its_type():
    v = ENVELOPE_VALIDATOR
    data = json.loads(encode("data", GOLDEN_BODIES["data"], mission=MISSION, sender=1, inc=0, ctr=0, t=5))
    assert v.is_valid(data)
    assert not v.is_valid(dict(data, body=GOLDEN_BODIES["ack"]))  # another type's body
    assert not v.is_valid(dict(data, sender=-1))  # only the runner's events come from -1
    ev = json.loads(encode("event", GOLDEN_BODIES["event"], mission=MISSION, sender=-1, inc=0, ctr=0, t=5))
    assert v.is_valid(ev) and not v.is_valid(dict(ev, body=dict(ev["body"], kind="steer")))
    # the kernel a report may name is in its schema, as in its checks
    rep = json.loads(encode("report", GOLDEN_BODIES["report"], mission=MISSION, sender=1, inc=0, ctr=0, t=5))
    assert v.is_valid(rep) and VALIDATORS["report"].is_valid(rep)
    bad = dict(rep, body=dict(rep["body"], hyper=dict(rep["body"]["hyper"], kernel="rbf")))
    assert not v.is_valid(bad) and decode(json.dumps(bad).encode(), **CFG).reason == "bad_body"
