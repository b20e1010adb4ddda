"""In-process missions: the same Robot code as the robot processes, driven by a plain loop.

Used for the single-robot tables (I-III), for quick studies (partition variants) and as the
reference a fault-free multi-process mission must reproduce exactly: with no faults every
surfacing delivers every robot's new samples and position to every other robot, which is what
this loop does (Algorithm 3).
"""

from __future__ import annotations

import numpy as np

from agents.programs.config import MissionConfig
from agents.programs.outcome import METRIC_KEYS, mission_outcome, pooled_curve, step_metrics
from agents.robot import Robot
from agents.programs.setups import STREAM_PLANNER, STREAM_SENSOR, Sensor, build_setups, rng_for


def is_surfacing(t: int, cfg: MissionConfig) -> bool:
    """Robots surface every epoch_steps steps and once more when the budget is spent."""
    return t % cfg.epoch_steps == 0 or t == cfg.n_steps


def make_robots(cfg: MissionConfig, field):
    setups = build_setups(cfg, field)
    robots, sensors = [], []
    for s in setups:
        robots.append(Robot(s, rng_for(cfg.seed, STREAM_PLANNER, s.rid)))
        sensors.append(Sensor(field, s.noise_std, rng_for(cfg.seed, STREAM_SENSOR, s.rid)))
    starts = {r.rid: r.pos.copy() for r in robots}
    for r in robots:
        r.repartition(starts, 0)
    return robots, sensors


def simulate(cfg: MissionConfig, field, progress=None, curves: bool = True) -> dict:
    """Run a whole mission in this process. Returns the outcome plus curves and paths."""
    robots, sensors = make_robots(cfg, field)
    true_vals: dict[tuple[int, int], float] = {}
    own_curves = {k: [] for k in METRIC_KEYS}
    paths = [[r.pos.tolist()] for r in robots]
    epochs = 0
    for t in range(1, cfg.n_steps + 1):
        for r, sen in zip(robots, sensors):
            rec = r.step(sen)
            true_vals[(r.rid, rec["seq"])] = sen.last_true
            paths[r.rid].append(rec["pos"])
        if cfg.robots == 1 and curves:
            r = robots[0]
            path_true = [true_vals[k] for k in sorted(true_vals)]
            m = step_metrics(field, r.x_hat(), r.gp.mean, path_true, cfg.grid_n)
            for k in METRIC_KEYS:
                own_curves[k].append(float(m[k]))
        if is_surfacing(t, cfg) and cfg.robots > 1:
            epochs += 1
            surface_all(robots, t)
        if progress:
            progress(t, cfg.n_steps)
    rows = robots[0].dataset_array()
    tv = np.array([true_vals[(int(o), int(s))] for o, s in rows[:, :2]])
    out = mission_outcome(field, rows, tv, robots[0].s.true_hyper if cfg.gp == "true" else robots[0].hyper,
                          robots[0].s.noise_std, cfg.grid_n, cfg.detect_radius)
    if curves:
        out["curves"] = own_curves if cfg.robots == 1 else pooled_curve(
            field, rows, tv, robots[0].s.true_hyper, cfg.n_steps, cfg.grid_n)
    out["paths"] = paths
    out["robots"] = [
        {"id": r.rid, "samples_taken": r.own_seq, "dataset_size": len(r.samples), "dataset_digest": r.digest(),
         "hotspot": [float(v) for v in r.x_hat()]}
        for r in robots
    ]
    out["surfacings"] = epochs
    return out


def surface_all(robots, t: int) -> None:
    """A fault-free surfacing: everyone gets every peer's new samples and current position."""
    outboxes = {}
    for r in robots:
        peers_have = [p.have for p in robots if p is not r]
        lack = set()
        for h in peers_have:
            lack.update(r.lacking(h, origins={r.rid}))
        outboxes[r.rid] = r.sample_rows(lack)
    positions = {r.rid: r.pos.copy() for r in robots}
    for r in robots:
        inbox = [row for p in robots if p is not r for row in outboxes[p.rid]]
        r.merge(inbox)
    for r in robots:
        r.repartition(positions, t)
