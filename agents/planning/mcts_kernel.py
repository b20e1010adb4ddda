"""GP-MCTS's search loop compiled with numba: Algorithm 2 exactly as ``MCTSPlanner._search``.

The numpy implementation in ``agents/planning/mcts.py`` is the reference; this kernel repeats it
operation for operation, so the two return bit-identical trees (tests/test_mcts_kernel.py runs
the same plans through both and compares every root child's Q, n and pose):

* the same random numbers, drawn by the caller (one uniform per rollout step, one per
  expansion), read the same way (free turn ``int(m u)``, redraw ``int(n_v (m u - int(m u)))``),
  and the same cos/sin table of the rollout headings;
* rotations written as ``x + (dx cos h - dy sin h)``, ``y + (dx sin h + dy cos h)``, prefix sums
  accumulated left to right (as ``np.cumsum``), ``math.cos``/``math.sin``/``math.log`` (numba
  calls the same C library as CPython's math module), no fastmath (no fused multiply-adds);
* the region test of ``Region.contains_xy`` (closed box, nearest generator with ties to the lowest
  index) and the bilinear lookup of ``UCBMap.__call__`` on uniform axes;
* a rollout's reward summed by numpy's pairwise summation (``_pairwise_sum``, the algorithm of
  numpy's float64 add.reduce: blocks of at most 128 with 8 accumulators, halved at multiples of 8).

What it gains: the reference spends its time in Python and small numpy calls (selection, a few
calls per boundary contact of a rollout); here a rollout costs a few nanoseconds per step and
never allocates. It covers rewards that are :class:`~agents.planning.ucb.UCBMap` on uniform axes
and regions without extra half-planes (``Region.kernel_form``); the planner uses the reference
for anything else. Compiled once and cached on disk (numba ``cache=True``) next to this file or,
where that is not writable, in numba's user cache (``NUMBA_CACHE_DIR``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["search", "pairwise_sum"]


@njit(cache=True, inline="always")
def _inside(x, y, box, gx, gy, owner):
    """Region.contains_xy for one point: closed box, then the owner's Voronoi cell (if > 1 generator)."""
    if not (x >= box[0] and x <= box[1] and y >= box[2] and y <= box[3]):
        return False
    ng = gx.shape[0]
    if ng > 1:
        best = 0
        bd = np.inf
        for g in range(ng):
            dx = x - gx[g]
            dy = y - gy[g]
            d = dx * dx + dy * dy
            if d < bd:  # strict: ties to the lowest index, as np.argmin
                bd = d
                best = g
        return best == owner
    return True


@njit(cache=True, inline="always")
def _ucb(x, y, u, lut):
    """UCBMap.__call__ for one point on uniform axes; lut = (lon0, lat0, lon1, lat1, scale_x,
    scale_y, W - 2, H - 2, W)."""
    fx = min(max(x, lut[0]), lut[2])
    fy = min(max(y, lut[1]), lut[3])
    fx -= lut[0]
    fy -= lut[1]
    fx *= lut[4]
    fy *= lut[5]
    j = int(fx)
    i = int(fy)
    if j > lut[6]:
        j = int(lut[6])
    if i > lut[7]:
        i = int(lut[7])
    tx = fx - j
    ty = fy - i
    w = int(lut[8])
    k = i * w + j
    u00, u01, u10, u11 = u[k], u[k + 1], u[k + w], u[k + w + 1]
    top = u00 + tx * (u01 - u00)
    bot = u10 + tx * (u11 - u10)
    return top + ty * (bot - top)


@njit(cache=True, inline="always")
def _valid_primitives(px, py, co, si, m, dxc, dyc, box, gx, gy, owner, cx, cy, valid):
    """The tree's boundary rule at pose (px, py, heading with cos co, sin si): fills cx, cy with
    the 2m primitive end points and valid[:nv] with the indices of the forward ones inside, or
    if none, of the turned-around ones inside; returns nv. (The turned-around ones are only
    computed when needed: they cannot change the result otherwise.)"""
    nv = 0
    for i in range(m):
        X = px + (dxc[i] * co - dyc[i] * si)
        Y = py + (dxc[i] * si + dyc[i] * co)
        cx[i], cy[i] = X, Y
        if _inside(X, Y, box, gx, gy, owner):
            valid[nv] = i
            nv += 1
    if nv == 0:
        for i in range(m, 2 * m):
            X = px + (dxc[i] * co - dyc[i] * si)
            Y = py + (dxc[i] * si + dyc[i] * co)
            cx[i], cy[i] = X, Y
            if _inside(X, Y, box, gx, gy, owner):
                valid[nv] = i
                nv += 1
    return nv


