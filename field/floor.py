"""The geometric floor of the detection times: no planner can detect k hotspots sooner.

A fleet starts at s_1..s_N and each robot moves at most `step` per mission step, measuring after
every step (mission time t = steps taken, the first measurement at t = 1). Hotspot h is detected
when a measurement lies within `radius` of it (field/metrics.py). Ignoring every constraint
but speed (no turning limit, no region, no budget), robot i can detect the hotspots of an
ordered sequence (h_1..h_j) at the earliest at

    T_i(h_1..h_j) = max(1, ceil(L / step)),
    L = min over p_1 in D(h_1), ..., p_j in D(h_j) of sum_l |p_l - p_{l-1}|, p_0 = s_i,

with D(h) the closed disc of the detection radius around h (the shortest path that touches the
discs in that order: a convex problem, solved here by coordinate descent; for one hotspot
L = max(|s_i - h| - radius, 0)). The floor for k hotspots is the best split of k distinct
hotspots among the robots,

    floor(k) = min over disjoint sets S_1..S_N with sum |S_i| = k of max_i min_order T_i(S_i),

found by a dynamic programme over subsets of the hotspots. It is a lower bound on any fleet's
time to detect k hotspots from those starts, and the value the paper's Tables IV and V must be
read against (the paper's starts and field formula are not given, so ours is a reconstruction).
"""

from __future__ import annotations

import itertools
import math

import numpy as np


def _on_disc(a, b, c, r, angles):
    """argmin over p in the disc (c, r) of |p - a| + |p - b| (b None: of |p - a|)."""
    if b is None:
        v = a - c
        n = float(np.hypot(*v))
        return a.copy() if n <= r else c + v * (r / n)
    ab = b - a
    L2 = float(ab @ ab)
    tt = 0.0 if L2 == 0 else min(max(float((c - a) @ ab) / L2, 0.0), 1.0)
    q = a + tt * ab  # the point of segment ab nearest c: if inside, the segment crosses the disc
    if float(np.hypot(*(q - c))) <= r:
        return q
    # else the optimum is on the circle: a dense look, then a finer one around the best angle
    for span in (math.pi, 2 * math.pi / angles.size):
        base = 0.0 if span == math.pi else best
        th = base + angles * (span / math.pi)
        P = c + r * np.column_stack([np.cos(th), np.sin(th)])
        cost = np.hypot(*(P - a).T) + np.hypot(*(P - b).T)
        best = float(th[int(np.argmin(cost))])
    return c + r * np.array([math.cos(best), math.sin(best)])


def path_length(start, discs, radius: float, sweeps: int = 200) -> float:
    """Length of the shortest path from `start` that touches the discs of `radius` around the
    points `discs` (j, 2) in order (0 for no disc). Block-coordinate descent on the touch
    points (each the best point of its disc between its two neighbours; the problem is convex),
    from the greedy touch points, until no sweep shortens the path by 1e-9."""
    s = np.asarray(start, dtype=float).reshape(2)
    h = np.asarray(discs, dtype=float).reshape(-1, 2)
    j = h.shape[0]
    if j == 0:
        return 0.0
    if j == 1:
        return max(float(np.hypot(*(h[0] - s))) - radius, 0.0)
    angles = np.linspace(-math.pi, math.pi, 721)
    p = []
    prev = s
    for c in h:
        prev = _on_disc(prev, None, c, radius, angles)
        p.append(prev)

    def length():
        q = np.vstack([s] + p)
        return float(np.sum(np.hypot(*np.diff(q, axis=0).T)))

    cur = length()
    for _ in range(sweeps):
        for i in range(j):
            a = s if i == 0 else p[i - 1]
            b = p[i + 1] if i + 1 < j else None
            p[i] = _on_disc(a, b, h[i], radius, angles)
        new = length()
        if cur - new < 1e-9:
            cur = min(cur, new)
            break
        cur = new
    return cur


def steps_for(length: float, step: float) -> int:
    """Mission time of the first measurement after travelling `length` (>= 1: t counts from 1)."""
    return max(1, int(math.ceil(length / step - 1e-9)))


def detection_floor(starts, hotspots, radius: float, step: float = 1.0, k_max: int | None = None) -> dict[int, int]:
    """{k: fewest mission steps for the fleet to detect k distinct hotspots} for k = 1..k_max
    (default: every hotspot); see the module docstring."""
    S = np.asarray(starts, dtype=float).reshape(-1, 2)
    H = np.asarray(hotspots, dtype=float).reshape(-1, 2)
    if not radius > 0 or not step > 0:
        raise ValueError(f"radius and step must be > 0, got {radius}, {step}")
    n_h = H.shape[0]
    k_max = n_h if k_max is None else min(int(k_max), n_h)
    full = 1 << n_h
    inf = math.inf
    # g[i][mask]: robot i's fewest steps to detect every hotspot of `mask` (best order)
    g = []
    for s in S:
        gi = [inf] * full
        gi[0] = 0
        for mask in range(1, full):
            members = [b for b in range(n_h) if mask >> b & 1]
            if len(members) > k_max:
                continue
            gi[mask] = min(steps_for(path_length(s, H[list(order)], radius), step)
                           for order in itertools.permutations(members))
        g.append(gi)
    # f[mask]: fewest steps for the robots so far to detect exactly the hotspots of `mask`
    f = [inf] * full
    f[0] = 0
    for gi in g:
        nf = list(f)
        for mask in range(1, full):
            sub = mask
            while sub:
                v = max(f[mask ^ sub], gi[sub])
                if v < nf[mask]:
                    nf[mask] = v
                sub = (sub - 1) & mask
        f = nf
    out = {}
    for k in range(1, k_max + 1):
        out[k] = int(min(f[m] for m in range(full) if bin(m).count("1") == k))
    return out
