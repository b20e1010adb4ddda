"""What one robot holds of every origin's samples, exactly: the have-vector and the runs above it.

A sample is named by (origin, seq), seq = 0, 1, 2, ... in the order its origin took it. Without
byte budgets every copy of a sample extends its holder's contiguous prefix, so the have-vector
(per origin, the highest seq h such that 0..h are all held; -1 for none) describes a dataset
exactly. A byte budget breaks that: a receiver keeps a prefix of each message *in the order the
sender packed it* (comms/send_order.py; own samples presumed delivered go last), so a robot may
hold seqs 0..4 and 7..9 of an origin. Then two robots with equal have-vectors may hold different
datasets, and "the lowest-id holder of everything up to seq s" may not exist although every
sample is held by someone.

:class:`Holdings` is the exact description: per origin the contiguous prefix ``top[o]`` and the
set ``above[o]`` of seqs held above ``top[o] + 1`` (never containing ``top[o] + 1``, which would
extend the prefix). On the wire (the ``have`` of an ack or a sync, comms/spec.py) an origin is
``[origin, top]`` when nothing is held above its prefix, as before, and ``[origin, top, a1, b1,
a2, b2, ...]`` with the inclusive runs a1..b1, a2..b2 held above it otherwise (ascending, each
starting at least two past the end of the one before: a gap of one seq at least). Gap-free
datasets are therefore written exactly as plain have-vectors are.
"""

from __future__ import annotations

from dataclasses import dataclass, field


def runs(seqs) -> list[tuple[int, int]]:
    """The maximal inclusive runs (a, b) of consecutive integers in `seqs`, ascending."""
    out: list[list[int]] = []
    for s in sorted(set(seqs)):
        if out and s == out[-1][1] + 1:
            out[-1][1] = s
        else:
            out.append([s, s])
    return [(a, b) for a, b in out]


@dataclass
class Holdings:
    """Exactly which samples of each origin a robot holds (module docstring).

    `top`: origin -> highest contiguous seq (-1 or absent: none); `above`: origin -> the seqs held
    above ``top + 1``. Origins absent from both hold nothing. Equality is equality of datasets."""

    top: dict[int, int] = field(default_factory=dict)
    above: dict[int, frozenset] = field(default_factory=dict)

    @classmethod
    def of(cls, held: dict[int, "list[int] | set[int]"], origins=()) -> "Holdings":
        """The holdings of a dataset given as origin -> its seqs (`origins`: listed even if empty)."""
        top, above = {int(o): -1 for o in origins}, {}
        for o, seqs in held.items():
            rs = runs(seqs)
            h = rs[0][1] if rs and rs[0][0] == 0 else -1
            top[int(o)] = h
            rest = {s for a, b in rs for s in range(a, b + 1) if s > h}
            if rest:
                above[int(o)] = frozenset(rest)
        return cls(top, above)

    @classmethod
    def from_wire(cls, entries) -> "Holdings":
        """From a checked ``have`` list ([origin, top, a1, b1, ...] per origin)."""
        top, above = {}, {}
        for o, h, *rs in entries:
            top[int(o)] = int(h)
            if rs:
                above[int(o)] = frozenset(s for a, b in zip(rs[::2], rs[1::2]) for s in range(int(a), int(b) + 1))
        return cls(top, above)

    def wire(self) -> list[list[int]]:
        """The ``have`` list, sorted by origin (module docstring)."""
        out = []
        for o in sorted(set(self.top) | set(self.above)):
            entry = [o, self.top.get(o, -1)]
            for a, b in runs(self.above.get(o, ())):
                entry += [a, b]
            out.append(entry)
        return out

    def holds(self, o: int, s: int) -> bool:
        return s <= self.top.get(o, -1) or s in self.above.get(o, ())

    def holds_all(self, o: int, seqs) -> bool:
        return all(self.holds(o, s) for s in seqs)

    def lacking(self, o: int, seqs) -> list[int]:
        """Of `seqs` (of origin `o`), those not held, in the order given."""
        h, ab = self.top.get(o, -1), self.above.get(o, ())
        if not ab and type(seqs) is list and (not seqs or max(seqs) <= h):
            return []  # the common answer, found at C speed: everything is within the prefix
        return [s for s in seqs if s > h and s not in ab]

    def prefix(self, o: int) -> int:
        """The have-vector's entry: the highest contiguous seq of `o` held (-1: none)."""
        return self.top.get(o, -1)

    def merged(self, other: "Holdings") -> "Holdings":
        """The union (what a peer is known to hold only grows within an incarnation)."""
        origins = set(self.top) | set(self.above) | set(other.top) | set(other.above)
        if not self.above and not other.above:  # gap-free on both sides: the union is the larger prefix
            st, ot = self.top, other.top
            return Holdings({o: max(st.get(o, -1), ot.get(o, -1)) for o in origins}, {})
        held = {}
        for o in origins:
            hi = max(self.top.get(o, -1), other.top.get(o, -1))
            extra = {s for s in self.above.get(o, frozenset()) | other.above.get(o, frozenset()) if s > hi}
            held[o] = (hi, extra)
        top, above = {}, {}
        for o, (hi, extra) in held.items():
            while hi + 1 in extra:  # runs above the prefix that now join it
                hi += 1
                extra.discard(hi)
            top[o] = hi
            if extra:
                above[o] = frozenset(extra)
        return Holdings(top, above)

    def _key(self):
        return ({o: h for o, h in self.top.items() if h >= 0} | {o: self.top.get(o, -1) for o in self.above},
                {o: a for o, a in self.above.items() if a})

    def __eq__(self, other) -> bool:
        if not isinstance(other, Holdings):
            return NotImplemented
        return self._key() == other._key()
