"""The one spec of the messages: the envelope's fields, and every type's body as a typed dataclass.

Every message is an envelope ``{type, v, mission, sender, inc, ctr, t, body[, sig]}`` (the codec,
comms/codec.py, writes and reads it; docs/messages.md). Its body is one of the frozen dataclasses
below, one per type; each field states its wire form in its metadata (``wire``: a :class:`Kind`).
From that one statement come

- the checks a received body passes (comms/validation.py, one checker per kind), with the
  rejection reasons of :data:`REASONS`;
- the JSON Schemas of the envelopes (comms/schemas.py), which the recorder writes into its MCAP
  channels (logs/schemas.py);
- the typed bodies :func:`comms.codec.decode` returns (``env.body.epoch``).

Field order is the order of the checks (the first problem found names the rejection). Numbers
are bounded with the project's validation vocabulary (field/validation.py: :class:`Interval`,
:class:`Options`). A sample is ``[origin, seq, t, lon, lat, value]`` (field/samples.py).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import ClassVar

from field import samples
from field.validation import Interval, Options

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
#: the kernels a report's hyperparameters may name (absent: the SE kernel)
KERNELS = ("matern32", "matern52")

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

#: the envelope's fields (``sig`` besides, only with a mission key, always last on the wire)
ENVELOPE_FIELDS = ("type", "v", "mission", "sender", "inc", "ctr", "t", "body")
MISSION_PATTERN = "[A-Za-z0-9_-]{1,64}"
SIG_PATTERN = "[0-9a-f]{64}"
DIGEST_PATTERN = "[0-9a-f]{1,128}"


# --------------------------------------------------------------------------- the kinds of field

class Kind:
    """The wire form of one body field (what is checked, and what its JSON Schema says)."""
    __slots__ = ()


@dataclass(frozen=True)
class Integer(Kind):
    """An integer (never a bool, never written as a float) in `interval` (closed ends)."""
    interval: Interval


@dataclass(frozen=True)
class Epoch(Kind):
    """A surfacing's number: an integer >= 0, at most one a step plus the first and the final
    one (``<= t_max + 1``, else ``bad_time``); `nullable`: or null (an event's)."""
    nullable: bool = False


@dataclass(frozen=True)
class NotAfterT(Kind):
    """A mission time: an integer >= 0 not later than the envelope's ``t`` (``bad_time``)."""


@dataclass(frozen=True)
class Boolean(Kind):
    """true or false."""


@dataclass(frozen=True)
class Number(Kind):
    """A finite number."""


@dataclass(frozen=True)
class Position(Kind):
    """``[lon, lat]``, finite, inside the mission's box (``out_of_bounds``)."""


@dataclass(frozen=True)
class Samples(Kind):
    """At most :data:`MAX_SAMPLES` samples ``[origin, seq, t, lon, lat, value]``: origin a robot of
    the mission, seq >= 0, ``t`` not after the envelope's, the position in the box."""


@dataclass(frozen=True)
class Have(Kind):
    """What a robot holds (comms/holdings.py): per origin ``[origin, highest contiguous seq held
    or -1, then first, last of each run held above it]``, origins unique and of the mission, runs
    ascending with a gap of one seq at least before each."""


@dataclass(frozen=True)
class RobotId(Kind):
    """A robot of the mission (``out_of_bounds`` otherwise); `sender`: the envelope's sender."""
    sender: bool = False


@dataclass(frozen=True)
class RobotIds(Kind):
    """A list of robots of the mission; `description` says whom."""
    description: str = ""


@dataclass(frozen=True)
class Link(Kind):
    """``[i, j]``, two robots of the mission, or null."""


@dataclass(frozen=True)
class Text(Kind):
    """A string matching `pattern` (its whole length); `description` words it in a rejection."""
    pattern: str
    description: str


@dataclass(frozen=True)
class Choice(Kind):
    """One of `options` (strings)."""
    options: Options


@dataclass(frozen=True)
class FreeObject(Kind):
    """A JSON object of any structure whose numbers are all finite; `description` says what."""
    description: str = ""


@dataclass(frozen=True)
class Cells(Kind):
    """``{generators: [[lon, lat], ...] or null, ids: [robot id, ...]}``, one generator per id."""


@dataclass(frozen=True)
class Hyper(Kind):
    """The kernel hyperparameters a robot used last: ``signal_std``, 2 ``lengthscales`` and
    ``noise_std``, positive finite numbers, and ``kernel`` (one of `kernels`) unless it is SE."""
    kernels: tuple = KERNELS


@dataclass(frozen=True)
class Endpoints(Kind):
    """At most `max_items` Zenoh endpoint strings of 1..`max_len` characters."""
    max_items: int = MAX_LISTEN
    max_len: int = MAX_ENDPOINT_LEN


COUNT = Integer(Interval(int, 0, INT64_MAX))


def wire(kind: Kind):
    """A body field whose wire form is `kind`."""
    return field(metadata={"wire": kind})


# --------------------------------------------------------------------------- the bodies

class Body:
    """A message body: a frozen dataclass whose fields are the wire's, in the order checked."""
    __slots__ = ()
    type: ClassVar[str]

    def as_dict(self) -> dict:
        """The body as the wire's JSON object (the same values, not copies)."""
        return {name: getattr(self, name) for name in NAMES[self.type]}


@dataclass(frozen=True, slots=True)
class DataBody(Body):
    """Round 1 of a surfacing: where the sender is and its own samples its peers lack."""
    type: ClassVar[str] = "data"
    epoch: int = wire(Epoch())
    final: bool = wire(Boolean())
    pos: list = wire(Position())
    heading: float = wire(Number())
    samples: list = wire(Samples())


@dataclass(frozen=True, slots=True)
class AckBody(Body):
    """Round 2: what the sender holds after merging round 1."""
    type: ClassVar[str] = "ack"
    epoch: int = wire(Epoch())
    pos: list = wire(Position())
    have: list = wire(Have())


@dataclass(frozen=True, slots=True)
class RepairBody(Body):
    """Round 3: samples the addressees lack."""
    type: ClassVar[str] = "repair"
    epoch: int = wire(Epoch())
    to: list = wire(RobotIds("the robots the repair is meant for"))
    samples: list = wire(Samples())


@dataclass(frozen=True, slots=True)
class SyncBody(Body):
    """The reconciliation after the final surfacing: what the sender holds now, and the peers it
    has heard holding exactly that."""
    type: ClassVar[str] = "sync"
    epoch: int = wire(Epoch())
    have: list = wire(Have())
    synced: list = wire(RobotIds("peers last heard holding what the sender holds"))
    to: list = wire(RobotIds("peers whose last sync lacked the samples"))
    samples: list = wire(Samples())


@dataclass(frozen=True, slots=True)
class ReportBody(Body):
    """A robot's final report to the mission runner."""
    type: ClassVar[str] = "report"
    samples_taken: int = wire(COUNT)
    dataset_size: int = wire(COUNT)
    dataset_digest: str = wire(Text(DIGEST_PATTERN, "1-128 lowercase hex digits"))
    hotspot: list = wire(Position())
    final_t: int = wire(NotAfterT())
    alive: bool = wire(Boolean())
    samples: list = wire(Samples())
    pid: int = wire(COUNT)
    inc: int = wire(COUNT)
    fits_not_converged: int = wire(COUNT)
    cells: dict = wire(Cells())
    hyper: dict = wire(Hyper())
    comms: dict = wire(FreeObject("the robot's comms counters and link table"))
    timing: dict = wire(FreeObject("seconds spent per phase"))


@dataclass(frozen=True, slots=True)
class EventBody(Body):
    """A fault, rejection or lifecycle event (a robot's, or the runner's: sender -1)."""
    type: ClassVar[str] = "event"
    kind: str = wire(Choice(Options(EVENT_KINDS)))
    link: list | None = wire(Link())
    epoch: int | None = wire(Epoch(nullable=True))
    detail: dict = wire(FreeObject())


@dataclass(frozen=True, slots=True)
class HelloBody(Body):
    """A robot announcing itself (with a mission key: what makes its liveliness a membership)."""
    type: ClassVar[str] = "hello"
    robot: int = wire(RobotId(sender=True))
    listen: list = wire(Endpoints())


#: type -> its body's dataclass
BODIES: dict[str, type] = {c.type: c for c in (DataBody, AckBody, RepairBody, ReportBody, EventBody,
                                                 HelloBody, SyncBody)}
assert tuple(BODIES) == TYPES
#: type -> ((field name, its Kind), ...) in the order checked
FIELDS: dict[str, tuple[tuple[str, Kind], ...]] = {
    t: tuple((f.name, f.metadata["wire"]) for f in fields(c)) for t, c in BODIES.items()}
#: type -> its body's field names, in the order checked
NAMES: dict[str, tuple[str, ...]] = {t: tuple(name for name, _ in fs) for t, fs in FIELDS.items()}
#: the samples' layout, for the schemas' descriptions
SAMPLE_COLUMNS = samples.COLUMNS
