"""JSON schemas of every recorded channel, and the topic -> schema table.

Every channel uses ``jsonschema`` schema encoding and ``json`` message encoding (MCAP well-known
encodings), so any MCAP tool and Foxglove can decode the messages without project code.

Three families of channels (see docs/recording.md for the full list):

* wire envelopes, recorded byte for byte as they crossed Zenoh: the recorder's channels are named
  by their key expression (``hotspot/<mission>/data/2``), a robot's own log has
  ``/robot/<id>/tx/<kind>`` and ``/robot/<id>/rx/<kind>``. Their schema is the envelope schema
  generated from the messages' one spec (comms/schemas.py ``ENVELOPE_SCHEMA``: each type's body
  held to its schema); binary envelopes have a channel of their own (``BINARY_ENCODING``).
* the project's own records (``hotspot.Step``, ``hotspot.Surface``, ``hotspot.Sample``,
  ``hotspot.Event``, ``hotspot.MissionConfig``, ``hotspot.MissionField``, ``hotspot.MissionFinal``,
  ``hotspot.RobotFinal``). Every one but the configuration carries the mission time ``t``; the
  MCAP log_time is that mission time (step t is t seconds), the publish_time the wall clock of
  the write (files written before log times followed the mission have the wall clock in both). They allow additional properties, so a field can
  be added without a new schema version.
* Foxglove views (``foxglove.LocationFix``, ``foxglove.Grid``, ``foxglove.Log``,
  ``foxglove.SceneUpdate``), field for field as Foxglove's published JSON schemas (SceneUpdate:
  the primitives the project draws), so a recording opens meaningfully in Foxglove; the tests
  validate what is written against the official schemas of the npm package @foxglove/schemas. The
  posterior grids are written as protobuf (logs/grid_pb.py), whose JSON form is this one. A view is
  written with the same log_time as the step or surfacing record it shows, which carries ``t``.
"""

from __future__ import annotations

import base64
import re
from typing import Any

import numpy as np

from comms import wire_binary
from comms.schemas import ENVELOPE_SCHEMA

JSON = "json"  # MCAP message encoding
JSONSCHEMA = "jsonschema"  # MCAP schema encoding

_NUM = {"type": "number"}
_INT = {"type": "integer"}
_T = {"type": "integer", "minimum": 0, "description": "mission time (step count)"}
_POINT = {"type": "array", "items": _NUM, "minItems": 2, "maxItems": 2, "description": "[lon, lat]"}
_POINTS = {"type": "array", "items": _POINT}
_NUMS = {"type": "array", "items": _NUM}
_HYPER = {
    "type": "object",
    "required": ["signal_std", "lengthscales", "noise_std"],
    "properties": {
        "signal_std": _NUM,
        "lengthscales": {"type": "array", "items": _NUM, "minItems": 2, "maxItems": 2},
        "noise_std": _NUM,
    },
}


def _obj(title: str, description: str, properties: dict, required: list[str]) -> dict:
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": title,
        "description": description,
        "type": "object",
        "properties": properties,
        "required": required,
    }


STEP = _obj(
    "hotspot.Step",
    "A robot's state after its t-th measurement.",
    {
        "t": _T,
        "epoch": _INT,
        "pos": _POINT,
        "heading": _NUM,
        "measurement": _NUM,
        "true_value": _NUM,
        "action": {"type": ["integer", "string", "null"],
                   "description": "motion primitive index, or a named action such as 'return'"},
        "planner": {"type": "object", "description": "planner statistics (free form)"},
        "hyper": _HYPER,
        "x_hat": _POINT,
    },
    ["t", "pos", "heading", "measurement", "true_value", "action", "planner", "hyper", "x_hat"],
)

