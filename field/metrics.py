"""The paper's metrics (section V), in percent, and the time to detect hotspots (Tables IV, V).

With f the true field, x* its global maximiser, x_hat the reported hotspot (argmax of the posterior
mean at the time of evaluation), range = f_max - f_min, D the prediction grid and x_1..x_n the
measurement locations so far:

    terminal_regret_pct       = 100 (f(x*) - f(x_hat)) / range
    avg_cumulative_regret_pct = 100 (1/n) sum_i (f(x*) - f(x_i)) / range
    rmse_pct                  = 100 sqrt(mean_{x in D} (mu(x) - f(x))^2) / range
    distance_pct              = 100 |x_hat - x*| / diagonal of the box

Every metric is a pure function of the state at one mission time, so calling these at every time
gives the curves and window averages the experiments need.

Detection: hotspot h (one of `field.hotspots(k)`) is detected at the first mission time t at
which some measurement (any robot's) lies within `radius` of it. `DEFAULT_DETECT_RADIUS` = 1.0 deg:
one default step length (robots move 1 unit per step), so a path that passes over a hotspot
detects it whatever its phase along the step; it is 2.7% of the paper box's diagonal and well
inside the synthetic bumps (width 3.65 deg): a measurement 1 deg from a peak reads at least
exp(-1 / (2 * 3.65^2)) = 96% of the bump's height above its surroundings.
"""
from __future__ import annotations

import numpy as np

from field.base import Field
from field.validation import as_points
from field.grid import Grid

#: detection radius (degrees, the field's coordinate units); see the module docstring
DEFAULT_DETECT_RADIUS = 1.0


def metrics(field: Field, x_hat, mu_grid, path_values, grid: Grid | None = None) -> dict:
    """The four `*_pct` metrics of the module docstring, as floats.

    x_hat: (2,) reported hotspot. mu_grid: the posterior mean on `grid` (default `field.grid(130)`),
    shape (H*W,) or (H, W). path_values: TRUE field values at the samples taken so far (n >= 1).
    """
    x_hat = as_points(x_hat)
    if x_hat.shape[0] != 1:
        raise ValueError(f"x_hat must be one point (lon, lat), got shape {x_hat.shape}")
    path_values = np.asarray(path_values, dtype=np.float64).ravel()
    if path_values.size == 0:
        raise ValueError("path_values is empty: average cumulative regret needs >= 1 sample")
    if grid is None:
        grid = field.grid(130)
    n = grid.lon.size
    own = (grid.shape == (n, n) and np.array_equal(grid.lon, field.grid(n).lon)
           and np.array_equal(grid.lat, field.grid(n).lat))
    truth = field.truth(n) if own else field.values(grid.points)  # the cached truth when we can
    mu = np.asarray(mu_grid, dtype=np.float64).ravel()
    if mu.size != truth.size:
        raise ValueError(f"mu_grid has {mu.size} values, the grid {grid.shape} has {truth.size}")
    rng = field.range
    if not rng > 0:
        raise ValueError(f"field {field.name!r} is constant (range {rng}): metrics undefined")
    f_max = field.f_max
    # x_hat is normally a grid point (argmax of mu on the grid): read its truth off the grid, so
    # a recording that holds only the grid's truth reproduces this number exactly.
    on_grid = np.flatnonzero((grid.points[:, 0] == x_hat[0, 0])
                             & (grid.points[:, 1] == x_hat[0, 1]))
    f_hat = truth[on_grid[0]] if on_grid.size else field.values(x_hat)[0]
    return {
        "terminal_regret_pct": float(100.0 * (f_max - f_hat) / rng),
        "avg_cumulative_regret_pct": float(100.0 * np.mean(f_max - path_values) / rng),
        "rmse_pct": float(100.0 * np.sqrt(np.mean((mu - truth) ** 2)) / rng),
        "distance_pct": float(100.0 * np.linalg.norm(x_hat[0] - field.argmax) / field.box.diagonal),
    }


def detect_times(field: Field, xy, t, radius: float | None = None, k: int = 4) -> list:
    """Earliest mission times at which 1, 2, ..., k distinct hotspots had been detected.

    xy (N, 2) measurement locations and t (N,) their integer mission times, in any order and from
    any robots. Entry j is the (j+1)-th smallest per-hotspot first-detection time, or None if
    fewer than j+1 hotspots were ever detected (or the field has fewer than j+1 hotspots).
    """
    radius = DEFAULT_DETECT_RADIUS if radius is None else float(radius)
    if not radius > 0:
        raise ValueError(f"detection radius must be > 0, got {radius}")
    xy = as_points(xy, "xy")
    t = np.asarray(t).ravel()
    if t.shape[0] != xy.shape[0]:
        raise ValueError(f"xy has {xy.shape[0]} points but t has {t.shape[0]} times")
    if t.size and not np.issubdtype(t.dtype, np.integer):
        if not np.all(t == np.round(t)):
            raise ValueError("mission times t must be integers")
        t = t.astype(np.int64)
    hs = field.hotspots(k)
    first = np.full(hs.shape[0], np.iinfo(np.int64).max, dtype=np.int64)
    if t.size:
        d2 = ((xy[:, None, :] - hs[None, :, :]) ** 2).sum(axis=-1)  # (N, k)
        hit = d2 <= radius * radius
        first = np.where(hit, t[:, None].astype(np.int64), first[None, :]).min(axis=0)
    never = np.iinfo(np.int64).max
    times = np.sort(first)
    out = [int(v) if v != never else None for v in times]
    return out + [None] * (int(k) - len(out))
