"""From a MissionConfig to the robots' setups: starts, seeds, sensors, TrueGP kernel.

Shared by the in-process simulator (agents/mission/inprocess.py), the robot process (agents/mission/robot_process.py) and
replay, so every path derives exactly the same robots from the same configuration.
"""

from __future__ import annotations

import math

import numpy as np

from agents.planning.bst import fleet_strips
from agents.plan.config import CHLOROPHYLL_FLEET_STARTS, SINGLE_STARTS, ConfigError, MissionConfig
from agents.plan.kernel_cache import true_hyper
from agents.robot import RobotSetup

# Purposes of the per-robot random streams (kept apart so that, e.g., planning more or less
# never shifts the sensor noise).
STREAM_PLANNER, STREAM_SENSOR, STREAM_BST = 1, 2, 3


def rng_for(seed: int, purpose: int, rid: int = 0, inc: int = 0) -> np.random.Generator:
    return np.random.default_rng([int(seed), int(purpose), int(rid), int(inc)])


def default_starts(cfg: MissionConfig, box) -> list[tuple[float, float]]:
    """Paper starts: one robot at (-149, 16) (synthetic) or (-142, 18) (chlorophyll); a fleet on
    the synthetic field in a 1-unit-spaced cluster near the bottom left, built for any size; the
    chlorophyll fleet at the paper's four points (more robots continue 1 unit west of the last)."""
    if cfg.starts is not None:
        starts = [tuple(p) for p in cfg.starts]
        for rid, p in enumerate(starts):
            if not box.contains(np.array([p]))[0]:
                raise ConfigError(f"--starts: robot {rid}'s start ({p[0]:g}, {p[1]:g}) lies outside the field's box "
                                  f"(lon {box.lon_min:g}..{box.lon_max:g}, lat {box.lat_min:g}..{box.lat_max:g})")
        return starts
    kind = cfg.field_kind
    if cfg.robots == 1 and kind in SINGLE_STARTS:
        starts = [SINGLE_STARTS[kind]]
    elif kind == "chlorophyll":
        starts = list(CHLOROPHYLL_FLEET_STARTS[: cfg.robots])
        while len(starts) < cfg.robots:
            lon, lat = starts[-1]
            starts.append((lon - 1.0, lat))
    else:
        # Bottom-left cluster for the synthetic field (and any user grid, scaled to its box):
        # rows of ceil(sqrt(k)) robots, 1 step apart, from 10% in from the corner.
        cols = max(1, math.ceil(math.sqrt(cfg.robots)))
        x0 = box.lon_min + 0.1 * box.width
        y0 = box.lat_min + 0.1 * box.height
        if kind == "synthetic" and cfg.robots == 1:
            x0, y0 = SINGLE_STARTS["synthetic"]
        starts = [(x0 + cfg.step * (i % cols), y0 + cfg.step * (i // cols)) for i in range(cfg.robots)]
    for p in starts:
        if not box.contains(np.array([p]))[0]:
            raise ConfigError(f"start {p} lies outside the field's box")
    return starts


def noise_std(cfg: MissionConfig, field) -> float:
    """Sensor noise std: noise_pct percent of the field's range (paper: 5%)."""
    return cfg.noise_pct / 100.0 * field.range


def bst_angle(cfg: MissionConfig) -> float:
    """BST orientation: drawn per trial from the seed unless fixed (the paper attributes BST's
    variance to its orientation). One angle for the whole fleet so strips are parallel."""
    if cfg.bst_angle is not None:
        return float(cfg.bst_angle)
    return float(rng_for(cfg.seed, STREAM_BST).uniform(0.0, math.pi))


def build_setups(cfg: MissionConfig, field) -> list[RobotSetup]:
    grid = field.grid(cfg.grid_n)
    sn = noise_std(cfg, field)
    th = true_hyper(field, sn, kernel=cfg.kernel)
    starts = default_starts(cfg, field.box)
    angle = bst_angle(cfg)
    strips = fleet_strips(field.box, np.array(starts), angle) if (cfg.planner == "bst" and cfg.robots > 1) else None
    setups = []
    for rid in range(cfg.robots):
        setups.append(
            RobotSetup(
                rid=rid,
                n_robots=cfg.robots,
                box=field.box,
                grid=grid,
                true_hyper=th,
                noise_std=sn,
                n_steps=cfg.n_steps,
                start=starts[rid],
                planner=cfg.planner,
                gp_mode=cfg.gp,
                partition=cfg.partition,
                generator_rule=cfg.generators,
                step=cfg.step,
                iterations=cfg.iterations,
                delta=cfg.delta,
                bst_angle=angle,
                bst_region=None if strips is None else strips[rid],
                mcts_kernel=cfg.mcts_kernel,
                epoch_steps=cfg.epoch_steps,
                rollout_horizon=cfg.rollout_horizon,
                rollout_boundary=cfg.rollout_boundary,
            )
        )
    return setups


class Sensor:
    """The simulator's sensor: the true field plus Gaussian noise from the robot's own stream."""

    def __init__(self, field, noise_std: float, rng: np.random.Generator):
        self.field, self.noise_std, self.rng = field, noise_std, rng
        self.last_true = float("nan")

    def __call__(self, pos) -> float:
        self.last_true = float(self.field.values(np.asarray(pos, dtype=float).reshape(1, 2))[0])
        return self.last_true + float(self.rng.normal(0.0, self.noise_std))


def make_robots(cfg: MissionConfig, field):
    """Bare robots and their sensors, as a robot node builds them but without a protocol, a log
    or a network (benchmarks of one robot's step, unit tests of the brain)."""
    from agents.robot import Robot

    setups = build_setups(cfg, field)
    return ([Robot(s, rng_for(cfg.seed, STREAM_PLANNER, s.rid)) for s in setups],
            [Sensor(field, s.noise_std, rng_for(cfg.seed, STREAM_SENSOR, s.rid)) for s in setups])