SURFACE = _obj(
    "hotspot.Surface",
    "What a robot computed at a surfacing: the Voronoi generators, its cell and a GP summary.",
    {
        "epoch": _INT,
        "t": _T,
        "generators": _POINTS,
        "owner": {"type": ["integer", "null"], "description": "index of this robot's generator"},
        "centroid": {"type": ["array", "null"], "items": _NUM, "minItems": 2, "maxItems": 2,
                     "description": "UCB-weighted centroid of the robot's own cell (eq. 2)"},
        "positions": {"type": "object", "description": "positions known: robot id -> [lon, lat]",
                      "patternProperties": {"^(0|[1-9][0-9]*)$": _POINT}, "additionalProperties": False},
        "have": {"type": "object", "description": "per origin robot id, the highest contiguous sample seq held "
                                                  "after this surfacing (-1: none)",
                 "patternProperties": {"^(0|[1-9][0-9]*)$": {"type": "integer", "minimum": -1}},
                 "additionalProperties": False},
        "above": {"type": "object", "description": "per origin robot id, the runs [first, last] of seqs held above "
                                                   "its contiguous prefix (gaps a byte budget left; absent: none)",
                  "patternProperties": {"^(0|[1-9][0-9]*)$": {"type": "array", "items": {
                      "type": "array", "items": {"type": "integer", "minimum": 0}, "minItems": 2, "maxItems": 2}}},
                  "additionalProperties": False},
        "gp": {"type": "object", "required": ["n", "mean_max", "std_mean"],
               "properties": {"n": {"type": "integer", "minimum": 0}, "mean_max": _NUM, "std_mean": _NUM}},
    },
    ["epoch", "t", "generators", "centroid", "positions", "gp"],
)

SAMPLE = _obj(
    "hotspot.Sample",
    "One of the robot's own samples, with the true field value at its position.",
    {
        "origin": {"type": "integer", "minimum": 0},
        "seq": {"type": "integer", "minimum": 0},
        "t": _T,
        "lon": _NUM,
        "lat": _NUM,
        "value": _NUM,
        "true_value": _NUM,
    },
    ["origin", "seq", "t", "lon", "lat", "value", "true_value"],
)

EVENT = _obj(
    "hotspot.Event",
    "A comms, fault-layer or lifecycle event. Kinds include drop, late, repair, partition, blackout, "
    "range, reject, barrier_timeout, crash, restart. For link events `peer` is the sender i of link "
    "i->j, j being the robot that logs it; `count` is how many envelopes the decision covered.",
    {
        "t": _T,
        "epoch": {"type": ["integer", "null"]},
        "kind": {"type": "string", "minLength": 1},
        "peer": {"type": ["integer", "null"]},
        "count": {"type": "integer", "minimum": 0},
        "reason": {"type": "string"},
        "key": {"type": "string", "description": "key expression the envelope came on"},
        "payload_b64": {"type": "string", "contentEncoding": "base64",
                        "description": "the exact bytes concerned (e.g. a rejected payload)"},
        "detail": {"type": "object"},
    },
    ["t", "kind"],
)

MISSION_CONFIG = _obj(
    "hotspot.MissionConfig",
    "The whole mission configuration (agents/plan/config.py MissionConfig as a dict), seed included.",
    {"mission": {"type": "string"}, "robots": {"type": "integer", "minimum": 1},
     "seed": {"type": "integer", "minimum": 0}},
    ["robots", "seed"],
)

MISSION_FIELD = _obj(
    "hotspot.MissionField",
    "The true field as the metrics use it: truth on the prediction grid, row-major "
    "(truth[i*W + j] is the value at (lon[j], lat[i])), its range, argmax and hotspots.",
    {
        "t": _T,
        "name": {"type": "string"},
        "box": {"type": "object", "required": ["lon_min", "lon_max", "lat_min", "lat_max"],
                "properties": {k: _NUM for k in ("lon_min", "lon_max", "lat_min", "lat_max")}},
        "lon": _NUMS,
        "lat": _NUMS,
        "truth": _NUMS,
        "f_max": _NUM,
        "f_min": _NUM,
        "argmax": _POINT,
        "hotspots": _POINTS,
        "digest": {"type": "string"},
        "units": {"type": ["string", "null"]},
    },
    ["name", "box", "lon", "lat", "truth", "f_max", "f_min", "argmax", "hotspots"],
)

_FINAL_ROBOT = {
    "type": "object",
    "required": ["id", "hotspot"],
    "properties": {
        "id": {"type": "integer", "minimum": 0},
        "hotspot": _POINT,
        "alive": {"type": "boolean"},
        "samples_taken": {"type": "integer", "minimum": 0},
        "dataset_size": {"type": "integer", "minimum": 0},
        "dataset_digest": {"type": "string"},
        "hyper": _HYPER,
        "mu_grid": {**_NUMS, "description": "final posterior mean on the grid, row-major, float64"},
    },
}

ROBOT_FINAL = {**_FINAL_ROBOT, "$schema": STEP["$schema"], "title": "hotspot.RobotFinal",
               "description": "A robot's final estimate (after the final hyperparameter fit).",
               "properties": {**_FINAL_ROBOT["properties"], "t": _T}}

