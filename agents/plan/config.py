"""Mission configuration: one validated, JSON-serialisable record shared by every process.

`hotspot run` builds a `MissionConfig` from its flags, writes it to the output directory and
serves it over Zenoh; every robot process rebuilds the identical object from that JSON, so all of
them agree on the field, the planner, the budget, the epochs and the seed.
"""

from __future__ import annotations

import dataclasses
import json
import math
import secrets
from dataclasses import dataclass

from comms.faults import FaultConfig, faults_from_dict
from field.errors import InputError
from field.validation import Interval, Options

PLANNERS = ("mcts", "bst")
GP_MODES = ("true", "adapt", "opt")
PARTITIONS = ("voronoi", "none")
GENERATOR_RULES = ("positions", "centroids", "lloyd")
MCTS_KERNELS = ("auto", "numba", "numpy")
#: GP-MCTS rollouts of "the remaining time budget minus the node's depth" (paper section V): the
#: mission's remaining budget, or the epoch's remaining steps (a fleet robot replans in a new cell
#: every epoch); at the region's edge a rollout step is redrawn among those that stay inside, or
#: the rollout ends there. docs/science.md has the study behind the defaults.
ROLLOUT_HORIZONS = ("mission", "epoch")
ROLLOUT_BOUNDARIES = ("redraw", "stop")
#: (horizon, boundary) when not given: one robot, and a fleet (docs/science.md: the choice study)
ROLLOUT_DEFAULT_SINGLE = ("mission", "stop")
ROLLOUT_DEFAULT_FLEET = ("epoch", "redraw")
#: the GP's kernel for TrueGP, AdaptGP and OptGP: the paper's SE, or product Matern 3/2, 5/2
#: (agents/gp/kernel.py)
KERNELS = ("se", "matern32", "matern52")
COMPRESSIONS = ("zstd", "lz4", "none")

#: Paper section V: the single robot starts at (-149, 16) on the synthetic field and (-142, 18) on
#: chlorophyll; the chlorophyll fleet at the four given points.
SINGLE_STARTS = {"synthetic": (-149.0, 16.0), "chlorophyll": (-142.0, 18.0)}
CHLOROPHYLL_FLEET_STARTS = [(-135.0, 12.0), (-132.0, 12.0), (-137.0, 12.0), (-138.0, 11.0)]


#: The layout of a configuration file (config.json, `--config`). A file without "format" was
#: written before the key existed and is read as format 1; a newer format is refused with one line.
CONFIG_FORMAT = 1


class ConfigError(InputError):
    """A configuration value is wrong; the message is one line that says what to fix."""


def fresh_mission_name() -> str:
    """A unique mission name, so parallel runs and trials never share a key space."""
    return "m-" + secrets.token_hex(4)


