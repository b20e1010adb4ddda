"""Voronoi partitioning of the prediction grid and its generators (paper eq. 2 and Algorithm 3).

* Cells: each grid point belongs to its nearest generator (ties to the lowest index;
  :func:`agents.planning.region.nearest_generator`, shared with :class:`agents.planning.region.Region`).
* Weighted centroid of cell i (eq. 2, read as in BRIEF): ``c_i = sum_x w(x) x / sum_x w(x)`` over
  the cell's grid points, with ``w = max(mu + beta_t^(1/2) sigma, 0)`` (the GP-UCB map; negative
  values would make the "centroid" leave the cell). A cell with zero total weight falls back to
  its unweighted centroid; an empty cell falls back to its generator.
* Generator rules (``generators(rule, ...)``):

  - ``positions``: Algorithm 3 as printed: the robots' positions are the generators.
  - ``centroids``: one Lloyd step: cells from the positions, generators = their weighted centroids.
  - ``lloyd``: Lloyd's algorithm on the weighted centroids (the centroidal Voronoi tessellation
    of coverage control), from the positions, until no generator moves more than ``tol`` or
    ``iters`` iterations.

All sums are ``np.bincount`` over the labels: no loop over grid points or cells. Deterministic.
"""

from __future__ import annotations

import sys

import numpy as np

from field.grid import tensor_axes
from field.validation import as_points
from agents.planning.region import Region, nearest_generator, nearest_generator_tensor

__all__ = ["RULES", "voronoi_labels", "weighted_centroids", "generators", "cell_of", "warm_lloyd"]

RULES = ("positions", "centroids", "lloyd")


def _points(x, name: str) -> np.ndarray:
    return as_points(x, name, nonempty=True)  # a cell needs a generator, a centroid a grid point


def voronoi_labels(grid_points, generators) -> np.ndarray:
    """int[G]: index of each grid point's nearest generator (ties to the lowest index)."""
    return nearest_generator(_points(grid_points, "grid_points"), _points(generators, "generators"))


def weighted_centroids(grid_points, labels, weights, k: int, fallback=None) -> np.ndarray:
    """float[k, 2]: UCB-weighted centroid of each cell (eq. 2): ``sum(w x) / sum(w)``, ``w = max(weights, 0)``.

    ``labels``: int[G] in 0..k-1; ``weights``: float[G] (the UCB map on the grid). A cell whose
    clipped weights sum to zero gets its unweighted centroid; an empty cell gets ``fallback[i]``
    (its generator); an empty cell without ``fallback`` is a ValueError.
    """
    X = _points(grid_points, "grid_points")
    G = len(X)
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1:
        raise ValueError(f"k must be an integer >= 1, got {k!r}")
    lab = np.asarray(labels)
    if lab.shape != (G,) or not np.issubdtype(lab.dtype, np.integer):
        raise ValueError(f"labels must be int[{G}], got {lab.dtype}{lab.shape}")
    if G and (lab.min() < 0 or lab.max() >= k):
        raise ValueError(f"labels must lie in 0..{k - 1}")
    w = np.asarray(weights, dtype=float)
    if w.shape != (G,) or not np.all(np.isfinite(w)):
        raise ValueError(f"weights must be finite float[{G}], got shape {w.shape}")
    w = np.maximum(w, 0.0)
    count = np.bincount(lab, minlength=k).astype(float)
    sw = np.bincount(lab, weights=w, minlength=k)
    swx = np.bincount(lab, weights=w * X[:, 0], minlength=k)
    swy = np.bincount(lab, weights=w * X[:, 1], minlength=k)
    sx = np.bincount(lab, weights=X[:, 0], minlength=k)
    sy = np.bincount(lab, weights=X[:, 1], minlength=k)
    out = np.empty((k, 2))
    heavy = sw > 0
    nonempty = count > 0
    flat = nonempty & ~heavy
    out[heavy, 0] = swx[heavy] / sw[heavy]
    out[heavy, 1] = swy[heavy] / sw[heavy]
    out[flat, 0] = sx[flat] / count[flat]
    out[flat, 1] = sy[flat] / count[flat]
    empty = ~nonempty
    if empty.any():
        if fallback is None:
            raise ValueError(f"cell(s) {np.flatnonzero(empty).tolist()} are empty and no fallback was given")
        fb = _points(fallback, "fallback")
        if fb.shape != (k, 2):
            raise ValueError(f"fallback must have shape ({k}, 2), got {fb.shape}")
        out[empty] = fb[empty]
    return out


