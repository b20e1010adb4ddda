"""GP-MCTS: Monte Carlo tree search over GP-UCB rewards (paper Algorithm 2 and section V).

One call of :meth:`MCTSPlanner.plan` builds a fresh tree rooted at the robot's pose and returns
the next position (one step of length ``step``).

Tree. A node is a pose (position, heading) at depth d (steps from the root). Its children are the
motion primitives: headings ``heading + linspace(-spread, spread, n_primitives)`` (section V: 5
primitives over [-pi/4, pi/4]), each moving ``step``. A node at depth ``steps_left`` is terminal
(the budget ends there).

One build iteration (``iterations`` = 50 in the paper):

1. Selection: from the root, while the node is fully expanded, go to the child maximising the UCT
   score ``Q/n + c sqrt(log n_v / n_child)`` (Algorithm 2 line 9, c = 2; ties to the first child).
2. Expansion: a uniformly random not-yet-created valid child of the node reached.
3. Simulation: a random-policy rollout from the new node of ``min(steps_left - depth, max_rollout)``
   steps (at least 0; section V: "remaining time budget minus the node's depth"); each step picks
   a primitive uniformly. The reward is the AVERAGE of ``reward(pts)`` (the GP-UCB map
   ``mu + beta_t^(1/2) sigma``) over the rollout's positions, the new node's own position included.
4. Backpropagation: the reward and a count are added to ``Q`` and ``n`` of every node from the new
   node up to the root.

Final choice: the root child with the highest mean value ``Q/n`` (``choice="mean"``, the reading of
"back-propagating average GP-UCB values"); ``choice="visits"`` takes the most-visited child instead.

Boundary rule (the robot never leaves its region):

* a tree child whose position is outside the region is invalid and never created;
* if no primitive of a node stays inside, the node uses the turned-around primitives
  ``heading + pi + offsets`` instead (only those that stay inside);
* if the ROOT still has no valid child (the robot is outside its region, e.g. after a repartition,
  or the region is thinner than a step), the robot steps straight toward ``region.anchor`` by at
  most ``step``, clipped to the box, and ``stats["mode"] == "return"`` (no tree is built);
* a rollout ends at its first position outside the region: the reward is averaged over the
  positions before it (the node's own position always counts, so the average is never empty).

Vectorisation: all random numbers of one call are drawn up front — the rollout turns as one
``(iterations, max_len)`` integer array and one uniform per iteration for the expansion choice —
and the rollout displacements are prefix sums of ``step (cos, sin)`` of the cumulative turns,
computed for all iterations at once and rotated to each node's heading:
``P_j = p + R(h) step [sum_{i<=j} cos c_i, sum_{i<=j} sin c_i]``. Per iteration only a few small
numpy calls remain: one rotation, one ``region.contains`` (which also checks the new node's own
primitives, so a node's children cost no extra call) and one ``reward``. Deterministic given ``rng``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["MCTSParams", "MCTSPlanner"]

_CHOICES = ("mean", "visits")


@dataclass(frozen=True)
class MCTSParams:
    """Planner settings; defaults are the paper's (section V)."""

    n_primitives: int = 5
    spread: float = math.pi / 4
    step: float = 1.0
    iterations: int = 50
    c: float = 2.0
    max_rollout: int | None = None  # cap on rollout length (None: only steps_left - depth)
    choice: str = "mean"  # final root child: highest Q/n ("mean") or most visits ("visits")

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

    @property
    def offsets(self) -> np.ndarray:
        """Heading offsets of the motion primitives."""
        if self.n_primitives == 1:
            return np.zeros(1)
        return np.linspace(-self.spread, self.spread, self.n_primitives)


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
        self.pending = None  # (candidate points, validity) checked during its rollout, unpacked on demand


def _wrap(h: float) -> float:
    return math.remainder(h, 2 * math.pi)


