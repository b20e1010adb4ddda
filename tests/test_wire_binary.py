"""The binary envelope (comms/wire_binary.py): lossless, as strict as JSON, signed, compact; and
the send orders (comms/send_order.py) and the byte budget's admission rule (comms/protocol.py)."""

import math
import struct
from functools import partial

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from comms import codec, keys, send_order, spec, wire_binary
from comms.faults import FaultConfigError, FaultModel, faults_from_dict
from comms.codec import Envelope, Rejected, encode
from comms.sizes import ack_bound, sample_costs
from comms.protocol import admit
from test_messages import (BOX, CFG, FAST, KEY, MISSION, N, T_MAX, _check_result, _paths, _replace,
                           assert_signature_covers, bodies, json_value, messages_, mutate)

# a bug in the decoder fails the test that finds it, not hides as a counted rejection
decode = partial(codec.decode, strict=True)

BINARY_TYPES = tuple(wire_binary.CODES)


def _binary(m):
    """A valid message of a type the binary format speaks, re-encoded in it."""
    env, body, raw, kx, signed = m
    e = {k: v for k, v in env.items() if k != "type"}
    return env, body, encode(env["type"], body, **e, key=KEY if signed else None,
                             key_expr=kx if signed else None, wire="binary"), kx, signed


binary_messages = messages_().filter(lambda m: m[0]["type"] in BINARY_TYPES).map(_binary)


def _bits(x):
    return struct.pack("<d", float(x)) if isinstance(x, float) else x


@given(binary_messages)
@FAST
def test_binary_round_trip_is_bit_exact_and_agrees_with_json(m):
    env, body, raw, kx, signed = m
    assert wire_binary.is_binary(raw) and codec.wire_format(raw) == "binary"
    got = decode(raw, **CFG, key_expr=kx, key=KEY if signed else None)
    assert isinstance(got, Envelope), got
    assert (got.type, got.v, got.sender, got.inc, got.ctr, got.t) == (
        env["type"], wire_binary.VERSION, env["sender"], env["inc"], env["ctr"], env["t"])
    assert got.body.as_dict() == body and got.raw == raw
    for a, b in zip(getattr(got.body, "samples", []), body.get("samples", [])):
        assert [_bits(x) for x in a] == [_bits(x) for x in b]  # -0.0 and every last bit kept
    as_json = decode(encode(env["type"], body, **{k: v for k, v in env.items() if k != "type"}), **CFG)
    assert isinstance(as_json, Envelope) and as_json.body == got.body
    assert isinstance(decode(raw, **CFG), Envelope)  # a signed message decodes where no key is in force


@given(st.binary(max_size=300))
@FAST
def test_arbitrary_bytes_after_the_magic_never_raise(tail):
    for head in (bytes([wire_binary.MAGIC]), bytes([wire_binary.MAGIC, 2, 0]), bytes([wire_binary.MAGIC, 2, 0, 1])):
        r = _check_result(decode(head + tail, **CFG))
        _check_result(decode(head + tail, **CFG, key=KEY, key_expr=keys.key(MISSION, "data", 0)))
        assert isinstance(r, (Envelope, Rejected))


@given(binary_messages, st.data())
@FAST
def test_mutated_binary_bytes_never_raise_and_signed_ones_are_rejected(m, data):
    env, body, raw, kx, signed = m
    mutated = mutate(raw, data)
    r = _check_result(decode(mutated, **CFG, key=KEY if signed else None, key_expr=kx if signed else None))
    if signed:
        assert isinstance(r, Rejected)


@given(messages_(signed=True).filter(lambda m: m[0]["type"] in BINARY_TYPES).map(_binary), st.data())
@FAST
def test_binary_signature_covers_every_byte_key_and_key_expr(m, data):
    assert_signature_covers(m, data, wire="binary")
    raw, kx = m[2], m[3]
    # clearing the signed flag (and dropping the MAC) is caught, not taken for an unsigned message
    stripped = raw[:2] + bytes([raw[2] & ~1]) + raw[3:-wire_binary.SIG_LEN]
    r = decode(stripped, **CFG, key=KEY, key_expr=kx)
    assert isinstance(r, Rejected) and r.reason == "unsigned"


