"""A robot node: the pure `Robot` (brain), its surfacing protocol, its sensor and its own log.

The same node runs in both worlds: in its own OS process over Zenoh
(agents/mission/robot_process.py drives it with comms/zenoh_driver.py) and, with every other
robot of the fleet, inside one process over the in-memory network (agents/mission/inprocess.py
with comms/memnet.py). The node holds everything those drivers share:

- stepping: plan, move, measure with the simulator's sensor, learn; log the step (flushed);
  tell the protocol of the new own sample; a scheduled crash (`crash = {id = T}`) ends the node
  at step T once its records are out;
- surfacing: `begin_actions()` starts a surfacing in the protocol; `execute(actions)` carries out
  what the protocol returns (publish on the endpoint, merge into the robot's GP, record events,
  arm the round deadline, repartition when it has surfaced); the final surfacing ends once the
  fleet has reconciled (comms/protocol.py), or at `reconcile_wait_s`;
- the end: the final report (dataset digest, samples, own estimate, comms counters).

An endpoint is comms/link.py's `MissionLink` or comms/memnet.py's `MemoryEndpoint`: both have
`publish(kind, body, t)`, `comms_counters()` and `alive`.

Restart: a node built with `recovered` (from `recover_from_records` on its previous
incarnation's log) takes incarnation `inc`, mission time T2, its own samples, its last position
and heading and the fleet positions it knew; the budget between the crash and T2 is lost; it
rejoins at the first surfacing after T2, where its peers wait for it (the schedule is in every
robot's configuration).
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from agents.plan.config import MissionConfig, is_surfacing
from agents.mission.outdir import log_paths  # noqa: F401 - the output layout lives there
from agents.plan.setups import STREAM_PLANNER, STREAM_SENSOR, Sensor, rng_for
from agents.robot import Robot
from comms.faults import FaultModel
from comms import send_order
from comms.spec import EVENT_KINDS
from comms.protocol import ArmDeadline, Merge, Publish, Record, Schedule, Surfaced, SurfacingProtocol
from logs.viz import NoViz

#: a stalled robot (faults `[stall]`) begins its surfacing this many barrier timeouts late
STALL_FACTOR = 1.5
#: records that end a wait (a round's deadline, a reconciliation tick): flushed at once, so that a
#: robot's log never stays unchanged longer than its longest single wait (`final_wait_s`, well
#: inside the supervisor's progress deadline: agents/mission/deadlines.py). Unflushed, the final
#: surfacing's data, ack and repair rounds and the first reconciliation tick wrote nothing for
#: final_wait_s + 3 barrier timeouts, one barrier timeout short of progress_s: under load the
#: supervisor killed robots waiting there as hung (agents/mission/deadlines.py)
WAIT_ENDS = ("barrier_timeout", "reconcile_wait", "reconcile_timeout")


def surfacing_times(cfg: MissionConfig, upto: int) -> list[int]:
    """Mission times 1..upto at which the fleet surfaces."""
    return [s for s in range(1, min(upto, cfg.n_steps) + 1) if is_surfacing(s, cfg)]


class RobotNode:
    """One robot of a mission, transport-agnostic (see the module docstring).

    connect(on_envelope, on_reject, on_sent) -> endpoint: opens the robot's network endpoint with
    the log's hooks; arm(ArmDeadline): starts a round deadline on the driver's clock;
    log: a logs.robotlog.RobotLog (an MCAP file, or an in-memory sink)."""

    def __init__(self, cfg: MissionConfig, rid: int, inc: int, field, setups, log, connect, arm,
                 recovered: dict | None = None, final_wait_s: float | None = None,
                 reconcile_wait_s: float | None = None):
        self.t_created = time.perf_counter()
        self.cfg, self.rid, self.inc, self.field = cfg, rid, inc, field
        self.setups = setups
        setup = setups[rid]
        self.robot = Robot(setup, rng_for(cfg.seed, STREAM_PLANNER, rid, inc))
        self.sensor = Sensor(field, setup.noise_std, rng_for(cfg.seed, STREAM_SENSOR, rid, inc))
        self.faults = FaultModel(cfg.fault_config, cfg.seed, cfg.robots)
        fc = self.faults.config
        self.crash_at = fc.crash.get(rid) if inc == 0 else None
        self.stall_epochs = set(fc.stall.get(rid, ()))
        self.schedule = Schedule(fc.crash, fc.restart)
        self.log = log
        self.arm = arm
        self.event_messages = self.event_bytes = 0
        self.recovered = recovered
        self.t0 = 0 if recovered is None else recovered["t2"]
        done = surfacing_times(cfg, self.t0)
        self.epoch = len(done)  # surfacings the fleet held before this incarnation's mission time
        self.protocol = SurfacingProtocol(rid, cfg.robots, self.faults, self.schedule, cfg.barrier_timeout,
                                          resend_all=cfg.resend_all, last_t=done[-1] if done else 0,
                                          first_epoch=self.epoch + 1, rejoining=recovered is not None,
                                          final_wait_s=final_wait_s, reconcile_wait_s=reconcile_wait_s,
                                          send_order=self._send_order)
        self.endpoint = connect(on_envelope=log.rx, on_reject=log.rejected, on_sent=log.tx)
        self.endpoint.wire = cfg.wire
        self.viz = NoViz()  # a live view's telemetry (logs/viz.py), set by the driver if one watches
        # wall seconds (perf_counter) and, as *_cpu_s, this process's CPU seconds (process_time:
        # all its threads, Zenoh's included); surface_cpu_s holds merge_cpu_s (the GP update with
        # the received rows, deferred by the GP to its next read) and partition_cpu_s (the Voronoi cells); startup_cpu_s is the CPU the
        # process spent before its first step (interpreter, imports, numba's cache, setups)
        self.timing = {"startup_s": 0.0, "plan_s": 0.0, "gp_s": 0.0, "surface_s": 0.0, "startup_cpu_s": 0.0,
                       "plan_cpu_s": 0.0, "gp_cpu_s": 0.0, "surface_cpu_s": 0.0, "merge_cpu_s": 0.0,
                       "partition_cpu_s": 0.0}
        self._surface_c0 = 0.0
        self.crashed = False
        self.last_surfaced: Surfaced | None = None
        self._surface_t0 = self._arrive_ns = 0

    def _send_order(self, seqs: list[int], known: list[int]) -> list[int]:
        """The order of my samples `seqs` in a data message (`--send-order`, comms/send_order.py);
        `known`: my samples every expected peer is known to hold."""
        rule = self.cfg.send_order
        if rule == "oldest":
            return seqs
        rows = self.protocol.rows
        xy = np.array([rows[(self.rid, s)][1:3] for s in seqs], dtype=float).reshape(-1, 2)
        kxy = np.array([rows[(self.rid, s)][1:3] for s in known], dtype=float).reshape(-1, 2)
        score = None
        if rule == "ucb":
            score = self.robot.ucb_map(max(self.robot.t, 1))(xy)
        perm = send_order.order(rule, seqs, xy=xy, known_xy=kxy, score=score)
        return [seqs[i] for i in perm]

    # ------------------------------------------------------------------ events
    def event(self, kind: str, link=None, epoch=None, detail=None) -> None:
        """Log a comms event and publish it on hotspot/<m>/event/<id> (kinds of the event schema)."""
        self.log.event(kind, link=link, epoch=epoch, detail=detail)
        self.viz.event(self.robot.t, kind, peer=None if link is None else link[0], detail=detail)
        if kind not in EVENT_KINDS:
            return  # local bookkeeping (e.g. late_delivered): the log has it
        body = {"kind": kind, "link": None if link is None else [int(v) for v in link], "epoch": epoch,
                "detail": detail or {}}
        try:
            _, raw = self.endpoint.publish("event", body, self.robot.t)
        except Exception as e:  # noqa: BLE001 - a diagnostic never stops a robot; say so
            sys.stderr.write(f"robot {self.rid}: event {kind} not published: {type(e).__name__}: {e}\n")
            return
        self.event_messages += 1
        self.event_bytes += len(raw)

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> None:
        """Before the first step: the initial cells (or, for a restart, the recovered state)."""
        self.timing["startup_s"] = time.perf_counter() - self.t_created
        self.timing["startup_cpu_s"] = time.process_time()
        if self.recovered is None:
            starts = {s.rid: np.array(s.start) for s in self.setups}
            self.robot.repartition(starts, 0)
            self.log.surface(self.robot, {"epoch": 0, "t": 0, "new_data": 0, "new_repair": 0, "heard": [],
                                          "positions": {}})
            self.viz.surface(0, 0, self.robot, {}, live=self.endpoint.alive)
        else:
            self._restore()
        self.log.flush()

    @property
    def done(self) -> bool:
        return self.robot.done

    def step(self) -> dict:
        """One step; afterwards `crashed` tells whether the scheduled crash struck (the driver
        then ends this node: SIGKILL for a process)."""
        ts, cs = time.perf_counter(), time.process_time()
        planned = self.robot.plan()
        tg, cg = time.perf_counter(), time.process_time()
        rec = self.robot.apply(planned, self.sensor)
        self.timing["plan_s"] += tg - ts
        self.timing["gp_s"] += time.perf_counter() - tg
        self.timing["plan_cpu_s"] += cg - cs
        self.timing["gp_cpu_s"] += time.process_time() - cg
        self.protocol.add_own([[self.rid, rec["seq"], rec["t"], rec["pos"][0], rec["pos"][1], rec["measurement"]]])
        self.log.step(rec, self.sensor.last_true, self.robot)
        self.viz.pose(rec["t"], rec["pos"][0], rec["pos"][1], self.robot.heading, keep=is_surfacing(rec["t"], self.cfg))
        if "fit_not_converged" in rec:  # OptGP's per-step fit: counted in the report, recorded here
            self.log.event("fit_not_converged", detail={"t": rec["t"], "message": rec["fit_not_converged"][:160]})
        self.log.flush()  # every step's records are out of the process before anything else
        if self.crash_at is not None and rec["t"] >= self.crash_at:
            self.event("crash", detail={"t": rec["t"], "samples": self.robot.own_seq})
            self.log.flush()
            self.crashed = True
        return rec

    def surfacing_due(self) -> bool:
        return is_surfacing(self.robot.t, self.cfg)

    def stalls_now(self) -> bool:
        """Faults `[stall]`: this robot misses the round deadlines of the coming surfacing."""
        return self.epoch + 1 in self.stall_epochs

    def begin_actions(self) -> list:
        """Start the surfacing due now (its actions are for `execute`)."""
        self.epoch += 1
        self._surface_t0 = time.perf_counter()
        self._surface_c0 = time.process_time()
        self._arrive_ns = time.time_ns()
        r = self.robot
        return self.protocol.begin(self.epoch, r.t, r.done, r.pos, r.heading, r.known_positions)

    def execute(self, actions) -> None:
        """Carry out the protocol's actions, in order."""
        for a in actions:
            if isinstance(a, Publish):
                _, raw = self.endpoint.publish(a.kind, a.body, self.robot.t)
                self.protocol.published(a.kind, raw)
            elif isinstance(a, Merge):
                c = time.process_time()
                self.robot.merge(a.rows)
                self.timing["merge_cpu_s"] += time.process_time() - c
            elif isinstance(a, Record):
                self.event(a.kind, link=a.link, epoch=a.epoch, detail=a.detail)
                if a.kind in WAIT_ENDS:  # out now: the supervisor reads a growing log as progress
                    self.log.flush()
            elif isinstance(a, ArmDeadline):
                self.arm(a)
            elif isinstance(a, Surfaced):
                self._surfaced(a)

    def _surfaced(self, s: Surfaced) -> None:
        info = dict(s.info, delivered_ns=time.time_ns(), arrive_ns=self._arrive_ns)
        # Partition from the positions this robot knows (stale where it heard nothing).
        if not s.final:
            c = time.process_time()
            # the GP's update with the merged rows is deferred to its next read (the first thing
            # repartition does): read it here, the same computation, to time it as the merge's
            r = self.robot
            if r.s.partition == "voronoi" and r.s.n_robots > 1:  # as repartition: only where it reads
                r.gp.mean, r.gp.std
            c2 = time.process_time()
            self.timing["merge_cpu_s"] += c2 - c
            self.robot.repartition(s.positions, s.t)
            self.timing["partition_cpu_s"] += time.process_time() - c2
        info["comms"] = self.endpoint.comms_counters(upto=s.epoch)
        info["done_ns"] = time.time_ns()
        self.timing["surface_s"] += time.perf_counter() - self._surface_t0
        self.timing["surface_cpu_s"] += time.process_time() - self._surface_c0
        self.log.surface(self.robot, info)
        self.log.flush()
        self.viz.surface(s.t, s.epoch, self.robot, info["links"], live=self.endpoint.alive)
        self.last_surfaced = s

    def report(self, publish: bool = True) -> dict:
        """The final report, published to the mission runner (unless not `publish`: nobody is
        there to hear it) and logged. A robot that stops before its budget is spent reports what
        it holds then (`final_t` short of the budget)."""
        r = self.robot
        # The robot's own estimate: argmax of its posterior after the final surfacing. The
        # mission's estimate (after the final hyperparameter fit) is the runner's, from the
        # survivors' identical datasets, so the fleet does not repeat that fit N times.
        x_hat = r.x_hat()
        comms = self.endpoint.comms_counters()
        p = self.protocol
        body = {
            "samples_taken": r.own_seq, "dataset_size": len(r.samples), "dataset_digest": r.digest(),
            "hotspot": [float(x_hat[0]), float(x_hat[1])], "final_t": r.t, "alive": True,
            "samples": r.sample_rows(), "hyper": r.hyper.to_dict(), "fits_not_converged": r.fits_not_converged,
            "cells": {"generators": None if r.generators is None else np.asarray(r.generators, float).tolist(),
                      "ids": sorted(int(k) for k in r.known_positions)},
            "comms": comms | {"links": p.stats.as_dict(), "barrier_timeouts": p.barrier_timeouts,
                              "event_messages": self.event_messages, "event_bytes": self.event_bytes,
                              "resend_all": p.resend_all},
            "timing": self.timing, "pid": os.getpid(), "inc": self.inc,
        }
        if publish:
            self.endpoint.publish("report", body, r.t)
        self.log.final(body)
        self.viz.final(r.t, x_hat)
        return body

    # ------------------------------------------------------------------ restart
    def _restore(self) -> None:
        rec = self.recovered
        restore(self.robot, rec, self.t0)
        self.protocol.add_own(rec["rows"])
        detail = {"inc": self.inc, "from": rec["from"], "samples": len(rec["rows"]),
                  "crash_t": rec["crash_t"], "last_step_t": rec["t"], "restart_t": self.t0,
                  "lost_steps": self.t0 - rec["t"], "pos": self.robot.pos.tolist(),
                  "log_complete": rec["complete"], "log_lost_bytes": rec["lost_bytes"]}
        self.event("restart", detail=detail)


