"""A real mission's recorded messages against the JSON Schemas generated from the one spec.

Two small missions (2 robots, 10 steps) are recorded: one as robot processes over Zenoh with a
mission key, every mid-mission exchange dropped and the JSON wire (every message type crosses: data, ack, repair, sync,
report, event, hello), one in process with the binary wire. In every MCAP file, every message of
an envelope channel (the recorder's key-expression channels, a robot's ``tx``/``rx`` topics) is
checked: a JSON envelope against the schema its channel carries, which must be the generated
``ENVELOPE_SCHEMA`` (each body held to its type's schema); a binary envelope's fields, read
without checks (``peek``), against its type's generated body schema.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
from pathlib import Path

import pytest

from comms import keys, wire_binary
from comms.codec import peek
from comms.schemas import BODY_SCHEMAS, ENVELOPE_SCHEMA
from comms.spec import TYPES
from conftest import hotspot_cmd
from logs import schemas
from logs.reader import scan_records

jsonschema = pytest.importorskip("jsonschema")

ROOT = Path(__file__).resolve().parents[1]
SMALL = ["--robots", "2", "--budget", "10", "--epoch-steps", "5", "--iterations", "10", "--grid", "30",
         "--seed", "5"]
ROBOT_TOPIC = re.compile(r"/robot/\d+/(tx|rx)/(\w+)")


def _run(out: Path, *extra: str) -> None:
    p = subprocess.run(hotspot_cmd("run", *SMALL, *extra, "--out", str(out), "--json"), capture_output=True,
                       text=True, timeout=300, cwd=ROOT)
    assert p.returncode == 0, p.stderr[-3000:]


@pytest.fixture(scope="module")
def missions(tmp_path_factory):
    base = tmp_path_factory.mktemp("recorded")
    key = base / "mission.key"
    key.write_text(os.urandom(32).hex())
    key.chmod(0o600)
    _run(base / "processes", "--wire", "json", "--dropout", "1.0", "--key-file", str(key))
    _run(base / "inprocess", "--in-process", "--wire", "binary", "--dropout", "1.0")
    return base


def _kind(topic: str) -> str | None:
    """The message type of an envelope channel, or None for any other channel."""
    m = ROBOT_TOPIC.fullmatch(topic)
    if m:
        return m.group(2)
    parsed = keys.parse_key(topic)
    return parsed[1] if parsed and parsed[1] in TYPES else None


def _envelopes(path: Path):
    """(topic, its kind, the channel's schema record, the message bytes) of every envelope channel."""
    chans = {}
    for kind, rec, schema in scan_records(path):
        if kind == "channel":
            chans[rec.id] = (rec.topic, schema)
        elif kind == "message":
            topic, schema = chans[rec.channel_id]
            k = _kind(topic)
            if k is not None:
                yield topic, k, schema, rec.data


def _check_files(out: Path) -> dict[str, dict[str, int]]:
    env_validator = jsonschema.Draft202012Validator(ENVELOPE_SCHEMA)
    body_validators = {t: jsonschema.Draft202012Validator(BODY_SCHEMAS[t]) for t in TYPES}
    seen: dict[str, dict[str, int]] = {"json": {}, "binary": {}}
    files = sorted(out.glob("*.mcap"))
    assert {f.name for f in files} >= {"mission.mcap", "robot-0.mcap", "robot-1.mcap"}
    for f in files:
        for topic, kind, schema, data in _envelopes(f):
            if schema.name == schemas.ENVELOPE_NAME:
                assert schema.encoding == schemas.JSONSCHEMA and json.loads(schema.data) == ENVELOPE_SCHEMA, topic
                obj = json.loads(data)
                errors = [e.message for e in env_validator.iter_errors(obj)]
                assert not errors, (f.name, topic, errors[:3])
                fmt = "json"
            else:
                assert schema.name == schemas.BINARY_ENVELOPE_NAME and wire_binary.is_binary(data), topic
                obj = peek(data)
                assert obj is not None and obj["v"] == wire_binary.VERSION, topic
                errors = [e.message for e in body_validators[obj["type"]].iter_errors(obj["body"])]
                assert not errors, (f.name, topic, errors[:3])
                fmt = "binary"
            assert obj["type"] == kind, (topic, obj["type"])
            seen[fmt][kind] = seen[fmt].get(kind, 0) + 1
    return seen


def test_every_recorded_json_envelope_validates_against_the_generated_schema(missions):
    seen = _check_files(missions / "processes")
    assert set(seen["json"]) == set(TYPES), seen  # every type was recorded, and checked
    assert not seen["binary"]


def test_every_recorded_binary_envelope_body_validates_against_its_types_schema(missions):
    seen = _check_files(missions / "inprocess")
    assert set(seen["binary"]) == set(wire_binary.CODES), seen
    assert set(seen["json"]) >= {"event"}, seen  # events are JSON whatever the wire
