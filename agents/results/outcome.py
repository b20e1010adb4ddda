"""A mission's science result from its samples alone: estimate, metrics, curves, detect times.

`hotspot run` calls this on the survivors' final dataset; `hotspot replay report` calls it on the
samples read back from MCAP. Same samples, same code, same numbers.

Metric curves (paper's figure after Table I). The estimate at mission time t is the argmax of a
GP under the hyperparameters the robot whose dataset the mission reports (the lowest-id
survivor) used at t. For one robot that GP holds every sample taken by t: its own GP at t,
operation for operation. For a fleet it is the combined GP as the fleet holds it, the paper's
GP_combined (Algorithm 3): the samples the lowest-id survivor held at the last surfacing at or
before t (`held_times`), constant between surfacings; the average cumulative regret is always
over the samples taken by t (the path, not a model). `pooled_curve(..., held=None)` pools every
sample taken by t instead, shared or not: what the fleet would report had it pooled its data at
every step (more optimistic than anything a robot holds). Nothing in it comes from the true
field but the metrics themselves (no oracle kernel: an AdaptGP or OptGP mission's curves and
final fit use only what the robots had).
The value "at the full budget" is the final estimate, after one full hyperparameter
optimisation started from the hyperparameters that robot used last (Algorithm 1, last lines).
"""

from __future__ import annotations

import numpy as np

from agents.gp.hyper import Hyper
from agents.gp.posterior import GridGP
from agents.robot import final_estimate
from field import samples
from field.metrics import DEFAULT_DETECT_RADIUS, detect_times, metrics

METRIC_KEYS = ("terminal_regret_pct", "avg_cumulative_regret_pct", "rmse_pct", "distance_pct")


def empty_comms() -> dict:
    """summary.json's comms block with nothing counted."""
    return {"messages_sent": 0, "messages_received": 0, "bytes_sent": 0, "bytes_received": 0, "links": {},
            "rejected": {}, "barrier_timeouts": 0}


def truth_at(field, xy) -> np.ndarray:
    """True field values at sample positions, one point at a time, exactly as the simulated
    sensor evaluates them (a batched evaluation can differ in the last bit), so the live run, the
    in-process simulator and replay (which reads the sensor's recorded truths) agree exactly."""
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    return np.array([field.values(p[None, :])[0] for p in xy])


def held_times(rows, n_steps: int, epoch_steps: int, surfaces=None) -> np.ndarray:
    """Per sample row, the mission time from which the fleet's combined GP holds it: the
    surfacing that ends its epoch (every epoch_steps, and the budget's last step), or, from the
    reporting robot's /surface records [{t, have {origin: highest contiguous seq}, above {origin:
    runs [first, last] held above it}}] (faults: a sample can arrive surfacings later; a byte
    budget can leave gaps), the first surfacing at which that robot held it, and never before its
    epoch's end. A sample no record covers counts from the last step."""
    rows = samples.as_rows(rows)
    t = rows[:, samples.T].astype(np.int64)
    e = int(epoch_steps)
    base = np.minimum(-(-t // e) * e, int(n_steps))
    recs = [s for s in (surfaces or []) if isinstance(s, dict) and "have" in s]
    if not recs:
        return base
    held = np.full(len(rows), int(n_steps), dtype=np.int64)
    origin, seq = rows[:, samples.ORIGIN].astype(np.int64), rows[:, samples.SEQ].astype(np.int64)
    for s in sorted(recs, key=lambda s: int(s["t"])):
        top = np.array([int(s["have"].get(str(o), s["have"].get(o, -1))) for o in origin.tolist()], dtype=np.int64) \
            if len(rows) else np.empty(0, np.int64)
        mine = seq <= top
        for o, rs in (s.get("above") or {}).items():
            for a, b in rs:
                mine |= (origin == int(o)) & (seq >= int(a)) & (seq <= int(b))
        now = mine & (held > int(s["t"]))
        held[now] = int(s["t"])
    return np.maximum(held, base)


def pooled_curve(field, rows: np.ndarray, true_values: np.ndarray, hyper, n_steps: int, grid_n: int,
                 held=None) -> dict:
    """Metrics at t = 1..n_steps of the GP of the samples held at t: those with time <= t
    (`held` None: the pooled GP), or those whose `held` time (`held_times`) is <= t (the
    fleet's combined GP); the average cumulative regret is over the samples taken by t.

    `hyper`: a Hyper (all along), or {t: Hyper} the hyperparameters in use after step t (a time
    missing keeps the previous ones). Incremental, as a robot's own GP: the samples of each
    mission time are appended as one block (O(n G) each), then the hyperparameters are set if
    they changed (a refit), so for one robot this is its own GP, operation for operation."""
    rows = samples.as_rows(rows)
    tv_all = np.asarray(true_values, dtype=float)
    path_t = np.sort(rows[:, samples.T].astype(int))
    path_tv = tv_all[np.argsort(rows[:, samples.T].astype(int), kind="stable")]
    held_t = rows[:, samples.T].astype(int) if held is None else np.asarray(held, dtype=int)
    order = np.lexsort((rows[:, samples.SEQ], rows[:, samples.ORIGIN], held_t))
    rows, held_t = rows[order], held_t[order]
    grid = field.grid(grid_n)
    by_t = hyper if isinstance(hyper, dict) else {}
    current = hyper if not isinstance(hyper, dict) else by_t[min(by_t)]
    gp = GridGP(current, grid.points, capacity=max(len(rows), 1))
    curves = {k: [] for k in METRIC_KEYS}
    bounds = np.searchsorted(held_t, np.arange(0, n_steps + 1), side="right")
    taken = np.searchsorted(path_t, np.arange(0, n_steps + 1), side="right")
    for t in range(1, n_steps + 1):
        a, b = bounds[t - 1], bounds[t]
        if b > a:
            gp.add(rows[a:b, samples.XY], rows[a:b, samples.VALUE])
        h = by_t.get(t, current)
        if h != current:
            gp.set_hyper(h)
            current = h
        mu = gp.mean
        x_hat = grid.points[int(np.argmax(mu))]
        m = metrics(field, x_hat, mu, path_tv[:taken[t]], grid=grid)
        for k in METRIC_KEYS:
            curves[k].append(float(m[k]))
    return curves


def mission_science(field, rows, true_values, init_hyper: Hyper, noise_std: float, grid_n: int,
                    detect_radius: float | None = None, k_hotspots: int = 4) -> dict:
    """Final estimate and metrics of a mission from its dataset (rows: origin, seq, t, lon, lat, y).

    Returns {hotspot, true_hotspot, metrics, detect_times, final_fit {hyper, converged, message}}."""
    rows = samples.as_rows(rows)
    tv = np.asarray(true_values, dtype=float)
    grid = field.grid(grid_n)
    x_hat, mu, hyper, (ok, msg) = final_estimate(rows, grid, init_hyper, noise_std)
    m = metrics(field, x_hat, mu, tv, grid=grid)
    r = DEFAULT_DETECT_RADIUS if detect_radius is None else detect_radius
    dt = detect_times(field, rows[:, samples.XY], rows[:, samples.T].astype(int), radius=r, k=k_hotspots)
    return {
        "hotspot": [float(x_hat[0]), float(x_hat[1])],
        "true_hotspot": [float(v) for v in field.argmax],
        "metrics": {k: float(m[k]) for k in METRIC_KEYS},
        "detect_times": [None if v is None else int(v) for v in dt],
        "final_fit": {"hyper": hyper.to_dict(), "converged": ok, "message": msg},
    }
