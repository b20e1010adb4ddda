"""`hotspot`: the command line. Parses, validates, dispatches; the work lives in other modules.

argparse lives here only: each verb's flags become typed options once, in `_dispatch`
(agents/programs/options.py; plain keyword arguments for the verbs of comms/ and logs/), so no
module below the CLI reads an argparse namespace.

Exit codes (BRIEF contract, docs/errors.md; the table is field/errors.py `EXIT_CODES`): every
error the project raises on purpose is a `HotspotError` carrying its exit code (2 for bad input,
`InputError`, with one line on stderr and no traceback; 1 for an environment failure, one plain
line); anything else is 1, also one line naming what failed (`--debug` shows the traceback).
"""

from __future__ import annotations

import argparse
import os
import sys

from agents.programs.environment import from_environment, size_zenoh_runtime

from_environment()  # first, before numpy loads: one BLAS thread, inherited by every child process

from agents.programs.config import (COMPRESSIONS, GENERATOR_RULES, GP_MODES, KERNELS, MCTS_KERNELS, PARTITIONS,
                                    PLANNERS, ROLLOUT_BOUNDARIES, ROLLOUT_DEFAULT_FLEET, ROLLOUT_DEFAULT_SINGLE,
                                    ROLLOUT_HORIZONS, ConfigError, MissionConfig)
from agents.programs.options import LIVE_RATE_HZ, ExperimentOptions, RobotOptions, RunOptions, check_external
from comms.spec import WIRES
from comms.send_order import ORDERS
from comms.session import DEFAULT_LISTEN
from field.errors import HotspotError, InputError, exit_code
from field.validation import PROBABILITY, Interval


