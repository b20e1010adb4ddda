"""GP-MCTS: Monte Carlo tree search over GP-UCB rewards (paper Algorithm 2 and section V).

One call of :meth:`MCTSPlanner.plan` builds a fresh tree rooted at the robot's pose and returns
the next position (one step of length ``step``).

Tree. A node is a pose (position, heading) at depth d (steps from the root). Its children are the
motion primitives: headings ``heading + o_k`` with the offsets ``o_k = (2k - (m - 1)) s / (m - 1)``,
k = 0..m-1 (``linspace(-s, s, m)``; section V: m = 5 primitives over [-pi/4, pi/4]), each moving
``step``. A node at depth ``steps_left`` is terminal (the budget ends there).

One build iteration (``iterations`` = 50 in the paper), Algorithm 2:

1. Selection: from the root, while the node is fully expanded, go to the child maximising the UCT
   score ``Q/n + c sqrt(log n_v / n_child)`` (Algorithm 2 line 9, c = 2; ties to the first child).
2. Expansion: a uniformly random not-yet-created valid child of the node reached.
3. Simulation: a random-policy rollout from the new node of ``L = min(steps_left - depth,
   max_rollout)`` steps (section V: "remaining time budget minus the node's depth"; no cap by
   default). Each step draws a primitive uniformly; if that step would leave the region, the step
   is redrawn uniformly among the primitives that stay inside (the turned-around ones
   ``heading + pi + o_k`` if no forward one does), the tree's own rule below. Drawing first and
   redrawing only on a rejection is the uniform choice among the valid primitives: with n_v of
   the m valid, P(k) = 1/m + ((m - n_v)/m)(1/n_v) = 1/n_v. Only if no primitive at all stays
   inside (a region thinner than a step there) does the rollout end early. With
   ``boundary="stop"`` a rollout instead ends at its first exit (at P_{l-1}). The horizon is the
   mission's remaining budget by default; ``plan(..., rollout_left=E)`` makes L = E - depth (a
   fleet robot's epoch: ``--rollout-horizon epoch``). The reward is the
   AVERAGE of ``reward(pts)`` (the GP-UCB map ``mu + beta_t^(1/2) sigma``) over the rollout's
   L + 1 positions, the new node's own position included.
4. Backpropagation: the reward and a count are added to ``Q`` and ``n`` of every node from the new
   node up to the root.

Final choice: the root child with the highest mean value ``Q/n`` (``choice="mean"``, the reading of
"back-propagating average GP-UCB values"); ``choice="visits"`` takes the most-visited child instead.

Boundary rule of the tree (the robot never leaves its region):

* a tree child whose position is outside the region is invalid and never created;
* if no primitive of a node stays inside, the node uses the turned-around primitives
  ``heading + pi + o_k`` instead (only those that stay inside);
* if the ROOT still has no valid child (the robot is outside its region, e.g. after a repartition,
  or the region is thinner than a step), the robot steps straight toward ``region.anchor`` by at
  most ``step``, clipped to the box, and ``stats["mode"] == "return"`` (no tree is built).

Vectorisation. All random numbers of one call are drawn up front: one uniform ``u`` per rollout
step as one ``(iterations, max_len)`` array, and one per iteration for the expansion choice. A
step's free turn is ``k = floor(m u)``; if it is redrawn, the choice among the n_v valid
primitives is ``floor(n_v (m u - k))`` (the fractional part of ``m u`` is uniform on [0, 1) and
independent of k), so a redraw needs no number of its own. A rollout's heading after j
free steps is ``h + A_j s/(m-1)`` with the integer ``A_j = sum_{i<j} (2 k_i - (m - 1))``, and its
displacement is the prefix sum ``S_j = step sum_{i<=j} (cos, sin)(A_i s/(m-1))`` read from a table
of ``step (cos, sin)(a s/(m-1))`` (math.cos, once per planner); both are computed for all
iterations at once (``A`` exactly, in integers). Between two redraws a rollout is a rigid
motion of that free path, ``P_l = P_b + R(h_b)(S_l - S_b)``, evaluated as one array with one
``region.contains_xy`` call that finds its first exit (the first segment also checks the new node's own primitives, so a
node's children cost no extra call); a redraw costs one small call on the 2m primitives. So a
rollout costs a few numpy calls per boundary contact, not per step, and one ``reward`` call.
Rotations are written out as ``x + (dx cos h - dy sin h)`` (no matrix product) so that a compiled
kernel can repeat them bit for bit. Deterministic given ``rng``.

Two implementations of the search loop: ``_search`` here (numpy, the reference) and
``agents/planning/mcts_kernel.py`` (numba), which repeats it operation for operation, so both
return the same tree bit for bit (tests/test_mcts_kernel.py). The planner takes the compiled one
when numba imports, the reward is a :class:`~agents.planning.ucb.UCBMap` on uniform axes and the
region has no extra half-planes; ``kernel="numpy"`` (a mission's ``mcts_kernel``) forces
the reference, ``kernel="numba"`` requires numba. ``stats["kernel"]`` says which one planned.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np

from agents.planning.region import Region
from agents.planning.ucb import UCBMap

__all__ = ["MCTSParams", "MCTSPlanner", "KERNELS", "BOUNDARIES", "warm_kernel"]

_CHOICES = ("mean", "visits")
#: What a rollout does at the region's edge: redraw the step among the primitives that stay
#: inside ("redraw"), or end there ("stop", the rollout's reward averages what it saw inside).
BOUNDARIES = ("redraw", "stop")
#: Search-loop implementations: "auto" (compiled where it applies and numba imports), "numba"
#: (numba required), "numpy" (the reference). Default "auto" (a mission's `mcts_kernel` setting).
KERNELS = ("auto", "numba", "numpy")

_compiled = None  # agents.planning.mcts_kernel once imported (numba loads only when first needed)
_compiled_error: Exception | None = None


_warm: bool | None = None  # None: not tried yet; then whether the compiled search is ready


def warm_kernel() -> bool:
    """Import the compiled search and compile it (or load it from numba's on-disk cache) now,
    with one tiny plan, so that no plan pays for it mid-mission. Planners call it when they are
    built, i.e. before a robot process joins its fleet: with a cold cache (a fresh checkout) the
    robots then compile before the mission starts instead of at their first step, where one
    robot's compile made its peers time out at a barrier. Once per process; returns whether
    the compiled search is available."""
    global _warm, _compiled, _compiled_error
    if _warm is None:
        _warm = False  # the tiny plan below builds a planner too
        if _load_kernel() is not None:
            axis = np.linspace(0.0, 4.0, 5)
            reward = UCBMap(SimpleNamespace(lon=axis, lat=axis), np.zeros(25), np.ones(25), 1.0)
            box = SimpleNamespace(lon_min=0.0, lon_max=4.0, lat_min=0.0, lat_max=4.0)
            region = Region(box, np.array([[1.0, 1.0], [3.0, 3.0]]), owner=0)
            try:
                MCTSPlanner(MCTSParams(iterations=2), kernel="numba").plan(
                    (1.0, 1.0), 0.0, reward, region, 3, np.random.default_rng(0))
            except Exception as e:  # a kernel that does not compile here: the reference plans
                _compiled, _compiled_error = None, e
            else:
                _warm = True
    return _warm


def _load_kernel():
    global _compiled, _compiled_error
    if _compiled is None and _compiled_error is None:
        try:
            from agents.planning import mcts_kernel  # local: numba, 0.31-0.37 s of CPU, and it may be missing
        except Exception as e:  # numba missing, broken or without a writable cache: the reference plans
            _compiled_error = e
        else:
            _compiled = mcts_kernel
    return _compiled


@dataclass(frozen=True)
class MCTSParams:
    """Planner settings; defaults are the paper's (section V)."""

    n_primitives: int = 5
    spread: float = math.pi / 4
    step: float = 1.0
    iterations: int = 50
    c: float = 2.0
    max_rollout: int | None = None  # cap on rollout length (None: only the horizon minus depth)
    choice: str = "mean"  # final root child: highest Q/n ("mean") or most visits ("visits")
    boundary: str = "redraw"  # a rollout step that leaves the region: redrawn ("redraw") or the end ("stop")

    def __post_init__(self):
        def _int(name, lo):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
                raise ValueError(f"MCTSParams.{name} must be an integer >= {lo}, got {v!r}")

        _int("n_primitives", 1)
        _int("iterations", 1)
        if self.max_rollout is not None:
            _int("max_rollout", 0)
        for name, positive in (("spread", False), ("step", True), ("c", False)):
            v = getattr(self, name)
            if not isinstance(v, (int, float, np.floating)) or not math.isfinite(v) or v < 0 or (positive and v == 0):
                raise ValueError(f"MCTSParams.{name} must be a finite {'positive' if positive else 'non-negative'} number, got {v!r}")
        if self.choice not in _CHOICES:
            raise ValueError(f"MCTSParams.choice must be one of {_CHOICES}, got {self.choice!r}")
        if self.boundary not in BOUNDARIES:
            raise ValueError(f"MCTSParams.boundary must be one of {BOUNDARIES}, got {self.boundary!r}")

    @property
    def half_step(self) -> float:
        """s / (m - 1): half the angle between neighbouring primitives (0 for one primitive)."""
        return float(self.spread) / (self.n_primitives - 1) if self.n_primitives > 1 else 0.0

    @property
    def offsets(self) -> np.ndarray:
        """Heading offsets of the motion primitives, o_k = (2k - (m - 1)) s / (m - 1)."""
        m = self.n_primitives
        return (2 * np.arange(m) - (m - 1)) * self.half_step


class _Node:
    __slots__ = ("x", "y", "h", "depth", "parent", "children", "unvisited", "Q", "n", "turned", "pending")

    def __init__(self, x, y, h, depth, parent):
        self.x, self.y, self.h = x, y, h
        self.depth = depth
        self.parent = parent
        self.children = None  # list of _Node once candidates are known
        self.unvisited = None  # list of (x, y, h) valid candidates not yet created
        self.Q = 0.0
        self.n = 0
        self.turned = False
        self.pending = None  # (candidate x, y, validity) checked during its rollout, unpacked on demand


def _wrap(h: float) -> float:
    return math.remainder(h, 2 * math.pi)


def _first_false(ok: np.ndarray) -> int:
    """Index of the first False of a bool array, or its length if there is none."""
    i = int(ok.argmin())
    return len(ok) if ok[i] else i


class MCTSPlanner:
    """GP-MCTS (Algorithm 2). Stateless between calls apart from its parameters and a cos table."""

    def __init__(self, params: MCTSParams | None = None, kernel: str | None = None):
        kernel = kernel or "auto"
        if kernel not in KERNELS:
            raise ValueError(f"MCTS kernel must be one of {KERNELS}, got {kernel!r}")
        if kernel != "numpy":
            warm_kernel()
        if kernel == "numba" and _load_kernel() is None:
            raise RuntimeError(f"MCTS kernel 'numba' requested but it is not available: {_compiled_error}")
        self.kernel = kernel
        self.params = p = params or MCTSParams()
        self._m = p.n_primitives
        self._half = p.half_step
        off = p.offsets
        # forward primitives then turned-around ones, for one validity check of all 2m
        self._all_off = np.concatenate([off, off + math.pi])
        self._all_off_list = self._all_off.tolist()
        # their unit-heading displacements, rotated to a node's heading elementwise
        self._dx = p.step * np.cos(self._all_off)
        self._dy = p.step * np.sin(self._all_off)
        self._amax = -1  # the rollout table covers |A| <= _amax
        self._ctab = self._stab = None

    # ------------------------------------------------------------------ tables and draws
    def _table(self, max_len: int):
        """step (cos, sin)(a s/(m-1)) for a = -amax..amax (index a + amax), amax >= (m-1) max_len.

        Scalar math.cos/sin, so an entry does not depend on the table's size or on numpy's SIMD
        kernels; the table only grows, so every call of a planner reads the same values."""
        need = (self._m - 1) * max_len
        if need > self._amax:
            step, half = self.params.step, self._half
            ang = [a * half for a in range(-need, need + 1)]
            self._ctab = np.array([step * math.cos(t) for t in ang])
            self._stab = np.array([step * math.sin(t) for t in ang])
            self._amax = need
        return self._ctab, self._stab, self._amax

    def _draw(self, rng: np.random.Generator, n_it: int, max_len: int):
        """All random numbers of one plan, in a fixed order: one uniform per rollout step
        (n_it, max_len), then one expansion uniform per iteration (n_it,)."""
        u_roll = rng.random((n_it, max_len))
        u_expand = rng.random(n_it)
        return u_roll, u_expand

    # ------------------------------------------------------------------ tree helpers
    def _set_candidates(self, node: _Node, X, Y, ok) -> None:
        """node.unvisited = its valid primitives (boundary rule); X, Y, ok: the 2m candidates, forward first."""
        m = self._m
        ok = ok.tolist()
        idx = [i for i in range(m) if ok[i]]
        if not idx:
            idx = [i for i in range(m, 2 * m) if ok[i]]
            node.turned = bool(idx)
        h, off = node.h, self._all_off_list
        node.children = []
        node.unvisited = [(float(X[i]), float(Y[i]), h + off[i]) for i in idx]

    def _candidates(self, node: _Node, region, steps_left: int) -> None:
        if node.depth >= steps_left:  # the budget ends here: terminal
            node.children, node.unvisited = [], []
            return
        co, si = math.cos(node.h), math.sin(node.h)
        X = node.x + (self._dx * co - self._dy * si)
        Y = node.y + (self._dx * si + self._dy * co)
        self._set_candidates(node, X, Y, region.contains_xy(X, Y))

    def _return_step(self, pos: np.ndarray, heading: float, region):
        step = self.params.step
        a = np.asarray(region.anchor, dtype=float)
        d = a - pos
        dist = float(np.hypot(d[0], d[1]))
        if dist == 0.0:
            nxt, h = pos.copy(), heading
        else:
            nxt = pos + d * min(1.0, step / dist)
            h = math.atan2(d[1], d[0])
        nxt = np.asarray(region.box.clip(nxt[None, :]), dtype=float).reshape(2)
        return nxt, h

    # ------------------------------------------------------------------ the search
    def plan(self, pos, heading, reward, region, steps_left: int, rng: np.random.Generator,
             rollout_left: int | None = None):
        """Next pose from ``pos``/``heading`` with ``steps_left`` steps of budget left (>= 1).

        ``rollout_left`` (default ``steps_left``): the horizon of the rollouts, a node at depth d
        rolling out ``rollout_left - d`` steps (capped by ``max_rollout``). A fleet robot that
        replans in a new cell every epoch may pass the epoch's remaining steps here
        (``--rollout-horizon epoch``); the tree's terminal depth stays ``steps_left``.

        ``reward``: callable float[N, 2] -> float[N] (the GP-UCB map); ``region``: a
        :class:`agents.planning.region.Region`. Returns ``(next_pos float[2], next_heading, stats)`` with
        stats keys ``iterations, tree_size, max_depth, best_value, mode ('mcts'|'turnaround'|
        'return'), rollout_len_max, rollout_mean_len, boundary_redraws``.
        """
        p = self.params
        pos = np.asarray(pos, dtype=float).reshape(-1)
        if pos.shape != (2,) or not np.all(np.isfinite(pos)):
            raise ValueError(f"pos must be a finite (lon, lat) pair, got {pos!r}")
        heading = float(heading)
        if not math.isfinite(heading):
            raise ValueError("heading must be finite")
        if isinstance(steps_left, bool) or not isinstance(steps_left, (int, np.integer)) or steps_left < 1:
            raise ValueError(f"steps_left must be an integer >= 1, got {steps_left!r}")
        steps_left = int(steps_left)
        if rollout_left is None:
            rollout_left = steps_left
        if isinstance(rollout_left, bool) or not isinstance(rollout_left, (int, np.integer)) or rollout_left < 1:
            raise ValueError(f"rollout_left must be an integer >= 1, got {rollout_left!r}")
        rollout_left = min(int(rollout_left), steps_left)

        root = _Node(float(pos[0]), float(pos[1]), heading, 0, None)
        self._candidates(root, region, steps_left)
        if not root.unvisited:
            nxt, h = self._return_step(pos, heading, region)
            stats = {"iterations": 0, "tree_size": 1, "max_depth": 0, "best_value": float("nan"),
                     "mode": "return", "rollout_len_max": 0, "rollout_mean_len": 0.0, "boundary_redraws": 0}
            return nxt, h, stats

        n_it = p.iterations
        max_len = rollout_left - 1 if p.max_rollout is None else min(rollout_left - 1, p.max_rollout)
        max_len = max(max_len, 0)
        draws = self._draw(rng, n_it, max_len)
        args = self._kernel_args(reward, region)
        if args is None:
            kids, size, max_depth, roll = self._search(root, reward, region, steps_left, max_len, draws,
                                                       rollout_left)
        else:
            kids, size, max_depth, roll = self._search_compiled(root, steps_left, max_len, draws, args,
                                                                rollout_left)

        means = [ch.Q / ch.n for ch in kids]
        if p.choice == "mean":
            i = int(np.argmax(means))
        else:
            i = max(range(len(kids)), key=lambda j: (kids[j].n, means[j]))
        best = kids[i]
        stats = {"iterations": n_it, "tree_size": size, "max_depth": max_depth, "best_value": float(means[i]),
                 "mode": "turnaround" if root.turned else "mcts", "rollout_len_max": roll[0],
                 "rollout_mean_len": roll[1] / n_it, "boundary_redraws": roll[2],
                 "kernel": "numpy" if args is None else "numba"}
        return np.array([best.x, best.y]), _wrap(best.h), stats

    def _kernel_args(self, reward, region):
        """(u, lut, box, gx, gy, owner) for the compiled search, or None where the reference plans."""
        if self.kernel == "numpy" or _load_kernel() is None:
            return None
        lut = getattr(reward, "kernel_lut", None)
        form = getattr(region, "kernel_form", None)
        lut = lut() if lut is not None else None
        form = form() if form is not None else None
        if lut is None or form is None:
            return None
        return (*lut, *form)

    def _search_compiled(self, root, steps_left, max_len, draws, args, rollout_left=None):
        """``_search`` through agents/planning/mcts_kernel.py (same arguments, same result)."""
        rollout_left = steps_left if rollout_left is None else rollout_left
        u_roll, u_expand = draws
        u, lut, box, gx, gy, owner = args
        ctab, stab, amax = self._table(max_len)
        cand = np.array(root.unvisited, dtype=np.float64).reshape(-1, 3)
        kids, st = _compiled.search(
            np.array([root.x, root.y, root.h]), cand, steps_left, rollout_left, self.params.boundary == "stop",
            max_len, u_roll, u_expand,
            self._m, self._half, float(self.params.c), self._dx, self._dy, self._all_off, ctab, stab, amax,
            box, gx, gy, owner, u, lut)
        children = []
        for x, y, h, q, n in kids.tolist():
            ch = _Node(x, y, h, 1, root)
            ch.Q, ch.n = q, int(n)
            children.append(ch)
        root.children = children
        size, max_depth, roll_max, roll_sum, redraws = st.tolist()
        return children, size, max_depth, (roll_max, roll_sum, redraws)

    def _search(self, root, reward, region, steps_left, max_len, draws, rollout_left=None):
        """The 50 iterations of Algorithm 2 on numpy arrays (the reference implementation).

        Returns (root's children, tree size, max depth, (longest rollout, total rollout steps,
        boundary redraws))."""
        u_roll, u_expand = draws
        rollout_left = steps_left if rollout_left is None else rollout_left
        stop = self.params.boundary == "stop"
        n_it, m, m2, half = len(u_expand), self._m, 2 * self._m, self._half
        mu = u_roll * m
        turns = mu.astype(np.int64)  # floor(m u): the free turns
        ctab, stab, amax = self._table(max_len)
        # A[i, j]: rollout i's heading index after j free steps; EX/EY[i, m2 + j] = S_j, after
        # the 2m primitive displacements (the candidates of the node simulated in iteration i)
        A = np.zeros((n_it, max_len + 1), dtype=np.int64)
        np.cumsum(2 * turns - (m - 1), axis=1, out=A[:, 1:])
        EX = np.zeros((n_it, m2 + max_len + 1))
        EY = np.zeros((n_it, m2 + max_len + 1))
        EX[:, :m2], EY[:, :m2] = self._dx, self._dy
        idx = A[:, 1:] + amax
        np.cumsum(ctab[idx], axis=1, out=EX[:, m2 + 1:])
        np.cumsum(stab[idx], axis=1, out=EY[:, m2 + 1:])
        A = A.tolist()
        u_expand = u_expand.tolist()
        dxc, dyc, all_off = self._dx, self._dy, self._all_off_list
        buf = np.empty((max_len + 1, 2))

        c = self.params.c
        log, sqrt, cos, sin = math.log, math.sqrt, math.cos, math.sin
        size, max_depth, roll_max, roll_sum, redraws = 1, 0, 0, 0, 0
        contains = region.contains_xy
        for it in range(n_it):
            # 1. selection
            v = root
            while True:
                if v.children is None:
                    if v.pending is not None:
                        self._set_candidates(v, *v.pending)
                        v.pending = None
                    else:
                        self._candidates(v, region, steps_left)
                if v.unvisited or not v.children:
                    break
                lnv = log(v.n)
                best, best_s = None, -math.inf
                for ch in v.children:
                    s = ch.Q / ch.n + c * sqrt(lnv / ch.n)
                    if s > best_s:
                        best, best_s = ch, s
                v = best
            # 2. expansion
            if v.unvisited:
                k = int(u_expand[it] * len(v.unvisited))
                x, y, h = v.unvisited.pop(k)
                ch = _Node(x, y, h, v.depth + 1, v)
                v.children.append(ch)
                v = ch
                size += 1
                if ch.depth > max_depth:
                    max_depth = ch.depth
            # 3. simulation: a new node's candidates are checked in the first segment's call
            L = min(max(rollout_left - v.depth, 0), max_len)
            fresh = v.children is None and v.pending is None and v.depth < steps_left
            if not fresh and v.children is None:
                v.children, v.unvisited = [], []  # terminal
            if not fresh and L == 0:
                r = float(reward(np.array([[v.x, v.y]]))[0])
                n = 1
            else:
                lo = 0 if fresh else m2
                co, si = cos(v.h), sin(v.h)
                ex, ey = EX[it, lo : m2 + L + 1], EY[it, lo : m2 + L + 1]
                X = v.x + (ex * co - ey * si)
                Y = v.y + (ex * si + ey * co)
                ok = contains(X, Y)
                if fresh:
                    v.pending = (X[:m2], Y[:m2], ok[:m2])
                X, Y, ok = X[m2 - lo :], Y[m2 - lo :], ok[m2 - lo :]
                ok[0] = True  # the node itself is inside by construction
                n = _first_false(ok)
                buf[:n, 0], buf[:n, 1] = X[:n], Y[:n]
                hb = v.h  # the heading that rotates the free path's S into the current segment
                Ai = A[it]
                sx, sy = EX[it, m2:], EY[it, m2:]
                while n <= L and not stop:
                    # free step n leaves the region: redraw it among the primitives from P_{n-1}
                    px, py = float(buf[n - 1, 0]), float(buf[n - 1, 1])
                    h = hb + Ai[n - 1] * half
                    co, si = cos(h), sin(h)
                    cx = px + (dxc * co - dyc * si)
                    cy = py + (dxc * si + dyc * co)
                    okc = contains(cx, cy).tolist()
                    valid = [i for i in range(m) if okc[i]] or [i for i in range(m, m2) if okc[i]]
                    if not valid:
                        break  # nothing stays inside: the rollout ends at P_{n-1}
                    redraws += 1
                    k = valid[int((mu[it, n - 1] - turns[it, n - 1]) * len(valid))]
                    bx, by = float(cx[k]), float(cy[k])
                    buf[n] = bx, by
                    hb = (h + all_off[k]) - Ai[n] * half
                    b, n = n, n + 1
                    if n > L:
                        break
                    # the free path from P_b on: P_l = P_b + R(hb)(S_l - S_b), l = b+1..L
                    co, si = cos(hb), sin(hb)
                    ex, ey = sx[b + 1 : L + 1] - sx[b], sy[b + 1 : L + 1] - sy[b]
                    X = bx + (ex * co - ey * si)
                    Y = by + (ex * si + ey * co)
                    j = _first_false(contains(X, Y))
                    buf[n : n + j, 0], buf[n : n + j, 1] = X[:j], Y[:j]
                    n += j
                r = float(np.asarray(reward(buf[:n])).sum()) / n
            roll_sum += n - 1
            if n - 1 > roll_max:
                roll_max = n - 1
            # 4. backpropagation
            while v is not None:
                v.Q += r
                v.n += 1
                v = v.parent
        return root.children, size, max_depth, (roll_max, roll_sum, redraws)
