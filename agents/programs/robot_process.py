"""`hotspot robot`: one robot as its own operating-system process.

It wraps the pure `Robot` state machine with three things:
- the simulator's sensor (the true field plus noise from the robot's own stream);
- a `MissionLink` (Zenoh) and the surfacing protocol (`Surfacer`), used only at surfacings;
- its own MCAP log, `robot-<id>.mcap`, flushed after every step so a SIGKILL loses nothing.

Lifecycle: load the configuration (file, or ask the mission over Zenoh), declare subscribers and
then the liveliness token, wait until every robot of the mission (and the recorder, if the
mission records) is present, then step; surface every `epoch_steps` steps and once more at the
end; publish the final report (dataset digest, samples, own estimate) and close the session.
Every comms event (fault decision, repair, barrier timeout, crash, restart) goes to the log and,
as an `event` envelope, to `hotspot/<m>/event/<id>` (for the recorder and live observers).

Crash and restart (issue 4). `crash = {id = T}` in the faults: at step T exactly, after the step's
records are flushed, the process SIGKILLs itself. `restart = {id = T2}`: the runner starts
`hotspot robot --id ID --inc 1 --recover` once the fleet reaches T2 (its last surfacing at or
before T2; agents/programs/runner.py). That process moves the old
log aside (`robot-<id>.mcap` -> `robot-<id>.inc0.mcap`, kept as it was: the first incarnation's
record), recovers from it its own samples (`/robot/<id>/sample`), last position and heading
(`/robot/<id>/step`) and the positions it knew (`/robot/<id>/surface`), writes a new
`robot-<id>.mcap`, takes incarnation 1 and mission time T2 (the budget between T and T2 is lost),
continues its own sequence numbers and rejoins at the first surfacing after T2, where its peers
wait for it (the schedule is in every robot's configuration).
"""

from __future__ import annotations

import json
import os
import signal
import sys
import time
from pathlib import Path

import numpy as np

from agents.programs.config import ConfigError, MissionConfig
from agents.robot import Robot
from agents.programs.setups import STREAM_PLANNER, STREAM_SENSOR, Sensor, build_setups, rng_for
from agents.programs.inprocess import is_surfacing
from comms.exchange import Schedule, Surfacer, resend_all_from_env
from comms.faults import FaultModel, faults_from_dict
from comms.messages import EVENT_KINDS
from comms.link import MissionLink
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
                        recovered=recovered).run()


def surfacing_times(cfg: MissionConfig, upto: int) -> list[int]:
    """Mission times 1..upto at which the fleet surfaces."""
    return [s for s in range(1, min(upto, cfg.n_steps) + 1) if is_surfacing(s, cfg)]


def prepare_recovery(cfg: MissionConfig, rid: int, inc: int, out: Path) -> dict:
    """Check a restart is scheduled, move the previous log aside and read it back (see module doc)."""
    from comms.faults import faults_from_dict as parse

    fc = parse(cfg.faults)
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
    rec = recover_from_log(prev, rid)
    rec.update(path=str(prev), t2=t2, crash_t=fc.crash.get(rid))
    return rec


def recover_from_log(path, rid: int) -> dict:
    """What robot `rid` knew before it died, from its own (possibly unfinished) log.

    Returns {'rows': own sample rows [rid, seq, t, lon, lat, value] with seq 0..n-1 (the
    contiguous prefix), 'true_values', 'pos', 'heading', 't' (its last step), 'positions'
    {id: [lon, lat]} (the fleet positions it knew at its last surfacing), 'read' (ReadReport)}.
    """
    from logs.reader import open_recording

    rec = open_recording(path)
    p = f"/robot/{rid}"
    samples, last_step, last_surface = {}, None, None
    for m in rec.messages([f"{p}/sample", f"{p}/step", f"{p}/surface"]):
        try:
            obj = json.loads(m.data)
        except ValueError:
            continue
        kind = m.topic.rsplit("/", 1)[1]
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
            "positions": {} if last_surface is None else last_surface.get("positions", {}),
            "read": rec.report}