MISSION_FINAL = _obj(
    "hotspot.MissionFinal",
    "The mission's final estimates: the reported hotspot, each robot's, and the metrics.",
    {"t": _T, "hotspot": _POINT, "robots": {"type": "array", "items": _FINAL_ROBOT},
     "metrics": {"type": "object", "additionalProperties": _NUM},
     "detect_times": {"type": "array", "items": {"type": ["integer", "null"]}}},
    ["t", "hotspot", "robots"],
)

# ----------------------------------------------------------------------------- Foxglove views
_TIME = {"type": "object", "title": "time",
         "properties": {"sec": {"type": "integer", "minimum": 0},
                        "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}}}
_XYZ = {"type": "object", "properties": {"x": _NUM, "y": _NUM, "z": _NUM}}
_QUAT = {"type": "object", "properties": {"x": _NUM, "y": _NUM, "z": _NUM, "w": _NUM}}


def _enum(title: str, names: list[str]) -> dict:
    return {"title": title, "oneOf": [{"title": n, "const": i} for i, n in enumerate(names)]}


LOCATION_FIX = {
    "title": "foxglove.LocationFix",
    "description": "A navigation satellite fix for any Global Navigation Satellite System",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "frame_id": {"type": "string"},
        "latitude": {"type": "number", "description": "Latitude in degrees"},
        "longitude": {"type": "number", "description": "Longitude in degrees"},
        "altitude": {"type": "number", "description": "Altitude in meters"},
        "position_covariance": {"type": "array", "items": _NUM, "minItems": 9, "maxItems": 9},
        "position_covariance_type": _enum("foxglove.PositionCovarianceType",
                                          ["UNKNOWN", "APPROXIMATED", "DIAGONAL_KNOWN", "KNOWN"]),
        "heading": {"type": "number", "description": "Heading (yaw angle), in radians, measured clockwise from north"},
    },
}

NUMERIC_TYPES = ["UNKNOWN", "UINT8", "INT8", "UINT16", "INT16", "UINT32", "INT32", "FLOAT32", "FLOAT64"]

GRID = {
    "title": "foxglove.Grid",
    "description": "A 2D grid of data",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "frame_id": {"type": "string"},
        "pose": {"title": "foxglove.Pose", "type": "object",
                 "properties": {"position": {**_XYZ, "title": "foxglove.Vector3"},
                                "orientation": {**_QUAT, "title": "foxglove.Quaternion"}}},
        "column_count": {"type": "integer", "minimum": 0},
        "cell_size": {"title": "foxglove.Vector2", "type": "object", "properties": {"x": _NUM, "y": _NUM}},
        "row_stride": {"type": "integer", "minimum": 0},
        "cell_stride": {"type": "integer", "minimum": 0},
        "fields": {"type": "array", "items": {
            "title": "foxglove.PackedElementField", "type": "object",
            "properties": {"name": {"type": "string"}, "offset": {"type": "integer", "minimum": 0},
                           "type": _enum("foxglove.NumericType", NUMERIC_TYPES)}}},
        "data": {"type": "string", "contentEncoding": "base64"},
    },
}

_POSE = {"title": "foxglove.Pose", "type": "object",
         "properties": {"position": {**_XYZ, "title": "foxglove.Vector3"},
                        "orientation": {**_QUAT, "title": "foxglove.Quaternion"}}}
_COLOR = {"title": "foxglove.Color", "type": "object",
          "properties": {"r": _NUM, "g": _NUM, "b": _NUM, "a": _NUM}}
_PRIMS = {
    "arrows": {"title": "foxglove.ArrowPrimitive", "type": "object", "properties": {
        "pose": _POSE, "shaft_length": _NUM, "shaft_diameter": _NUM, "head_length": _NUM,
        "head_diameter": _NUM, "color": _COLOR}},
    "spheres": {"title": "foxglove.SpherePrimitive", "type": "object", "properties": {
        "pose": _POSE, "size": {**_XYZ, "title": "foxglove.Vector3"}, "color": _COLOR}},
    "lines": {"title": "foxglove.LinePrimitive", "type": "object", "properties": {
        "type": _enum("foxglove.LineType", ["LINE_STRIP", "LINE_LOOP", "LINE_LIST"]), "pose": _POSE,
        "thickness": _NUM, "scale_invariant": {"type": "boolean"},
        "points": {"type": "array", "items": {**_XYZ, "title": "foxglove.Point3"}}, "color": _COLOR,
        "colors": {"type": "array", "items": _COLOR}, "indices": {"type": "array", "items": _INT}}},
    "texts": {"title": "foxglove.TextPrimitive", "type": "object", "properties": {
        "pose": _POSE, "billboard": {"type": "boolean"}, "font_size": _NUM,
        "scale_invariant": {"type": "boolean"}, "color": _COLOR, "text": {"type": "string"}}},
}
_OTHER_PRIMS = ("cubes", "cylinders", "triangles", "models")  # written empty

