"""A mission directory's files, by name: the one place each name is spelled.

The names are the user's contract (BRIEF: the output directory holds summary.json, mission.mcap,
robot-<id>.mcap and PNG plots). They live here, in the lowest room that reads a mission
directory (replay, the mission record and the timeline read its recordings; logs/ imports
nothing of agents/), and every writer and reader imports them: the runner and its drivers
(agents/mission/), the output directory's lock and --force (agents/mission/outdir.py), the
pictures and the replay report (agents/results/), the Python API, tools/ and benchmarks/.

- ``summary.json`` (SUMMARY), ``config.json`` (CONFIG), ``faults.toml`` (FAULTS, when the mission
  has faults), ``mission.png`` and ``links.png`` (the pictures);
- ``mission.mcap`` (MISSION_RECORDING): the recorder's file;
- ``robot-<id>.mcap``: robot <id>'s log of its current incarnation, and
  ``robot-<id>.inc<k>.mcap``: the log of its incarnation k once a restart has put it aside
  (`robot_log`);
- ``report.json``: what `hotspot replay report` writes beside its mission.png.
"""

from __future__ import annotations

import re
from pathlib import Path

SUMMARY = "summary.json"
CONFIG = "config.json"
FAULTS = "faults.toml"
MISSION_RECORDING = "mission.mcap"
MISSION_PNG = "mission.png"
LINKS_PNG = "links.png"
REPORT = "report.json"
#: every robot's log, each incarnation's included
ROBOT_LOGS = "robot-*.mcap"
#: what a mission writes in its directory (globs): --force removes these first
MISSION_FILES = (SUMMARY, CONFIG, FAULTS, MISSION_RECORDING, MISSION_PNG, LINKS_PNG, ROBOT_LOGS)

_KEPT = re.compile(r"^robot-(\d+)\.inc(\d+)\.mcap$")


def robot_log(rid: int, inc: int | None = None) -> str:
    """`robot-<id>.mcap`, or with `inc` the kept log of that incarnation, `robot-<id>.inc<k>.mcap`."""
    return f"robot-{int(rid)}.mcap" if inc is None else f"robot-{int(rid)}.inc{int(inc)}.mcap"


def kept_incarnation(name: str) -> int | None:
    """k of a kept log's name `robot-<id>.inc<k>.mcap`; None for any other name."""
    m = _KEPT.match(name)
    return int(m.group(2)) if m else None


def kept_logs(directory, rid: int) -> list[Path]:
    """Robot rid's kept logs (`robot-<id>.inc<k>.mcap`) in `directory`, earliest incarnation first."""
    found = [(kept_incarnation(p.name), p) for p in Path(directory).glob(f"robot-{int(rid)}.inc*.mcap")]
    return [p for k, p in sorted((k, p) for k, p in found if k is not None)]


def recordings(directory) -> list[Path]:
    """Every recording of a mission directory: the robots' logs (every incarnation), then the
    recorder's file; empty if it holds none."""
    d = Path(directory)
    return sorted(d.glob(ROBOT_LOGS)) + sorted(d.glob(MISSION_RECORDING))
