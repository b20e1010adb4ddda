"""`hotspot robot`: one robot as its own operating-system process.

A `RobotNode` (agents/mission/robot_node.py: the pure `Robot`, its surfacing protocol, the
simulator's sensor and its own MCAP log `robot-<id>.mcap`, flushed after every step so a SIGKILL
loses nothing) over a `MissionLink` (Zenoh), driven at surfacings by comms/zenoh_driver.py.

Lifecycle: load the configuration (file, or ask the mission over Zenoh), declare subscribers and
then the liveliness token, wait until every robot of the mission (and the recorder, if the
mission records) is present, then step; surface every `epoch_steps` steps and once more at the
end; publish the final report (dataset digest, samples, own estimate) and close the session.
Every comms event (fault decision, repair, barrier timeout, crash, restart) goes to the log and,
as an `event` envelope, to `hotspot/<m>/event/<id>` (for the recorder and live observers).

Crash and restart. `crash = {id = T}` in the faults: at step T exactly, after the step's
records are flushed, the process SIGKILLs itself. `restart = {id = T2}`: the runner starts
`hotspot robot --id ID --inc 1 --recover` once the fleet has finished its last surfacing at or
before T2 (agents/mission/runner.py). That process moves the old log aside (`robot-<id>.mcap` ->
`robot-<id>.inc0.mcap`, kept as it was: the first incarnation's record), recovers from it its own
samples (`/robot/<id>/sample`), last position and heading (`/robot/<id>/step`) and the positions
it knew (`/robot/<id>/surface`), writes a new `robot-<id>.mcap`, takes incarnation 1 and mission
time T2 and rejoins at the first surfacing after T2 (agents/mission/robot_node.py).
A stall (`[stall]` in the faults) pauses the process for STALL_FACTOR barrier timeouts before
that surfacing (a wall-clock fault).
"""

from __future__ import annotations

import os
import signal
import sys
import threading
from pathlib import Path

from agents.system.children import StartFailed
from agents.plan.config import ConfigError, MissionConfig
from agents.mission.deadlines import Deadlines, REPORT_CONFIRM_S, fmt_s
from agents.system.environment import size_zenoh_runtime
from agents.system.resources import check_robot_memory
from agents.plan.options import RobotOptions
from agents.mission.outdir import log_file, rotate_log
from agents.mission.robot_node import STALL_FACTOR, RobotNode, recover_from_file
from agents.plan.setups import build_setups
from comms.config_query import fetch_config
from comms.keyfile import read_key_file
from comms.lifeline import quiet_std_streams, watch_parent
from comms.link import MissionLink
from comms.session import DEFAULT_LISTEN
from comms.zenoh_driver import WallClockDeadline, surface_over_zenoh
from field.spec import load_field
from logs.robotlog import RobotLog
from logs.viz import VizPublisher

#: a robot started by hand waits this long for the mission's configuration
START_TIMEOUT_S = 120.0


def log(msg: str) -> None:
    sys.stderr.write(msg + "\n")
    sys.stderr.flush()


def load_config(a: RobotOptions) -> MissionConfig:
    if a.config:
        try:
            text = Path(a.config).read_text()
        except OSError as e:
            raise ConfigError(f"cannot read config {a.config}: {e.strerror}") from None
        return MissionConfig.from_json(text)
    return MissionConfig.from_json(fetch_config(a.mission, a.connect, a.zenoh_config, timeout=START_TIMEOUT_S))


def read_key(path: str | None) -> bytes | None:
    if not path:
        return None
    return read_key_file(path)


class Stop:
    """Why this robot must stop, once something asked: a signal (SIGINT, SIGTERM: the runner's
    orderly stop, or an operator's) or the runner's process going (the watch pipe). The first
    request wins; `wake` (set once the link exists) wakes the driver's waits."""

    def __init__(self):
        self.reason: str | None = None
        self.signum: int | None = None
        self.armed = False  # robot_main arms it once the robot is built
        self.event = threading.Event()
        self.wake = None

    def request(self, reason: str, signum: int | None = None) -> None:
        if self.reason is None:
            self.reason, self.signum = reason, signum
        self.event.set()
        if self.wake is not None:
            # from a signal handler too: the link's condition is taken on another thread
            threading.Thread(target=self.wake, name="stop-wake", daemon=True).start()

    def __bool__(self) -> bool:
        return self.reason is not None

    @property
    def runner_gone(self) -> bool:
        return self.reason == "runner gone"