def restore(robot: Robot, rec: dict, t: int) -> None:
    """Put a fresh Robot into the state recovered from its log, at mission time `t`."""
    robot.merge(rec["rows"])  # own samples into the GP and `have`
    robot.own_seq = len(rec["rows"])
    robot.t = t  # the budget between the crash and t is lost
    if rec["pos"] is not None:
        robot.pos = np.asarray(rec["pos"], dtype=float)
        robot.heading = float(rec["heading"])
    robot.known_positions[robot.rid] = robot.pos.copy()
    robot.advance_hyper()  # AdaptGP's schedule / OptGP's fit at the new mission time
    known = {int(k): np.asarray(v, dtype=float) for k, v in rec["positions"].items()}
    robot.repartition(known | {robot.rid: robot.pos}, t)


def recover_from_records(records, rid: int) -> dict:
    """What robot `rid` knew before it died, from its own (possibly unfinished) log's records
    `(topic, obj)` of /robot/<id>/sample, /step and /surface.

    Returns {'rows': own sample rows [rid, seq, t, lon, lat, value] with seq 0..n-1 (the
    contiguous prefix), 'true_values', 'pos', 'heading', 't' (its last step), 'positions'
    {id: [lon, lat]} (the fleet positions it knew at its last surfacing)}."""
    samples, last_step, last_surface = {}, None, None
    for topic, obj in records:
        kind = topic.rsplit("/", 1)[1]
        if kind == "sample" and int(obj["origin"]) == rid:
            samples[int(obj["seq"])] = obj
        elif kind == "step" and (last_step is None or obj["t"] >= last_step["t"]):
            last_step = obj
        elif kind == "surface" and (last_surface is None or obj["t"] >= last_surface["t"]):
            last_surface = obj
    n = 0
    while n in samples:
        n += 1
    rows = [[rid, s, int(samples[s]["t"]), float(samples[s]["lon"]), float(samples[s]["lat"]),
             float(samples[s]["value"])] for s in range(n)]
    return {"rows": rows, "true_values": [float(samples[s]["true_value"]) for s in range(n)],
            "pos": None if last_step is None else [float(v) for v in last_step["pos"]],
            "heading": None if last_step is None else float(last_step["heading"]),
            "t": 0 if last_step is None else int(last_step["t"]),
            "positions": {} if last_surface is None else last_surface.get("positions", {})}


