"""The replay guard: a sender's messages are fresh once, and never from an older incarnation."""

from __future__ import annotations


class ReplayGuard:
    """Rejects replayed and stale messages per sender from ``(inc, ctr)``.

    A sender's state is its newest incarnation and, within it, the highest counter seen plus a
    bitmap of the ``window`` counters below it (RFC 4303's anti-replay window): a counter already
    seen, or older than the window, is ``'replayed'``; an older incarnation is
    ``'stale_incarnation'``; a newer incarnation resets the state. The window lets messages that
    Zenoh reorders across key expressions (it orders per key only) through exactly once;
    ``window=0`` accepts only strictly increasing counters.
    """

    def __init__(self, window: int = 256):
        if type(window) is not int or window < 0:
            raise ValueError(f"window must be a non-negative integer, got {window!r:.40}")
        self.window = window
        self._state: dict[int, tuple[int, int, int]] = {}  # sender -> (inc, highest ctr, bitmap)

    def check(self, env) -> str | None:
        """``None`` (and remember ``env``, an accepted comms.codec.Envelope) if it is fresh, else
        ``'replayed'`` or ``'stale_incarnation'``."""
        s, inc, ctr = env.sender, env.inc, env.ctr
        cur = self._state.get(s)
        if cur is None or inc > cur[0]:
            self._state[s] = (inc, ctr, 1)
            return None
        cinc, top, bits = cur
        if inc < cinc:
            return "stale_incarnation"
        if ctr > top:
            bits = ((bits << (ctr - top)) | 1) & ((1 << (self.window + 1)) - 1) if ctr - top <= self.window else 1
            self._state[s] = (inc, ctr, bits)
            return None
        age = top - ctr
        if age > self.window or (bits >> age) & 1:
            return "replayed"
        self._state[s] = (inc, top, bits | (1 << age))
        return None

    def incarnation(self, sender: int) -> int | None:
        """The newest incarnation seen from ``sender``, or ``None``."""
        cur = self._state.get(sender)
        return None if cur is None else cur[0]