@dataclass
class MissionConfig:
    mission: str = ""
    robots: int = 4
    field: str = "synthetic"
    planner: str = "mcts"
    gp: str = "true"
    partition: str = "voronoi"
    generators: str = "lloyd"
    budget: int | None = None  # None: 350 for one robot (Table I), 130 for a fleet (Tables IV-VI)
    epoch_steps: int = 10
    seed: int = 0
    noise_pct: float = 5.0  # sensor noise std, percent of the field's range (paper section V)
    step: float = 1.0
    eta: float = 0.0  # measurement time; a step costs step + eta of the budget
    iterations: int = 50
    delta: float = 0.1
    grid_n: int = 130
    starts: list[list[float]] | None = None
    bst_angle: float | None = None
    detect_radius: float | None = None
    barrier_timeout: float = 10.0
    start_timeout: float | None = None  # None: derived (agents/mission/deadlines.py)
    # the faults, parsed once (comms.faults.FaultConfig); given as the faults file's TOML-shaped
    # dict (validated() parses it), None or {} for none. config.json holds `to_dict()`'s form.
    faults: FaultConfig | None = None
    record: bool = True
    resend_all: bool = False  # traffic baseline: resend every own sample at every surfacing
    wire: str = "binary"  # envelope format of data, ack, repair and report: binary | json (docs/messages.md)
    send_order: str = "oldest"  # which own samples go first in a data message (comms/send_order.py)
    mcts_kernel: str = "auto"  # MCTS search loop: auto | numba | numpy (the same plans bit for bit)
    # rollouts last the mission's remaining budget or the epoch's steps; a rollout step leaving the
    # region is redrawn or the rollout stops; None: ROLLOUT_DEFAULT_SINGLE or ROLLOUT_DEFAULT_FLEET
    rollout_horizon: str | None = None
    rollout_boundary: str | None = None
    kernel: str = "se"  # the GP's kernel: se | matern32 | matern52 (product Matern)
    compression: str = "zstd"  # the recordings' chunk compression: none | lz4 | zstd (logs/writer.py)

    # ------------------------------------------------------------------ derived values
    @property
    def n_steps(self) -> int:
        """Steps the budget allows: each step moves `step` at unit speed and measures for `eta`."""
        return int(math.floor(self.budget / (self.step + self.eta) + 1e-9))

    @property
    def field_kind(self) -> str:
        return self.field.split(":", 1)[0]

    @property
    def fault_config(self) -> FaultConfig:
        """The faults (an empty FaultConfig, which injects nothing, for none)."""
        return self.faults if self.faults is not None else FaultConfig()

    def to_dict(self) -> dict:
        """The JSON-shaped record (faults in the faults file's form, {} for none)."""
        d = dataclasses.asdict(dataclasses.replace(self, faults=None))
        d["faults"] = self.faults.to_dict() if self.faults is not None else {}
        return d

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)

    def to_file_json(self) -> str:
        """config.json's text: the configuration and the format it is written in."""
        return json.dumps({**self.to_dict(), "format": CONFIG_FORMAT}, sort_keys=True)

    @classmethod
    def from_dict(cls, d: dict) -> "MissionConfig":
        if not isinstance(d, dict):
            raise ConfigError("configuration must be a JSON object")
        d = dict(d)
        fmt = d.pop("format", 1)
        if isinstance(fmt, bool) or not isinstance(fmt, int) or fmt < 1:
            raise ConfigError(f"configuration format must be a positive integer, got {fmt!r:.40}")
        if fmt > CONFIG_FORMAT:
            from agents import __version__

            raise ConfigError(f"configuration format {fmt} was written by a newer hotspot-swarm; this one "
                              f"({__version__}) reads format {CONFIG_FORMAT}: read it with the version that wrote it")
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            from agents import __version__

            raise ConfigError(f"unknown configuration key(s): {', '.join(repr(k)[:40] for k in unknown[:5])} "
                              f"(hotspot-swarm {__version__} reads the keys of docs/configuration.md; a file written "
                              f"by a newer version is read by that version)")
        return cls(**d).validated()

    @classmethod
    def from_json(cls, text: str) -> "MissionConfig":
        try:
            d = json.loads(text)
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise ConfigError(f"configuration is not valid JSON: {e}") from None
        return cls.from_dict(d)

    # ------------------------------------------------------------------ validation
    def validated(self) -> "MissionConfig":
        """Check every value, fill defaults; raise ConfigError with a one-line message."""
        from comms.keys import validate_mission_name

        if not self.mission:
            self.mission = fresh_mission_name()
        try:
            validate_mission_name(self.mission)
        except ValueError as e:
            raise ConfigError(str(e)) from None
        _int(self, "robots", lo=1, hi=64)
        _choice(self, "planner", PLANNERS)
        _choice(self, "gp", GP_MODES)
        _choice(self, "partition", PARTITIONS)
        _choice(self, "generators", GENERATOR_RULES)
        _choice(self, "mcts_kernel", MCTS_KERNELS)
        dflt = ROLLOUT_DEFAULT_SINGLE if self.robots == 1 else ROLLOUT_DEFAULT_FLEET
        if self.rollout_horizon is None:
            self.rollout_horizon = dflt[0]
        if self.rollout_boundary is None:
            self.rollout_boundary = dflt[1]
        _choice(self, "rollout_horizon", ROLLOUT_HORIZONS)
        _choice(self, "rollout_boundary", ROLLOUT_BOUNDARIES)
        _choice(self, "kernel", KERNELS)

        from comms.spec import WIRES
        from comms.send_order import ORDERS

        _choice(self, "wire", WIRES)
        _choice(self, "send_order", ORDERS)
        _choice(self, "compression", COMPRESSIONS)
        if self.budget is None:
            self.budget = 350 if self.robots == 1 else 130
        _int(self, "budget", lo=1, hi=100_000)
        _int(self, "epoch_steps", lo=1, hi=100_000)
        _int(self, "seed", lo=0, hi=2**63 - 1)
        _int(self, "iterations", lo=1, hi=100_000)
        _int(self, "grid_n", lo=4, hi=1000)
        _num(self, "noise_pct", lo=0.0, hi=100.0, lo_open=True)
        _num(self, "step", lo=0.0, hi=1e6, lo_open=True)
        _num(self, "eta", lo=0.0, hi=1e6)
        _num(self, "delta", lo=0.0, hi=1.0, lo_open=True, hi_open=True)
        _num(self, "barrier_timeout", lo=0.0, hi=86400.0, lo_open=True)
        if self.start_timeout is not None:
            _num(self, "start_timeout", lo=0.0, hi=86400.0, lo_open=True)
        if self.detect_radius is not None:
            _num(self, "detect_radius", lo=0.0, hi=1e6, lo_open=True)
        if self.bst_angle is not None:
            _num(self, "bst_angle", lo=-1e3, hi=1e3)
        if self.n_steps < 1:
            raise ConfigError(f"budget {self.budget} allows no step of length {self.step} + eta {self.eta}")
        if self.starts is not None:
            if not isinstance(self.starts, list) or not all(
                isinstance(p, (list, tuple)) and len(p) == 2 and all(_finite(v) for v in p) for p in self.starts
            ):
                raise ConfigError("starts must be a list of [lon, lat] pairs of finite numbers")
            if len(self.starts) < self.robots:
                raise ConfigError(f"--starts gives {len(self.starts)} positions for {self.robots} robots")
            self.starts = [[float(a), float(b)] for a, b in self.starts[: self.robots]]
        for name in ("record", "resend_all"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"{name.replace('_', '-')} must be true or false, got {getattr(self, name)!r:.40}")
        if isinstance(self.faults, dict):  # the faults file's form: parsed here, once
            try:
                self.faults = faults_from_dict(self.faults) if self.faults else None
            except ValueError as e:
                # split on newlines only: str.splitlines also splits on \x1c-\x1e, \x85, ... (a key may hold them)
                raise ConfigError(str(e).split("\n")[0] or "bad faults") from None
        elif self.faults is not None and not isinstance(self.faults, FaultConfig):
            raise ConfigError("faults must be an object")
        if self.faults is not None:
            fc = self.faults
            try:
                fc.check_robots(self.robots)
            except ValueError as e:
                raise ConfigError(str(e).split("\n")[0] or "bad faults") from None
            for rid, t in sorted(fc.crash.items()):
                if t > self.n_steps:
                    raise ConfigError(f"faults: crash.'{rid}' at t = {t} is beyond the budget's {self.n_steps} steps")
            for rid, t in sorted(fc.restart.items()):
                if t >= self.n_steps:
                    raise ConfigError(f"faults: restart.'{rid}' at t = {t} leaves no step of the budget's "
                                      f"{self.n_steps} (a restart must come before t = {self.n_steps})")
            # (a stall at the final surfacing is caught up in the reconciliation after it)
        if not isinstance(self.field, str) or not self.field:
            raise ConfigError("field must be a spec string: synthetic, chlorophyll:PATH or grid:PATH.npz")
        return self