def robot_main(a: RobotOptions) -> int:
    stop = Stop()
    watch = a.watch_fd
    if watch is not None:
        quiet_std_streams()  # our output is a pipe to the runner: once it has gone, writes are dropped

    def on_signal(signum, _frame):
        if not stop.armed:  # still loading (a hand-started robot may wait for its configuration)
            if signum == signal.SIGINT:
                raise KeyboardInterrupt
            raise SystemExit(128 + signum)
        stop.request(signal.Signals(signum).name, signum)

    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, on_signal)
    watch_parent(watch, lambda: stop.request("runner gone"))
    cfg = load_config(a)
    size_zenoh_runtime(cfg.robots + 1)  # its peers: the other robots, the runner, the recorder
    if cfg.mission != a.mission:
        raise ConfigError(f"config is for mission {cfg.mission!r}, not {a.mission!r}")
    if not 0 <= a.id < cfg.robots:
        raise ConfigError(f"--id {a.id} is not a robot of this {cfg.robots}-robot mission")
    if watch is None:  # a robot started by hand: does it fit here? (the runner checks its own fleet)
        check_robot_memory(cfg)
    out = Path(a.out or Path("runs") / cfg.mission)
    out.mkdir(parents=True, exist_ok=True)
    recovered = None
    if a.recover:
        recovered = prepare_recovery(cfg, a.id, a.inc, out)
    if stop:
        log(f"robot {a.id}: stopped ({stop.reason}) before it started")
        return 128 + stop.signum if stop.signum else 1
    fate = cfg.fault_config.supervision_of(a.id)
    if fate is not None and fate.t == 0 and a.inc == 0:
        meet_fate(fate.event)  # before it joins: its liveliness is never declared
    stop.armed = True  # from here a signal is an orderly stop
    return RobotProcess(cfg, a.id, a.inc, out, a.connect, [a.listen or DEFAULT_LISTEN], a.zenoh_config, read_key(a.key_file),
                        recovered=recovered, viz=a.viz_rate if a.viz else None, stop=stop).run()


def prepare_recovery(cfg: MissionConfig, rid: int, inc: int, out: Path) -> dict:
    """Check a restart is scheduled, move the previous log aside and read it back (see module doc)."""
    fc = cfg.fault_config
    if inc < 1:
        raise ConfigError("--recover needs --inc 1 or higher (a restart takes a new incarnation)")
    if rid not in fc.restart:
        raise ConfigError(f"--recover: robot {rid} has no restart time in the mission's faults (restart.'{rid}')")
    t2 = fc.restart[rid]
    if t2 >= cfg.n_steps:
        raise ConfigError(f"--recover: restart time {t2} leaves no step of the {cfg.n_steps}-step budget")
    prev = rotate_log(out, rid, inc)
    if not prev.exists():
        raise ConfigError(f"--recover: no previous log {log_file(out, rid)} (or {prev}) to recover from")
    rec = recover_from_file(prev, rid)
    rec.update(t2=t2, crash_t=fc.crash.get(rid))
    return rec


