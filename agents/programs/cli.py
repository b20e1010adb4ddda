"""`hotspot`: the command line. Parses, validates, dispatches; the work lives in other modules.

Exit codes (BRIEF contract): 0 success; 2 bad input, with one line on stderr and no traceback;
1 anything else.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

from agents.programs.config import GENERATOR_RULES, GP_MODES, PARTITIONS, PLANNERS, ConfigError, MissionConfig


class BadInput(Exception):
    """Raised anywhere below the CLI for input the user must fix (exit 2)."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2 (argparse prints usage + error by default)
        sys.stderr.write(f"{self.prog}: error: {message}\n")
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


def _prob(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a probability in [0, 1], got {text!r}") from None
    if not 0.0 <= v <= 1.0:
        raise argparse.ArgumentTypeError(f"expected a probability in [0, 1], got {text!r}")
    return v


def _at(text: str):
    """ID@T, as in --crash 2@60."""
    try:
        a, b = text.split("@")
        return int(a), int(b)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected ID@T (e.g. 2@60), got {text!r}") from None


def add_mission_flags(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("mission")
    g.add_argument("--robots", type=int, default=4, help="number of robots (default 4; 1 = Table I's single robot)")
    g.add_argument("--field", default="synthetic", help="synthetic | chlorophyll:PATH (NEO CSV) | grid:PATH.npz")
    g.add_argument("--planner", choices=PLANNERS, default="mcts", help="GP-MCTS or boustrophedon (default mcts)")
    g.add_argument("--gp", choices=GP_MODES, default="true", help="hyperparameters: true | adapt | opt (default true)")
    g.add_argument("--partition", choices=PARTITIONS, default="voronoi", help="fleet partition (default voronoi)")
    g.add_argument("--generators", choices=GENERATOR_RULES, default=MissionConfig.generators,
                   help="Voronoi generators: robot positions, one weighted-centroid step, or Lloyd iterations "
                        f"(default {MissionConfig.generators}; see README)")
    g.add_argument("--budget", type=int, default=None, help="time budget (default 350 for one robot, 130 for a fleet)")
    g.add_argument("--epoch-steps", type=int, default=MissionConfig.epoch_steps,
                   help=f"steps between surfacings (default {MissionConfig.epoch_steps})")
    g.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    g.add_argument("--noise-pct", type=float, default=5.0, help="sensor noise std, %% of the field range (default 5)")
    g.add_argument("--step", type=float, default=1.0, help="step length (default 1)")
    g.add_argument("--eta", type=float, default=0.0, help="measurement time (default 0)")
    g.add_argument("--iterations", type=int, default=50, help="MCTS build iterations (default 50)")
    g.add_argument("--starts", type=_starts, default=None, help="start positions 'lon,lat;lon,lat;...'")
    g.add_argument("--bst-angle", type=float, default=None, help="fix the boustrophedon orientation (radians)")
    g.add_argument("--detect-radius", type=float, default=None, help="hotspot detection radius (degrees)")
    g.add_argument("--barrier-timeout", type=float, default=10.0, help="seconds to wait for a live peer (default 10)")
    g.add_argument("--mission", default="", help="mission name (default: a fresh unique name)")


def config_from_args(a) -> MissionConfig:
    cfg = MissionConfig(
        mission=a.mission, robots=a.robots, field=a.field, planner=a.planner, gp=a.gp, partition=a.partition,
        generators=a.generators, budget=a.budget, epoch_steps=a.epoch_steps, seed=a.seed, noise_pct=a.noise_pct,
        step=a.step, eta=a.eta, iterations=a.iterations, starts=a.starts, bst_angle=a.bst_angle,
        detect_radius=a.detect_radius, barrier_timeout=a.barrier_timeout,
    )
    if (getattr(a, "faults", None) or getattr(a, "dropout", None) is not None or getattr(a, "crash", None)
            or getattr(a, "restart", None) or getattr(a, "faulty_final", False)):
        cfg.faults = faults_from_args(a)
    if getattr(a, "no_record", False):
        cfg.record = False
    return cfg.validated()


def faults_from_args(a) -> dict:
    """Fault flags and --faults FILE merged into one plain dict (validated by comms/faults.py)."""
    from comms.faults import load_faults_toml, with_cli

    base = load_faults_toml(a.faults) if a.faults else None
    cfg = with_cli(base, dropout=a.dropout, crash=[f"{i}@{t}" for i, t in a.crash or []],
                   restart=[f"{i}@{t}" for i, t in a.restart or []],
                   faulty_final=True if a.faulty_final else None)
    cfg.check_robots(a.robots)
    return cfg.to_dict()


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="hotspot", description="Find the hotspot of a field with a fleet of robots over Zenoh.")
    sub = p.add_subparsers(dest="cmd", required=True, parser_class=_Parser)

    r = sub.add_parser("run", help="run a whole mission on this machine (robot processes over Zenoh)")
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
    n.add_argument("--in-process", action="store_true", help="run the robots in this process, no Zenoh (fast)")
    n.add_argument("--no-record", action="store_true", help="do not start the mission recorder")
    n.add_argument("--out", default=None, help="output directory (default runs/<mission>/)")
    n.add_argument("--json", action="store_true", help="print summary.json to stdout and nothing else")

    rb = sub.add_parser("robot", help="one robot process (fleets spanning machines)")
    rb.add_argument("--id", type=int, required=True)
    rb.add_argument("--mission", required=True)
    rb.add_argument("--connect", action="append", default=[], help="Zenoh endpoint of the mission")
    rb.add_argument("--listen", default="tcp/127.0.0.1:0")
    rb.add_argument("--config", default=None, help="mission config JSON (default: ask the mission over Zenoh)")
    rb.add_argument("--zenoh-config", default=None)
    rb.add_argument("--key-file", default=None)
    rb.add_argument("--out", default=None, help="directory for robot-<id>.mcap (default runs/<mission>/)")
    rb.add_argument("--inc", type=int, default=0, help="incarnation (restarts take a new one)")
    rb.add_argument("--recover", action="store_true", help="restart: recover samples and position from the log")

    ro = sub.add_parser("router", help="a Zenoh router (router-mode session) for fleets that meet at one place")
    ro.add_argument("--listen", action="append", required=True, help="endpoint to listen on (repeatable)")
    ro.add_argument("--zenoh-config", default=None, help="base Zenoh configuration (TLS, auth); mode is forced")

    rc = sub.add_parser("record", help="record a mission's traffic to MCAP")
    rc.add_argument("--connect", action="append", default=[], required=True)
    rc.add_argument("--mission", required=True)
    rc.add_argument("--out", required=True)
    rc.add_argument("--zenoh-config", default=None)

    rp = sub.add_parser("replay", help="look into, re-publish and analyse recordings")
    rsub = rp.add_subparsers(dest="replay_cmd", required=True, parser_class=_Parser)
    ri = rsub.add_parser("info", help="like ros2 bag info")
    ri.add_argument("file")
    ri.add_argument("--json", action="store_true")
    rr = rsub.add_parser("report", help="rebuild the mission's metrics and plots from recordings alone")
    rr.add_argument("path", help="a mission directory or an MCAP file")
    rr.add_argument("--out", default=None)
    rr.add_argument("--json", action="store_true")
    rpl = rsub.add_parser("play", help="re-publish recorded messages over Zenoh")
    rpl.add_argument("file")
    rpl.add_argument("--rate", type=float, default=10.0, help="mission-time units per second (default 10)")
    rpl.add_argument("--start-offset", type=float, default=0.0)
    rpl.add_argument("--topics", nargs="*", default=None)
    rpl.add_argument("--loop", action="store_true")
    rpl.add_argument("--connect", action="append", default=[])
    rpl.add_argument("--listen", default=None)
    rpl.add_argument("--prefix", default="replay")
    rrec = rsub.add_parser("recover", help="write a well-formed copy of an unfinished recording")
    rrec.add_argument("file")
    rrec.add_argument("--out", required=True)

    ex = sub.add_parser("experiment", help="reproduce a table of the paper over many trials")
    ex.add_argument("name", help="table1 | table2 | table3 | table4 | table5 | table6 | partitions | faults")
    ex.add_argument("--trials", type=int, default=None)
    ex.add_argument("--jobs", type=int, default=1)
    ex.add_argument("--seed", type=int, default=0)
    ex.add_argument("--field", default=None)
    ex.add_argument("--budget", type=int, default=None)
    ex.add_argument("--epoch-steps", type=int, default=None)
    ex.add_argument("--in-process", action="store_true", help="fleet tables: robots in one process (no Zenoh)")
    ex.add_argument("--json", action="store_true")
    ex.add_argument("--out", default=None)

    fs = sub.add_parser("field", help="fields")
    fsub = fs.add_subparsers(dest="field_cmd", required=True, parser_class=_Parser)
    show = fsub.add_parser("show", help="draw a field and its hotspots")
    show.add_argument("spec")
    show.add_argument("--out", required=True)
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return _dispatch(args) or 0
    except (BadInput, ConfigError) as e:
        sys.stderr.write(f"hotspot: error: {e}\n")
        return 2
    except ValueError as e:  # validation errors from field/, comms/, logs/ are user errors
        sys.stderr.write(f"hotspot: error: {e}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write("hotspot: interrupted\n")
        return 1
    except Exception as e:  # not the user's fault: still one line, exit 1 (HOTSPOT_DEBUG=1 shows where)
        if os.environ.get("HOTSPOT_DEBUG"):
            raise
        sys.stderr.write(f"hotspot: internal error: {type(e).__name__}: {e} (HOTSPOT_DEBUG=1 for the traceback)\n")
        return 1


def _dispatch(a) -> int:
    if a.cmd == "run":
        from agents.programs.runner import run_mission

        cfg = config_from_args(a)
        if a.key_file:  # refuse a missing, exposed or short key before any process starts
            from comms.keyfile import read_key_file

            read_key_file(a.key_file)
        return run_mission(cfg, a)
    if a.cmd == "robot":
        from agents.programs.robot_process import robot_main

        return robot_main(a)
    if a.cmd == "router":
        from comms.router import router_main

        return router_main(a)
    if a.cmd == "record":
        from logs.recorder import record_main

        return record_main(a)
    if a.cmd == "replay":
        from logs.replay import replay_main

        return replay_main(a)
    if a.cmd == "experiment":
        from agents.programs.experiments import experiment_main

        return experiment_main(a)
    if a.cmd == "field":
        from field.plot import plot_field
        from field.spec import load_field

        fld = load_field(a.spec)
        plot_field(fld, a.out, title=a.spec)
        print(f"wrote {a.out}: {fld.name}, max {fld.f_max:.4g} at ({fld.argmax[0]:.2f}, {fld.argmax[1]:.2f})")
        return 0
    return 1


def emit_json(obj) -> None:
    sys.stdout.write(json.dumps(obj, indent=2, sort_keys=False) + "\n")
    sys.stdout.flush()


if __name__ == "__main__":
    sys.exit(main())