@given(messages_(signed=False).filter(lambda m: m[0]["type"] in BINARY_TYPES), st.data())
@FAST
def test_a_mutated_body_gets_the_same_verdict_in_both_formats(m, data):
    """Replace one value of a valid body; where the binary format can carry the result at all,
    both decoders accept it or reject it for the same reason."""
    env, body, raw, kx, _ = m
    path = data.draw(st.sampled_from([p for p in _paths(body) if p]))
    new = data.draw(json_value | st.sampled_from([float("nan"), float("inf"), -1, 2**63, N, T_MAX + 5]))
    mutated = _replace(body, path, new)
    e = {k: v for k, v in env.items() if k != "type"}
    try:
        rb = decode(encode(env["type"], mutated, **e, check=False, wire="binary"), **CFG)
    except ValueError:
        return  # not representable in binary (a string for a number, a float for an integer, ...)
    try:
        rj = decode(encode(env["type"], mutated, **e, check=False), **CFG)
    except ValueError:  # JSON cannot write NaN: decode its text instead
        rj = None
    _check_result(rb)
    if rj is not None:
        assert type(rb) is type(rj), (rb, rj)
        if isinstance(rb, Rejected):
            assert rb.reason == rj.reason, (rb, rj)


def _one(type_="data", **over):
    env = dict(mission=MISSION, sender=1, inc=0, ctr=3, t=20)
    env.update(over.pop("env", {}))
    body = {"data": {"epoch": 2, "final": False, "pos": [-140.0, 20.0], "heading": 0.0,
                     "samples": [[1, 0, 1, -140.0, 20.0, 0.5], [1, 1, 2, -140.5, 20.0, 0.25]]},
            "ack": {"epoch": 2, "pos": [-140.0, 20.0], "have": [[0, 3], [1, -1]]},
            "repair": {"epoch": 2, "samples": [], "to": [0]}}[type_]
    body.update(over)
    return encode(type_, body, **env, check=False, wire="binary")


def _at(raw, i, b):
    return raw[:i] + bytes([b]) + raw[i + 1:]


BINARY_CASES = [
    ("oversized", _one() + b"\0" * spec.MAX_BYTES, {}),
    ("bad_envelope", _one()[:3], {}),
    ("bad_envelope", _one()[:8], {}),  # cut inside the mission name
    ("bad_envelope", _at(_one(), 2, 0x80), {}),  # unknown flag
    ("bad_envelope", _one()[:4] + b"\x02\xff\xfe" + _one()[7:], {}),  # mission not ASCII
    ("bad_envelope", bytes([wire_binary.MAGIC, 2, 0, 1, 8]) + b"m-test_1\x01\x00" + b"\xff" * 9 + b"\x01\x14", {}),
    ("bad_envelope", bytes([wire_binary.MAGIC, 2, 0, 1, 8]) + b"m-test_1\x01\x00" + b"\xff" * 11, {}),
    ("unknown_type", _at(_one(), 3, 9), {}),
    ("bad_version", _at(_one(), 1, 3), {}),
    ("wrong_mission", _one(env={"mission": "other"}), {}),
    ("unknown_sender", _one(env={"sender": N}), {}),
    ("bad_time", _one(env={"t": T_MAX + 1}), {}),
    ("bad_time", _one(samples=[[1, 0, 21, -140.0, 20.0, 0.5]]), {}),
    ("bad_time", _one(epoch=T_MAX + 2), {}),
    ("bad_body", _one() + b"\0", {}),  # trailing bytes
    ("bad_body", _one()[:-1], {}),  # cut inside the floats
    ("bad_body", _at(_one(), wire_binary.parse(_one()).body_at + 1, 2), {}),  # final = 2
    ("bad_body", _one(samples=[[1, -1, 1, -140.0, 20.0, 0.5]]), {}),
    ("bad_body", _one("ack", have=[[0, 1], [0, 2]]), {}),
    ("non_finite", _one(samples=[[1, 0, 1, -140.0, 20.0, 0.5]])[:-8] + struct.pack("<d", math.nan), {}),
    ("non_finite", _one(heading=0.0).replace(struct.pack("<d", 0.0), struct.pack("<d", math.inf), 1), {}),
    ("out_of_bounds", _one(pos=[-100.0, 20.0]), {}),
    ("out_of_bounds", _one(samples=[[N, 0, 1, -140.0, 20.0, 0.5]]), {}),
    ("out_of_bounds", _one("repair", to=[0, 9]), {}),
    ("unsigned", _one(), {"key": KEY, "key_expr": keys.key(MISSION, "data", 1)}),
    ("bad_signature", _at(_one(), 2, 1) + b"\0" * 32, {"key": KEY, "key_expr": keys.key(MISSION, "data", 1)}),
    ("key_mismatch", _one(), {"key_expr": keys.key(MISSION, "data", 2)}),
    ("key_mismatch", _one(), {"key_expr": keys.key(MISSION, "ack", 1)}),
    ("key_mismatch", _one(), {"key_expr": "somewhere/else"}),
]


