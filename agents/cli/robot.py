"""`hotspot robot`: one robot process (fleets spanning machines; the runner starts its robots so)."""

from __future__ import annotations

import argparse

from agents.cli.args import non_negative
from agents.plan.options import LIVE_RATE_HZ, RobotOptions
from agents.system.environment import size_zenoh_runtime
from comms.session import DEFAULT_LISTEN

OUT = "dir"


def add_parser(sub, command) -> None:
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
    rb.add_argument("--viz-rate", type=non_negative, default=LIVE_RATE_HZ, metavar="HZ",
                    help=f"with --viz: this robot's pose at most HZ times a second, and at every surfacing "
                         f"(default {LIVE_RATE_HZ:g}; 0: every step); skipped steps' points go with the next")
    rb.add_argument("--watch-fd", type=int, default=None, help=argparse.SUPPRESS)  # the runner's pipe


def main(a) -> int:
    size_zenoh_runtime(None)  # sized again once the robot knows its fleet (robot_process.py)
    from agents.mission.robot_process import robot_main

    return robot_main(RobotOptions(id=a.id, mission=a.mission, connect=list(a.connect), listen=a.listen,
                                   config=a.config, zenoh_config=a.zenoh_config, key_file=a.key_file,
                                   out=a.out, inc=a.inc, recover=a.recover, viz=a.viz, viz_rate=a.viz_rate,
                                   watch_fd=a.watch_fd))