def log_state(records, rid: int) -> dict:
    """From one incarnation's log records: the seqs of its own /sample records, the `exchange`
    of its last /surface record (its counters at its last surfacing), the hyperparameters it
    used after each step (`step_hypers`) and `surfaces` [{t, have, above}] (what it held after each
    surfacing)."""
    seqs, exchange, surfaces = set(), {}, []
    for topic, obj in records:
        if topic.endswith("/sample"):
            seqs.add(int(obj["seq"]))
        elif topic.endswith("/surface"):
            exchange = obj.get("exchange") or {}
            if "have" in obj:
                surfaces.append({"t": int(obj["t"]), "have": obj["have"], **({"above": obj["above"]} if "above" in obj else {})})
    return {"seqs": seqs, "exchange": exchange, "hypers": step_hypers(records), "surfaces": surfaces}


def step_hypers(records) -> dict[int, dict]:
    """{t: hyperparameters the robot used after step t} from its /step records."""
    return {int(obj["t"]): obj["hyper"] for topic, obj in records if topic.endswith("/step")}


def file_log_states(out: Path, rid: int, on_error=None) -> list[dict]:
    """Per log file of robot rid in the output directory `out` (every incarnation, earliest
    first): its incarnation and `log_state`. An unreadable file counts as empty, and `on_error`
    (if given) is told why."""
    from logs.reader import RecordingError

    states = []
    for n, f in enumerate(p for p in log_paths(out, rid) if p.exists()):
        try:
            records = file_records(f, robot_topics(rid))[0]
        except RecordingError as e:
            if on_error is not None:
                on_error(f"  cannot read {f}: {e}")
            records = []
        states.append(dict(log_state(records, rid), inc=n))
    return states