@pytest.mark.parametrize("reason,raw,kw", BINARY_CASES, ids=[f"{c[0]}-{i}" for i, c in enumerate(BINARY_CASES)])
def test_each_rejection_reason_in_binary(reason, raw, kw):
    r = decode(raw, **CFG, **kw)
    assert isinstance(r, Rejected) and r.reason == reason, r


def test_a_report_keeps_its_json_fields_strict_and_its_samples_binary():
    body = {"samples_taken": 1, "dataset_size": 1, "dataset_digest": "ab", "hotspot": [-140.0, 20.0],
            "final_t": 20, "alive": True, "samples": [[1, 0, 1, -140.0, 20.0, 0.5]], "pid": 1, "inc": 0,
            "comms": {"links": {"0->1": {"sent": 1}}}, "timing": {"plan_s": 0.5}, "fits_not_converged": 0,
            "cells": {"generators": None, "ids": [0, 1]},
            "hyper": {"signal_std": 0.2, "lengthscales": [5.0, 5.0], "noise_std": 0.01}}
    raw = encode("report", body, mission=MISSION, sender=1, inc=0, ctr=9, t=20, wire="binary")
    got = decode(raw, **CFG)
    assert isinstance(got, Envelope) and got.body.as_dict() == body
    h = wire_binary.parse(raw)
    j0 = raw.index(b"{")
    dup = raw[:j0] + raw[j0:].replace(b'"alive":true', b'"alive":true,"alive":true', 1)
    dup = dup[:h.body_at] + bytes([dup[h.body_at] + 13]) + dup[h.body_at + 1:]  # the JSON part's length
    r = decode(dup, **CFG)
    assert isinstance(r, Rejected) and r.reason == "not_json", r


def test_event_and_hello_stay_json_and_encode_refuses_bad_binary_bodies():
    ev = encode("event", {"kind": "drop", "link": None, "epoch": None, "detail": {}}, mission=MISSION,
                sender=-1, inc=0, ctr=1, t=0, wire="binary")
    assert ev[:1] == b"{"
    with pytest.raises(ValueError):
        encode("data", {"epoch": 1}, mission=MISSION, sender=0, inc=0, ctr=1, t=0, wire="binary")
    with pytest.raises(ValueError):
        encode("data", {"epoch": 1, "final": False, "pos": [0.0, 0.0], "heading": 0.0,
                        "samples": [[0, 0, 5, 0.0, 0.0, 0.0]]}, mission=MISSION, sender=0, inc=0, ctr=1, t=0,
               wire="binary")  # a sample later than the message
    with pytest.raises(ValueError):
        encode("data", {}, mission=MISSION, sender=0, inc=0, ctr=1, t=0, wire="yaml")


# --------------------------------------------------------------------------- sizes