@njit(cache=True, inline="always")
def _block_sum(a, lo, n):
    """numpy's pairwise_sum for n <= 128: sequential below 8, else 8 accumulators."""
    if n < 8:
        res = 0.0
        for i in range(lo, lo + n):
            res += a[i]
        return res
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    i = 8
    end = n - n % 8
    while i < end:
        r0 += a[lo + i]
        r1 += a[lo + i + 1]
        r2 += a[lo + i + 2]
        r3 += a[lo + i + 3]
        r4 += a[lo + i + 4]
        r5 += a[lo + i + 5]
        r6 += a[lo + i + 6]
        r7 += a[lo + i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


@njit(cache=True)
def pairwise_sum(a, lo, n):
    """sum(a[lo:lo + n]) in numpy's order: the pairwise summation of float64 add.reduce,
    s(lo, n) = block(lo, n) for n <= 128, else s(lo, n2) + s(lo + n2, n - n2) with n2 = n // 2
    rounded down to a multiple of 8. The recursion runs on explicit stacks (numba's on-disk
    cache cannot reload a self-recursive function)."""
    if n <= 128:
        return _block_sum(a, lo, n)
    # work items (lo, n, combine?) and a value stack; depth <= log2(n) < 64
    w_lo = np.empty(192, np.int64)
    w_n = np.empty(192, np.int64)
    w_c = np.empty(192, np.bool_)
    val = np.empty(128)
    sp, vp = 1, 0
    w_lo[0], w_n[0], w_c[0] = lo, n, False
    while sp > 0:
        sp -= 1
        l, k, comb = w_lo[sp], w_n[sp], w_c[sp]
        if comb:  # left + right, the two values the node's halves left on the stack
            vp -= 1
            val[vp - 1] = val[vp - 1] + val[vp]
        elif k <= 128:
            val[vp] = _block_sum(a, l, k)
            vp += 1
        else:
            k2 = k // 2
            k2 -= k2 % 8
            w_lo[sp], w_n[sp], w_c[sp] = l, k, True
            w_lo[sp + 1], w_n[sp + 1], w_c[sp + 1] = l + k2, k - k2, False
            w_lo[sp + 2], w_n[sp + 2], w_c[sp + 2] = l, k2, False  # popped first: the left half
            sp += 3
    return val[0]


@njit(cache=True)
def search(root, root_cand, steps_left, roll_left, stop, max_len, u_roll, u_expand, m, half, c,
           dxc, dyc, all_off, ctab, stab, amax, box, gx, gy, owner, u, lut):
    """The iterations of Algorithm 2 (selection, expansion, rollout, backpropagation).

    root: (x, y, h); root_cand: (k, 3) the root's valid candidates (x, y, h) in order; roll_left:
    the rollouts' horizon (a node at depth d rolls out roll_left - d steps, at most max_len);
    stop: a rollout ends at its first exit from the region instead of redrawing. The other
    arguments are those of ``MCTSPlanner._search`` in array form (see ``mcts.py``). Returns
    ``(children (nc, 5) rows x, y, h, Q, n of the root's children in creation order,
    stats int64[5] = size, max_depth, longest rollout, total rollout steps, boundary redraws)``.
    """
    n_it = u_expand.shape[0]
    m2 = 2 * m
    cap = n_it + 1
    nx = np.empty(cap)
    ny = np.empty(cap)
    nh = np.empty(cap)
    depth = np.zeros(cap, np.int64)
    parent = np.full(cap, -1, np.int64)
    Q = np.zeros(cap)
    cnt = np.zeros(cap, np.int64)
    nch = np.zeros(cap, np.int64)
    child = np.empty((cap, m2), np.int64)
    nun = np.zeros(cap, np.int64)
    ux = np.empty((cap, m2))
    uy = np.empty((cap, m2))
    uh = np.empty((cap, m2))
    vals = np.empty(max_len + 1)
    cx = np.empty(m2)
    cy = np.empty(m2)
    valid = np.empty(m2, np.int64)

    nx[0], ny[0], nh[0] = root[0], root[1], root[2]
    for i in range(root_cand.shape[0]):
        ux[0, i], uy[0, i], uh[0, i] = root_cand[i, 0], root_cand[i, 1], root_cand[i, 2]
    nun[0] = root_cand.shape[0]
    size, max_depth, roll_max, roll_sum, redraws = 1, 0, 0, 0, 0

    for it in range(n_it):
        # 1. selection
        v = 0
        while nun[v] == 0 and nch[v] > 0:
            lnv = math.log(cnt[v])
            best, best_s = -1, -np.inf
            for j in range(nch[v]):
                w = child[v, j]
                s = Q[w] / cnt[w] + c * math.sqrt(lnv / cnt[w])
                if s > best_s:
                    best, best_s = w, s
            v = best
        # 2. expansion (pop the k-th unvisited candidate, keeping the others' order)
        fresh = False
        if nun[v] > 0:
            k = int(u_expand[it] * nun[v])
            w = size
            size += 1
            nx[w], ny[w], nh[w] = ux[v, k], uy[v, k], uh[v, k]
            for j in range(k, nun[v] - 1):
                ux[v, j], uy[v, j], uh[v, j] = ux[v, j + 1], uy[v, j + 1], uh[v, j + 1]
            nun[v] -= 1
            depth[w] = depth[v] + 1
            parent[w] = v
            child[v, nch[v]] = w
            nch[v] += 1
            v = w
            if depth[w] > max_depth:
                max_depth = depth[w]
            fresh = depth[w] < steps_left  # else terminal: no candidates, no children
        # 3. simulation
        L = min(max(roll_left - depth[v], 0), max_len)
        if not fresh and L == 0:
            r = _ucb(nx[v], ny[v], u, lut)
            n = 1
        else:
            x0, y0, h0 = nx[v], ny[v], nh[v]
            co, si = math.cos(h0), math.sin(h0)
            if fresh:  # the new node's candidates (tree boundary rule: forward, else turned around)
                nv = _valid_primitives(x0, y0, co, si, m, dxc, dyc, box, gx, gy, owner, cx, cy, valid)
                for j in range(nv):
                    i = valid[j]
                    ux[v, j], uy[v, j], uh[v, j] = cx[i], cy[i], h0 + all_off[i]
                nun[v] = nv
            # the rollout: P_l = P_b + R(hb)(S_l - S_b) between redraws (b = 0: the node, S_0 = 0)
            bx, by, hb, sbx, sby = x0, y0, h0, 0.0, 0.0
            px = bx + (0.0 * co - 0.0 * si)
            py = by + (0.0 * si + 0.0 * co)
            vals[0] = _ucb(px, py, u, lut)
            n = 1
            a, sx, sy = 0, 0.0, 0.0
            l = 1
            while l <= L:
                a_prev = a
                mu = u_roll[it, l - 1] * m
                t = int(mu)  # the free turn
                a += 2 * t - (m - 1)
                if l == 1:
                    sx, sy = ctab[a + amax], stab[a + amax]
                else:
                    sx += ctab[a + amax]
                    sy += stab[a + amax]
                ex = sx - sbx
                ey = sy - sby
                X = bx + (ex * co - ey * si)
                Y = by + (ex * si + ey * co)
                if _inside(X, Y, box, gx, gy, owner):
                    vals[n] = _ucb(X, Y, u, lut)
                    n += 1
                    px, py = X, Y
                    l += 1
                    continue
                if stop:
                    break  # the rollout ends at P_{l-1}, its first exit
                # free step l leaves the region: redraw it among the primitives from P_{l-1}
                h = hb + a_prev * half
                nv = _valid_primitives(px, py, math.cos(h), math.sin(h), m, dxc, dyc, box, gx, gy, owner,
                                       cx, cy, valid)
                if nv == 0:
                    break  # nothing stays inside: the rollout ends at P_{l-1}
                redraws += 1
                k = valid[int((mu - t) * nv)]
                bx, by = cx[k], cy[k]
                vals[n] = _ucb(bx, by, u, lut)
                n += 1
                px, py = bx, by
                hb = (h + all_off[k]) - a * half
                co, si = math.cos(hb), math.sin(hb)
                sbx, sby = sx, sy
                l += 1
            r = pairwise_sum(vals, 0, n) / n
        roll_sum += n - 1
        if n - 1 > roll_max:
            roll_max = n - 1
        # 4. backpropagation
        while v >= 0:
            Q[v] += r
            cnt[v] += 1
            v = parent[v]

    kids = np.empty((nch[0], 5))
    for j in range(nch[0]):
        w = child[0, j]
        kids[j, 0], kids[j, 1], kids[j, 2], kids[j, 3], kids[j, 4] = nx[w], ny[w], nh[w], Q[w], cnt[w]
    stats = np.array([size, max_depth, roll_max, roll_sum, redraws], np.int64)
    return kids, stats