class MCTSPlanner:
    """GP-MCTS (Algorithm 2). Stateless between calls apart from its parameters."""

    def __init__(self, params: MCTSParams | None = None):
        self.params = params or MCTSParams()
        self._off = self.params.offsets
        # forward primitives then turned-around ones, for one vectorised validity check
        self._all_off = np.concatenate([self._off, self._off + math.pi]).tolist()
        # unit-heading displacements of the primitives, rotated to a node's heading by one matmul
        self._all_dirs = self.params.step * np.column_stack([np.cos(self._all_off), np.sin(self._all_off)])

    # ------------------------------------------------------------------ tree helpers
    @staticmethod
    def _rotation(h: float) -> np.ndarray:
        """Right-multiplying matrix that turns row vectors by h."""
        co, si = math.cos(h), math.sin(h)
        return np.array([[co, si], [-si, co]])

    def _set_candidates(self, node: _Node, pts: np.ndarray, ok) -> None:
        """node.unvisited = its valid primitives (boundary rule); pts/ok: the 2m candidates, forward first."""
        m = len(self._off)
        ok = ok.tolist()
        idx = [i for i in range(m) if ok[i]]
        if not idx:
            idx = [i for i in range(m, 2 * m) if ok[i]]
            node.turned = bool(idx)
        h = node.h
        node.children = []
        node.unvisited = [(float(pts[i, 0]), float(pts[i, 1]), _wrap(h + self._all_off[i])) for i in idx]

    def _candidates(self, node: _Node, region, steps_left: int) -> None:
        if node.depth >= steps_left:  # the budget ends here: terminal
            node.children, node.unvisited = [], []
            return
        pts = self._all_dirs @ self._rotation(node.h)
        pts += (node.x, node.y)
        self._set_candidates(node, pts, region.contains(pts))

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
    def plan(self, pos, heading, reward, region, steps_left: int, rng: np.random.Generator):
        """Next pose from ``pos``/``heading`` with ``steps_left`` steps of budget left (>= 1).

        ``reward``: callable float[N, 2] -> float[N] (the GP-UCB map); ``region``: a
        :class:`agents.planning.region.Region`. Returns ``(next_pos float[2], next_heading, stats)`` with
        stats keys ``iterations, tree_size, max_depth, best_value, mode ('mcts'|'turnaround'|
        'return'), rollout_len_max``.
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

        root = _Node(float(pos[0]), float(pos[1]), heading, 0, None)
        self._candidates(root, region, steps_left)
        if not root.unvisited:
            nxt, h = self._return_step(pos, heading, region)
            stats = {"iterations": 0, "tree_size": 1, "max_depth": 0, "best_value": float("nan"),
                     "mode": "return", "rollout_len_max": 0}
            return nxt, h, stats

        # all random numbers of this call, drawn at once
        n_it = p.iterations
        max_len = steps_left - 1 if p.max_rollout is None else min(steps_left - 1, p.max_rollout)
        max_len = max(max_len, 0)
        turns = rng.integers(0, len(self._off), size=(n_it, max_len))
        u_expand = rng.random(n_it).tolist()
        cum = np.cumsum(self._off[turns], axis=1)
        # E[i, :m2] = the 2m primitive displacements (candidates of the node simulated in iteration i);
        # E[i, m2 + j] = step * sum_{l<j} (cos, sin)(cum[i, l]), the rollout's displacement after j steps.
        # Rotated to the node's heading by one matmul, they are checked by one region.contains call.
        m2 = len(self._all_off)
        E = np.zeros((n_it, m2 + max_len + 1, 2))
        E[:, :m2] = self._all_dirs
        np.cumsum(p.step * np.cos(cum), axis=1, out=E[:, m2 + 1:, 0])
        np.cumsum(p.step * np.sin(cum), axis=1, out=E[:, m2 + 1:, 1])

        c = p.c
        log = math.log
        sqrt = math.sqrt
        size, max_depth, roll_max = 1, 0, 0
        contains = region.contains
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
            # 3. simulation (vectorised rollout; a new node's candidates are checked in the same call)
            L = min(max(steps_left - v.depth, 0), max_len)
            fresh = v.children is None and v.pending is None and v.depth < steps_left
            if not fresh and L == 0:
                if v.children is None:
                    v.children, v.unvisited = [], []
                r = float(reward(np.array([[v.x, v.y]]))[0])
            else:
                lo = 0 if fresh else m2
                P = E[it, lo : m2 + L + 1] @ self._rotation(v.h)
                P += (v.x, v.y)
                ok = contains(P)
                if fresh:
                    v.pending = (P[:m2], ok[:m2])
                elif v.children is None and v.pending is None:
                    v.children, v.unvisited = [], []
                P, inside = P[m2 - lo :], ok[m2 - lo :]
                inside[0] = True  # the node itself is inside by construction
                n_in = int(inside.argmin())
                if inside[n_in]:
                    n_in = L + 1
                if n_in - 1 > roll_max:
                    roll_max = n_in - 1
                r = float(np.asarray(reward(P[:n_in])).sum()) / n_in
            # 4. backpropagation
            while v is not None:
                v.Q += r
                v.n += 1
                v = v.parent

        kids = root.children
        means = [ch.Q / ch.n for ch in kids]
        if p.choice == "mean":
            i = int(np.argmax(means))
        else:
            i = max(range(len(kids)), key=lambda j: (kids[j].n, means[j]))
        best = kids[i]
        stats = {"iterations": n_it, "tree_size": size, "max_depth": max_depth, "best_value": float(means[i]),
                 "mode": "turnaround" if root.turned else "mcts", "rollout_len_max": roll_max}
        return np.array([best.x, best.y]), best.h, stats
