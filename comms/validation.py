"""The checks a received envelope passes, derived from the one spec (comms/spec.py).

Every body field is checked by the checker of its :class:`~comms.spec.Kind`, in the spec's field
order; a failure raises :class:`Reject` (``reason`` one of :data:`~comms.spec.REASONS`, ``detail``
saying where), which the codec (comms/codec.py) turns into a ``Rejected``. The same checks run on
both envelope formats: the binary reader (comms/wire_binary.py) rebuilds the JSON decoder's dict.

Checks that need the mission (the box, the robot ids, the time budget) read them from a
:class:`Ctx`; a ``None`` there skips that check (the encoder checks a body's structure and times
only: ids and bounds are the receiver's to check).
"""

from __future__ import annotations

import math
import re
from typing import Any

from comms import spec, wire_binary
from comms.keys import parse_key
from field import samples

INT64_MAX = spec.INT64_MAX
#: one exception for a rejection, whichever the format
Reject = wire_binary.Malformed

_SIG = re.compile(spec.SIG_PATTERN)
_ENVELOPE_FIELDS = frozenset(spec.ENVELOPE_FIELDS)


def fail(reason: str, detail: str):
    raise Reject(reason, detail)


def short(x: Any) -> str:
    """A value as a rejection's detail quotes it (at most 40 characters)."""
    s = repr(x)
    return s if len(s) <= 40 else s[:37] + "..."


class Bounds:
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
        tol = spec.BOUNDS_TOL_REL * max(x1 - x0, y1 - y0, 1e-300)
        self.x0, self.x1, self.y0, self.y1 = x0 - tol, x1 + tol, y0 - tol, y1 + tol


class Ctx:
    """What a body is checked against: the mission's robot count, box, the envelope's ``t``, the
    time budget, the sender and the type. ``None`` skips that check."""
    __slots__ = ("robots", "bounds", "t", "t_max", "sender", "type")

    def __init__(self, robots, bounds, t, t_max, sender, type_):
        self.robots, self.bounds, self.t, self.t_max, self.sender, self.type = robots, bounds, t, t_max, sender, type_


# --------------------------------------------------------------------------- values

def check_int(x: Any, where: str, lo: int, hi: int = INT64_MAX) -> int:
    if type(x) is not int:
        _non_finite_or(x, where, "bad_body", "an integer")
    if not lo <= x <= hi:
        fail("bad_body", f"{where} must be in [{lo}, {hi}], got {short(x)}")
    return x


def _non_finite_or(x: Any, where: str, reason: str, what: str):
    if type(x) is float and not math.isfinite(x):
        fail("non_finite", f"{where} is {x}")
    fail(reason, f"{where} must be {what}, got {short(x)}")


def check_num(x: Any, where: str) -> float:
    if type(x) is float:
        if not math.isfinite(x):
            fail("non_finite", f"{where} is {x}")
        return x
    if type(x) is int:
        return x
    fail("bad_body", f"{where} must be a number, got {short(x)}")


def check_pos(p: Any, where: str, ctx: Ctx) -> None:
    if type(p) is not list or len(p) != 2:
        fail("bad_body", f"{where} must be [lon, lat], got {short(p)}")
    x = check_num(p[0], where + "[0]")
    y = check_num(p[1], where + "[1]")
    b = ctx.bounds
    if b is not None and not (b.x0 <= x <= b.x1 and b.y0 <= y <= b.y1):
        fail("out_of_bounds", f"{where} ({x}, {y}) is outside the mission box")


def check_robot(r: Any, where: str, ctx: Ctx) -> None:
    check_int(r, where, 0)
    if ctx.robots is not None and r >= ctx.robots:
        fail("out_of_bounds", f"{where} {r} is not a robot of the mission (0..{ctx.robots - 1})")


def check_epoch(e: Any, where: str, ctx: Ctx) -> None:
    check_int(e, where, 0)
    # at most one surfacing per step, plus the first and the final one
    if ctx.t_max is not None and e > ctx.t_max + 1:
        fail("bad_time", f"{where} {e} exceeds the mission's possible surfacings ({ctx.t_max + 1})")


