"""Boustrophedon (BST) baseline (paper section V, and "Every robot individually follows a
boustrophedon pattern" for the fleet).

Geometry. Lanes run along ``u = (cos a, sin a)``; ``v = (-sin a, cos a)`` is the lane normal. The
allowed area is a convex polygon (a box, a Voronoi cell or a strip: see
:meth:`agents.planning.region.Region.halfplanes`), inset by a hair (``_INSET`` x its size) so every path
point is strictly inside and ``region.contains`` holds despite rounding. With ``n`` lanes the
polygon's width ``W`` across ``v`` is cut into ``n`` equal bands and a lane runs through the middle
of each (spacing ``d = W / n``, so no point is farther than ``d / 2`` across lanes from one). Each
lane is the chord of the polygon on its line; consecutive lanes are joined end to end (a straight
segment, inside by convexity), alternating direction (the "ox-turning" pattern).

Budget fit. The pattern can be entered at either end of its first or its last lane; the entry with
the smallest total length (transit from ``start`` + pattern) is used. The number of lanes ``n`` is
the largest for which that total fits the budget ``n_steps * step``, found by bisection over ``n``
(lane spacing ``W / n``; at least one lane, at most ``ceil(2 W / step)``: lanes closer than half a
step add nothing a step-sampled path can resolve). If the pattern is shorter than the budget the
robot retraces it in reverse, back and forth. The path is resampled at arc lengths
``step, 2 step, ..., n_steps step``: the measurement positions, each at most ``step`` from the last.

The orientation is drawn per trial (:func:`bst_angle`, uniform in [0, pi)): the paper attributes
BST's variance across trials to it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from agents.planning.region import Region

__all__ = ["BSTPattern", "bst_pattern", "boustrophedon", "bst_angle", "fleet_strips"]

_INSET = 1e-9  # relative inset of the polygon, against rounding on its boundary


@dataclass(frozen=True)
class BSTPattern:
    """A fitted boustrophedon: ``vertices`` (the polyline from the entry on, without ``start``)."""

    vertices: np.ndarray  # float[m, 2]
    n_lanes: int
    spacing: float  # lane spacing W / n
    transit: float  # |start - entry|
    length: float  # pattern length without the transit


def _as_region(region_or_box) -> Region:
    return region_or_box if isinstance(region_or_box, Region) else Region.whole(region_or_box)


def _frame(angle: float):
    u = np.array([math.cos(angle), math.sin(angle)])
    v = np.array([-math.sin(angle), math.cos(angle)])
    return u, v


def _lanes(A, b, u, v, r_lo, W, n):
    """Lane end points float[n', 2, 2] (entry side s_lo first) for n lanes; empty lanes dropped."""
    r = r_lo + (np.arange(n) + 0.5) * (W / n)
    au, av = A @ u, A @ v  # constraint a.(s u + r v) <= b  ->  s * au <= b - r * av
    rhs = b[None, :] - r[:, None] * av[None, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        bound = rhs / au[None, :]
    pos, neg = au > 1e-15, au < -1e-15
    s_hi = np.min(np.where(pos[None, :], bound, np.inf), axis=1)
    s_lo = np.max(np.where(neg[None, :], bound, -np.inf), axis=1)
    par = ~(pos | neg)  # constraints parallel to the lanes: the lane must satisfy them outright
    ok = (s_lo <= s_hi) & np.all((rhs >= 0) | ~par[None, :], axis=1) & np.isfinite(s_lo) & np.isfinite(s_hi)
    r, s_lo, s_hi = r[ok], s_lo[ok], s_hi[ok]
    p_lo = s_lo[:, None] * u + r[:, None] * v
    p_hi = s_hi[:, None] * u + r[:, None] * v
    return np.stack([p_lo, p_hi], axis=1)


def _snake(ends: np.ndarray, start: np.ndarray):
    """Best of the 4 entries: (vertices float[2n, 2], transit, length)."""
    n = len(ends)
    best = None
    for order in (np.arange(n), np.arange(n)[::-1]):
        for flip in (0, 1):
            sel = (np.arange(n) + flip) % 2  # which end is entered first, alternating
            first = ends[order, sel]
            second = ends[order, 1 - sel]
            V = np.stack([first, second], axis=1).reshape(-1, 2)
            length = float(np.linalg.norm(np.diff(V, axis=0), axis=1).sum())
            transit = float(np.linalg.norm(V[0] - start))
            if best is None or transit + length < best[1] + best[2] - 1e-12:
                best = (V, transit, length)
    return best


def bst_pattern(region_or_box, start, n_steps: int, step: float = 1.0, angle: float = 0.0) -> BSTPattern:
    """Fit the boustrophedon to the budget ``n_steps * step`` (see the module docstring)."""
    region = _as_region(region_or_box)
    start = np.asarray(start, dtype=float).reshape(-1)
    if start.shape != (2,) or not np.all(np.isfinite(start)):
        raise ValueError(f"start must be a finite (lon, lat) pair, got {start!r}")
    if isinstance(n_steps, bool) or not isinstance(n_steps, (int, np.integer)) or n_steps < 1:
        raise ValueError(f"n_steps must be an integer >= 1, got {n_steps!r}")
    if not (math.isfinite(step) and step > 0):
        raise ValueError(f"step must be a positive number, got {step!r}")
    if not math.isfinite(angle):
        raise ValueError("angle must be finite")
    verts = region.vertices()
    if len(verts) < 3:
        raise ValueError("the region has no interior: no boustrophedon fits in it")
    A, b = region.halfplanes()
    size = float(np.ptp(verts, axis=0).max())
    b = b - _INSET * size * np.linalg.norm(A, axis=1)
    u, v = _frame(angle)
    rv = verts @ v
    r_lo, W = float(rv.min()), float(np.ptp(rv))
    if W <= 0:
        raise ValueError("the region has no interior: no boustrophedon fits in it")
    budget = n_steps * step

    def fit(n):
        ends = _lanes(A, b, u, v, r_lo, W, n)
        if len(ends) == 0:
            return None
        return _snake(ends, start), len(ends)

    def total(n):
        f = fit(n)
        return math.inf if f is None else f[0][1] + f[0][2]

    lo, hi = 1, max(1, math.ceil(2 * W / step))
    if total(hi) <= budget:
        lo = hi
    else:
        while hi - lo > 1:  # invariant: total(hi) > budget; lo fits or lo == 1
            mid = (lo + hi) // 2
            if total(mid) <= budget:
                lo = mid
            else:
                hi = mid
    f = fit(lo)
    if f is None:
        raise ValueError("the region is too thin for a boustrophedon lane")
    (V, transit, length), n_lanes = f
    return BSTPattern(vertices=V, n_lanes=n_lanes, spacing=W / lo, transit=transit, length=length)


def boustrophedon(region_or_box, start, n_steps: int, step: float = 1.0, angle: float = 0.0) -> np.ndarray:
    """float[n_steps, 2]: the measurement positions of a boustrophedon from ``start`` (module docstring).

    ``region_or_box``: a ``Box`` or an :class:`agents.planning.region.Region` (whole box, Voronoi cell or strip).
    """
    pat = bst_pattern(region_or_box, start, n_steps, step, angle)
    start = np.asarray(start, dtype=float).reshape(2)
    budget = n_steps * step
    V = pat.vertices
    pieces = [start[None, :], V]
    if pat.length > 0 and pat.transit + pat.length < budget:
        reps = math.ceil((budget - pat.transit - pat.length) / pat.length)
        back = V[::-1][1:]
        fwd = V[1:]
        pieces += [back if i % 2 == 0 else fwd for i in range(reps)]
    P = np.concatenate(pieces)
    seg = np.linalg.norm(np.diff(P, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 0])  # np.interp needs strictly increasing arc lengths
    P = P[keep]
    s = np.concatenate([[0.0], np.cumsum(seg[seg > 0])])
    t = step * np.arange(1, n_steps + 1)
    if len(P) == 1:
        return np.repeat(P, n_steps, axis=0)
    return np.column_stack([np.interp(t, s, P[:, 0]), np.interp(t, s, P[:, 1])])


def bst_angle(rng: np.random.Generator) -> float:
    """Lane orientation for one trial, uniform in [0, pi)."""
    return float(rng.uniform(0.0, math.pi))


def _clip_area(poly: np.ndarray, n: np.ndarray, c: float) -> float:
    """Area of the convex polygon ``poly`` (ccw) intersected with ``{x : n.x <= c}``."""
    d = poly @ n - c
    out = []
    m = len(poly)
    for i in range(m):  # Sutherland-Hodgman against one half-plane (m <= a few corners)
        p, q, dp, dq = poly[i], poly[(i + 1) % m], d[i], d[(i + 1) % m]
        if dp <= 0:
            out.append(p)
        if (dp < 0) != (dq < 0) and dp != dq:
            out.append(p + (q - p) * (dp / (dp - dq)))
    if len(out) < 3:
        return 0.0
    x, y = np.array(out).T
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def fleet_strips(box, starts, angle: float) -> list[Region]:
    """Split ``box`` into k equal-area strips parallel to the lanes, one per robot.

    The strips are bands ``c_{i} <= v . x <= c_{i+1}`` across the lane normal ``v`` (boundaries by
    bisection on the clipped area), returned as :class:`Region` objects with those two half-planes;
    robots are assigned to strips in the order of ``v . start`` (ties by robot id), so robot i's
    strip is ``result[i]``.
    """
    starts = np.asarray(starts, dtype=float)
    if starts.ndim != 2 or starts.shape[1] != 2 or len(starts) < 1 or not np.all(np.isfinite(starts)):
        raise ValueError(f"starts must be a finite float[k, 2] with k >= 1, got shape {np.shape(starts)}")
    if not math.isfinite(angle):
        raise ValueError("angle must be finite")
    k = len(starts)
    _, v = _frame(angle)
    poly = Region.whole(box).vertices()
    rv = poly @ v
    lo, hi = float(rv.min()), float(rv.max())
    total = _clip_area(poly, v, hi + 1.0)
    cuts = [lo]
    for i in range(1, k):
        target = total * i / k
        a, z = cuts[-1], hi
        for _ in range(60):
            m = 0.5 * (a + z)
            if _clip_area(poly, v, m) < target:
                a = m
            else:
                z = m
        cuts.append(0.5 * (a + z))
    cuts.append(hi)
    order = np.argsort(starts @ v, kind="stable")
    out: list[Region | None] = [None] * k
    for strip, rid in enumerate(order):
        A = np.array([-v, v])
        b = np.array([-cuts[strip], cuts[strip + 1]])
        if strip == 0:
            b[0] += (hi - lo) + 1.0  # outer sides are the box's own
        if strip == k - 1:
            b[1] += (hi - lo) + 1.0
        out[int(rid)] = Region(box, halfplanes=(A, b))
    return out
