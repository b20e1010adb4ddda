"""The flags that make up a mission's configuration and its faults, shared by `hotspot run`, and
their one conversion into a `MissionConfig` (agents/plan/config.py): from the flags, or from
`--config FILE` with the flags typed beside it on top."""

from __future__ import annotations

import argparse

from agents.cli.args import BadInput, add_kernel_flag, add_rollout_flags, parse_starts
from agents.plan.config import COMPRESSIONS, GENERATOR_RULES, GP_MODES, MCTS_KERNELS, PARTITIONS, PLANNERS, ConfigError, MissionConfig
from comms.spec import WIRES
from comms.send_order import ORDERS


#: argparse names of the flags that make up a mission's configuration (and faults)
MISSION_ATTRS = ("robots", "field", "planner", "gp", "partition", "generators", "budget", "epoch_steps", "seed",
                 "noise_pct", "step", "eta", "iterations", "mcts_kernel", "rollout_horizon",
                 "rollout_boundary", "kernel", "starts", "bst_angle", "detect_radius",
                 "grid_n", "barrier_timeout", "resend_all", "wire", "send_order", "mission", "faults", "dropout",
                 "crash", "restart", "faulty_final", "no_record", "compression")


def add_mission_flags(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("mission")
    d = MissionConfig  # every default is the configuration's own (agents/plan/config.py)
    g.add_argument("--robots", type=int, default=d.robots,
                   help=f"number of robots (default {d.robots}; 1 = Table I's single robot)")
    g.add_argument("--field", default=d.field, help=f"field spec (default {d.field}; docs/fields.md)")
    g.add_argument("--planner", choices=PLANNERS, default=d.planner, help=f"GP-MCTS or boustrophedon (default {d.planner})")
    g.add_argument("--gp", choices=GP_MODES, default=d.gp, help=f"hyperparameters known, scheduled or optimised (default {d.gp})")
    g.add_argument("--partition", choices=PARTITIONS, default=d.partition, help=f"fleet partition (default {d.partition})")
    g.add_argument("--generators", choices=GENERATOR_RULES, default=d.generators,
                   help="Voronoi generators: robot positions, one weighted-centroid step, or Lloyd iterations "
                        f"(default {d.generators}; see README)")
    g.add_argument("--budget", type=int, default=None, help="time budget (default 350 for one robot, 130 for a fleet)")
    g.add_argument("--epoch-steps", type=int, default=d.epoch_steps, help=f"steps between surfacings (default {d.epoch_steps})")
    g.add_argument("--seed", type=int, default=d.seed, help=f"random seed (default {d.seed})")
    g.add_argument("--noise-pct", type=float, default=d.noise_pct,
                   help=f"sensor noise std, %% of the field range (default {d.noise_pct:g})")
    g.add_argument("--step", type=float, default=d.step, help=f"step length (default {d.step:g})")
    g.add_argument("--eta", type=float, default=d.eta, help=f"measurement time (default {d.eta:g})")
    g.add_argument("--iterations", type=int, default=d.iterations, help=f"MCTS build iterations (default {d.iterations})")
    g.add_argument("--mcts-kernel", choices=MCTS_KERNELS, default=d.mcts_kernel,
                   help="MCTS search loop: compiled (numba) where it applies, or the numpy reference; "
                        f"both plan the same paths (default {d.mcts_kernel})")
    add_rollout_flags(g, None, None)
    add_kernel_flag(g, d.kernel)
    g.add_argument("--starts", type=parse_starts, default=None, help="start positions 'lon,lat;lon,lat;...'")
    g.add_argument("--bst-angle", type=float, default=None, help="fix the boustrophedon orientation (radians)")
    g.add_argument("--detect-radius", type=float, default=None, help="hotspot detection radius (degrees)")
    g.add_argument("--grid", type=int, default=d.grid_n, dest="grid_n",
                   help=f"prediction grid points per axis (default the paper's {d.grid_n})")
    g.add_argument("--barrier-timeout", type=float, default=None,
                   help=f"seconds to wait for a live peer (default {d.barrier_timeout:g}; a fleet of processes: "
                        f"{d.barrier_timeout:g} s x max(1, (robots + 2) / (3 x cores)), "
                        f"agents/mission/deadlines.py)")
    g.add_argument("--resend-all", action="store_true",
                   help="traffic baseline: every robot resends all its samples at every surfacing")
    g.add_argument("--wire", choices=WIRES, default=d.wire,
                   help=f"envelope format of data, ack, repair and report messages (default {d.wire}; "
                        "docs/messages.md)")
    g.add_argument("--send-order", choices=ORDERS, default=d.send_order,
                   help="which own samples a data message carries first when a byte budget cuts it: "
                        f"oldest, newest, spread (farthest-point), ucb (default {d.send_order}; docs/faults.md)")
    g.add_argument("--mission", default="", help="mission name (default: a fresh unique name)")
    g.add_argument("--compression", choices=COMPRESSIONS, default=d.compression,
                   help=f"chunk compression of the recordings (default {d.compression}; docs/recording.md)")


def _default_barrier(a) -> float:
    """A fleet of robot processes (`hotspot run` without --in-process) waits longer at its barriers
    the more processes share a core (agents/mission/deadlines.py barrier_timeout_for); in process
    (logical time), and for any other command, the configuration's default."""
    if getattr(a, "cmd", None) == "run" and not getattr(a, "in_process", False):
        from agents.mission.deadlines import barrier_timeout_for

        return barrier_timeout_for(a.robots)
    return MissionConfig.barrier_timeout


def config_from_args(a) -> MissionConfig:
    if getattr(a, "config", None):
        return config_from_file(a)
    cfg = MissionConfig(
        mission=a.mission, robots=a.robots, field=a.field, planner=a.planner, gp=a.gp, partition=a.partition,
        generators=a.generators, budget=a.budget, epoch_steps=a.epoch_steps, seed=a.seed, noise_pct=a.noise_pct,
        step=a.step, eta=a.eta, iterations=a.iterations, starts=a.starts, bst_angle=a.bst_angle,
        detect_radius=a.detect_radius, grid_n=a.grid_n, resend_all=a.resend_all, mcts_kernel=a.mcts_kernel,
        rollout_horizon=a.rollout_horizon, rollout_boundary=a.rollout_boundary, kernel=a.kernel,
        wire=a.wire, send_order=a.send_order,
        compression=a.compression,
        barrier_timeout=_default_barrier(a) if a.barrier_timeout is None else a.barrier_timeout,
        start_timeout=getattr(a, "start_timeout", None),
    )
    if (getattr(a, "faults", None) or getattr(a, "dropout", None) is not None or getattr(a, "crash", None)
            or getattr(a, "restart", None) or getattr(a, "faulty_final", False)):
        cfg.faults = faults_from_args(a)
    if getattr(a, "no_record", False):
        cfg.record = False
    return cfg.validated()


def config_from_file(a) -> MissionConfig:
    """`run --config FILE [flags]`: the configuration as written, with the mission and fault
    flags given beside it on top (the flags win; the runner records the result in config.json)."""
    d = _read_config_dict(a)
    given = set(getattr(a, "given", ())) & set(MISSION_ATTRS)  # what was typed (track_given)
    for attr in given - {"faults", "dropout", "crash", "restart", "faulty_final", "no_record"}:
        d[attr] = getattr(a, attr)
    if "no_record" in given and a.no_record:
        d["record"] = False
    if given & {"faults", "dropout", "crash", "restart", "faulty_final"}:
        from comms.faults import FaultConfigError, faults_from_dict, load_faults_toml, with_cli

        try:
            base = load_faults_toml(a.faults) if a.faults else faults_from_dict(d.get("faults") or {})
        except FaultConfigError:
            raise
        except ValueError as e:
            raise ConfigError(f"--config {a.config}: faults: {e}") from None
        fc = with_cli(base, dropout=a.dropout, crash=[f"{i}@{t}" for i, t in a.crash or []],
                      restart=[f"{i}@{t}" for i, t in a.restart or []],
                      faulty_final=True if a.faulty_final else None)
        d["faults"] = fc  # parsed once: MissionConfig takes the FaultConfig as it is
    return MissionConfig.from_dict(d)


def _read_config_dict(a) -> dict:
    import json

    try:
        raw = open(a.config, "rb").read()
    except OSError as e:
        raise ConfigError(f"cannot read config {a.config}: {e.strerror or e}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise ConfigError(f"--config {a.config}: not a UTF-8 text file (a configuration is JSON, "
                          f"as a run's config.json)") from None
    try:
        d = json.loads(text)
    except json.JSONDecodeError as e:
        raise ConfigError(f"--config {a.config}: configuration is not valid JSON: {e}") from None
    if not isinstance(d, dict):
        raise ConfigError(f"--config {a.config}: configuration must be a JSON object")
    return d


#: `run` flags an in-process mission cannot honour (there is no network): refused, never ignored
NETWORK_FLAGS = (("listen", "--listen"), ("zenoh_config", "--zenoh-config"), ("external", "--external"),
                 ("key_file", "--key-file"), ("barrier_timeout", "--barrier-timeout"), ("connect", "--connect"),
                 ("start_timeout", "--start-timeout"), ("exec_robots", "--exec-robots"))


def refuse_network_flags(a) -> None:
    """--in-process runs every robot in this process: a network flag would be silently ignored."""
    for attr, flag in NETWORK_FLAGS:
        if getattr(a, attr, None) not in (None, False, [], ""):
            raise BadInput(f"{flag} needs robot processes over Zenoh; drop it or drop --in-process")


def faults_from_args(a):
    """Fault flags and --faults FILE merged into one comms.faults.FaultConfig (parsed once)."""
    from comms.faults import load_faults_toml, with_cli

    base = load_faults_toml(a.faults) if a.faults else None
    cfg = with_cli(base, dropout=a.dropout, crash=[f"{i}@{t}" for i, t in a.crash or []],
                   restart=[f"{i}@{t}" for i, t in a.restart or []],
                   faulty_final=True if a.faulty_final else None)
    cfg.check_robots(a.robots)
    return cfg
