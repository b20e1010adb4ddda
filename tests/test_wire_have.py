"""An ack's have list through the binary wire: the inline reading of plain entries
(comms/wire_binary.py `_read_have`) and the general one of entries with runs give back what was
sent, in any mix, with one- and two-byte seqs; a cut or overlong varint is still a rejection."""

import random

from comms.codec import Rejected, decode, encode
from field.box import PAPER_BOX


def _ack(have):
    return encode("ack", {"epoch": 3, "pos": [-140.0, 20.0], "have": have}, mission="m-1", sender=0, inc=0,
                  ctr=1, t=30, wire="binary")


def test_have_lists_round_trip_and_cuts_are_rejected():
    rng = random.Random(9)
    for trial in range(300):
        n = rng.randint(0, 64)
        have = []
        for o in rng.sample(range(64), n):
            top = rng.choice([-1, 0, 5, 126, 127, 128, 200, 16382, 16383, 20000])
            entry = [o, top]
            if rng.random() < 0.3:
                a = top + 2
                for _ in range(rng.randint(1, 3)):
                    b = a + rng.randint(0, 3)
                    entry += [a, b]
                    a = b + 2 + rng.randint(0, 200)
            have.append(entry)
        raw = _ack(have)
        env = decode(raw, mission="m-1", robots=64, bounds=PAPER_BOX, t_max=130, strict=True)
        assert not isinstance(env, Rejected), env
        assert env.body.have == have
        cut = raw[:rng.randint(len(raw) - 3 * len(have) - 2, len(raw) - 1)] if have else raw[:-1]
        assert isinstance(decode(cut, mission="m-1", robots=64, bounds=PAPER_BOX, t_max=130), Rejected)