def restore(robot: Robot, rec: dict, t: int) -> None:
    """Put a fresh Robot into the state recovered from its log, at mission time `t`."""
    robot.merge(rec["rows"])  # own samples into the GP and `have`
    robot.own_seq = len(rec["rows"])
    robot.t = t  # the budget between the crash and t is lost
    if rec["pos"] is not None:
        robot.pos = np.asarray(rec["pos"], dtype=float)
        robot.heading = float(rec["heading"])
    robot.known_positions[robot.rid] = robot.pos.copy()
    robot._advance_hyper()  # AdaptGP's schedule / OptGP's fit at the new mission time
    known = {int(k): np.asarray(v, dtype=float) for k, v in rec["positions"].items()}
    robot.repartition(known | {robot.rid: robot.pos}, t)


class RobotProcess:
    def __init__(self, cfg: MissionConfig, rid: int, inc: int, out: Path, connect, listen, zenoh_config, key,
                 recovered: dict | None = None):
        self.t_created = time.perf_counter()
        self.recovered = recovered
        self.cfg, self.rid, self.inc = cfg, rid, inc
        self.field = load_field(cfg.field)
        self.setups = build_setups(cfg, self.field)
        setup = self.setups[rid]
        self.robot = Robot(setup, rng_for(cfg.seed, STREAM_PLANNER, rid, inc))
        self.sensor = Sensor(self.field, setup.noise_std, rng_for(cfg.seed, STREAM_SENSOR, rid, inc))
        self.faults = FaultModel(faults_from_dict(cfg.faults), cfg.seed, cfg.robots)
        self.crash_at = self.faults.config.crash.get(rid)
        self.schedule = Schedule(self.faults.config.crash, self.faults.config.restart)
        self.event_messages = self.event_bytes = 0
        self.log = RobotLog(out / f"robot-{rid}.mcap", rid, cfg, self.field, setup.true_hyper)
        self.link = MissionLink(cfg.mission, rid, cfg.robots, inc, self.field.box, cfg.n_steps,
                                connect=connect, listen=listen, zenoh_config=zenoh_config, key=key,
                                on_envelope=self.log.rx, on_reject=self.log.rejected,
                                on_sent=self.log.tx)
        self.t0 = 0 if recovered is None else recovered["t2"]
        done = surfacing_times(cfg, self.t0)
        self.epoch0 = len(done)  # surfacings the fleet held before this incarnation's mission time
        self.surfacer = Surfacer(self.robot, self.link, self.faults, cfg.robots, cfg.barrier_timeout,
                                 on_event=self.event, schedule=self.schedule, last_t=done[-1] if done else 0,
                                 resend_all=resend_all_from_env(), rejoining=recovered is not None)
        self.timing = {"startup_s": 0.0, "plan_s": 0.0, "gp_s": 0.0, "surface_s": 0.0}

    def event(self, kind: str, link=None, epoch=None, detail=None) -> None:
        """Log a comms event and publish it on hotspot/<m>/event/<id> (kinds of the event schema)."""
        self.log.event(kind, link=link, epoch=epoch, detail=detail)
        if kind not in EVENT_KINDS:
            return  # local bookkeeping (e.g. late_delivered): the log has it
        body = {"kind": kind, "link": None if link is None else [int(v) for v in link], "epoch": epoch,
                "detail": detail or {}}
        try:
            _, raw = self.link.publish("event", body, self.robot.t)
        except Exception as e:  # diagnostics never stop a robot
            log(f"robot {self.rid}: event not published: {e}")
            return
        self.event_messages += 1
        self.event_bytes += len(raw)

    def wait_for_fleet(self) -> None:
        # Peers scheduled to be down now are not waited for (a restarted robot starts mid-mission).
        want = {j for j in range(self.cfg.robots) if j != self.rid and not self.schedule.dead(j, self.t0)}
        ok = self.link.wait_for(lambda: want <= self.link.alive and (self.link.recorder_alive or not self.cfg.record),
                                START_TIMEOUT_S)
        if not ok:
            raise RuntimeError(f"robot {self.rid}: fleet not complete after {START_TIMEOUT_S:.0f}s "
                               f"(alive: {sorted(self.link.alive)}, recorder: {self.link.recorder_alive})")

    def run(self) -> int:
        t0 = self.t_created
        try:
            self.wait_for_fleet()
            self.timing["startup_s"] = time.perf_counter() - t0
            if self.recovered is None:
                starts = {s.rid: np.array(s.start) for s in self.setups}
                self.robot.repartition(starts, 0)
                self.log.surface(self.robot, {"epoch": 0, "t": 0, "new_data": 0, "new_repair": 0, "heard": [],
                                              "positions": {}})
            else:
                self._restore()
            epoch = self.epoch0
            while not self.robot.done:
                ts = time.perf_counter()
                planned = self.robot.plan()
                tg = time.perf_counter()
                rec = self.robot.apply(planned, self.sensor)
                self.timing["plan_s"] += tg - ts
                self.timing["gp_s"] += time.perf_counter() - tg
                self.log.step(rec, self.sensor.last_true, self.robot)
                if self.crash_at is not None and rec["t"] >= self.crash_at and self.inc == 0:
                    self.log.flush()  # every step's records are out of the process before the kill
                    self.event("crash", detail={"t": rec["t"], "samples": self.robot.own_seq})
                    self.log.flush()
                    os.kill(os.getpid(), signal.SIGKILL)
                if is_surfacing(self.robot.t, self.cfg):
                    epoch += 1
                    ts = time.perf_counter()
                    final = self.robot.done
                    arrive_ns = time.time_ns()
                    info = self.surfacer.surface(epoch, self.robot.t, final)
                    info["arrive_ns"], info["done_ns"] = arrive_ns, time.time_ns()
                    self.timing["surface_s"] += time.perf_counter() - ts
                    self.log.surface(self.robot, info)
                self.log.flush()
            self.report()
            return 0
        finally:
            self.link.close()
            self.log.close()

    def _restore(self) -> None:
        rec = self.recovered
        restore(self.robot, rec, self.t0)
        detail = {"inc": self.inc, "from": Path(rec["path"]).name, "samples": len(rec["rows"]),
                  "crash_t": rec["crash_t"], "last_step_t": rec["t"], "restart_t": self.t0,
                  "lost_steps": self.t0 - rec["t"], "pos": self.robot.pos.tolist(),
                  "log_complete": rec["read"].complete, "log_lost_bytes": rec["read"].lost_bytes}
        self.event("restart", detail=detail)
        log(f"robot {self.rid}: restarted as incarnation {self.inc} at t = {self.t0}: recovered "
            f"{len(rec['rows'])} samples from {rec['path']}")
        self.log.flush()

    def report(self) -> None:
        r = self.robot
        # The robot's own estimate: argmax of its posterior after the final surfacing. The
        # mission's estimate (after the final hyperparameter fit) is the runner's, from the
        # survivors' identical datasets, so the fleet does not repeat that fit N times.
        x_hat = r.x_hat()
        comms = self.link.comms_counters()
        body = {
            "samples_taken": r.own_seq, "dataset_size": len(r.samples), "dataset_digest": r.digest(),
            "hotspot": [float(x_hat[0]), float(x_hat[1])], "final_t": r.t, "alive": True,
            "samples": r.sample_rows(),
            "comms": comms | {"links": self.surfacer.stats.as_dict(),
                              "barrier_timeouts": self.surfacer.barrier_timeouts,
                              "event_messages": self.event_messages, "event_bytes": self.event_bytes,
                              "resend_all": self.surfacer.resend_all},
            "timing": self.timing, "pid": os.getpid(), "inc": self.inc,
        }
        self.link.publish("report", body, r.t)
        self.log.final(body)
        if not self.link.confirm_report():
            log(f"robot {self.rid}: the mission runner did not confirm the report")
