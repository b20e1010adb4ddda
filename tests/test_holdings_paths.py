"""comms/holdings.py's shortcuts (gap-free unions, nothing lacking) answer exactly as the general
rules do: random holdings with and without runs above their prefixes, against the definitions."""

import random

from comms.holdings import Holdings


def _held(h: Holdings, o: int, upto: int) -> set:
    return {s for s in range(upto) if h.holds(o, s)}


def _random(rng: random.Random, origins: int, gaps: bool) -> Holdings:
    held = {}
    for o in range(origins):
        top = rng.randint(-1, 40)
        seqs = set(range(top + 1))
        if gaps and rng.random() < 0.5:
            seqs |= {s for s in range(top + 2, 60) if rng.random() < 0.3}
        held[o] = sorted(seqs)
    return Holdings.of(held, origins=range(origins))


def test_unions_and_lacking_follow_their_definitions():
    rng = random.Random(5)
    for trial in range(400):
        n = rng.randint(1, 12)
        a, b = _random(rng, n, gaps=trial % 2 == 0), _random(rng, rng.randint(1, n), gaps=trial % 3 == 0)
        m = a.merged(b)
        for o in range(n):
            assert _held(m, o, 70) == _held(a, o, 70) | _held(b, o, 70), (trial, o)
        assert m == Holdings.of({o: sorted(_held(m, o, 70)) for o in range(n)}, origins=range(n))
        for o in range(n):
            seqs = rng.sample(range(70), rng.randint(0, 30))
            want = [s for s in seqs if not a.holds(o, s)]
            assert a.lacking(o, seqs) == want
            assert a.lacking(o, tuple(seqs)) == want
            prefix = list(range(a.prefix(o) + 1))
            assert a.lacking(o, prefix) == []
