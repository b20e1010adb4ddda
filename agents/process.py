"""`hotspot robot`: one robot as its own operating-system process.

It wraps the pure `Robot` state machine with three things:
- the simulator's sensor (the true field plus noise from the robot's own stream);
- a `MissionLink` (Zenoh) and the surfacing protocol (`Surfacer`), used only at surfacings;
- its own MCAP log, `robot-<id>.mcap`, flushed after every step so a SIGKILL loses nothing.

Lifecycle: load the configuration (file, or ask the mission over Zenoh), declare subscribers and
then the liveliness token, wait until every robot of the mission (and the recorder, if the
mission records) is present, then step; surface every `epoch_steps` steps and once more at the
end; publish the final report (dataset digest, samples, own estimate) and close the session.
"""

from __future__ import annotations

import os
import signal
import sys
import time
from pathlib import Path

import numpy as np

from agents.config import ConfigError, MissionConfig
from agents.robot import Robot
from agents.setups import STREAM_PLANNER, STREAM_SENSOR, Sensor, build_setups, rng_for
from agents.sim import is_surfacing
from comms.exchange import Surfacer
from comms.faults import FaultModel, faults_from_dict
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
    return RobotProcess(cfg, a.id, a.inc, out, a.connect, [a.listen], a.zenoh_config, read_key(a.key_file)).run()


class RobotProcess:
    def __init__(self, cfg: MissionConfig, rid: int, inc: int, out: Path, connect, listen, zenoh_config, key):
        self.t_created = time.perf_counter()
        self.cfg, self.rid, self.inc = cfg, rid, inc
        self.field = load_field(cfg.field)
        setup = build_setups(cfg, self.field)[rid]
        self.robot = Robot(setup, rng_for(cfg.seed, STREAM_PLANNER, rid, inc))
        self.sensor = Sensor(self.field, setup.noise_std, rng_for(cfg.seed, STREAM_SENSOR, rid, inc))
        self.faults = FaultModel(faults_from_dict(cfg.faults), cfg.seed, cfg.robots)
        self.crash_at = self.faults.config.crash.get(rid)
        self.log = RobotLog(out / f"robot-{rid}.mcap", rid, cfg, self.field, setup.true_hyper)
        self.link = MissionLink(cfg.mission, rid, cfg.robots, inc, self.field.box, cfg.n_steps,
                                connect=connect, listen=listen, zenoh_config=zenoh_config, key=key,
                                on_envelope=self.log.rx, on_reject=self.log.rejected,
                                on_sent=self.log.tx)
        self.surfacer = Surfacer(self.robot, self.link, self.faults, cfg.robots, cfg.barrier_timeout,
                                 on_event=self.log.event)
        self.timing = {"startup_s": 0.0, "plan_s": 0.0, "gp_s": 0.0, "surface_s": 0.0}

    def wait_for_fleet(self) -> None:
        want = set(range(self.cfg.robots)) - {self.rid}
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
            starts = {r: np.array(s.start) for r, s in enumerate(build_setups(self.cfg, self.field))}
            self.robot.repartition(starts, 0)
            self.log.surface(self.robot, {"epoch": 0, "t": 0, "new_data": 0, "new_repair": 0, "heard": [],
                                          "positions": {}})
            epoch = 0
            while not self.robot.done:
                ts = time.perf_counter()
                planned = self.robot.plan()
                tg = time.perf_counter()
                rec = self.robot.apply(planned, self.sensor)
                self.timing["plan_s"] += tg - ts
                self.timing["gp_s"] += time.perf_counter() - tg
                self.log.step(rec, self.sensor.last_true, self.robot)
                if self.crash_at is not None and rec["t"] >= self.crash_at and self.inc == 0:
                    self.log.event("crash", detail={"t": rec["t"]})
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
                              "barrier_timeouts": self.surfacer.barrier_timeouts},
            "timing": self.timing, "pid": os.getpid(), "inc": self.inc,
        }
        self.link.publish("report", body, r.t)
        self.log.final(body)
        if not self.link.confirm_report():
            log(f"robot {self.rid}: the mission runner did not confirm the report")