def _sizes(wire, signed, n=100):
    rows = [[2, i, i + 1, -150.0 + i * 0.1234567891, 20.0 + i * 1e-3 / 7, math.sin(i) / 3] for i in range(n)]
    kx = keys.key("m-1a2b3c4d", "data", 2)
    kw = dict(mission="m-1a2b3c4d", sender=2, inc=0, ctr=1234, t=130, wire=wire,
              key=KEY if signed else None, key_expr=kx if signed else None)
    body = {"epoch": 13, "final": False, "pos": [-140.123456789, 20.987654321], "heading": 0.785398}
    full = encode("data", dict(body, samples=rows), **kw)
    empty = encode("data", dict(body, samples=[]), **kw)
    return len(empty), (len(full) - len(empty)) / n


@pytest.mark.parametrize("signed", [False, True])
def test_binary_costs_at_most_32_bytes_a_sample_and_less_than_half_of_json(signed):
    fixed_b, per_b = _sizes("binary", signed)
    fixed_j, per_j = _sizes("json", signed)
    assert per_b <= 32 and per_b < 0.5 * per_j
    assert fixed_b < fixed_j


@given(binary_messages)
@FAST
def test_sample_costs_add_up_to_the_message(m):
    _, body, raw, kx, signed = m
    env = decode(raw, **CFG, key=KEY if signed else None, key_expr=kx if signed else None)
    fixed, costs = sample_costs(env)
    assert fixed + sum(costs) == len(raw) and len(costs) == len(getattr(env.body, "samples", []))
    assert all(c >= 27 for c in costs)  # three varints and three float64s


# --------------------------------------------------------------------------- send orders

def test_send_orders_are_permutations_with_their_rules():
    seq = [5, 3, 4, 6]
    xy = np.array([[0.0, 0.0], [10.0, 0.0], [1.0, 0.0], [5.0, 0.0]])
    assert [seq[i] for i in send_order.order("oldest", seq)] == [3, 4, 5, 6]
    assert [seq[i] for i in send_order.order("newest", seq)] == [6, 5, 4, 3]
    # farthest point from the oldest (seq 3 at x=10): x=0 (seq 5), then x=5 (seq 6), then x=1 (seq 4)
    assert [seq[i] for i in send_order.order("spread", seq, xy=xy)] == [3, 5, 6, 4]
    # seeded by what the peers hold (x=10): the farthest of the rest first
    assert [seq[i] for i in send_order.order("spread", seq, xy=xy, known_xy=[[10.0, 0.0]])][0] == 5
    assert [seq[i] for i in send_order.order("ucb", seq, score=[0.1, 0.9, 0.9, 0.5])] == [3, 4, 6, 5]
    with pytest.raises(ValueError):
        send_order.order("random", seq)
    with pytest.raises(ValueError):
        send_order.order("ucb", seq, score=[1.0])


@given(st.lists(st.tuples(st.floats(-10, 10), st.floats(-10, 10)), min_size=0, max_size=30), st.data())
@FAST
def test_every_order_is_a_deterministic_permutation(pts, data):
    k = len(pts)
    seq = data.draw(st.lists(st.integers(0, 10**6), min_size=k, max_size=k, unique=True))
    score = data.draw(st.lists(st.floats(-5, 5), min_size=k, max_size=k))
    for rule in send_order.ORDERS:
        p = send_order.order(rule, seq, xy=np.array(pts).reshape(-1, 2), score=score)
        assert sorted(p.tolist()) == list(range(k))
        assert (p == send_order.order(rule, seq, xy=np.array(pts).reshape(-1, 2), score=score)).all()