def generators(rule: str, positions, grid_points, ucb_values, iters: int = 50, tol: float = 1e-6) -> np.ndarray:
    """float[k, 2]: the Voronoi generators for robot ``positions`` (float[k, 2]) under ``rule``.

    ``ucb_values``: float[G], the GP-UCB map on ``grid_points`` (weights before clipping at 0).
    ``iters``/``tol`` bound the ``lloyd`` rule (``tol`` in domain units: max generator movement).
    """
    if rule not in RULES:
        raise ValueError(f"unknown generator rule {rule!r}; choose one of {', '.join(RULES)}")
    pos = _points(positions, "positions")
    X = _points(grid_points, "grid_points")
    w = np.asarray(ucb_values, dtype=float)
    if w.shape != (len(X),):
        raise ValueError(f"ucb_values must be float[{len(X)}], got shape {w.shape}")
    if isinstance(iters, bool) or not isinstance(iters, (int, np.integer)) or iters < 1:
        raise ValueError(f"iters must be an integer >= 1, got {iters!r}")
    if not (np.isfinite(tol) and tol >= 0):
        raise ValueError(f"tol must be a non-negative number, got {tol!r}")
    if rule == "positions":
        return pos.copy()
    k = len(pos)
    n = 1 if rule == "centroids" else int(iters)
    if not np.all(np.isfinite(w)):
        raise ValueError(f"ucb_values must be finite float[{len(X)}]")
    # the weights and weighted coordinates do not change between iterations: once
    wc = np.maximum(w, 0.0)
    wx, wy = wc * X[:, 0], wc * X[:, 1]
    g = pos.copy()
    axes = tensor_axes(X) if n > 1 and k > 1 else None  # the prediction grid: labels per axis
    kern = _kernel() if axes is not None else None
    for _ in range(n):
        if kern is not None:  # the same labels and sums in one compiled pass (lloyd_kernel.py)
            lab, sw, swx, swy = kern(axes[0], axes[1], g, wc, wx, wy)
            new = _from_sums(X, lab, sw, swx, swy, k, g)
        else:
            lab = nearest_generator(X, g) if axes is None else nearest_generator_tensor(*axes, g)
            new = _centroids(X, lab, wc, wx, wy, k, g)
        moved = float(np.max(np.hypot(*(new - g).T)))
        g = new
        if moved < tol:
            break
    return g


#: the compiled Lloyd iteration (agents/planning/lloyd_kernel.py): None until first asked, False
#: where numba cannot load it (then the numpy path, which gives the same bits)
_LLOYD = None


def _kernel():
    """The compiled iteration where numba is already loaded (an MCTS robot's process loads it for
    its search); elsewhere (BST fleets) the numpy path: the same bits, and importing numba for
    the partition alone would cost more start-up (about 0.5 s of CPU) than it saves."""
    global _LLOYD
    if _LLOYD is None:
        if "numba" not in sys.modules:
            return None
        try:
            from agents.planning.lloyd_kernel import cell_sums  # local: numba (0.31-0.37 s of CPU), may be missing
        except Exception:  # numba missing or broken: the numpy path
            _LLOYD = False
        else:
            _LLOYD = cell_sums
    return _LLOYD or None


def warm_lloyd() -> bool:
    """Load (or compile) the compiled Lloyd iteration now, on a tiny grid, so that no surfacing
    pays for it (the launcher calls it before its first fork). Returns whether it is available."""
    global _LLOYD
    if _LLOYD is None:
        try:
            import numba  # noqa: F401  (local: asked for it, 0.31-0.37 s of CPU: load numba, then the kernel)
        except Exception:
            _LLOYD = False
    kern = _kernel()
    if kern is None:
        return False
    axis = np.linspace(0.0, 1.0, 3)
    w = np.ones(9)
    try:
        kern(axis, axis, np.array([[0.0, 0.0], [1.0, 1.0]]), w, w, w)
    except Exception:  # it does not compile here: the numpy path
        _LLOYD = False
        return False
    return True


def _centroids(X, lab, wc, wx, wy, k, fallback) -> np.ndarray:
    """weighted_centroids' arithmetic, exactly (the same bincounts), for the Lloyd loop: clipped
    weights and weighted coordinates given, no re-validation, unweighted sums only if needed."""
    return _from_sums(X, lab, np.bincount(lab, weights=wc, minlength=k), np.bincount(lab, weights=wx, minlength=k),
                      np.bincount(lab, weights=wy, minlength=k), k, fallback)


def _from_sums(X, lab, sw, swx, swy, k, fallback) -> np.ndarray:
    """The centroids from the cells' weighted sums (sw, swx, swy); cells without weight as in
    weighted_centroids (unweighted centroid, or the fallback if empty)."""
    out = np.empty((k, 2))
    heavy = sw > 0
    out[heavy, 0] = swx[heavy] / sw[heavy]
    out[heavy, 1] = swy[heavy] / sw[heavy]
    if not heavy.all():
        count = np.bincount(lab, minlength=k).astype(float)
        flat = (count > 0) & ~heavy
        out[flat, 0] = np.bincount(lab, weights=X[:, 0], minlength=k)[flat] / count[flat]
        out[flat, 1] = np.bincount(lab, weights=X[:, 1], minlength=k)[flat] / count[flat]
        empty = count == 0
        out[empty] = fallback[empty]
    return out


def cell_of(robot_id: int, generators, box, grid_points=None) -> Region:
    """The Voronoi cell of ``generators[robot_id]`` within ``box``, as a :class:`Region`."""
    return Region(box, _points(generators, "generators"), owner=robot_id, grid_points=grid_points)
