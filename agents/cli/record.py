"""`hotspot record`: a mission's traffic to MCAP (logs/recorder.py)."""

from __future__ import annotations

import argparse

from agents.cli.args import regex
from agents.system.environment import size_zenoh_runtime

OUT = "file"


def add_parser(sub, command) -> None:
    rc = command(sub, "record", help="record a mission's traffic to MCAP")
    rc.add_argument("--connect", action="append", default=[], required=True,
                    help="Zenoh endpoint of the mission (repeatable)")
    rc.add_argument("--mission", required=True, help="the mission to record (its key space hotspot/<mission>/)")
    rc.add_argument("--out", required=True, help="the MCAP file to write")
    rc.add_argument("--compression", choices=("none", "lz4", "zstd"), default="zstd",
                    help="chunk compression of the recording (default zstd)")
    rc.add_argument("--zenoh-config", default=None, help="Zenoh configuration file, passed through unchanged")
    rc.add_argument("--topics", type=regex, default=None, metavar="REGEX",
                    help="record only keys matching REGEX (re.search)")
    rc.add_argument("--exclude", type=regex, default=None, metavar="REGEX", help="do not record keys matching REGEX")
    rc.add_argument("--watch-fd", type=int, default=None, help=argparse.SUPPRESS)  # the runner's pipe


def main(a) -> int:
    size_zenoh_runtime(None)
    from logs.recorder import record_main

    return record_main(a.mission, a.out, a.connect, zenoh_config=a.zenoh_config, topics=a.topics,
                       exclude=a.exclude, compression=a.compression, watch_fd=a.watch_fd)