def test_spread_covers_a_path_evenly():
    """On a straight path of 64 samples, the first 4 of the spread order lie one per quarter."""
    xy = np.stack([np.linspace(0, 63, 64), np.zeros(64)], axis=1)
    first = send_order.order("spread", list(range(64)), xy=xy)[:4]
    assert sorted(int(x) // 16 for x in xy[first, 0]) == [0, 1, 2, 3]


# --------------------------------------------------------------------------- the budget

def test_admit_keeps_the_longest_prefix_that_fits():
    assert admit(None, 0, 50, [27] * 4) == (4, 158)
    assert admit(100, 0, 50, [27] * 4) == (1, 77)
    assert admit(104, 0, 50, [27, 27]) == (2, 104)
    assert admit(104, 30, 50, [27, 27]) == (0, 50)
    assert admit(100, 0, 50, [27, 27], reserve=60) == (-1, 0)  # not even the envelope: held back whole
    assert admit(100, 0, 10, []) == (0, 10)


def test_bandwidth_presets_links_and_after():
    fm = FaultModel(faults_from_dict({"bandwidth": {"preset": "iridium-sbd", "links": {"0->1": 1024}}}), 0, 3)
    assert fm.budget(1, 0) == 270 and fm.budget(0, 1) == 1024
    assert fm.budget(1, 0, after=True) is None  # after the mission the robots are recovered: unbudgeted
    fm = FaultModel(faults_from_dict({"bandwidth": {"bytes": 340, "after": True}}), 0, 3)
    assert fm.budget(2, 1, after=True) == 340
    assert faults_from_dict({"bandwidth": {"preset": "radio", "bytes": 500}}).bandwidth.bytes == 500
    with pytest.raises(FaultConfigError, match="bandwidth.links"):
        FaultModel(faults_from_dict({"bandwidth": {"bytes": 9, "links": {"0->7": 10}}}), 0, 3)
    for bad in ({"bytes": 0}, {"preset": "carrier-pigeon"}, {}, {"after": "yes"}, {"bytes": 3.5}, {"rate": 1}):
        with pytest.raises(FaultConfigError, match="bandwidth"):
            faults_from_dict({"bandwidth": bad})


def test_ack_bound_is_at_least_any_ack_that_follows():
    for wire in ("binary", "json"):
        for key in (None, KEY):
            kx = keys.key(MISSION, "data", 1)
            kw = dict(mission=MISSION, sender=1, inc=0, t=T_MAX, wire=wire, key=key, key_expr=kx if key else None)
            data = decode(encode("data", {"epoch": 3, "final": False, "pos": [-140.0, 20.0], "heading": 0.0,
                                          "samples": []}, ctr=10, **kw), **CFG, key=key, key_expr=kx if key else None)
            ack = encode("ack", {"epoch": 3, "pos": [-140.00000000000003, 20.000000000000004],
                                 "have": [[o, T_MAX - 1] for o in range(N)]}, ctr=11, **dict(
                kw, key_expr=keys.key(MISSION, "ack", 1) if key else None))
            assert len(ack) <= ack_bound(data, N) <= len(ack) + 80


def test_a_have_with_runs_round_trips_and_a_gap_free_one_costs_what_a_have_vector_did():
    """Runs held above a prefix (comms/holdings.py) in both formats; without runs an entry is
    [origin, seq] in JSON and two varints in binary, as before runs existed."""
    env = dict(mission=MISSION, sender=1, inc=0, ctr=3, t=20)
    plain = {"epoch": 2, "pos": [-140.0, 20.0], "have": [[0, 3], [1, -1]]}
    ranged = {"epoch": 2, "pos": [-140.0, 20.0], "have": [[0, 3, 5, 7, 9, 9], [1, -1, 1, 2]]}
    for wire in ("binary", "json"):
        for body in (plain, ranged):
            got = decode(encode("ack", body, **env, wire=wire), **CFG)
            assert not isinstance(got, Rejected) and got.body.have == body["have"], (wire, got)
    b = encode("ack", plain, **env, wire="binary")
    assert b.endswith(bytes([2, 0, 4, 2, 0]))  # 2 origins; origin 0 (no runs), seq 3 + 1; origin 1, seq -1 + 1
    assert encode("ack", plain, **env, wire="json").count(b"[0,3]") == 1
    # a runs flag with nothing after it is cut short, a run count of zero is refused
    for raw in (b[:-5] + bytes([2, 1, 4]), b[:-5] + bytes([2, 1, 4, 0, 2, 0])):
        assert decode(raw, **CFG).reason == "bad_body"
    with pytest.raises(ValueError, match="runs must ascend"):
        encode("ack", {"epoch": 2, "pos": [-140.0, 20.0], "have": [[0, 3, 4, 6]]}, **env, wire="binary", check=False)
