"""Real link cuts at random moments of a two-host mission: 30 seeded schedules (root).

    nice -n 10 python benchmarks/random_cuts.py [--n 30] [--first-seed 100] [--max-length 60] [--out FILE.json]

Each schedule (tools/random_cuts.py: `draw(seed)`) cuts host b's link in the join, between
surfacings, during the final surfacing or while the robots reconcile and report, for 1 s to
`--max-length` s (beyond the remote deadline included), in a fresh two-namespace lab (the README's
`--external 2 3` layout, lease 3 s, `--barrier-timeout 2`, budget 40). Prints one line per
schedule (what was predicted, what happened, whether they match) and writes every outcome to
`--out` (default benchmarks/random_cuts.json). The machine's same-run baseline
(benchmarks/baseline.py) is printed beside the wall times. Exit 0 when every outcome matched its
prediction, 1 otherwise.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from baseline import baseline_s  # noqa: E402  (benchmarks/baseline.py)
from tools import random_cuts  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="random_cuts.py")
    ap.add_argument("--n", type=int, default=30)
    ap.add_argument("--first-seed", type=int, default=100)
    ap.add_argument("--max-length", type=float, default=60.0)
    ap.add_argument("--out", default=str(Path(__file__).with_suffix(".json")))
    a = ap.parse_args(argv)
    base0 = baseline_s()
    rows = []
    for seed in range(a.first_seed, a.first_seed + a.n):
        s = random_cuts.draw(seed, lengths=(1.0, a.max_length))
        t0 = time.perf_counter()
        with tempfile.TemporaryDirectory(prefix="cuts-") as d:
            o = random_cuts.run(s, Path(d))
        o["bench_s"] = round(time.perf_counter() - t0, 1)
        o["mismatch"] = random_cuts.check(o) if o["cut"] else ["the mission ended before the moment of the cut"]
        rows.append(o)
        ok = "as predicted" if not o["mismatch"] else "MISMATCH: " + "; ".join(o["mismatch"])
        print(f"{s}: predicted {o['predicted']}; runner exit {o['run_exit']}, robots {o['robot_exits']}, "
              f"lost {o.get('lost')}, digests {o.get('digests')}, sizes {o.get('sizes')}, {o['bench_s']} s: {ok}",
              flush=True)
        Path(a.out).write_text(json.dumps({"baseline_s": [base0], "outcomes": rows}, indent=1) + "\n")
    base1 = baseline_s()
    Path(a.out).write_text(json.dumps({"baseline_s": [base0, base1], "outcomes": rows}, indent=1) + "\n")
    bad = [o for o in rows if o["mismatch"]]
    print(f"{len(rows) - len(bad)} of {len(rows)} as predicted; baseline {base0:.2f} s before, {base1:.2f} s after; "
          f"wrote {a.out}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
