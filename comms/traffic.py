"""What a robot's endpoint sent and received: the counters behind summary.json's `comms` block.

Shared by the Zenoh link (comms/link.py) and the in-memory endpoint (comms/memnet.py), so both
worlds count alike. Received round envelopes (data, ack, repair) are counted per surfacing
(`epoch` in their body): a snapshot taken at the end of surfacing e (`counters(upto=e)`, what a
robot's log keeps, and all that is known of a robot that died after e) then holds exactly the
messages of surfacings up to e, however early a faster peer's next-surfacing messages arrived.
Rejected messages and every other kind are counted on arrival.
"""

from __future__ import annotations

from collections import Counter


class Traffic:
    def __init__(self):
        self.messages_sent = self.bytes_sent = 0
        self.rejected: Counter = Counter()
        self._rx: dict[int | None, list[int]] = {}  # epoch (None: none) -> [messages, bytes]

    def sent(self, raw: bytes) -> None:
        self.messages_sent += 1
        self.bytes_sent += len(raw)

    def received(self, raw: bytes, epoch: int | None = None, rejected: str | None = None) -> None:
        """One message arrived: an accepted one of surfacing `epoch` (None: not a round
        message), or one rejected for the reason `rejected` (always counted on arrival)."""
        if rejected is not None:
            self.rejected[rejected] += 1
            epoch = None
        c = self._rx.setdefault(epoch, [0, 0])
        c[0] += 1
        c[1] += len(raw)

    def counters(self, upto: int | None = None) -> dict:
        """summary.json's per-robot counters; with `upto`, received round messages of surfacings
        after `upto` are left out (see the module docstring)."""
        got = [c for e, c in self._rx.items() if upto is None or e is None or e <= upto]
        return {"messages_sent": self.messages_sent, "messages_received": sum(c[0] for c in got),
                "bytes_sent": self.bytes_sent, "bytes_received": sum(c[1] for c in got),
                "rejected": dict(self.rejected)}
