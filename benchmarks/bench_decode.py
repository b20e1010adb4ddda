"""CPU per decode (comms.codec.decode) of typical round messages, beside the machine's baseline.

    python -m benchmarks.bench_decode [--reps N]

Data messages of 5 and 100 samples and an ack of 4 origins, in both wire formats; each figure is
the best of 5 runs of N decodes (process time), in microseconds (docs/notes/messages-spec.md).
"""
from __future__ import annotations

import argparse
import json
import time

from benchmarks.baseline import baseline_s
from comms.codec import decode, encode

MISSION = "m-bench"
BOX = (-155.5, -129.5, 9.0, 35.0)


def _rows(n: int) -> list:
    return [[1, i, 1 + i % 100, -140.0 + (i % 50) * 0.1, 20.0 + (i % 30) * 0.1, 0.5 + i * 1e-3] for i in range(n)]


def messages() -> list[tuple[str, bytes]]:
    out = []
    for wire in ("binary", "json"):
        for n in (5, 100):
            body = {"epoch": 3, "final": False, "pos": [-140.1, 20.2], "heading": 0.7, "samples": _rows(n)}
            out.append((f"{wire} data {n}", encode("data", body, mission=MISSION, sender=1, inc=0, ctr=5, t=120,
                                                   wire=wire)))
        ack = {"epoch": 3, "pos": [-140.1, 20.2], "have": [[o, 100] for o in range(4)]}
        out.append((f"{wire} ack", encode("ack", ack, mission=MISSION, sender=1, inc=0, ctr=6, t=120, wire=wire)))
    return out


def per_decode_us(raw: bytes, reps: int) -> float:
    best = float("inf")
    for _ in range(5):
        t0 = time.process_time()
        for _ in range(reps):
            decode(raw, mission=MISSION, robots=4, bounds=BOX, t_max=130)
        best = min(best, (time.process_time() - t0) / reps)
    return round(best * 1e6, 2)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--reps", type=int, default=2000, help="decodes per run (default %(default)s)")
    a = ap.parse_args()
    before = baseline_s()
    us = {name: per_decode_us(raw, a.reps) for name, raw in messages()}
    print(json.dumps({"baseline_s": [round(before, 3), round(baseline_s(), 3)], "decode_us": us}, indent=1))


if __name__ == "__main__":
    main()