class RobotProcess:
    """A RobotNode over Zenoh: waits for the fleet, steps, surfaces, reports.

    Stopping (`stop`, see `Stop`): the step in hand is finished, a surfacing in progress is
    abandoned (its peers leave this robot behind: its liveliness goes when the session closes),
    the report of what it holds now (`final_t` short of the budget) goes to the runner, the log
    is finished, and the process exits 128 + the signal. When the runner has gone there is
    nobody to report to: the log gets the final record only, and the exit is 1. A stop that
    does not end within the mission's exit deadline (agents/mission/deadlines.py) ends the
    process at once (its log is flushed after every step: nothing measured is lost)."""

    def __init__(self, cfg: MissionConfig, rid: int, inc: int, out: Path, connect, listen, zenoh_config, key,
                 recovered: dict | None = None, viz: float | None = None, stop: Stop | None = None):
        self.cfg, self.rid = cfg, rid
        self.stop = stop if stop is not None else Stop()
        self.deadlines = Deadlines(cfg)
        self.field = load_field(cfg.field)
        setups = build_setups(cfg, self.field)
        self.log = RobotLog(log_file(out, rid), rid, cfg, self.field, setups[rid].true_hyper)
        self.deadline = WallClockDeadline()
        self.link = None
        # the faults file's [[supervision]] entry of this robot (hang, kill, freeze after step t)
        self.fate = cfg.fault_config.supervision_of(rid)

        def open_link(**hooks):
            self.link = MissionLink(cfg.mission, rid, cfg.robots, inc, self.field.box, cfg.n_steps,
                                    connect=connect, listen=listen, zenoh_config=zenoh_config, key=key, **hooks)
            return self.link

        try:
            # the final surfacing waits for a live peer that is behind (back from a partition, its
            # link stalled) as long as the supervisor lets a robot go without a step or a surfacing
            self.node = RobotNode(cfg, rid, inc, self.field, setups, self.log, open_link, self.deadline.arm,
                                  recovered=recovered, final_wait_s=self.deadlines.final_wait_s,
                                  reconcile_wait_s=self.deadlines.reconcile_s)
            if viz is not None:  # telemetry for the runner's live view, on this robot's own session (logs/viz.py)
                self.node.viz = VizPublisher(self.link.session, cfg.mission, rid, pose_hz=viz)
        except BaseException:
            if self.link is not None:
                self.link.close()
            self.log.close()
            raise
        self.stop.wake = self.link.wake
        if self.stop:
            self.link.wake()

    def wait_for_fleet(self) -> bool:
        """Wait for every peer (and the recorder) to be present; False if stopped meanwhile. The
        wait belongs to the mission's start (`start_s`, `--start-timeout`); past it, StartFailed:
        one line naming who never joined, exit 1 (docs/notes/lifecycle-edges.md: a cut while the
        fleet meshes can leave peers that never dial each other)."""
        # Peers scheduled to be down now are not waited for (a restarted robot starts mid-mission).
        n = self.node
        want = {j for j in range(self.cfg.robots) if j != self.rid and not n.schedule.dead(j, n.t0)}
        limit = self.deadlines.start_s
        ok = self.link.wait_for(lambda: bool(self.stop) or (want <= self.link.alive
                                                             and (self.link.recorder_alive or not self.cfg.record)),
                                limit)
        if self.stop:
            return False
        if not ok:
            raise StartFailed(never_joined(self.rid, limit, want - self.link.alive,
                                           self.cfg.record and not self.link.recorder_alive))
        return True

    def _meet_fate(self) -> None:
        """The faults file's supervision event of this robot, after its step t (docs/faults.md):
        hang (this thread blocks for good; the Zenoh session and liveliness stay up), kill
        (SIGKILL, unplanned: the runner loses it as "died"), freeze (SIGSTOP: everything stops,
        so its liveliness lapses while its process remains)."""
        self.log.flush()
        meet_fate(self.fate.event)

    def run(self) -> int:
        node = self.node
        started = False
        try:
            if self.wait_for_fleet():
                started = True
                node.start()
                if node.recovered is not None:
                    log(f"robot {self.rid}: restarted as incarnation {node.inc} at t = {node.t0}: recovered "
                        f"{len(node.recovered['rows'])} samples from {node.recovered['from']}")
                while not node.done and not self.stop:
                    node.step()
                    if node.crashed:
                        os.kill(os.getpid(), signal.SIGKILL)
                    if self.fate is not None and node.robot.t >= self.fate.t:
                        self._meet_fate()
                    if self.stop:
                        break
                    if node.surfacing_due():
                        if node.stalls_now():  # the injected fault itself (a stop ends it early)
                            self.stop.event.wait(STALL_FACTOR * self.cfg.barrier_timeout)
                        if surface_over_zenoh(self.link, node.protocol, node.execute, node.begin_actions,
                                              self.deadline, stopped=lambda: bool(self.stop)) is None:
                            break  # stopped in the middle of the surfacing
            if self.stop and not started:
                log(f"robot {self.rid}: {self.stop.reason}: stopped before the mission started")
                return 1 if self.stop.runner_gone else 128 + (self.stop.signum or 0)
            if self.stop:
                return self._stopped()
            if not self._deliver_report(report_limit(self.deadlines.report_s, node.last_surfaced)):
                return 1
            return 0
        finally:
            node.viz.close()  # after the report is confirmed: closing drops what Zenoh still queues
            self.link.close()
            self.log.close()

    def _stopped(self) -> int:
        """The orderly end of a stopped robot (see the class docstring)."""
        node, why = self.node, self.stop.reason
        limit = self.deadlines.exit_s
        # never outlive a stop by more than the exit deadline, whatever blocks below
        t = threading.Timer(limit, lambda: os._exit(1 if self.stop.runner_gone else 128 + (self.stop.signum or 0)))
        t.daemon = True
        t.start()
        if self.stop.runner_gone:
            log(f"robot {self.rid}: the mission runner has gone; stopping at t = {node.robot.t}")
            node.report(publish=False)
            return 1
        log(f"robot {self.rid}: {why}: stopping at t = {node.robot.t} of {self.cfg.n_steps} "
            f"(reporting what it holds; at most {fmt_s(limit)})")
        self._deliver_report(REPORT_CONFIRM_S)
        return 128 + (self.stop.signum or 0)

    def _deliver_report(self, limit: float) -> bool:
        """Publish the final report, and publish it again until the runner confirms it holds it
        (its "no" means "not received": the report may have gone out while the link was cut), for
        at most `limit` seconds. False, said on stderr, if it never did."""
        body = self.node.report()
        tries = self.link.confirm_report(limit, republish=lambda: self.link.publish("report", body, body["final_t"]))
        if tries is None:
            log(f"robot {self.rid}: the mission runner did not confirm the report within {fmt_s(limit)}")
            return False
        if tries > 1:
            log(f"robot {self.rid}: the mission runner confirmed the report (published {tries} times)")
        return True


