"""Wire bytes of each envelope in both formats: the fixed bytes per envelope, the marginal bytes
per sample in a 100-sample data message, and the smallest useful byte budget (docs/messages.md).

    python -m benchmarks.wire_sizes [--robots 4] [--json]

Messages are built as a robot builds them (a fresh mission name of 10 characters, counters and
times of a 130-step mission's last surfacing, positions with full float64 digits), unsigned and
signed with a key.
"""

from __future__ import annotations

import argparse
import json
import math

from comms import codec, keys
from comms.sizes import ack_bound

MISSION = "m-1a2b3c4d"


def sizes(robots: int = 4) -> dict:
    out = {}
    for wire in ("json", "binary"):
        for signed in (False, True):
            key = b"k" * 32 if signed else None

            def enc(kind, body, ctr=4321, t=130):
                return len(codec.encode(kind, body, mission=MISSION, sender=2, inc=0, ctr=ctr, t=t, wire=wire,
                                           key=key, key_expr=keys.key(MISSION, kind, 2) if signed else None))
            pos = [-140.12345678901234, 20.987654321098765]
            rows = [[2, 30 + i, 31 + i, -150.0 + i * 0.123456789012345, 20.0 + math.sin(i) / 7,
                     0.5 + math.cos(i) / 3] for i in range(100)]
            data = {"epoch": 13, "final": False, "pos": pos, "heading": 0.7853981633974483}
            d0, d100 = enc("data", dict(data, samples=[])), enc("data", dict(data, samples=rows))
            ack = enc("ack", {"epoch": 13, "pos": pos, "have": [[o, 129] for o in range(robots)]})
            rep = enc("repair", {"epoch": 13, "samples": [], "to": []})
            env = codec.decode(codec.encode("data", dict(data, samples=rows[:1]), mission=MISSION, sender=2,
                                            inc=0, ctr=4321, t=130, wire=wire, key=key,
                                            key_expr=keys.key(MISSION, "data", 2) if signed else None),
                               mission=MISSION, robots=robots, bounds=(-155.5, -129.5, 9, 35), t_max=130,
                               key=key, key_expr=keys.key(MISSION, "data", 2) if signed else None)
            bound = ack_bound(env, robots)
            per = (d100 - d0) / 100
            out[f"{wire}{'-signed' if signed else ''}"] = {
                "data_fixed": d0, "per_sample": per, "ack": ack, "ack_bound": bound, "repair_empty": rep,
                # a data envelope, room for its ack, one sample: the least that moves a sample
                "smallest_useful_budget": d0 + bound + math.ceil(per)}
    return out


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robots", type=int, default=4)
    p.add_argument("--json", action="store_true")
    a = p.parse_args(argv)
    s = sizes(a.robots)
    if a.json:
        print(json.dumps(s, indent=1))
        return
    cols = ["data_fixed", "per_sample", "ack", "ack_bound", "repair_empty", "smallest_useful_budget"]
    print(f"{'format':16}" + "".join(f"{c:>24}" for c in cols))
    for k, v in s.items():
        print(f"{k:16}" + "".join(f"{v[c]:>24}" for c in cols))


if __name__ == "__main__":
    main()