def check_samples(s: Any, where: str, ctx: Ctx) -> None:
    if type(s) is not list:
        fail("bad_body", f"{where} must be a list, got {short(s)}")
    if len(s) > spec.MAX_SAMPLES:
        fail("bad_body", f"{where} holds {len(s)} samples, more than {spec.MAX_SAMPLES}")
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


def _explain_sample(smp: Any, where: str, ctx: Ctx) -> None:
    if type(smp) is not list or len(smp) != 6:
        fail("bad_body", f"{where} must be [{', '.join(samples.COLUMNS)}], got {short(smp)}")
    o, q, t, x, y, v = smp
    check_int(o, where + ".origin", 0)
    check_int(q, where + ".seq", 0)
    check_int(t, where + ".t", 0)
    for val, name in ((x, ".lon"), (y, ".lat"), (v, ".value")):
        check_num(val, where + name)
    check_robot(o, where + ".origin", ctx)
    if ctx.t is not None and t > ctx.t:
        fail("bad_time", f"{where}.t {t} is later than the message's t {ctx.t}")
    check_pos([x, y], where, ctx)
    fail("bad_body", f"{where} rejected")  # unreachable unless the fast path and this disagree


def check_finite_deep(x: Any, where: str) -> None:
    stack = [x]
    while stack:
        y = stack.pop()
        if type(y) is float:
            if not math.isfinite(y):
                fail("non_finite", f"{where} holds {y}")
        elif type(y) is list:
            stack.extend(y)
        elif type(y) is dict:
            stack.extend(y.values())


def check_robots(ids: Any, name: str, ctx: Ctx) -> None:
    """A list of robot ids of this mission (a sync's `synced`, a repair's or a sync's `to`)."""
    if type(ids) is not list:
        fail("bad_body", f"{name} must be a list, got {short(ids)}")
    for i, r in enumerate(ids):
        check_robot(r, f"{name}[{i}]", ctx)


def check_have(have: Any, name: str, ctx: Ctx) -> None:
    if type(have) is not list:
        fail("bad_body", f"{name} must be a list, got {short(have)}")
    seen = set()
    nr = ctx.robots
    for i, h in enumerate(have):
        # fast path for a well-formed entry without runs; anything odd is re-examined below
        if type(h) is list and len(h) == 2:
            o, q = h
            if (type(o) is int and type(q) is int and 0 <= o <= INT64_MAX and -1 <= q <= INT64_MAX
                    and (nr is None or o < nr) and o not in seen):
                seen.add(o)
                continue
        if type(h) is not list or len(h) < 2 or len(h) % 2:
            fail("bad_body", f"{name}[{i}] must be [origin, seq, first, last, ...], got {short(h)}")
        check_int(h[0], f"{name}[{i}].origin", 0)
        end = check_int(h[1], f"{name}[{i}].seq", -1)
        check_robot(h[0], f"{name}[{i}].origin", ctx)
        if h[0] in seen:
            fail("bad_body", f"{name}[{i}]: origin {h[0]} listed twice")
        seen.add(h[0])
        for k in range(2, len(h), 2):  # runs held above the prefix: ascending, gaps between
            a = check_int(h[k], f"{name}[{i}][{k}]", end + 2)
            end = check_int(h[k + 1], f"{name}[{i}][{k + 1}]", a)


def check_cells(c: Any, where: str, ctx: Ctx) -> None:
    """{generators: [[lon, lat], ...] or null, ids: [robot id, ...]} (as many ids as generators)."""
    if type(c) is not dict or set(c) != {"generators", "ids"}:
        fail("bad_body", f"{where} must be {{generators, ids}}, got {short(c)}")
    ids, gens = c["ids"], c["generators"]
    if type(ids) is not list:
        fail("bad_body", f"{where}.ids must be a list, got {short(ids)}")
    for i, r in enumerate(ids):
        check_robot(r, f"{where}.ids[{i}]", ctx)
    if gens is not None:
        if type(gens) is not list or len(gens) != len(ids):
            fail("bad_body", f"{where}.generators must be null or one [lon, lat] per id, got {short(gens)}")
        for i, g in enumerate(gens):
            check_pos(g, f"{where}.generators[{i}]", ctx)