def is_surfacing(t: int, cfg: MissionConfig) -> bool:
    """Robots surface every epoch_steps steps and once more when the budget is spent."""
    return t % cfg.epoch_steps == 0 or t == cfg.n_steps


def n_surfacings(cfg: MissionConfig) -> int:
    """How many surfacings a mission holds (the last one is the final surfacing)."""
    return cfg.n_steps // cfg.epoch_steps + (1 if cfg.n_steps % cfg.epoch_steps else 0)


def _finite(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _check(cfg, name: str, c, shown: str | None = None):
    """The value of `name` against the constraint `c` (field/validation.py), or ConfigError."""
    v = getattr(cfg, name)
    if not c.holds(v):
        raise ConfigError(f"{shown or name.replace('_', '-')} must be {c.describe()}, got {v!r}")
    return v


def _int(cfg, name, lo, hi):
    _check(cfg, name, Interval(int, lo, hi))


def _num(cfg, name, lo, hi, lo_open=False, hi_open=False):
    closed = {(False, False): "both", (True, False): "right", (False, True): "left", (True, True): "neither"}
    setattr(cfg, name, float(_check(cfg, name, Interval(float, lo, hi, closed[lo_open, hi_open]))))


def _choice(cfg, name, choices):
    _check(cfg, name, Options(tuple(choices)), shown=name)
