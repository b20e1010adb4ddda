"""Lloyd's partition, compiled against numpy: per repartition, and in a 4-robot trial.

    python benchmarks/bench_lloyd.py [--repeats 5] [--json]

Per fleet size k (4, 8, 16, 32): the CPU of one `partition.generators("lloyd", ...)` on the
130 x 130 grid (random positions, a smooth UCB-like map, seeded), through the compiled iteration
(agents/planning/lloyd_kernel.py) and through the numpy path, alternated in the same run, and
whether both gave the same bits. Then a 4-robot, budget-130 trial (`simulate()` in this warm
process, no output directory) both ways, alternated: its CPU, and whether the summaries are
equal. Medians over `--repeats`; the one-thread baseline (benchmarks/baseline.py) before and after.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from agents.system.environment import from_environment  # noqa: E402

from_environment()  # one BLAS thread, before numpy loads (as every hotspot entry point)

import numpy as np  # noqa: E402

from agents.planning import partition as P  # noqa: E402
from baseline import baseline_s  # noqa: E402


def _with(compiled: bool, f, *args, **kw):
    saved = P._LLOYD
    if not compiled:
        P._LLOYD = False
    try:
        return f(*args, **kw)
    finally:
        P._LLOYD = saved


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    from agents.plan.config import MissionConfig
    from agents.mission.inprocess import simulate
    from field.box import PAPER_BOX
    from field.grid import Grid
    from field.spec import load_field

    if not P.warm_lloyd():
        sys.exit("bench_lloyd: the compiled Lloyd iteration is not available here (numba)")
    X = Grid.regular(PAPER_BOX, 130).points
    rng = np.random.default_rng(0)
    w = 0.3 * np.sin(X[:, 0] / 3.0) * np.cos(X[:, 1] / 4.0) + 0.5 + 0.1 * rng.random(len(X))
    out = {"baseline_before_s": baseline_s(), "per_repartition": {}}
    for k in (4, 8, 16, 32):
        pos = np.column_stack([rng.uniform(PAPER_BOX.lon_min, PAPER_BOX.lon_max, k),
                               rng.uniform(PAPER_BOX.lat_min, PAPER_BOX.lat_max, k)])
        ts = {True: [], False: []}
        same = True
        for _ in range(a.repeats):
            for compiled in (True, False):
                c = time.process_time()
                g = _with(compiled, P.generators, "lloyd", pos, X, w)
                ts[compiled].append(time.process_time() - c)
                if compiled:
                    ref = g
                else:
                    same &= g.tobytes() == ref.tobytes()
        out["per_repartition"][k] = {"compiled_ms": 1e3 * statistics.median(ts[True]),
                                     "numpy_ms": 1e3 * statistics.median(ts[False]), "identical": same}
    cfg = MissionConfig(robots=4, budget=130, mission="bench-lloyd").validated()
    fld = load_field(cfg.field)
    simulate(cfg, fld, curves=True)  # warm
    ts = {True: [], False: []}
    docs = {}
    for _ in range(a.repeats):
        for compiled in (True, False):
            c = time.process_time()
            s = _with(compiled, simulate, cfg, fld, curves=True)
            ts[compiled].append(time.process_time() - c)
            docs[compiled] = json.dumps({k: s[k] for k in ("hotspot", "metrics", "detect_times", "curves")},
                                        sort_keys=True)
    out["trial"] = {"compiled_cpu_s": statistics.median(ts[True]), "numpy_cpu_s": statistics.median(ts[False]),
                    "identical": docs[True] == docs[False]}
    out["baseline_after_s"] = baseline_s()
    if a.json:
        print(json.dumps(out, indent=2))
        return
    print(f"baseline {out['baseline_before_s']:.3f} s before, {out['baseline_after_s']:.3f} s after; "
          f"medians of {a.repeats}")
    for k, r in out["per_repartition"].items():
        print(f"  {k:2d} generators: compiled {r['compiled_ms']:6.1f} ms, numpy {r['numpy_ms']:6.1f} ms per repartition"
              f" ({r['numpy_ms'] / r['compiled_ms']:.1f}x); identical: {r['identical']}")
    t = out["trial"]
    print(f"  4-robot trial: compiled {t['compiled_cpu_s']:.2f} s, numpy {t['numpy_cpu_s']:.2f} s CPU; "
          f"identical: {t['identical']}")


if __name__ == "__main__":
    main()
