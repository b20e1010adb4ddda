"""`hotspot run`: a whole mission on this machine, as robot processes over Zenoh or in process."""

from __future__ import annotations

from agents.cli.args import id_at, non_negative, positive, probability
from agents.cli.mission_flags import add_mission_flags, config_from_args, refuse_network_flags
from agents.plan.config import MissionConfig
from agents.plan.options import LIVE_RATE_HZ, RunOptions, check_external
from agents.system.environment import size_zenoh_runtime

#: --out names a directory
OUT = "dir"


def add_parser(sub, command) -> None:
    r = command(sub, "run", help="run a whole mission on this machine (robot processes over Zenoh)")
    add_mission_flags(r)
    f = r.add_argument_group("faults")
    f.add_argument("--faults", default=None, help="TOML faults file (see docs/faults.md)")
    f.add_argument("--dropout", type=probability, default=None, help="per-link probability a surfacing's exchange is lost")
    f.add_argument("--crash", type=id_at, action="append", help="SIGKILL robot ID at mission time T (ID@T)")
    f.add_argument("--restart", type=id_at, action="append", help="restart robot ID at mission time T (ID@T)")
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
    n.add_argument("--live-wait", type=positive, default=0.0, metavar="SECONDS",
                   help="with --live: start the mission once a viewer subscribed to every channel (at most SECONDS)")
    n.add_argument("--live-rate", type=non_negative, default=LIVE_RATE_HZ, metavar="HZ",
                   help=f"with --live: each robot's pose at most HZ times a second (default {LIVE_RATE_HZ:g}; every "
                        f"surfacing's pose always; 0: every step; the recordings keep every step)")
    n.add_argument("--start-timeout", type=positive, default=None, metavar="SECONDS",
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


def run_options(a, cfg: MissionConfig) -> RunOptions:
    """`hotspot run`'s flags besides the configuration, typed; `--external` checked here, once."""
    return RunOptions(out=a.out, force=a.force, in_process=a.in_process, json=a.json, progress=a.progress,
                      external=check_external(a.external, cfg.robots), listen=a.listen, connect=a.connect,
                      zenoh_config=a.zenoh_config, key_file=a.key_file, live=a.live, live_wait=a.live_wait,
                      live_rate=a.live_rate, exec_robots=a.exec_robots)


def main(a) -> int:
    if a.in_process:
        refuse_network_flags(a)
    cfg = config_from_args(a)
    opts = run_options(a, cfg)
    if a.key_file:  # refuse a missing, exposed or short key before any process starts
        from comms.keyfile import read_key_file

        read_key_file(a.key_file)
    from agents.system.launcher import start_for_mission

    # the robots' launcher first: its imports (0.7 s of CPU) overlap the runner's own
    group, launcher = started = start_for_mission(cfg, opts.in_process, opts.external,
                                                  fork=not opts.exec_robots)
    try:
        from agents.mission.runner import run_mission
    except BaseException:
        if launcher is not None:
            launcher.close()
        raise
    if not opts.in_process:
        size_zenoh_runtime(cfg.robots + 1)  # the runner's peers: the robots and the recorder
    return run_mission(cfg, opts, started)
