"""How far each draw of a `gp:` field is from the acceptance threshold (field/random_fields.py).

A `gp:SEED` field is the first draw of its generator whose fourth hotspot has a prominence of at
least MIN_PROMINENCE = 0.1 of the range on the check grid. A draw whose prominence lies within
rounding of 0.1 could be accepted on one machine and rejected on another, and the two would then
hold different fields altogether. This prints, for every draw (rejected and accepted) of the given
seeds, the margin |p4 - 0.1|, with p4 computed two ways:

- exactly, by a union-find watershed over the check grid's cells in decreasing order (ties in
  height by grid order, 8-connected, as `Field.hotspots` defines prominence): a peak's key col is
  the value of the cell at which its component merges into one with a higher peak;
- as GPField decides it (`_fourth_prominence`: a level sweep, then bisection to 1e-6 of the range).

Usage (from the repository root):

    python tools/prominence_margins.py                  # gp:100-119 and the tests' seeds
    python tools/prominence_margins.py 100-119 --lengthscale 5
"""
from __future__ import annotations

import argparse
import itertools
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from field.random_fields import MAX_DRAWS, MIN_PROMINENCE, GPField, gp_node_draws  # noqa: E402

#: (seeds, lengthscale) of every gp field the committed results and the tests use
DEFAULT_SETS = [(range(100, 120), 5.0), (range(0, 50), 5.0), (range(0, 3), 2.0), (range(0, 3), 1.0),
                (range(3, 4), 2.5)]


def exact_fourth_prominence(img: np.ndarray) -> float:
    """p4 / range by a union-find watershed (module docstring); 0 when there are < 4 peaks."""
    h, w = img.shape
    flat = img.ravel()
    n = flat.size
    order = np.lexsort((np.arange(n), -flat))  # highest first, ties by grid order
    parent = np.full(n, -1)
    peak = np.zeros(n, dtype=int)
    prom = {}

    def find(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    rank = np.empty(n, dtype=int)
    rank[order] = np.arange(n)
    for c in order:
        r, q = divmod(int(c), w)
        roots = set()
        for dr, dq in itertools.product((-1, 0, 1), repeat=2):
            rr, qq = r + dr, q + dq
            if (dr or dq) and 0 <= rr < h and 0 <= qq < w and parent[rr * w + qq] >= 0:
                roots.add(find(rr * w + qq))
        if not roots:
            parent[c], peak[c] = c, c
            continue
        best = min(roots, key=lambda x: rank[peak[x]])
        for x in roots - {best}:
            prom[peak[x]] = flat[peak[x]] - flat[c]
            parent[x] = best
        parent[c] = best
    spread = float(flat.max() - flat.min())
    rest = sorted(prom.values(), reverse=True)
    return float(rest[2]) / spread if len(rest) >= 3 and spread > 0 else 0.0


def margins(seed: int, lengthscale: float):
    """[(draw, exact p4, GPField's p4)] up to and including the accepted draw."""
    probe = GPField.__new__(GPField)  # only for its _fourth_prominence (no state needed)
    _, step, draws = gp_node_draws(seed, lengthscale)
    out = []
    for k, G in enumerate(itertools.islice(draws, MAX_DRAWS), start=1):
        img = G[::step, ::step]
        est = probe._fourth_prominence(img)
        out.append((k, exact_fourth_prominence(img), est))
        if est >= MIN_PROMINENCE:
            break
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("seeds", nargs="?", help="A-B (default: the results' and the tests' seeds)")
    ap.add_argument("--lengthscale", type=float, default=5.0)
    a = ap.parse_args(argv)
    if a.seeds:
        lo, _, hi = a.seeds.partition("-")
        sets = [(range(int(lo), int(hi or lo) + 1), a.lengthscale)]
    else:
        sets = DEFAULT_SETS
    print("spec | draws | accepted p4 (margin) | smallest margin of a rejected draw | max |exact - GPField's|")
    worst = (np.inf, "")
    for seeds, ls in sets:
        for s in seeds:
            rows = margins(s, ls)
            k, p_acc, e_acc = rows[-1]
            rej = [abs(p - MIN_PROMINENCE) for _, p, _ in rows[:-1]]
            diff = max(abs(p - e) for _, p, e in rows)
            same_side = all((p >= MIN_PROMINENCE) == (e >= MIN_PROMINENCE) for _, p, e in rows)
            spec = f"gp:{s}" + (f",lengthscale={ls:g}" if ls != 5.0 else "")
            m = min([abs(p_acc - MIN_PROMINENCE)] + rej)
            worst = min(worst, (m, spec))
            rej_s = f"{min(rej):.2e}" if rej else "-"
            print(f"{spec} | {k} | {p_acc:.4f} ({p_acc - MIN_PROMINENCE:+.4f}) | {rej_s} | {diff:.1e}"
                  + ("" if same_side else " | SIDES DIFFER"))
    print(f"smallest margin of any draw: {worst[0]:.2e} ({worst[1]})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