SCENE_UPDATE = {
    "title": "foxglove.SceneUpdate",
    "description": "An update to the entities displayed in a 3D scene (the primitives this project draws: "
                   "arrows, spheres, lines, texts; see Foxglove's schema for the others)",
    "type": "object",
    "properties": {
        "deletions": {"type": "array", "items": {
            "title": "foxglove.SceneEntityDeletion", "type": "object",
            "properties": {"timestamp": _TIME, "type": _enum("foxglove.SceneEntityDeletionType", ["MATCHING_ID", "ALL"]),
                           "id": {"type": "string"}}}},
        "entities": {"type": "array", "items": {
            "title": "foxglove.SceneEntity", "type": "object",
            "properties": {"timestamp": _TIME, "frame_id": {"type": "string"}, "id": {"type": "string"},
                           "lifetime": {**_TIME, "title": "duration"}, "frame_locked": {"type": "boolean"},
                           "metadata": {"type": "array", "items": {
                               "title": "foxglove.KeyValuePair", "type": "object",
                               "properties": {"key": {"type": "string"}, "value": {"type": "string"}}}},
                           **{k: {"type": "array", "items": v} for k, v in _PRIMS.items()},
                           **{k: {"type": "array"} for k in _OTHER_PRIMS}}}},
    },
}

LOG_LEVELS = ["UNKNOWN", "DEBUG", "INFO", "WARNING", "ERROR", "FATAL"]

LOG = {
    "title": "foxglove.Log",
    "description": "A log message",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "level": _enum("foxglove.LogLevel", LOG_LEVELS),
        "message": {"type": "string"},
        "name": {"type": "string"},
        "file": {"type": "string"},
        "line": {"type": "integer", "minimum": 0},
    },
}

ENVELOPE_NAME = "hotspot.Envelope"
#: the binary envelope (comms/wire_binary.py): its MCAP message encoding, schema name and schema
#: encoding; the schema's data is the layout in words (no standard schema language describes it)
BINARY_ENCODING = "hotspot-wire-v2"
BINARY_ENVELOPE_NAME = "hotspot.EnvelopeBinary"
BINARY_SCHEMA_ENCODING = "hotspot-wire"


def binary_envelope_schema() -> bytes:
    """The binary envelope's layout (comms/wire_binary.py's docstring), as the schema's data."""
    return (wire_binary.__doc__ or "").encode("utf-8")

_ID = r"(0|[1-9][0-9]*)"
_KIND = r"[A-Za-z0-9_-]+"
#: (topic pattern, schema name, schema); the first match wins
TOPICS: list[tuple[re.Pattern, str, Any]] = [
    (re.compile(rf"/robot/{_ID}/step"), "hotspot.Step", STEP),
    (re.compile(rf"/robot/{_ID}/surface"), "hotspot.Surface", SURFACE),
    (re.compile(rf"/robot/{_ID}/sample"), "hotspot.Sample", SAMPLE),
    (re.compile(rf"/robot/{_ID}/event"), "hotspot.Event", EVENT),
    (re.compile(rf"/robot/{_ID}/final"), "hotspot.RobotFinal", ROBOT_FINAL),
    (re.compile(rf"/robot/{_ID}/(tx|rx)/{_KIND}"), ENVELOPE_NAME, ENVELOPE_SCHEMA),
    (re.compile(rf"/robot/{_ID}/location"), "foxglove.LocationFix", LOCATION_FIX),
    (re.compile(rf"/robot/{_ID}/(mean|std)"), "foxglove.Grid", GRID),
    (re.compile(rf"/robot/{_ID}/scene"), "foxglove.SceneUpdate", SCENE_UPDATE),
    (re.compile(rf"/robot/{_ID}/log"), "foxglove.Log", LOG),
    (re.compile(r"/mission/config"), "hotspot.MissionConfig", MISSION_CONFIG),
    (re.compile(r"/mission/field"), "hotspot.MissionField", MISSION_FIELD),
    (re.compile(r"/mission/final"), "hotspot.MissionFinal", MISSION_FINAL),
    (re.compile(r"/mission/event"), "hotspot.Event", EVENT),
    (re.compile(r"/mission/log"), "foxglove.Log", LOG),
    # anything else not starting with "/" is a Zenoh key expression (the recorder's channels,
    # under any root; a rogue's odd key included): its payload is recorded as an envelope
    (re.compile(r"[^/].*", re.S), ENVELOPE_NAME, ENVELOPE_SCHEMA),
]