def check_hyper(h: Any, where: str, kernels: tuple) -> None:
    """Positive finite numbers, and the kernel's name where it is not the SE kernel."""
    base = {"signal_std", "lengthscales", "noise_std"}
    if type(h) is not dict or not (set(h) == base or set(h) == base | {"kernel"}):
        fail("bad_body", f"{where} must be {{signal_std, lengthscales, noise_std[, kernel]}}, got {short(h)}")
    if "kernel" in h and h["kernel"] not in kernels:
        fail("bad_body", f"{where}.kernel must be {' or '.join(kernels)} (absent for SE), got {short(h['kernel'])}")
    ls = h["lengthscales"]
    if type(ls) is not list or len(ls) != 2:
        fail("bad_body", f"{where}.lengthscales must be 2 numbers, got {short(ls)}")
    for name, v in (("signal_std", h["signal_std"]), ("lengthscales[0]", ls[0]), ("lengthscales[1]", ls[1]),
                    ("noise_std", h["noise_std"])):
        x = check_num(v, f"{where}.{name}")
        if not x > 0:
            fail("bad_body", f"{where}.{name} must be positive, got {short(v)}")


# --------------------------------------------------------------------------- one checker per kind

def _integer(k: spec.Integer, x, where, ctx):
    check_int(x, where, k.interval.lo, k.interval.hi)


def _epoch(k: spec.Epoch, x, where, ctx):
    if not (k.nullable and x is None):
        check_epoch(x, where, ctx)


def _not_after_t(k, x, where, ctx):
    t = check_int(x, where, 0)
    if ctx.t is not None and t > ctx.t:
        fail("bad_time", f"{where} {t} is later than the message's t {ctx.t}")


def _boolean(k, x, where, ctx):
    if type(x) is not bool:
        fail("bad_body", f"{where} must be a boolean, got {short(x)}")


def _robot_id(k: spec.RobotId, x, where, ctx):
    check_robot(x, where, ctx)
    if k.sender and ctx.sender is not None and x != ctx.sender:
        fail("bad_body", f"{ctx.type} {where} {x} is not its sender {ctx.sender}")


def _link(k, x, where, ctx):
    if x is not None:
        if type(x) is not list or len(x) != 2:
            fail("bad_body", f"{where} must be [i, j] or null, got {short(x)}")
        check_robot(x[0], f"{where}[0]", ctx)
        check_robot(x[1], f"{where}[1]", ctx)


def _text(k: spec.Text, x, where, ctx):
    if type(x) is not str or re.fullmatch(k.pattern, x) is None:
        fail("bad_body", f"{where} must be {k.description}, got {short(x)}")


def _choice(k: spec.Choice, x, where, ctx):
    if type(x) is not str or not k.options.holds(x):
        fail("bad_body", f"{ctx.type} {where} must be one of {k.options.values}, got {short(x)}")


def _free_object(k, x, where, ctx):
    if type(x) is not dict:
        fail("bad_body", f"{where} must be an object, got {short(x)}")
    check_finite_deep(x, where)


def _endpoints(k: spec.Endpoints, x, where, ctx):
    if type(x) is not list or len(x) > k.max_items:
        fail("bad_body", f"{where} must be a list of at most {k.max_items} endpoints, got {short(x)}")
    for i, e in enumerate(x):
        if type(e) is not str or not 1 <= len(e) <= k.max_len:
            fail("bad_body", f"{where}[{i}] must be a string of 1-{k.max_len} characters")