def last_logged_t(path: Path, rid: int) -> int | None:
    """The mission time of robot rid's last step in one log file (read tolerantly; None: no step,
    no file, or unreadable)."""
    from logs.reader import RecordingError

    if not Path(path).exists():
        return None
    try:
        records = file_records(path, [f"/robot/{rid}/step"])[0]
    except (RecordingError, OSError):
        return None
    return max((int(o["t"]) for _, o in records), default=None)


def file_records(path, topics):
    """(topic, obj) of the JSON records on `topics` in an MCAP file (finished or not), and the
    reader's report (complete? bytes lost?). An unreadable file raises RecordingError."""
    from logs.reader import open_recording

    rec = open_recording(path)
    out = []
    for m in rec.messages(list(topics)):
        try:
            out.append((m.topic, json.loads(m.data)))
        except ValueError:
            continue
    return out, rec.report


def recover_from_file(path, rid: int) -> dict:
    """`recover_from_records` on robot `rid`'s log file, with where it came from."""
    records, report = file_records(path, robot_topics(rid))
    rec = recover_from_records(records, rid)
    rec.update({"from": Path(path).name, "complete": report.complete, "lost_bytes": report.lost_bytes})
    return rec


def robot_topics(rid: int) -> list[str]:
    p = f"/robot/{rid}"
    return [f"{p}/sample", f"{p}/step", f"{p}/surface"]

