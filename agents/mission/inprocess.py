"""In-process missions: the robot processes' code, all in this process, over the in-memory network.

Every robot is the same `RobotNode` as in a robot process (agents/mission/robot_node.py), with
the same surfacing protocol, fault decisions, logs, crashes, restarts and final reports; only the
transport differs: comms/memnet.py carries the same encoded envelopes through the same decoder,
and round deadlines are logical events (they fire only where a peer really stays silent: a
stalled robot). So for every fault model that does not depend on the wall clock, an in-process
mission equals the multi-process mission of the same seed and faults: the same science, the same
per-link counters (tests/test_equal_worlds.py).

The loop: every live robot takes step t (in id order); at a surfacing time the whole fleet
surfaces (`MemoryNetwork.run_surfacing`); a crashed robot leaves the network at its crash step;
a restarted one comes back, recovered from its own log, once the fleet has finished its last
surfacing at or before the restart time (as the mission runner restarts a process) and the loop
has reached it (the supervisor's `reached`: a robot back earlier would wait there). Then every
survivor reports and the summary is built as for processes (agents/results/summary.py).

Supervision is the same state machine as a fleet of processes' (agents/mission/supervisor.py),
driven here on a logical clock (`LogicalDeadlines`: a step or a surfacing is one second): the
restart plan, the faults file's `[[supervision]]` entries (a robot that hangs, is killed or
freezes; an interrupt), the verdicts (`lost`, with reason and mission time) and so the exit code
are the supervisor's, as for processes.

With `out`, robots write their `robot-<id>.mcap` and the network's tap writes `mission.mcap`
there (so `hotspot replay report` works on an in-process run); without it (experiments, property
tests) each robot's log is an in-memory sink holding what a restart and the summary read back.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from agents.plan.config import ConfigError, MissionConfig, is_surfacing
from agents.results.outcome import METRIC_KEYS, truth_at
from agents.mission.outdir import log_file, rotate_log
from agents.mission.robot_node import (STALL_FACTOR, RobotNode, file_log_states, log_state, recover_from_file,
                                        recover_from_records, robot_topics, surfacing_times)
from agents.plan.setups import build_setups
from agents.results.summary import fleet_summary
from agents.mission.supervisor import Finish, Kill, Lost, Signal, Spawn, Stopping, Supervisor
from comms.memnet import MemoryNetwork
from comms.codec import Rejected, decode
from comms.protocol import Schedule
from field.metrics import metrics
from logs.mission_files import MISSION_RECORDING
from logs.recorder import MissionRecording
from logs.robotlog import MemorySink, RobotLog
from logs.viz import DirectViz

#: after the budget, how many logical seconds the supervisor is given to account for every robot
#: (a hung robot is found within progress_s of its last step)
SETTLE_S = 20


class LogicalDeadlines:
    """The supervisor's deadlines on the in-process logical clock, on which a step and a surfacing
    each take one second: a robot without a step or a surfacing for more than 2.5 s (two steps and
    a surfacing) is hung; exiting takes no time. Joining does not either, but a restarted robot
    waits in its joining phase (no step in its new log) until the fleet reaches its restart time,
    at most an epoch after it came back: the start deadline is an epoch and two seconds."""

    progress_s = 2.5
    remote_progress_s = 2.5
    exit_s = 1.0

    def __init__(self, cfg: MissionConfig):
        self.start_s = cfg.epoch_steps + 2.0


class InProcessFleet:
    """One mission's robots in this process (see the module docstring)."""

    def __init__(self, cfg: MissionConfig, field, out: Path | None = None, tap=None, view=None):
        self.cfg, self.field, self.out = cfg, field, None if out is None else Path(out)
        self.setups = build_setups(cfg, field)
        fc = cfg.fault_config
        self.crash = dict(fc.crash)
        self.fates = {e.robot: e for e in fc.supervision if e.robot is not None}
        early = sorted(r for r, e in self.fates.items() if e.t == 0)
        if early:  # in memory every robot joins at once: nothing to be kept from
            raise ConfigError(f"supervision: robot {early[0]}'s {self.fates[early[0]].event} at t = 0 (before it "
                              f"joins) needs robot processes; drop --in-process or give it t >= 1")
        self.clock = 0.0  # logical seconds (LogicalDeadlines)
        self.last_step: dict[int, int] = {}
        self.mission_t = 0  # the step the loop has reached: the fleet's mission clock
        self.sup = Supervisor(cfg.n_steps, cfg.robots, LogicalDeadlines(cfg), crash=fc.crash, restart=fc.restart,
                              surfacings=lambda t: surfacing_times(cfg, t),
                              schedule_dead=Schedule(fc.crash, fc.restart).dead, last_t=self.last_step.get,
                              reached=lambda t: self.mission_t >= t,
                              interrupt_at=fc.interrupt_at)
        self.interrupted = False
        self.t_reached = 0  # the last step taken (run, or a driver calling step itself)
        self.stuck: set[int] = set()  # hung or frozen: no steps, no surfacings, until the supervisor kills it
        self.view = view  # a live view (logs/live.py) fed directly by the robots
        self.tap = tap  # sees every publication: the mission recording, or an observer's
        if self.out is not None and cfg.record and tap is None:
            self.tap = MissionRecording(self.out / MISSION_RECORDING, compression=cfg.compression)
        self.net = MemoryNetwork(cfg.mission, cfg.robots, field.box, cfg.n_steps, tap=self.tap)
        self.sinks: dict[int, list[MemorySink]] = {}  # rid -> one sink per incarnation (no `out`)
        self.reports: dict[int, dict] = {}  # the survivors' final reports, once they are in
        self.nodes: dict[int, RobotNode] = {}
        self.dead: set[int] = set()
        self.own_curve: OwnCurve | None = None  # a lone robot's curves, read off its GP (run)

    # ------------------------------------------------------------------ robots
    def _log(self, rid: int):
        setup = self.setups[rid]
        if self.out is not None:
            return RobotLog(log_file(self.out, rid), rid, self.cfg, self.field, setup.true_hyper)
        sink = MemorySink(robot_topics(rid))
        self.sinks.setdefault(rid, []).append(sink)
        return RobotLog(None, rid, self.cfg, self.field, setup.true_hyper, sink=sink)

    def _node(self, rid: int, inc: int = 0, recovered=None) -> RobotNode:
        log = self._log(rid)
        ep = {}

        def connect(**hooks):
            ep["e"] = self.net.join(rid, inc, **hooks)
            return ep["e"]

        node = RobotNode(self.cfg, rid, inc, self.field, self.setups, log, connect, lambda a: ep["e"].arm(a),
                         recovered=recovered)
        if self.view is not None:
            node.viz = DirectViz(self.view, rid)
        node.start()
        return node

    def _recover(self, rid: int, inc: int, t2: int) -> dict:
        if self.out is not None:
            prev = rotate_log(self.out, rid, inc)  # as the restarted process does: the old log is kept aside
            rec = recover_from_file(prev, rid)
        else:
            rec = recover_from_records(self.sinks[rid][-1].records, rid)
            rec.update({"from": "memory", "complete": True, "lost_bytes": 0})
        rec.update(t2=t2, crash_t=self.crash.get(rid))
        return rec

    def log_states(self, rid: int) -> list[dict]:
        """Per incarnation of robot rid: its incarnation, own sample seqs, last exchange counters."""
        if self.out is not None:
            return file_log_states(self.out, rid)
        return [dict(log_state(s.records, rid), inc=n) for n, s in enumerate(self.sinks.get(rid, []))]

    # ------------------------------------------------------------------ the mission
    def run(self, progress=None, curves: bool = True, should_stop=None) -> dict:
        """The whole mission; `should_stop()` (a signal, in `hotspot run --in-process`) is asked
        before every step: when true, every robot reports what it holds at the step reached
        (`t_reached`) and the summary is built from the union of their datasets."""
        cfg = self.cfg
        self.t_reached = 0
        self.own_curve = OwnCurve(self.field, cfg.grid_n) if curves and cfg.robots == 1 else None
        try:
            self.start()
            for t in range(1, cfg.n_steps + 1):
                if self.interrupted or should_stop is not None and should_stop():
                    break
                self.t_reached = t
                self.step(t)
                self.surface(t)
                if progress:
                    progress(t, cfg.n_steps)
            reports = self.report()
        finally:
            rec_info = self.close()
        pid = os.getpid()
        supervision = {"lost": dict(self.sup.lost), "stopped_by": self.stopped_by()}
        crash = {rid: t for rid, t in self.crash.items() if rid not in self.sup.lost}
        summary = fleet_summary(cfg, self.field, self.setups, reports, {r: pid for r in range(cfg.robots)},
                                crash, self.restarted, {}, self.log_states, rec_info, curves=curves,
                                supervision=supervision,
                                own_curves=self.own_curve.curves(cfg.n_steps) if self.own_curve else None)
        return summary

    def stopped_by(self) -> dict | None:
        """summary.json's `stopped_by`: an interrupt stops the fleet after the step reached."""
        return {"signal": "SIGINT", "t": self.t_reached, "cut_short": False} if self.interrupted else None

    @property
    def restarted(self) -> dict[int, int]:
        return self.sup.restarted

    def _tick(self) -> bool:
        """The supervisor looks at the fleet at the logical time now; True once it is done."""
        return self._execute(self.sup.tick(self.clock))

    def _execute(self, actions) -> bool:
        done = False
        for a in actions:
            if isinstance(a, Spawn):
                recovered = self._recover(a.rid, a.inc, self.sup.restarted[a.rid]) if a.inc else None
                if a.inc and self.own_curve is not None:
                    self.own_curve.broken = True  # a recovered GP is built by other operations
                self.dead.discard(a.rid)
                self.last_step.pop(a.rid, None)  # its new log has no step yet
                self.nodes[a.rid] = self._node(a.rid, a.inc, recovered=recovered)
                self.sup.spawned(a.rid, a.inc, self.clock)
                self.sup.token(a.rid, True, self.clock)  # joining takes no logical time
            elif isinstance(a, Kill):
                if a.rid in self.nodes:
                    self._end(a.rid)
                    self.sup.exited(a.rid, -9, self.clock)
            elif isinstance(a, Stopping):
                self.interrupted = True
            elif isinstance(a, Lost):
                self.net.declare_lost(a.rid)  # the survivors' reconciliation stops waiting for it
            elif isinstance(a, Signal):
                pass  # every robot stops at the step reached
            elif isinstance(a, Finish):
                done = True
        return done

    def start(self) -> None:
        self._execute(self.sup.begin(self.clock))
        self._tick()

    def step(self, t: int) -> list:
        """Every live robot takes its steps up to t (a restarted one only after its restart time;
        one the supervisor restarted late catches up, as a robot process runs ahead to its next
        surfacing); a robot whose scheduled crash strikes leaves. Returns [(node, record)]."""
        self.t_reached = max(self.t_reached, t)
        out = []
        self.clock += 1.0
        self.mission_t = t
        for rid in sorted(self.nodes):
            node = self.nodes[rid]
            while rid in self.nodes and rid not in self.stuck and node.robot.t < t:
                out.append((node, node.step()))
                if self.own_curve is not None:
                    self.own_curve.step(node)
                self.last_step[rid] = node.robot.t
                self.sup.progressed(rid, self.clock)
                self.sup.data_seen(rid, node.robot.t, self.clock)
                if node.crashed:
                    self._end(rid)
                    self.sup.exited(rid, -9, self.clock)
                elif rid in self.fates and node.robot.t >= self.fates[rid].t:
                    self._meet_fate(rid, self.fates.pop(rid).event)
        return out

    def _meet_fate(self, rid: int, event: str) -> None:
        """A faults-file supervision event after the robot's step (as a robot process meets it)."""
        if event == "kill":  # SIGKILL: it leaves, unplanned
            self._end(rid)
            self.sup.exited(rid, -9, self.clock)
            return
        self.stuck.add(rid)  # hang: present and silent; freeze: its liveliness lapses too
        if event == "freeze":
            self.net.leave(rid)
            self.sup.token(rid, False, self.clock)

    def surface(self, t: int) -> None:
        """The fleet's surfacing at t, if one is due; then the restarts that are due."""
        if is_surfacing(t, self.cfg):
            parts = [self.nodes[r] for r in sorted(self.nodes) if r not in self.stuck]
            stall = STALL_FACTOR * self.cfg.barrier_timeout
            for n in parts:
                self.sup.surfaced(n.rid, t)
            self.net.run_surfacing(parts, {n.rid: stall for n in parts if n.stalls_now()})
            self.clock += 1.0
            for n in parts:
                self.sup.repair_seen(n.rid, t)
        self._tick()

    def report(self) -> dict[int, dict]:
        """Every survivor reports (over the network, as to the mission runner) and leaves;
        returns the reports as the runner decodes them."""
        if self.interrupted or self.t_reached < self.cfg.n_steps:
            self._execute(self.sup.stop("SIGINT", self.clock))
        for rid in sorted(self.nodes):
            if rid in self.stuck:
                continue
            self.nodes[rid].report()
            self.net.leave(rid)
        reports = {}
        for rid, raw in sorted(self.net.reports.items()):
            env = decode(raw, mission=self.cfg.mission, robots=self.cfg.robots, bounds=self.field.box,
                         t_max=self.cfg.n_steps)
            if isinstance(env, Rejected):  # our own robots' reports: a failure here is a bug
                raise RuntimeError(f"robot {rid}'s report does not decode: {env.reason}: {env.detail}")
            reports[rid] = env.body.as_dict()  # the results read reports as records
            self.sup.report(rid, reports[rid], self.clock)
            self.sup.exited(rid, 0, self.clock)
        for _ in range(SETTLE_S):  # the stuck ones: the supervisor's deadlines find them
            if self._tick():
                break
            self.clock += 1.0
        self.reports = reports
        return reports

    def close(self) -> dict:
        """Close every log and the mission recording; returns what the recording holds."""
        for node in self.nodes.values():
            node.log.close()
        return (self.tap.close() or {}) if self.tap is not None else {}

    def _end(self, rid: int) -> None:
        """A robot crashed or was killed: it leaves the network (its liveliness goes) and stops."""
        node = self.nodes.pop(rid)
        if self.own_curve is not None:
            self.own_curve.broken = True
        self.stuck.discard(rid)
        self.net.leave(rid)
        node.log.abandon()
        self.dead.add(rid)