class BadInput(InputError):
    """Input the user must fix that only the CLI sees (exit 2)."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2 (argparse prints usage + error by default)
        sys.stderr.write(f"hotspot: error: {message} (see {self.prog} --help)\n")
        sys.exit(2)


def _starts(text: str):
    """--starts "lon,lat;lon,lat;..." """
    try:
        pts = [[float(v) for v in p.split(",")] for p in text.split(";") if p.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--starts expects 'lon,lat;lon,lat;...', got {text!r}") from None
    if not pts or any(len(p) != 2 for p in pts):
        raise argparse.ArgumentTypeError(f"--starts expects 'lon,lat;lon,lat;...', got {text!r}")
    return pts


def _float_in(c: Interval):
    """An argparse type: a float the constraint `c` holds for (field/validation.py), else
    "expected <c.describe()>, got 'TEXT'"."""
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {c.describe()}, got {text!r}") from None
        if not c.holds(v):
            raise argparse.ArgumentTypeError(f"expected {c.describe()}, got {text!r}")
        return v

    return parse


_prob = _float_in(PROBABILITY)
_positive = _float_in(Interval(float, 0, None, "neither"))
_non_negative = _float_in(Interval(float, 0, None, "left"))


def _method_list(text: str) -> list[str]:
    """--methods 'A,B (x, y),C': names split at commas outside parentheses."""
    out, depth, cur = [], 0, ""
    for ch in text:
        depth += (ch == "(") - (ch == ")")
        if ch == "," and depth <= 0:
            out.append(cur)
            cur = ""
        else:
            cur += ch
    out.append(cur)
    return [m.strip() for m in out if m.strip()]


def _regex(text: str) -> str:
    import re

    try:
        re.compile(text)
    except re.error as e:
        raise argparse.ArgumentTypeError(f"bad regular expression {text!r}: {e}") from None
    return text




def _at(text: str):
    """ID@T, as in --crash 2@60."""
    try:
        a, b = text.split("@")
        return int(a), int(b)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected ID@T (e.g. 2@60), got {text!r}") from None


#: argparse names of the flags that make up a mission's configuration (and faults)
MISSION_ATTRS = ("robots", "field", "planner", "gp", "partition", "generators", "budget", "epoch_steps", "seed",
                 "noise_pct", "step", "eta", "iterations", "mcts_kernel", "rollout_horizon",
                 "rollout_boundary", "kernel", "starts", "bst_angle", "detect_radius",
                 "grid_n", "barrier_timeout", "resend_all", "wire", "send_order", "mission", "faults", "dropout",
                 "crash", "restart", "faulty_final", "no_record", "compression")


def add_mission_flags(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("mission")
    d = MissionConfig  # every default is the configuration's own (agents/programs/config.py)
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
    g.add_argument("--starts", type=_starts, default=None, help="start positions 'lon,lat;lon,lat;...'")
    g.add_argument("--bst-angle", type=float, default=None, help="fix the boustrophedon orientation (radians)")
    g.add_argument("--detect-radius", type=float, default=None, help="hotspot detection radius (degrees)")
    g.add_argument("--grid", type=int, default=d.grid_n, dest="grid_n",
                   help=f"prediction grid points per axis (default the paper's {d.grid_n})")
    g.add_argument("--barrier-timeout", type=float, default=None,
                   help=f"seconds to wait for a live peer (default {d.barrier_timeout:g}; a fleet of processes: "
                        f"{d.barrier_timeout:g} s x max(1, (robots + 2) / (3 x cores)), "
                        f"agents/programs/deadlines.py)")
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


def add_rollout_flags(g, horizon, boundary) -> None:
    """--rollout-horizon and --rollout-boundary (docs/science.md: the fleet's rollout reading)."""
    g.add_argument("--rollout-horizon", choices=ROLLOUT_HORIZONS, default=horizon,
                   help="GP-MCTS rollouts last the mission's remaining budget or the epoch's remaining steps, "
                        f"minus the node's depth (default: {ROLLOUT_DEFAULT_SINGLE[0]} for one robot, "
                        f"{ROLLOUT_DEFAULT_FLEET[0]} for a fleet)")
    g.add_argument("--rollout-boundary", choices=ROLLOUT_BOUNDARIES, default=boundary,
                   help="a rollout step that leaves the robot's region is redrawn among those inside, or the "
                        f"rollout stops there (default: {ROLLOUT_DEFAULT_SINGLE[1]} for one robot, "
                        f"{ROLLOUT_DEFAULT_FLEET[1]} for a fleet)")


def add_kernel_flag(g, default) -> None:
    g.add_argument("--kernel", choices=KERNELS, default=default,
                   help="the GP's kernel for TrueGP, AdaptGP and OptGP: the paper's squared exponential or a product "
                        f"Matern (nu 3/2, 5/2; docs/science.md) (default {default or 'the configuration default'})")


def _default_barrier(a) -> float:
    """A fleet of robot processes (`hotspot run` without --in-process) waits longer at its barriers
    the more processes share a core (agents/programs/deadlines.py barrier_timeout_for); in process
    (logical time), and for any other command, the configuration's default."""
    if getattr(a, "cmd", None) == "run" and not getattr(a, "in_process", False):
        from agents.programs.deadlines import barrier_timeout_for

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


def _track_given(p: argparse.ArgumentParser) -> None:
    """Make every flag of `p` and its subcommands note its destination in the namespace's
    `given` set when it is typed (a flag given with its default value included), so that one
    parse tells the flags the user gave from the defaults (`run --config FILE`: the flags win)."""
    stack = [p]
    while stack:
        q = stack.pop()
        for act in q._actions:
            if isinstance(act, argparse._SubParsersAction):
                stack.extend(act.choices.values())
            elif not isinstance(act, (argparse._HelpAction, argparse._VersionAction)):
                act.__class__ = _tracked(type(act))


_TRACKED: dict = {}


def _tracked(cls):
    if cls not in _TRACKED:
        def __call__(self, parser, namespace, values, option_string=None):
            if not isinstance(getattr(namespace, "given", None), set):
                namespace.given = set()
            namespace.given.add(self.dest)
            return cls.__call__(self, parser, namespace, values, option_string)

        _TRACKED[cls] = type(f"Given{cls.__name__}", (cls,), {"__call__": __call__})
    return _TRACKED[cls]


def config_from_file(a) -> MissionConfig:
    """`run --config FILE [flags]`: the configuration as written, with the mission and fault
    flags given beside it on top (the flags win; the runner records the result in config.json)."""
    d = _read_config_dict(a)
    given = set(getattr(a, "given", ())) & set(MISSION_ATTRS)  # what was typed (_track_given)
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


def build_parser() -> argparse.ArgumentParser:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                        help="show the traceback of an error (not recorded anywhere)")
    p = _Parser(prog="hotspot", description="Find the hotspot of a field with a fleet of robots over Zenoh.",
                parents=[common])
    from agents import __version__

    p.add_argument("--version", action="version", version=f"hotspot-swarm {__version__}",
                   help="print the version and exit")
    sub = p.add_subparsers(dest="cmd", required=True, parser_class=_Parser)

    def command(group, name, **kw):  # every (sub)command takes --debug too
        return group.add_parser(name, parents=[common], **kw)

    r = command(sub, "run", help="run a whole mission on this machine (robot processes over Zenoh)")
    add_mission_flags(r)
    f = r.add_argument_group("faults")
    f.add_argument("--faults", default=None, help="TOML faults file (see docs/faults.md)")
    f.add_argument("--dropout", type=_prob, default=None, help="per-link probability a surfacing's exchange is lost")
    f.add_argument("--crash", type=_at, action="append", help="SIGKILL robot ID at mission time T (ID@T)")
    f.add_argument("--restart", type=_at, action="append", help="restart robot ID at mission time T (ID@T)")
    f.add_argument("--faulty-final", action="store_true", help="let faults hit the final surfacing too")
    n = r.add_argument_group("network and output")
    n.add_argument("--listen", default=None, help="the mission's Zenoh endpoint (default: a free loopback port)")
    n.add_argument("--connect", default=None,
                   help="join a Zenoh router at this endpoint instead of being the mission's endpoint")
    n.add_argument("--zenoh-config", default=None, help="Zenoh configuration file, passed through unchanged")
    n.add_argument("--key-file", default=None, help="mission key: sign and check every message (HMAC-SHA256)")
    n.add_argument("--external", type=int, nargs="*", default=[], help="robot ids NOT started here (they join)")
    n.add_argument("--in-process", action="store_true",
                   help="run the robots in this process over an in-memory network: the same protocol and faults, "
                        "logical round deadlines (fast, deterministic)")
    n.add_argument("--no-record", action="store_true", help="do not start the mission recorder")
    n.add_argument("--exec-robots", action="store_true",
                   help="start every robot as a fresh interpreter (exec) instead of forking it from the "
                        "launcher, which has already imported a robot's code (the same science; slower start)")
    n.add_argument("--live", nargs="?", const="127.0.0.1:8765", default=None, metavar="[HOST:]PORT",
                   help="serve the mission to Foxglove while it runs (WebSocket, default 127.0.0.1:8765; docs/live.md)")
    n.add_argument("--live-wait", type=_positive, default=0.0, metavar="SECONDS",
                   help="with --live: start the mission once a viewer subscribed to every channel (at most SECONDS)")
    n.add_argument("--live-rate", type=_non_negative, default=LIVE_RATE_HZ, metavar="HZ",
                   help=f"with --live: each robot's pose at most HZ times a second (default {LIVE_RATE_HZ:g}; every "
                        f"surfacing's pose always; 0: every step; the recordings keep every step)")
    n.add_argument("--start-timeout", type=_positive, default=None, metavar="SECONDS",
                   help="how long the fleet may take to come up, robots started elsewhere included "
                        "(default: derived from the mission, docs/errors.md)")
    n.add_argument("--out", default=None, help="output directory (default runs/<mission>/); must be empty")
    n.add_argument("--force", action="store_true",
                   help="use a non-empty --out: first remove the files of the mission there (summary, logs, picture)")
    n.add_argument("--json", action="store_true", help="print summary.json to stdout and nothing else")
    n.add_argument("--progress", action="store_true",
                   help="show the mission's progress on stderr even when it is not a terminal (one line per "
                        "surfacing; robot processes: each robot's last surfacing); a terminal shows it by "
                        "default, --json hides it")
    n.add_argument("--config", default=None, metavar="FILE",
                   help="the mission configuration as JSON (a run's config.json); mission and fault flags given "
                        "beside it win, and the result is recorded in the new config.json")

    rb = command(sub, "robot", help="one robot process (fleets spanning machines)")
    rb.add_argument("--id", type=int, required=True, help="this robot's id, 0..N-1")
    rb.add_argument("--mission", required=True, help="the mission's name (its key space hotspot/<mission>/)")
    rb.add_argument("--connect", action="append", default=[], help="Zenoh endpoint of the mission")
    rb.add_argument("--listen", default=DEFAULT_LISTEN, help=f"this robot's Zenoh endpoint (default {DEFAULT_LISTEN})")
    rb.add_argument("--config", default=None, help="mission config JSON (default: ask the mission over Zenoh)")
    rb.add_argument("--zenoh-config", default=None, help="Zenoh configuration file, passed through unchanged")
    rb.add_argument("--key-file", default=None, help="mission key: sign and check every message (HMAC-SHA256)")
    rb.add_argument("--out", default=None, help="directory for robot-<id>.mcap (default runs/<mission>/)")
    rb.add_argument("--inc", type=int, default=0, help="incarnation (restarts take a new one)")
    rb.add_argument("--recover", action="store_true", help="restart: recover samples and position from the log")
    rb.add_argument("--viz", action="store_true", help="publish telemetry for the mission's live view (logs/viz.py)")
    rb.add_argument("--viz-rate", type=_non_negative, default=LIVE_RATE_HZ, metavar="HZ",
                    help=f"with --viz: this robot's pose at most HZ times a second, and at every surfacing "
                         f"(default {LIVE_RATE_HZ:g}; 0: every step); skipped steps' points go with the next")
    rb.add_argument("--watch-fd", type=int, default=None, help=argparse.SUPPRESS)  # the runner's pipe

    ro = command(sub, "router", help="a Zenoh router (router-mode session) for fleets that meet at one place")
    ro.add_argument("--listen", action="append", required=True, help="endpoint to listen on (repeatable)")
    ro.add_argument("--zenoh-config", default=None, help="base Zenoh configuration (TLS, auth); mode is forced")

    rc = command(sub, "record", help="record a mission's traffic to MCAP")
    rc.add_argument("--connect", action="append", default=[], required=True,
                    help="Zenoh endpoint of the mission (repeatable)")
    rc.add_argument("--mission", required=True, help="the mission to record (its key space hotspot/<mission>/)")
    rc.add_argument("--out", required=True, help="the MCAP file to write")
    rc.add_argument("--compression", choices=("none", "lz4", "zstd"), default="zstd",
                    help="chunk compression of the recording (default zstd)")
    rc.add_argument("--zenoh-config", default=None, help="Zenoh configuration file, passed through unchanged")
    rc.add_argument("--topics", type=_regex, default=None, metavar="REGEX",
                    help="record only keys matching REGEX (re.search)")
    rc.add_argument("--exclude", type=_regex, default=None, metavar="REGEX", help="do not record keys matching REGEX")
    rc.add_argument("--watch-fd", type=int, default=None, help=argparse.SUPPRESS)  # the runner's pipe

    rp = command(sub, "replay", help="look into, re-publish and analyse recordings")
    rsub = rp.add_subparsers(dest="replay_cmd", required=True, parser_class=_Parser)
    ri = command(rsub, "info", help="like ros2 bag info")
    ri.add_argument("file", help="an MCAP file, or a mission directory (each of its MCAP files)")
    ri.add_argument("--json", action="store_true", help="print one JSON document instead of the table")
    rr = command(rsub, "report", help="rebuild the mission's metrics and plots from recordings alone")
    rr.add_argument("path", help="a mission directory or an MCAP file")
    rr.add_argument("--out", default=None, help="directory for the rebuilt summary and pictures")
    rr.add_argument("--json", action="store_true", help="print the rebuilt summary as one JSON document")
    rpl = command(rsub, "play", help="re-publish recorded messages over Zenoh, or serve them to Foxglove")
    rpl.add_argument("files", nargs="+", help="MCAP files or mission directories (each message served once)")
    rpl.add_argument("--foxglove", nargs="?", const="127.0.0.1:8765", default=None, metavar="[HOST:]PORT",
                     help="serve to Foxglove with play/pause/seek/speed (default 127.0.0.1:8765) instead of Zenoh")
    speed = rpl.add_mutually_exclusive_group()
    speed.add_argument("--rate", type=_positive, default=None, metavar="FACTOR",
                       help="speed factor, as ros2 bag play: one mission step is one second, so 1 plays a step a "
                            "second and 10 ten (default 1)")
    speed.add_argument("--steps-per-second", type=_positive, default=None, metavar="N",
                       help="the same speed given as mission steps per wall second")
    rpl.add_argument("--start-offset", type=float, default=0.0, metavar="T",
                     help="start at mission time T (steps)")
    rpl.add_argument("--topics", nargs="*", default=None, help="only these channels (exact topic names)")
    rpl.add_argument("--loop", action="store_true", help="play again from the start when the end is reached")
    rpl.add_argument("--connect", action="append", default=[], help="Zenoh endpoint to publish through (repeatable)")
    rpl.add_argument("--listen", default=None, help="this player's Zenoh endpoint")
    rpl.add_argument("--prefix", default="replay",
                     help="publish under PREFIX/ instead of the live key space (default replay; '' for none)")
    rrec = command(rsub, "recover", help="write a well-formed copy of an unfinished recording")
    rrec.add_argument("file", help="the unfinished MCAP file")
    rrec.add_argument("--out", required=True, help="the well-formed copy to write (never the input)")

    ex = command(sub, "experiment", help="reproduce a table of the paper over many trials")
    ex.add_argument("name", help="table1 | table2 | table3 | table4 | table5 | table6 | partitions | faults | bandwidth, "
                                 "or show FILE.json (print a result file's tables)")
    ex.add_argument("file", nargs="?", default=None, help="with show: the experiment's JSON (its --json or result.json)")
    ex.add_argument("--trials", type=int, default=None, help="trials per method (default: the table's)")
    ex.add_argument("--methods", type=_method_list, default=None,
                    help="only these methods (or fault conditions), comma-separated, e.g. 'dropout 0.3,burst'")
    ex.add_argument("--jobs", type=int, default=1, help="parallel in-process trials (default 1)")
    ex.add_argument("--fields", default=None, metavar="FAMILY:A-B",
                    help="unseen random fields, one per trial: trial i on FAMILY:(A+i), e.g. gp:0-19 or bumps:0-9")
    ex.add_argument("--resume", action="store_true", help="run only the trials missing from --out's trials.jsonl")
    ex.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                    help="run the trials on a Dask distributed cluster (pip install 'hotspot-swarm[cluster]')")
    ex.add_argument("--seed", type=int, default=0, help="trial i's seed is SEED + i (default 0)")
    ex.add_argument("--field", default=None, help="one field for every trial (default: the table's)")
    ex.add_argument("--budget", type=int, default=None, help="time budget of every trial (default: the table's)")
    ex.add_argument("--epoch-steps", type=int, default=None, help="steps between surfacings (default: the table's)")
    ex.add_argument("--in-process", action="store_true", help="fleet tables: robots in one process (no Zenoh)")
    add_rollout_flags(ex, None, None)
    add_kernel_flag(ex, None)
    ex.add_argument("--starts", type=_starts, default=None,
                    help="fleet tables: start positions 'lon,lat;lon,lat;...' (default: the table's)")
    ex.add_argument("--json", action="store_true", help="print the result as one JSON document and nothing else")
    ex.add_argument("--out", default=None, help="directory for trials.jsonl, the result and the curves")

    fs = command(sub, "field", help="fields")
    fsub = fs.add_subparsers(dest="field_cmd", required=True, parser_class=_Parser)
    show = command(fsub, "show", help="draw a field and its hotspots")
    show.add_argument("spec", help="a field spec (docs/fields.md)")
    show.add_argument("--out", default=None, help="the PNG to write")
    show.add_argument("--json", action="store_true", help="print the field's box, extrema and hotspots as JSON")

    xp = command(sub, "export", help="write a mission's samples, paths and posterior as CSV, Parquet and NetCDF")
    xp.add_argument("dir", help="a mission directory (hotspot run --out)")
    xp.add_argument("--out", required=True, help="directory for samples.csv, samples.parquet, paths.csv, posterior.nc")

    ly = command(sub, "layout", help="write the Foxglove layout for hotspot missions")
    ly.add_argument("--out", default="hotspot-layout.json", help="the file to write (default hotspot-layout.json)")
    _track_given(p)
    return p


