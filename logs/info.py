"""`info(path)`: what a recording holds, like ``ros2 bag info``, computed from the file alone.

Per-link counts, link ``i->j`` (robot i sends, robot j receives), counted at the receiver as the
live exchange counts them (comms/protocol.py LinkStats), from robot j's records:

* ``sent``: data envelopes from i that reached j: ``/robot/j/rx/data`` records with ``sender`` i;
* ``late``: ``/robot/j/event`` records of kind ``late`` with ``peer`` i;
* ``dropped``: the same for the losing kinds ``drop``, ``partition``, ``blackout``, ``range``;
* ``delivered``: sent - dropped - late (each arrived data envelope gets exactly one outcome);
* ``repaired``: samples relayed by i that were new to j: ``repair`` events with ``peer`` i,
  counting their ``count`` (else ``detail.samples``, else 1).

A file without any robot rx/event channel (the recorder's alone) falls back to the wire: each data
envelope on ``<root>/<mission>/data/i`` counts as sent to every peer j != i (robots 0..N-1, N from
``/mission/config``, else the robots seen), and event envelopes on ``<root>/<mission>/event/j``
(``body`` {kind, link: [i, j]}) give the outcomes. One robot's file gives the links into it; the
merge of all files (logs.reader.merge) the whole table.

Byte counters (``bytes_offered``, ``bytes_delivered``, ``held_back``: what a byte budget let
through, docs/faults.md) are the receiver's own, from robot j's last ``/robot/j/surface``
record (its ``exchange.links``, cumulative; the last one follows the reconciliation), so they
equal summary.json's ``comms.links``; a file without surface records (the recorder's) has none.
"""

from __future__ import annotations

import json
import re

from comms import wire_binary
from logs import schemas
from logs.reader import open_recording

LINK_FIELDS = ("sent", "delivered", "dropped", "late", "repaired")
BYTE_FIELDS = ("bytes_offered", "bytes_delivered", "held_back")
LOSS_KINDS = ("drop", "partition", "blackout", "range")
_ROBOT = re.compile(r"/robot/(0|[1-9][0-9]*)/.+")
_KEY = re.compile(r"[^/].*/[A-Za-z0-9_-]+/[A-Za-z0-9_-]+/(0|[1-9][0-9]*)")  # <root>/<m>/<kind>/<id>


def robot_of(topic: str) -> int | None:
    """The robot id a topic belongs to (``/robot/<id>/...`` or ``<root>/<m>/<kind>/<id>``), else None."""
    m = _ROBOT.fullmatch(topic) or _KEY.fullmatch(topic)
    return int(m.group(1)) if m else None


def _json(data: bytes):
    try:
        return json.loads(data)
    except (ValueError, UnicodeDecodeError):
        return None


def _int(v) -> int | None:
    return v if type(v) is int else None


def _sender(ev: dict) -> int | None:
    """The sending end i of an event's link: ``peer``, else ``link[0]`` or ``detail.link[0]``."""
    if _int(ev.get("peer")) is not None:
        return ev["peer"]
    for link in (ev.get("link"), (ev.get("detail") or {}).get("link") if isinstance(ev.get("detail"), dict) else None):
        if isinstance(link, list) and len(link) == 2 and _int(link[0]) is not None:
            return link[0]
    return None


def _mission_size(rec) -> int | None:
    """N, the number of robots in the recorded ``/mission/config`` (robot and recorder files
    both carry it), else None."""
    for m in rec.messages("/mission/config"):
        cfg = _json(m.data)
        return _int(cfg.get("robots")) if isinstance(cfg, dict) else None
    return None


