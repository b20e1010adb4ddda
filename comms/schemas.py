"""The JSON Schemas (draft 2020-12) of the envelopes, generated from the one spec (comms/spec.py).

- :data:`BODY_SCHEMAS` ``[type]``: a body alone, one property per field of its dataclass, the
  property's schema from the field's kind (:func:`kind_schema`);
- :data:`SCHEMAS` ``[type]``: the whole JSON envelope of one type as it is on the wire;
- :data:`ENVELOPE_SCHEMA`: the envelope of any type, its body held to its type's schema (one
  ``if``/``then`` per type). The recorder writes it into every envelope channel of its MCAP files
  (logs/schemas.py), so a recording describes its own messages.

A schema says less than the checks (comms/validation.py) can: the box and the robot ids of the
mission, the time bounds, integers written as floats, unique ``have`` origins, runs ascending,
``hello.robot == sender``. Everything the decoder accepts is valid under these schemas, and
everything they refuse the decoder rejects (tests/test_messages.py).
"""

from __future__ import annotations

import copy

from comms import spec
from comms.keys import RUNNER_ID

DRAFT = "https://json-schema.org/draft/2020-12/schema"


def _int(minimum: int, maximum: int = spec.INT64_MAX) -> dict:
    return {"type": "integer", "minimum": minimum, "maximum": maximum}


def _obj(props: dict, optional=()) -> dict:
    return {"type": "object", "properties": props, "required": sorted(set(props) - set(optional)),
            "additionalProperties": False}


_NUM = {"type": "number"}
_POS = {"type": "array", "prefixItems": [_NUM, _NUM], "items": False, "minItems": 2, "description": "[lon, lat]"}
_SAMPLE = {"type": "array", "prefixItems": [_int(0), _int(0), _int(0), _NUM, _NUM, _NUM], "items": False,
           "minItems": len(spec.SAMPLE_COLUMNS),
           "description": f"[{', '.join(spec.SAMPLE_COLUMNS)}] (field/samples.py)"}
_POSITIVE = {"type": "number", "exclusiveMinimum": 0}


def kind_schema(kind: spec.Kind) -> dict:
    """The JSON Schema of one body field of `kind` (comms/spec.py)."""
    k = type(kind)
    if k is spec.Integer:
        return _int(kind.interval.lo, kind.interval.hi)
    if k is spec.Epoch:
        return {"anyOf": [{"type": "null"}, _int(0)]} if kind.nullable else _int(0)
    if k is spec.NotAfterT:
        return dict(_int(0), description="a mission time, not later than the envelope's t")
    if k is spec.Boolean:
        return {"type": "boolean"}
    if k is spec.Number:
        return dict(_NUM)
    if k is spec.Position:
        return _POS
    if k is spec.Samples:
        return {"type": "array", "items": _SAMPLE, "maxItems": spec.MAX_SAMPLES}
    if k is spec.Have:
        return {"type": "array",
                "description": "[origin, highest contiguous seq held or -1, then first, last of each run held above it]",
                "items": {"type": "array", "prefixItems": [_int(0), _int(-1)], "items": _int(0), "minItems": 2}}
    if k is spec.RobotId:
        return _int(0)
    if k is spec.RobotIds:
        return dict({"type": "array", "items": _int(0)}, **({"description": kind.description} if kind.description else {}))
    if k is spec.Link:
        return {"anyOf": [{"type": "null"},
                          {"type": "array", "prefixItems": [_int(0), _int(0)], "items": False, "minItems": 2}]}
    if k is spec.Text:
        return {"type": "string", "pattern": f"^{kind.pattern}$"}
    if k is spec.Choice:
        return {"enum": list(kind.options.values)}
    if k is spec.FreeObject:
        return dict({"type": "object"}, **({"description": kind.description} if kind.description else {}))
    if k is spec.Cells:
        return dict(_obj({"generators": {"anyOf": [{"type": "null"}, {"type": "array", "items": _POS}]},
                          "ids": {"type": "array", "items": _int(0)}}),
                    description="the robot's last Voronoi generators and their ids (one generator per id)")
    if k is spec.Hyper:
        return _obj({"signal_std": _POSITIVE,
                     "lengthscales": {"type": "array", "items": _POSITIVE, "minItems": 2, "maxItems": 2},
                     "noise_std": _POSITIVE, "kernel": {"enum": list(kind.kernels)}}, optional=("kernel",))
    if k is spec.Endpoints:
        return {"type": "array", "maxItems": kind.max_items,
                "items": {"type": "string", "minLength": 1, "maxLength": kind.max_len}}
    raise TypeError(f"no JSON Schema for the field kind {kind!r}")


#: type -> the JSON Schema of its body
BODY_SCHEMAS: dict[str, dict] = {t: _obj({name: kind_schema(kind) for name, kind in fields})
                                 for t, fields in spec.FIELDS.items()}


def _envelope_props(type_: str | None) -> dict:
    return {
        "type": {"enum": list(spec.TYPES)} if type_ is None else {"const": type_},
        "v": _int(1) if type_ is None else {"const": spec.VERSIONS[type_]},
        "mission": {"type": "string", "pattern": f"^{spec.MISSION_PATTERN}$"},
        "sender": _int(RUNNER_ID if type_ is None or type_ in spec.RUNNER_TYPES else 0),
        "inc": _int(0), "ctr": _int(0), "t": _int(0),
        "body": {"type": "object"} if type_ is None else BODY_SCHEMAS[type_],
        "sig": {"type": "string", "pattern": f"^{spec.SIG_PATTERN}$"},
    }


def _envelope_schema(type_: str | None) -> dict:
    schema = {"$schema": DRAFT, "title": f"hotspot-swarm {type_ or 'envelope'} v{spec.VERSION}",
              "type": "object", "properties": _envelope_props(type_),
              "required": sorted(spec.ENVELOPE_FIELDS), "additionalProperties": False}
    if type_ is None:  # each type's body, version and senders
        schema["allOf"] = [{"if": {"properties": {"type": {"const": t}}, "required": ["type"]},
                            "then": {"properties": {k: v for k, v in _envelope_props(t).items()
                                                    if k in ("v", "sender", "body")}}}
                           for t in spec.TYPES]
    return copy.deepcopy(schema)  # no dict shared between exported schemas


#: one schema per type, each describing the whole envelope as it is on the wire
SCHEMAS: dict[str, dict] = {t: _envelope_schema(t) for t in spec.TYPES}
#: the envelope of any type, its body held to its type's schema
ENVELOPE_SCHEMA: dict = _envelope_schema(None)
