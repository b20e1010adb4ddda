"""What an envelope's bytes cost: per sample (a byte budget keeps a prefix of a message's samples)
and at most for the ack that follows a data message (the room a byte budget leaves for it)."""

from __future__ import annotations

import json

from comms import wire_binary
from comms.codec import Envelope, encode, wire_format
from comms.spec import AckBody

#: the types whose body carries samples
_WITH_SAMPLES = frozenset({"data", "repair", "report", "sync"})
#: a number whose JSON text is as long as any float's (the sign, 17 digits, the point, e-100)
_LONGEST_FLOAT = -1.2345678901234567e-100
#: counters an ack may be ahead of the data before it (the events published in between)
_CTR_SLACK = 1000


def sample_costs(env: Envelope) -> tuple[int, list[int]]:
    """``(fixed, costs)`` of an accepted envelope: the wire bytes that are not its samples', and
    each sample's, in message order, so that ``fixed + sum(costs[:k])`` is the size of the message
    cut after its first k samples (a byte budget keeps such a prefix). In JSON a sample costs its
    text and the comma before it (none before the first); an ack has no samples."""
    raw = env.raw
    if wire_binary.is_binary(raw):
        return wire_binary.sample_costs(raw)
    rows = env.body.samples if env.type in _WITH_SAMPLES else None
    if not rows:
        return len(raw), []
    dumps = json.dumps
    costs = [len(dumps(r, separators=(",", ":"))) + 1 for r in rows]
    costs[0] -= 1
    return len(raw) - sum(costs), costs


def ack_bound(data: Envelope, n_robots: int, have: list | None = None) -> int:
    """An upper bound on the wire bytes of the ack that follows ``data`` from the same sender at the
    same surfacing, in the same format, signed alike: every origin listed with a seq up to the
    data's ``t`` (a robot takes at most one sample a step; -1 written as long as 10) and no run above it, a position as long
    as a float can be, the counter up to :data:`_CTR_SLACK` ahead. A byte budget leaves this much
    room for the ack. With `have` (a have list with runs, comms/holdings.py): the same bound for
    an ack listing that (the protocol lists only the runs that keep its ack within the first)."""
    raw = data.raw
    binary = wire_binary.is_binary(raw)
    body = AckBody(epoch=data.body.epoch, pos=[_LONGEST_FLOAT, _LONGEST_FLOAT],
                   have=[[o, max(data.t, 10)] for o in range(n_robots)] if have is None else have)  # "-1" is as long as "10"
    size = len(encode("ack", body, mission=data.mission, sender=data.sender, inc=data.inc,
                      ctr=data.ctr + _CTR_SLACK, t=data.t, check=False, wire=wire_format(raw)))
    if binary:
        return size + (wire_binary.SIG_LEN if raw[2] & 1 else 0)
    return size + (len(',"sig":""') + 64 if raw.endswith(b'"}') and b',"sig":"' in raw[-80:] else 0)
