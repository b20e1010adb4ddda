"""Sizes of a mission's finished recordings, per compression, and what fills a robot log.

    python benchmarks/recording_sizes.py                       # this checkout: none and zstd
    python benchmarks/recording_sizes.py --before /work/main   # and a checkout with the code before
    python benchmarks/recording_sizes.py --json

Each checkout runs the same mission (`hotspot run --in-process --seed 3`, the defaults: 4 robots,
budget 130, 14 surfacings counting t = 0) with `--compression none` and `--compression zstd`, its
own code on PYTHONPATH; sizes are those of the finished files (`stat`). Then, for robot-0.mcap of
each zstd run, every topic's payload bytes and what zstd (level 3) makes of that topic's payloads
alone, so the table says what dominates a file, and what zstd makes of its grids' values at 23
(float32 as it is), 16, 13 and 10 mantissa bits. Missions are deterministic (same seed, same
science), so the runs differ only by how they record. Results: docs/notes/recording-compression.md.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))  # this checkout's readers (logs/grid_pb.py), not an installed copy
MISSION = ["--in-process", "--seed", "3"]


def run(root: Path, compression: str, out: Path) -> dict[str, int]:
    env = dict(os.environ, PYTHONPATH=str(root))
    cmd = [sys.executable, "-m", "agents.cli", "run", *MISSION, "--compression", compression,
           "--json", "--out", str(out)]
    p = subprocess.run(cmd, cwd=root, env=env, capture_output=True, text=True)
    if p.returncode != 0:
        raise SystemExit(f"recording_sizes: {' '.join(cmd)} in {root} exited {p.returncode}: {p.stderr[-500:]}")
    return {f.name: f.stat().st_size for f in sorted(out.glob("*.mcap"))}


def topics(path: Path) -> dict[str, tuple[int, int, int]]:
    """{topic: (messages, payload bytes, zstd-3 bytes of the payloads alone)}, largest first."""
    import zstandard

    from logs.reader import open_recording

    by: dict[str, list[bytes]] = {}
    for m in open_recording(path).messages():
        by.setdefault(m.topic, []).append(bytes(m.data))
    z = zstandard.ZstdCompressor(level=3)
    rows = {t: (len(v), sum(map(len, v)), len(z.compress(b"".join(v)))) for t, v in by.items()}
    return dict(sorted(rows.items(), key=lambda kv: -kv[1][1]))


def grid_bits(path: Path, bits=(23, 16, 13, 10)) -> dict[int, int]:
    """zstd-3 bytes of all the posterior grids' float32 values of a robot log (concatenated),
    rounded to each number of mantissa bits (23: as float32 is): what the rounding buys."""
    import base64

    import numpy as np
    import zstandard

    from logs import grid_pb
    from logs.reader import open_recording

    grids = [np.frombuffer(base64.b64decode(grid_pb.load(m.schema_name, m.data)["data"]), "<f4")
             for m in open_recording(path).messages() if m.schema_name == grid_pb.SCHEMA_NAME]
    z = zstandard.ZstdCompressor(level=3)
    out = {b: len(z.compress(b"".join(grid_pb.round_mantissa(g, b).tobytes() for g in grids))) for b in bits}
    return {"values_bytes": sum(g.nbytes for g in grids)} | out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--before", type=Path, default=None, help="a checkout with the code before (e.g. /work/main)")
    ap.add_argument("--json", action="store_true", help="print the figures as JSON")
    a = ap.parse_args(argv)
    roots = {"after": ROOT} | ({"before": a.before.resolve()} if a.before else {})
    res: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        for label, root in roots.items():
            for c in ("none", "zstd"):
                out = Path(tmp) / f"{label}-{c}"
                res[f"{label}/{c}"] = {"files": run(root, c, out)}
                if c == "zstd":
                    res[f"{label}/{c}"]["robot-0 topics"] = topics(out / "robot-0.mcap")
                    res[f"{label}/{c}"]["robot-0 grid bits"] = grid_bits(out / "robot-0.mcap")
    for k, v in res.items():
        v["total"] = sum(v["files"].values())
    if a.json:
        print(json.dumps(res, indent=2))
        return 0
    base = res.get("before/none", res["after/none"])["total"]
    for k, v in res.items():
        print(f"{k:12s} total {v['total']:>11,}  ({base / v['total']:.2f}x smaller than "
              f"{'before' if 'before/none' in res else 'after'}/none)")
        for name, size in v["files"].items():
            print(f"    {name:16s} {size:>11,}")
    for k, v in res.items():
        if "robot-0 topics" in v:
            print(f"{k}: robot-0.mcap by topic (messages, payload bytes, zstd-3 of the payloads alone)")
            for t, (n, raw, z) in v["robot-0 topics"].items():
                print(f"    {t:24s} {n:5d} {raw:>11,} {z:>11,}")
            g = v["robot-0 grid bits"]
            print(f"{k}: robot-0's grid values ({g['values_bytes']:,} float32 bytes), zstd-3 by mantissa bits kept: "
                  + ", ".join(f"{b}: {n:,}" for b, n in g.items() if b != "values_bytes"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
