"""`hotspot robot`: one robot as its own operating-system process.

A `RobotNode` (agents/programs/robot_node.py: the pure `Robot`, its surfacing protocol, the
simulator's sensor and its own MCAP log `robot-<id>.mcap`, flushed after every step so a SIGKILL
loses nothing) over a `MissionLink` (Zenoh), driven at surfacings by comms/zenoh_driver.py.

Lifecycle: load the configuration (file, or ask the mission over Zenoh), declare subscribers and
then the liveliness token, wait until every robot of the mission (and the recorder, if the
mission records) is present, then step; surface every `epoch_steps` steps and once more at the
end; publish the final report (dataset digest, samples, own estimate) and close the session.
Every comms event (fault decision, repair, barrier timeout, crash, restart) goes to the log and,
as an `event` envelope, to `hotspot/<m>/event/<id>` (for the recorder and live observers).

Crash and restart (issue 4). `crash = {id = T}` in the faults: at step T exactly, after the step's
records are flushed, the process SIGKILLs itself. `restart = {id = T2}`: the runner starts
`hotspot robot --id ID --inc 1 --recover` once the fleet has finished its last surfacing at or
before T2 (agents/programs/runner.py). That process moves the old log aside (`robot-<id>.mcap` ->
`robot-<id>.inc0.mcap`, kept as it was: the first incarnation's record), recovers from it its own
samples (`/robot/<id>/sample`), last position and heading (`/robot/<id>/step`) and the positions
it knew (`/robot/<id>/surface`), writes a new `robot-<id>.mcap`, takes incarnation 1 and mission
time T2 and rejoins at the first surfacing after T2 (agents/programs/robot_node.py).
A stall (`[stall]` in the faults) pauses the process for STALL_FACTOR barrier timeouts before
that surfacing (a wall-clock fault).
"""

from __future__ import annotations

import os
import signal
import sys
import time
from pathlib import Path

from agents.programs.config import ConfigError, MissionConfig
from agents.programs.robot_node import STALL_FACTOR, RobotNode, recover_from_file
from agents.programs.setups import build_setups
from comms.faults import faults_from_dict
from comms.link import MissionLink
from comms.zenoh_driver import WallClockDeadline, surface_over_zenoh
from field.spec import load_field
from logs.robotlog import RobotLog

START_TIMEOUT_S = 120.0


def log(msg: str) -> None:
    sys.stderr.write(msg + "\n")
    sys.stderr.flush()


def load_config(a) -> MissionConfig:
    if a.config:
        try:
            text = Path(a.config).read_text()
        except OSError as e:
            raise ConfigError(f"cannot read config {a.config}: {e.strerror}") from None
        return MissionConfig.from_json(text)
    from comms.config_query import fetch_config

    return MissionConfig.from_json(fetch_config(a.mission, a.connect, a.zenoh_config, timeout=START_TIMEOUT_S))


def read_key(path: str | None) -> bytes | None:
    if not path:
        return None
    from comms.keyfile import read_key_file

    return read_key_file(path)


def robot_main(a) -> int:
    cfg = load_config(a)
    if cfg.mission != a.mission:
        raise ConfigError(f"config is for mission {cfg.mission!r}, not {a.mission!r}")
    if not 0 <= a.id < cfg.robots:
        raise ConfigError(f"--id {a.id} is not a robot of this {cfg.robots}-robot mission")
    out = Path(a.out or Path("runs") / cfg.mission)
    out.mkdir(parents=True, exist_ok=True)
    recovered = None
    if getattr(a, "recover", False):
        recovered = prepare_recovery(cfg, a.id, a.inc, out)
    return RobotProcess(cfg, a.id, a.inc, out, a.connect, [a.listen], a.zenoh_config, read_key(a.key_file),
                        recovered=recovered, viz=a.viz).run()