CHECKERS = {
    spec.Integer: _integer,
    spec.Epoch: _epoch,
    spec.NotAfterT: _not_after_t,
    spec.Boolean: _boolean,
    spec.Number: lambda k, x, where, ctx: check_num(x, where),
    spec.Position: lambda k, x, where, ctx: check_pos(x, where, ctx),
    spec.Samples: lambda k, x, where, ctx: check_samples(x, where, ctx),
    spec.Have: lambda k, x, where, ctx: check_have(x, where, ctx),
    spec.RobotId: _robot_id,
    spec.RobotIds: lambda k, x, where, ctx: check_robots(x, where, ctx),
    spec.Link: _link,
    spec.Text: _text,
    spec.Choice: _choice,
    spec.FreeObject: _free_object,
    spec.Cells: lambda k, x, where, ctx: check_cells(x, where, ctx),
    spec.Hyper: lambda k, x, where, ctx: check_hyper(x, where, k.kernels),
    spec.Endpoints: _endpoints,
}
#: type -> ((field name, its checker, its kind), ...) in the spec's order
PLANS = {t: tuple((name, CHECKERS[type(kind)], kind) for name, kind in fs) for t, fs in spec.FIELDS.items()}
_NAME_SETS = {t: frozenset(names) for t, names in spec.NAMES.items()}


def check_fields(body: dict, where: str, fields: frozenset) -> None:
    keys = body.keys()
    if keys != fields:
        missing, extra = sorted(fields - keys), sorted(keys - fields)
        fail("bad_body", f"{where}: missing {missing}, unexpected {[short(k) for k in extra[:3]]}"
             if missing else f"{where}: unexpected fields {[short(k) for k in extra[:3]]}")


def check_body(type_: str, body: dict, ctx: Ctx) -> None:
    """A body (a dict, as parsed) against its type's spec: exactly its fields, each its kind."""
    check_fields(body, f"{type_} body", _NAME_SETS[type_])
    for name, check, kind in PLANS[type_]:
        check(kind, body[name], name, ctx)


# --------------------------------------------------------------------------- the envelope

def check_envelope(obj: dict) -> None:
    """Shape and types of the envelope fields (reason ``bad_envelope``)."""
    keys = obj.keys()
    if not _ENVELOPE_FIELDS <= keys or len(keys) - len(_ENVELOPE_FIELDS) > ("sig" in keys):
        missing = sorted(_ENVELOPE_FIELDS - keys)
        extra = sorted(k for k in keys - _ENVELOPE_FIELDS if k != "sig")
        fail("bad_envelope", f"missing {missing}" if missing
             else f"unexpected fields {[short(k) for k in extra[:3]]}")
    for name in ("type", "mission"):
        if type(obj[name]) is not str:
            fail("bad_envelope", f"{name} must be a string, got {short(obj[name])}")
    for name in ("v", "sender", "inc", "ctr", "t"):
        x = obj[name]
        if type(x) is not int:
            _non_finite_or(x, name, "bad_envelope", "an integer")
        if not -INT64_MAX <= x <= INT64_MAX:
            fail("bad_envelope", f"{name} does not fit in 64 bits")
    for name in ("inc", "ctr"):
        if obj[name] < 0:
            fail("bad_envelope", f"{name} must be >= 0, got {obj[name]}")
    if type(obj["body"]) is not dict:
        fail("bad_envelope", f"body must be an object, got {short(obj['body'])}")
    if "sig" in obj and (type(obj["sig"]) is not str or _SIG.fullmatch(obj["sig"]) is None):
        fail("bad_envelope", f"sig must be 64 lowercase hex digits, got {short(obj['sig'])}")


def check_key_and_time(key_expr, mission: str, type_: str, sender: int, t: int, t_max: int) -> None:
    """The envelope's key (if it arrived on one) is its own mission's, type's and sender's, and
    its mission time is within the budget: the same checks for both envelope formats."""
    if key_expr is not None:
        parsed = parse_key(key_expr)
        if parsed is None:
            fail("key_mismatch", f"key {short(key_expr)} is outside the key space")
        if parsed != (mission, type_, sender):
            fail("key_mismatch", f"{type_} from {sender} on key {short(key_expr)}")
    if not 0 <= t <= t_max:
        fail("bad_time", f"t {t} outside [0, {t_max}]")