def meet_fate(event: str) -> None:
    """A supervision event of the faults file, now: kill (SIGKILL), freeze (SIGSTOP), hang (this
    thread blocks for good). Never returns (a frozen process is killed by the runner)."""
    if event == "kill":
        os.kill(os.getpid(), signal.SIGKILL)
    elif event == "freeze":
        os.kill(os.getpid(), signal.SIGSTOP)
    threading.Event().wait()


def report_limit(report_s: float, final) -> float:
    """How long a robot republishes its report until the runner confirms it: `report_s` (the
    runner's patience with a robot on another machine) less what its reconciliation after the
    final surfacing (`final`: its Surfaced, or None) already waited for peers, at least
    REPORT_CONFIRM_S. Both waits are bounded by the same patience: a robot cut off for good
    waited it out for its peers, and the runner, which waits that long from the moment the
    robot's liveliness went, has given it up by then (waiting both in a row kept such a robot
    up for twice the remote deadline)."""
    sync = (getattr(final, "info", None) or {}).get("sync") or {}
    return max(REPORT_CONFIRM_S, report_s - float(sync.get("waited_s") or 0.0))


def never_joined(rid: int, limit: float, missing, recorder_missing: bool) -> str:
    """The one line of a robot whose fleet was not complete within the start deadline."""
    who = [f"robot {j}" for j in sorted(missing)] + (["the recorder"] if recorder_missing else [])
    names = " and ".join(who) if len(who) <= 2 else ", ".join(who[:-1]) + " and " + who[-1]
    verb = "never joined" if who else "was not complete"
    return (f"robot {rid}: the fleet was not complete within {fmt_s(limit)} of its start "
            f"(see --start-timeout): {names or 'the fleet'} {verb}")