def prepare_recovery(cfg: MissionConfig, rid: int, inc: int, out: Path) -> dict:
    """Check a restart is scheduled, move the previous log aside and read it back (see module doc)."""
    fc = faults_from_dict(cfg.faults)
    if inc < 1:
        raise ConfigError("--recover needs --inc 1 or higher (a restart takes a new incarnation)")
    if rid not in fc.restart:
        raise ConfigError(f"--recover: robot {rid} has no restart time in the mission's faults (restart.'{rid}')")
    t2 = fc.restart[rid]
    if t2 >= cfg.n_steps:
        raise ConfigError(f"--recover: restart time {t2} leaves no step of the {cfg.n_steps}-step budget")
    cur, prev = out / f"robot-{rid}.mcap", out / f"robot-{rid}.inc{inc - 1}.mcap"
    if cur.exists():
        os.replace(cur, prev)
    if not prev.exists():
        raise ConfigError(f"--recover: no previous log {cur} (or {prev}) to recover from")
    rec = recover_from_file(prev, rid)
    rec.update(t2=t2, crash_t=fc.crash.get(rid))
    return rec


class RobotProcess:
    """A RobotNode over Zenoh: waits for the fleet, steps, surfaces, reports."""

    def __init__(self, cfg: MissionConfig, rid: int, inc: int, out: Path, connect, listen, zenoh_config, key,
                 recovered: dict | None = None, viz: bool = False):
        self.cfg, self.rid = cfg, rid
        self.field = load_field(cfg.field)
        setups = build_setups(cfg, self.field)
        self.log = RobotLog(out / f"robot-{rid}.mcap", rid, cfg, self.field, setups[rid].true_hyper)
        self.deadline = WallClockDeadline()
        self.link = None

        def open_link(**hooks):
            self.link = MissionLink(cfg.mission, rid, cfg.robots, inc, self.field.box, cfg.n_steps,
                                    connect=connect, listen=listen, zenoh_config=zenoh_config, key=key, **hooks)
            return self.link

        try:
            self.node = RobotNode(cfg, rid, inc, self.field, setups, self.log, open_link, self.deadline.arm,
                                  recovered=recovered)
            if viz:  # telemetry for the runner's live view, on this robot's own session (logs/viz.py)
                from logs.viz import VizPublisher

                self.node.viz = VizPublisher(self.link.session, cfg.mission, rid)
        except BaseException:
            if self.link is not None:
                self.link.close()
            self.log.close()
            raise

    def wait_for_fleet(self) -> None:
        # Peers scheduled to be down now are not waited for (a restarted robot starts mid-mission).
        n = self.node
        want = {j for j in range(self.cfg.robots) if j != self.rid and not n.schedule.dead(j, n.t0)}
        ok = self.link.wait_for(lambda: want <= self.link.alive and (self.link.recorder_alive or not self.cfg.record),
                                START_TIMEOUT_S)
        if not ok:
            raise RuntimeError(f"robot {self.rid}: fleet not complete after {START_TIMEOUT_S:.0f}s "
                               f"(alive: {sorted(self.link.alive)}, recorder: {self.link.recorder_alive})")

    def run(self) -> int:
        node = self.node
        try:
            self.wait_for_fleet()
            node.start()
            if node.recovered is not None:
                log(f"robot {self.rid}: restarted as incarnation {node.inc} at t = {node.t0}: recovered "
                    f"{len(node.recovered['rows'])} samples from {node.recovered['from']}")
            while not node.done:
                node.step()
                if node.crashed:
                    os.kill(os.getpid(), signal.SIGKILL)
                if node.surfacing_due():
                    if node.stalls_now():
                        time.sleep(STALL_FACTOR * self.cfg.barrier_timeout)  # the injected fault itself
                    surface_over_zenoh(self.link, node.protocol, node.execute, node.begin_actions, self.deadline)
            node.report()
            if not self.link.confirm_report():
                log(f"robot {self.rid}: the mission runner did not confirm the report")
            return 0
        finally:
            node.viz.close()  # after the report is confirmed: closing drops what Zenoh still queues
            self.link.close()
            self.log.close()