class OwnCurve:
    """A lone robot's metric curves read off its own GP after every step.

    For one robot the curves' GP (agents/results/outcome.py `pooled_curve`) is the robot's own
    GP at each mission time, operation for operation: the same sample appended at t, then the
    same hyperparameters set, then the mean read (the robot reads it for x_hat). So the metrics
    at t can be taken from the robot's posterior as it stands after step t instead of
    rebuilding it, the same bits (tests/test_inprocess_curves.py) for half the curves' cost
    and none of their GP. Only where that identity holds: one incarnation that takes every step
    (`broken` once the robot is crashed, killed or restarted; `curves` None unless it stepped at
    every t), else the summary rebuilds the curves as for a fleet."""

    def __init__(self, field, grid_n: int):
        self.field, self.grid = field, field.grid(grid_n)
        self.tv: list[float] = []
        self.by_t: dict[str, list[float]] = {k: [] for k in METRIC_KEYS}
        self.broken = False

    def step(self, node) -> None:
        r = node.robot
        if self.broken or r.t != len(self.tv) + 1:
            self.broken = True
            return
        self.tv.append(float(truth_at(self.field, r.pos)[0]))
        mu = r.gp.mean
        x_hat = self.grid.points[int(np.argmax(mu))]
        m = metrics(self.field, x_hat, mu, np.array(self.tv), grid=self.grid)
        for k in METRIC_KEYS:
            self.by_t[k].append(float(m[k]))

    def curves(self, n_steps: int) -> dict | None:
        return None if self.broken or len(self.tv) != n_steps else self.by_t


def simulate(cfg: MissionConfig, field, progress=None, curves: bool = True, out: Path | None = None,
             view=None) -> dict:
    """Run a whole mission in this process; returns its summary.json document. `view`: a live
    view (logs/live.py) to feed."""
    return InProcessFleet(cfg, field, out, view=view).run(progress=progress, curves=curves)