def _one_line(e: BaseException) -> str:
    return " ".join(str(e).split()) or type(e).__name__


def main(argv=None) -> int:
    """The `hotspot` command. Called with argv None (the console script, `python -m`) for a
    robot, a recorder or a mission runner, the process ends here with os._exit (`_exit_now`)."""
    code = _main(argv)
    if argv is None and len(sys.argv) > 1 and sys.argv[1] in FAST_EXIT:
        _exit_now(int(code or 0))
    return code


def _main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if args.cmd in ("robot", "record"):  # named at once, before the heavy imports (ps, top, pgrep)
        from comms.lifeline import set_process_name

        set_process_name(f"hotspot-robot{args.id}" if args.cmd == "robot" else "hotspot-record")
    debug = getattr(args, "debug", False)
    try:
        return _dispatch(args) or 0
    except HotspotError as e:  # every room's errors: bad input (exit 2) or a known environment failure
        if debug:
            raise
        sys.stderr.write(f"hotspot: {'error: ' if isinstance(e, InputError) else ''}{_one_line(e)}\n")
        return e.exit_code
    except KeyboardInterrupt:
        sys.stderr.write("hotspot: interrupted\n")
        return exit_code("sigint")
    except Exception as e:  # not the user's input: still one line naming what failed, exit 1
        if debug:
            raise
        sys.stderr.write(f"hotspot: internal error: {type(e).__name__}: {_one_line(e)} (--debug for the traceback)\n")
        return exit_code("failure")