def for_topic(topic: str) -> tuple[str, dict]:
    """``(schema name, schema)`` of a recorded topic; ValueError for a topic the project never writes."""
    for pattern, name, schema in TOPICS:
        if pattern.fullmatch(topic):
            return name, schema
    raise ValueError(f"no schema for topic {topic!r:.120}; pass schema_name and schema explicitly")


# ----------------------------------------------------------------------------- Foxglove builders
def foxglove_time(log_time_ns: int) -> dict:
    """Foxglove ``time`` {sec, nsec} from nanoseconds."""
    sec, nsec = divmod(int(log_time_ns), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def location_fix(lon: float, lat: float, log_time_ns: int, frame_id: str) -> dict:
    """A ``foxglove.LocationFix`` for a robot at (lon, lat) degrees; covariance unknown."""
    return {"timestamp": foxglove_time(log_time_ns), "frame_id": frame_id,
            "latitude": float(lat), "longitude": float(lon), "altitude": 0.0,
            "position_covariance": [0.0] * 9, "position_covariance_type": 0}


def grid(lon, lat, values, log_time_ns: int, *, name: str = "mean", frame_id: str = "lonlat",
         dtype: str = "float32") -> dict:
    """A ``foxglove.Grid`` of ``values`` (H x W, ``values[i, j]`` at ``(lon[j], lat[i])``).

    Cells are centred on the (uniformly spaced) grid points: the grid's corner (``pose``) is half
    a cell below ``(lon[0], lat[0])``; x is longitude and y latitude, in degrees. ``dtype``
    'float32' (compact, for viewing) or 'float64' (exact).
    """
    lon = np.asarray(lon, dtype=float)
    lat = np.asarray(lat, dtype=float)
    if dtype not in ("float32", "float64"):
        raise ValueError(f"grid dtype must be 'float32' or 'float64', got {dtype!r}")
    v = np.asarray(values, dtype="<f4" if dtype == "float32" else "<f8")
    if lon.ndim != 1 or lat.ndim != 1 or lon.size < 2 or lat.size < 2:
        raise ValueError("grid needs 1-D lon and lat vectors of at least 2 points")
    if v.shape != (lat.size, lon.size):
        raise ValueError(f"grid values must have shape (len(lat), len(lon)) = {(lat.size, lon.size)}, got {v.shape}")
    dx = (lon[-1] - lon[0]) / (lon.size - 1)
    dy = (lat[-1] - lat[0]) / (lat.size - 1)
    item = v.dtype.itemsize
    return {
        "timestamp": foxglove_time(log_time_ns),
        "frame_id": frame_id,
        "pose": {"position": {"x": float(lon[0] - dx / 2), "y": float(lat[0] - dy / 2), "z": 0.0},
                 "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}},
        "column_count": int(lon.size),
        "cell_size": {"x": float(dx), "y": float(dy)},
        "row_stride": int(lon.size * item),
        "cell_stride": int(item),
        "fields": [{"name": name, "offset": 0, "type": NUMERIC_TYPES.index(dtype.upper())}],
        "data": base64.b64encode(np.ascontiguousarray(v).tobytes()).decode(),
    }


def log_line(message: str, log_time_ns: int, *, level: str = "INFO", name: str = "",
             file: str = "", line: int = 0) -> dict:
    """A ``foxglove.Log`` record; ``level`` one of UNKNOWN, DEBUG, INFO, WARNING, ERROR, FATAL."""
    if level not in LOG_LEVELS:
        raise ValueError(f"log level must be one of {LOG_LEVELS}, got {level!r}")
    return {"timestamp": foxglove_time(log_time_ns), "level": LOG_LEVELS.index(level),
            "message": str(message), "name": name, "file": file, "line": int(line)}
