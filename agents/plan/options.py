"""Typed options of the programs' verbs: what the CLI turns its flags into, once, at its edge.

Below the CLI (agents/cli/) no module sees an argparse namespace: the runner takes a
`MissionConfig` and a `RunOptions`, a robot process a `RobotOptions`, an experiment an
`ExperimentOptions`; the Python API (agents/api.py) builds the same records. comms/ and logs/
verbs (router, recorder, replay) take plain keyword arguments or their own records
(`logs.replay.PlayOptions`), since they may not import the programs.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from agents.plan.config import ConfigError

#: `hotspot run --live`: each robot's pose at most this often a second (a viewer draws at <= 60
#: frames a second; a 4-robot mission steps ~60 times a second per robot on this machine)
LIVE_RATE_HZ = 10.0


def check_external(external, robots: int) -> tuple[int, ...]:
    """`--external` ids, each a robot of the mission (exit 2 otherwise), sorted and unique."""
    ids = tuple(sorted(set(external or ())))
    bad = [r for r in ids if not 0 <= r < robots]
    if bad:
        raise ConfigError(f"--external {bad[0]} is not a robot of this {robots}-robot mission "
                          f"(ids 0..{robots - 1})")
    return ids


@dataclass(frozen=True)
class RunOptions:
    """`hotspot run`: what the runner reads besides the configuration."""

    out: str | None = None  # None: runs/<mission>/
    force: bool = False
    in_process: bool = False
    json: bool = False
    progress: bool = False
    external: tuple[int, ...] = ()  # robot ids started elsewhere (checked by check_external)
    listen: str | None = None
    connect: str | None = None
    zenoh_config: str | None = None
    key_file: str | None = None
    live: str | None = None  # [HOST:]PORT of the Foxglove live view
    live_wait: float = 0.0
    live_rate: float = LIVE_RATE_HZ
    exec_robots: bool = False  # start every robot as a fresh interpreter, not forked by the launcher


@dataclass(frozen=True)
class RobotOptions:
    """`hotspot robot`: one robot process."""

    id: int
    mission: str
    connect: list[str] = field(default_factory=list)
    listen: str | None = None  # None: comms.session.DEFAULT_LISTEN
    config: str | None = None  # None: ask the mission over Zenoh
    zenoh_config: str | None = None
    key_file: str | None = None
    out: str | None = None  # None: runs/<mission>/
    inc: int = 0
    recover: bool = False
    viz: bool = False
    viz_rate: float = LIVE_RATE_HZ
    watch_fd: int | None = None  # the runner's pipe (agents/system/children.py)


@dataclass(frozen=True)
class ExperimentOptions:
    """`hotspot experiment NAME`."""

    name: str
    trials: int | None = None
    methods: list | None = None
    jobs: int = 1
    fields: str | None = None
    resume: bool = False
    scheduler: str | None = None
    seed: int = 0
    field: str | None = None
    budget: int | None = None
    epoch_steps: int | None = None
    in_process: bool = True
    rollout_horizon: str | None = None
    rollout_boundary: str | None = None
    kernel: str | None = None
    starts: list | None = None
    json: bool = True
    out: str | None = None