def run_options(a, cfg: MissionConfig):
    """`hotspot run`'s flags besides the configuration, typed; `--external` checked here, once."""
    return RunOptions(out=a.out, force=a.force, in_process=a.in_process, json=a.json, progress=a.progress,
                      external=check_external(a.external, cfg.robots), listen=a.listen, connect=a.connect,
                      zenoh_config=a.zenoh_config, key_file=a.key_file, live=a.live, live_wait=a.live_wait,
                      live_rate=a.live_rate, exec_robots=a.exec_robots)


def check_outputs(a) -> None:
    """Every --out is checked before any work (agents/programs/outdir.py): a file where a
    directory is wanted, a directory where a file is, a missing or unwritable parent: exit 2."""
    from agents.programs.outdir import OutputError, check_out_file

    out = getattr(a, "out", None)
    if out is None:
        return
    if a.cmd in ("record", "field", "layout") or (a.cmd == "replay" and a.replay_cmd == "recover"):
        check_out_file(out)
    elif a.cmd in ("run", "experiment", "export") or (a.cmd == "replay" and a.replay_cmd == "report"):
        from pathlib import Path

        p = Path(out)
        if p.exists() and not p.is_dir():
            raise OutputError(f"--out {p}: exists and is not a directory")
        parent = next((q for q in p.absolute().parents if q.exists()), None)
        if parent is not None and not parent.is_dir():
            raise OutputError(f"--out {p}: {parent} is not a directory")