def _links(rec, robots: list[int], n: int | None) -> dict:
    topics = list(rec.channels)
    rx = [t for t in topics if re.fullmatch(r"/robot/\d+/rx/data", t)]
    ev = [t for t in topics if re.fullmatch(r"/robot/\d+/event", t)]
    wire = not (rx or ev)
    if wire:
        rx = [t for t in topics if _KEY.fullmatch(t) and t.split("/")[-2] == "data"]
        ev = [t for t in topics if _KEY.fullmatch(t) and t.split("/")[-2] == "event"]
    if not (rx or ev):
        return {}
    counts: dict[tuple[int, int], dict[str, int]] = {}

    def bump(i, j, name, k=1):
        if n is not None and (i >= n or j >= n):  # not a link of this fleet (a rogue's key)
            return
        counts.setdefault((i, j), dict.fromkeys(LINK_FIELDS, 0))[name] += k

    peers = list(range(n)) if n else robots
    for m in rec.messages(rx + ev):
        j = robot_of(m.topic)
        obj = _json(m.data) if not wire_binary.is_binary(m.data) else wire_binary.header(m.data)
        if not isinstance(obj, dict):
            continue
        if m.topic in rx:
            if wire:  # published by j: reaches every peer
                for k in peers:
                    if k != j:
                        bump(j, k, "sent")
            elif (i := _int(obj.get("sender"))) is not None and i != j:
                bump(i, j, "sent")
            continue
        if wire:
            obj = obj.get("body")
            if not isinstance(obj, dict):
                continue
            link = obj.get("link")
            if not (isinstance(link, list) and len(link) == 2 and all(_int(x) is not None for x in link)):
                continue
            i, j = link
        else:
            i = _sender(obj)
        kind = obj.get("kind")
        if i is None or i == j:
            continue
        if kind == "late":
            bump(i, j, "late")
        elif kind in LOSS_KINDS:
            bump(i, j, "dropped")
        elif kind == "repair":
            detail = obj.get("detail") if isinstance(obj.get("detail"), dict) else {}
            k = _int(obj.get("count"))
            k = k if k is not None else _int(detail.get("samples"))
            bump(i, j, "repaired", 1 if k is None else max(k, 0))
    for c in counts.values():
        c["delivered"] = c["sent"] - c["dropped"] - c["late"]
    return {f"{i}->{j}": counts[(i, j)] for i, j in sorted(counts)}


def _link_bytes(rec, n: int | None) -> dict:
    """{"i->j": {bytes_offered, bytes_delivered, held_back}} from each robot j's last surface record."""
    last: dict[int, dict] = {}
    topics = [t for t in rec.channels if re.fullmatch(r"/robot/(0|[1-9][0-9]*)/surface", t)]
    for m in rec.messages(topics) if topics else ():
        obj = _json(m.data)
        if isinstance(obj, dict):
            last[robot_of(m.topic)] = obj
    out = {}
    for j, obj in sorted(last.items()):
        ex = obj.get("exchange")
        links = ex.get("links") if isinstance(ex, dict) else None
        for k, v in (links or {}).items() if isinstance(links, dict) else ():
            ends = k.split("->") if isinstance(k, str) else []
            if (len(ends) == 2 and ends[1] == str(j) and ends[0].isdigit() and isinstance(v, dict)
                    and (n is None or int(ends[0]) < n)):
                out[k] = {f: _int(v.get(f)) or 0 for f in BYTE_FIELDS}
    return out


def wire_formats(rec) -> dict[str, int]:
    """Envelopes recorded per wire format ({"binary": n, "json": m}; a format absent is left out)."""
    c = rec.schema_counts
    out = {"binary": c.get(schemas.BINARY_ENVELOPE_NAME, 0), "json": c.get(schemas.ENVELOPE_NAME, 0)}
    return {k: v for k, v in out.items() if v}


