"""The mission's Zenoh key space: everything lives under ``hotspot/<mission>/``.

=====================  ==========================================================
key                    what is there
=====================  ==========================================================
``data/<id>``          robot ``id``'s surfacing data (``data`` envelopes)
``ack/<id>``           what robot ``id`` holds (``ack`` envelopes)
``repair/<id>``        samples robot ``id`` resends for peers that lack them
``report/<id>``        robot ``id``'s final report
``event/<id>``         fault, rejection and lifecycle events of robot ``id``
                       (``event/-1`` is the mission runner's)
``hello/<id>``         robot ``id`` announcing itself when it joins
``alive/<id>``         liveliness token of robot ``id``
``recorder/alive``     liveliness token of the recorder
``run/alive``          liveliness token of the mission runner
``config``             queryable answering with the mission configuration
=====================  ==========================================================

Ids are written in canonical decimal (no sign except ``-1``, no leading zeros), so one
robot has exactly one key per kind. The mission name becomes a key-expression chunk, so it
is restricted to 1-64 characters of ``[A-Za-z0-9_-]``: no ``/``, ``*``, ``$``, ``#`` or ``?``
can reach Zenoh from a user's ``--mission``. ``root`` defaults to ``hotspot``; replay may
publish under a root of its own (for example ``replay/hotspot``).
"""

from __future__ import annotations

import re

from comms.errors import CommsInputError

ROOT = "hotspot"

#: kinds that take a robot id: ``hotspot/<mission>/<kind>/<id>``
ID_KINDS = ("data", "ack", "repair", "report", "report_ack", "event", "hello", "alive", "sync", "lost")
#: kinds without an id; the kind is the rest of the key after the mission
SINGLE_KINDS = ("recorder/alive", "run/alive", "config")
#: the mission runner's id; only ``event`` keys may carry it
RUNNER_ID = -1

_NAME = re.compile(r"[A-Za-z0-9_-]{1,64}")
_CHUNK = re.compile(r"[A-Za-z0-9_-]+")
_ID = re.compile(r"0|[1-9][0-9]{0,17}|-1")


def validate_mission_name(name: object) -> str:
    """Return ``name`` if it is 1-64 characters of ``[A-Za-z0-9_-]``, else raise CommsInputError."""
    if not isinstance(name, str) or _NAME.fullmatch(name) is None:
        raise CommsInputError(
            f"mission name must be 1-64 characters of A-Z a-z 0-9 _ -, got {name!r:.80}"
        )
    return name


def _validate_root(root: str) -> str:
    if not isinstance(root, str) or not all(_CHUNK.fullmatch(c) for c in root.split("/")):
        raise ValueError(f"key root must be '/'-separated chunks of A-Z a-z 0-9 _ -, got {root!r:.80}")
    return root


def _validate_rid(kind: str, rid: object) -> int:
    if type(rid) is not int:
        raise ValueError(f"key kind {kind!r} needs an integer robot id, got {rid!r:.40}")
    if rid < 0 and not (kind == "event" and rid == RUNNER_ID):
        raise ValueError(f"robot id must be >= 0 (or -1 for the runner's events), got {rid}")
    return rid


def key(mission: str, kind: str, rid: int | None = None, *, root: str = ROOT) -> str:
    """The key ``<root>/<mission>/<kind>[/<rid>]``; raises ValueError on a bad name, kind or id."""
    validate_mission_name(mission)
    _validate_root(root)
    if kind in ID_KINDS:
        return f"{root}/{mission}/{kind}/{_validate_rid(kind, rid)}"
    if kind in SINGLE_KINDS:
        if rid is not None:
            raise ValueError(f"key kind {kind!r} takes no robot id, got {rid!r:.40}")
        return f"{root}/{mission}/{kind}"
    raise ValueError(f"unknown key kind {kind!r:.40}; expected one of {ID_KINDS + SINGLE_KINDS}")


def kind_wildcard(mission: str, kind: str, *, root: str = ROOT) -> str:
    """``<root>/<mission>/<kind>/*``: every robot's key of one id kind (e.g. all ``alive`` tokens)."""
    validate_mission_name(mission)
    _validate_root(root)
    if kind not in ID_KINDS:
        raise ValueError(f"kind_wildcard needs an id kind {ID_KINDS}, got {kind!r:.40}")
    return f"{root}/{mission}/{kind}/*"


def mission_wildcard(mission: str, *, root: str = ROOT) -> str:
    """``<root>/<mission>/**``: the whole key space of one mission (what the recorder subscribes to)."""
    validate_mission_name(mission)
    _validate_root(root)
    return f"{root}/{mission}/**"


def parse_key(key_expr: object, *, root: str = ROOT) -> tuple[str, str, int | None] | None:
    """``(mission, kind, rid or None)`` for a key of the space, ``None`` for anything else.

    Never raises on its input: foreign keys, wildcards, non-canonical ids and non-strings all
    give ``None``.
    """
    _validate_root(root)
    if not isinstance(key_expr, str):
        return None
    prefix = root + "/"
    if not key_expr.startswith(prefix):
        return None
    parts = key_expr[len(prefix):].split("/")
    if len(parts) < 2 or _NAME.fullmatch(parts[0]) is None:
        return None
    mission, rest = parts[0], parts[1:]
    if len(rest) == 2 and rest[0] in ID_KINDS and _ID.fullmatch(rest[1]):
        rid = int(rest[1])
        if rid == RUNNER_ID and rest[0] != "event":
            return None
        return mission, rest[0], rid
    tail = "/".join(rest)
    if tail in SINGLE_KINDS:
        return mission, tail, None
    return None