def _dispatch(a) -> int:
    check_outputs(a)
    if a.cmd == "run":
        if a.in_process:
            refuse_network_flags(a)
        cfg = config_from_args(a)
        opts = run_options(a, cfg)
        if a.key_file:  # refuse a missing, exposed or short key before any process starts
            from comms.keyfile import read_key_file

            read_key_file(a.key_file)
        from agents.programs.launcher import start_for_mission

        # the robots' launcher first: its imports (0.7 s of CPU) overlap the runner's own
        group, launcher = started = start_for_mission(cfg, opts.in_process, opts.external,
                                                      fork=not opts.exec_robots)
        try:
            from agents.programs.runner import run_mission
        except BaseException:
            if launcher is not None:
                launcher.close()
            raise
        if not opts.in_process:
            size_zenoh_runtime(cfg.robots + 1)  # the runner's peers: the robots and the recorder
        return run_mission(cfg, opts, started)
    if a.cmd in ("robot", "record", "router", "replay"):
        size_zenoh_runtime(None)  # a robot sizes it again once it knows its fleet (robot_process.py)
    if a.cmd == "robot":
        from agents.programs.robot_process import robot_main

        return robot_main(RobotOptions(id=a.id, mission=a.mission, connect=list(a.connect), listen=a.listen,
                                       config=a.config, zenoh_config=a.zenoh_config, key_file=a.key_file,
                                       out=a.out, inc=a.inc, recover=a.recover, viz=a.viz, viz_rate=a.viz_rate,
                                       watch_fd=a.watch_fd))
    if a.cmd == "router":
        from comms.router import router_main

        return router_main(a.listen, a.zenoh_config)
    if a.cmd == "record":
        from logs.recorder import record_main

        return record_main(a.mission, a.out, a.connect, zenoh_config=a.zenoh_config, topics=a.topics,
                           exclude=a.exclude, compression=a.compression, watch_fd=a.watch_fd)
    if a.cmd == "replay":
        if a.replay_cmd == "report":
            from agents.programs.report import report_main

            return report_main(a.path, a.out, as_json=a.json)
        if a.replay_cmd == "info":
            from logs.replay import info_main

            return info_main(a.file, as_json=a.json)
        if a.replay_cmd == "recover":
            from logs.replay import recover_main

            return recover_main(a.file, a.out)
        from logs.replay import PlayOptions, play_main

        # --rate is a speed factor on the 1 step = 1 s time base
        return play_main(PlayOptions(files=tuple(a.files), rate=a.steps_per_second or a.rate or 1.0,
                                     start_offset=a.start_offset, topics=None if a.topics is None else tuple(a.topics),
                                     loop=a.loop, foxglove=a.foxglove, connect=tuple(a.connect), listen=a.listen,
                                     prefix=a.prefix))
    if a.cmd == "experiment" and a.name == "show":
        from agents.programs.results_tables import show_main

        return show_main(a.file)
    if a.cmd == "experiment" and a.file is not None:
        raise BadInput(f"experiment {a.name} takes no file argument (only `experiment show FILE.json` does)")
    if a.cmd == "export":
        from agents.programs.export import export_main

        return export_main(a.dir, a.out)
    if a.cmd == "layout":
        from logs.layout import write_layout

        print(f"wrote {write_layout(a.out)}")
        return 0
    if a.cmd == "experiment":
        from agents.programs.experiments import experiment_main

        for flag, v in (("--budget", a.budget), ("--epoch-steps", a.epoch_steps), ("--trials", a.trials)):
            if v is not None and v < 1:  # 0 must not mean "the table's default"
                raise ConfigError(f"{flag} must be >= 1, got {v}")

        return experiment_main(ExperimentOptions(
            name=a.name, trials=a.trials, methods=a.methods, jobs=a.jobs, fields=a.fields, resume=a.resume,
            scheduler=a.scheduler, seed=a.seed, field=a.field, budget=a.budget, epoch_steps=a.epoch_steps,
            in_process=a.in_process, rollout_horizon=a.rollout_horizon, rollout_boundary=a.rollout_boundary,
            kernel=a.kernel, starts=a.starts, json=a.json, out=a.out))
    if a.cmd == "field":
        from field.plot import plot_field
        from field.spec import load_field

        if a.out is None and not a.json:
            raise BadInput("field show needs --out FILE.png, --json, or both")
        fld = load_field(a.spec)
        if a.out is not None:
            plot_field(fld, a.out, title=a.spec)
        if a.json:
            import json

            print(json.dumps(field_json(a.spec, fld)))
        else:
            print(f"wrote {a.out}: {fld.name}, max {fld.f_max:.4g} at ({fld.argmax[0]:.2f}, {fld.argmax[1]:.2f})")
        return 0
    return 1