def info(path) -> dict:
    """Summary of one recording: ``file``, ``duration_s``, ``message_count``, ``channels``
    {topic: {``count``, ``schema``}}, ``robots`` (ids below the recorded fleet size N),
    ``foreign_ids`` (topic ids at or above N: a rogue peer's keys), ``links`` {"i->j": {sent,
    delivered, dropped, late, repaired, and from robot files bytes_offered, bytes_delivered,
    held_back}} between robots, ``complete`` and ``lost`` {``bytes``,
    ``error``} (from the tolerant reader), ``start_ns``/``end_ns``, ``metadata`` {name: {key:
    value}} and ``attachments`` [{name, media_type, size, log_time_ns}].
    RecordingError for a file that is not MCAP."""
    rec = open_recording(path)
    ids = {r for t in rec.channels if (r := robot_of(t)) is not None}
    n = _mission_size(rec)
    # a topic id outside the configured fleet (a rogue peer's key) is not a robot of this mission
    robots = sorted(ids if n is None else {r for r in ids if r < n})
    return {
        "file": str(path),
        "duration_s": rec.duration_s,
        "message_count": rec.report.messages,
        "channels": {t: {"count": count, "schema": s} for t, (s, count) in sorted(rec.channels.items())},
        "wire": wire_formats(rec),
        "robots": robots,
        "foreign_ids": sorted(ids - set(robots)),
        "links": _with_bytes(_links(rec, robots, n), _link_bytes(rec, n)),
        "complete": rec.report.complete,
        "lost": {"bytes": rec.report.lost_bytes, "error": rec.report.error},
        "start_ns": rec.start_ns,
        "end_ns": rec.end_ns,
        "metadata": rec.metadata,
        "attachments": [{"name": a.name, "media_type": a.media_type, "size": a.size, "log_time_ns": a.log_time_ns}
                        for a in rec.attachments],
    }


def _with_bytes(links: dict, nbytes: dict) -> dict:
    for k, v in nbytes.items():
        links.setdefault(k, dict.fromkeys(LINK_FIELDS, 0)).update(v)
    return dict(sorted(links.items(), key=lambda kv: tuple(int(x) for x in kv[0].split("->"))))


def _table(header: list[str], rows: list[list], left=(0,), indent: str = "  ") -> list[str]:
    """Text columns (``left``) left-aligned, the rest (numbers) right-aligned."""
    cells = [header] + [[str(c) for c in r] for r in rows]
    widths = [max(len(r[k]) for r in cells) for k in range(len(header))]
    return [indent + "  ".join(c.ljust(w) if k in left else c.rjust(w)
                               for k, (c, w) in enumerate(zip(r, widths))).rstrip() for r in cells]


def format_info(d: dict) -> str:
    """`info`'s dict as a human-readable block (``ros2 bag info`` style)."""
    lost = d["lost"]
    state = "yes" if d["complete"] else f"no, {lost['bytes']} bytes lost ({lost['error']})"
    lines = [
        f"File:       {d['file']}",
        f"Complete:   {state}",
        f"Duration:   {d['duration_s']:.3f} s",
        f"Messages:   {d['message_count']}",
        f"Robots:     {', '.join(map(str, d['robots'])) or '-'}",
    ]
    if d.get("foreign_ids"):
        lines.append(f"Not robots: {', '.join(map(str, d['foreign_ids']))} (topic ids outside the configured fleet)")
    if d.get("wire"):
        lines.append("Wire:       " + ", ".join(f"{k} ({v} envelopes)" for k, v in d["wire"].items()))
    lines.append(f"Channels:   {len(d['channels'])}")
    if d["channels"]:
        lines += _table(["topic", "schema", "count"],
                        [[t, c["schema"], c["count"]] for t, c in d["channels"].items()], left=(0, 1))
    if d["links"]:
        lines.append("Links:")
        cols = [*LINK_FIELDS, *(f for f in BYTE_FIELDS if any(f in v for v in d["links"].values()))]
        lines += _table(["link", *cols], [[k, *(v.get(f, "-") for f in cols)] for k, v in d["links"].items()])
    meta = d.get("metadata") or {}
    lines.append(f"Metadata:   {len(meta)}")
    for name, kv in sorted(meta.items()):
        lines.append(f"  {name}")
        for k, v in sorted(kv.items()):
            v = " ".join(str(v).split())
            lines.append(f"    {k}: {v if len(v) <= 100 else v[:97] + '...'}".rstrip())
    atts = d.get("attachments") or []
    lines.append(f"Attachments: {len(atts)}")
    if atts:
        lines += _table(["name", "media type", "bytes"], [[a["name"], a["media_type"], a["size"]] for a in atts],
                        left=(0, 1))
    return "\n".join(lines)