def field_json(spec: str, fld) -> dict:
    """`field show --json`: what a script needs to know about a field without drawing it."""
    b = fld.box
    return {"spec": spec, "name": fld.name, "units": getattr(fld, "units", None),
            "box": {"lon": [b.lon_min, b.lon_max], "lat": [b.lat_min, b.lat_max], "diagonal": b.diagonal},
            "max": {"value": fld.f_max, "at": [float(v) for v in fld.argmax]},
            "min": {"value": fld.f_min, "at": [float(v) for v in fld.argmin]},
            "hotspots": [[float(x), float(y)] for x, y in fld.hotspots()], "digest": fld.digest()}


#: commands whose process ends with os._exit once main() has done its work (see _exit_now); the
#: runner starts its children through the `hotspot` console script, which calls main() with no argv
FAST_EXIT = ("robot", "record", "run")


def _exit_now(code: int) -> None:
    """End a robot, recorder or runner process without the interpreter's teardown: by the time
    main() returns, every file is closed and every Zenoh session closed, and what remains is
    finalising modules, which with numba loaded costs about 0.5 s of CPU per process (measured:
    docs/notes/fleet-speed-and-scale.md), paid by every robot of a fleet at once, on the fleet's
    critical path (the runner reaps the robots before it writes the summary)."""
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a pipe whose reader has gone
            pass
    os._exit(code)


if __name__ == "__main__":
    sys.exit(main())
