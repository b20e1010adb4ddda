"""How long a mission's processes may be silent before the supervisor acts: every wait of a
`hotspot run` is one of these, derived from the configuration and this machine's cores.

There is no fixed mission timeout: a mission ends when every robot is accounted for (it
reported, it crashed as planned, or it was lost), and a robot is lost within one of these
deadlines of going silent. The formulas (seconds):

- contention  c = max(1, (local processes + load average at start) / cores): how many processes
  share a core (robots, recorder and runner; other users' load counts too).
- start_s     = START_FLOOR_S + START_CPU_S * c_start, c_start = max(1, (robots + 2 + load) / cores)
  (the load average at start counts, as in c: other users' processes slow the start as much):
  every process has spawned, imported, built its setups and declared its liveliness token (the
  runner's wait for the fleet, a robot's wait for its peers). `--start-timeout S` replaces it.
- step_s      = STEP_SAFETY * c * (STEP_BASE_CPU_S + plan + gp) with
  plan = PLAN_CPU_S * iterations * steps (MCTS: each build iteration rolls out at most the budget),
  gp = GP_CPU_S * n * G (a block update over the grid, n = robots * steps samples at most, G grid
  points), + FIT_CPU_S * n^3 for AdaptGP and OptGP (a refit per step); at least STEP_FLOOR_S.
- surfacing_s = 3 * barrier_timeout (data, ack and repair rounds, each waited for at the final
  surfacing) + 2 * JOIN_TIMEOUT_S where a restart rejoins + STALL_FACTOR * barrier_timeout
  where a stall is configured.
- progress_s  = max(PROGRESS_FLOOR_S, step_s + surfacing_s): the longest a running robot's log
  may stay unchanged (a step or a surfacing writes to it); longer, and the robot is hung. For a
  robot on another machine (its log is not here) the runner sees its surfacings only:
  epoch_steps * step_s + progress_s.
- final_wait_s = max(barrier_timeout, progress_s - surfacing_s - barrier_timeout): how long a
  robot's final data round waits for a live peer that is suspect or reconciling
  (comms/protocol.py `round_deadline`). A robot writes its log (flushed) whenever a wait ends
  (a `barrier_timeout` record, agents/mission/robot_node.py WAIT_ENDS), so its longest silence
  is its longest single wait, final_wait_s, which leaves at least min(surfacing_s +
  barrier_timeout, step_s) before progress_s: it is never taken for hung. (Before, nothing was written from the final
  data round to the first reconciliation tick: final_wait_s + 3 barrier timeouts, one barrier
  timeout short of progress_s, which the load ate.)
- reconcile_s = remote_progress_s: how long the reconciliation after the final surfacing
  (comms/protocol.py) waits for a peer that is not yet in sync, away or not: as long as the
  runner waits for a robot cut off on another machine before it declares it unreachable (a
  lost robot's verdict, a `lost/<id>` token, ends the wait for it at once). While it waits a
  robot logs a `reconcile_wait` record every barrier timeout, so it is never taken for hung.
- exit_s      = step_s + REPORT_CONFIRM_S + CLOSE_S: from a report, or a request to stop, to the
  process's exit; longer, and it is killed.
- report_s    = max(REPORT_CONFIRM_S, remote_progress_s): how long a robot that has finished its
  mission republishes its report until the runner confirms it (its link may be cut: the runner
  waits that long for a robot on another machine before it declares it unreachable), then
  exits 1; less what its reconciliation already waited for peers (at least REPORT_CONFIRM_S,
  agents/mission/robot_process.py `report_limit`: one patience, not two in a row). A robot
  that is stopping confirms within REPORT_CONFIRM_S (its exit deadline).
- barrier_timeout (the default of a fleet of processes, `barrier_timeout_for`; `--barrier-timeout S`
  replaces it): BARRIER_BASE_S * max(1, (robots + 2) / (BARRIER_PROCS_PER_CORE * cores)). A robot
  waits at a barrier for the slowest live peer; with more processes than cores the peers arrive
  spread over about one epoch of the fleet's wall time, which grows with the processes per core
  (measured at 16 and 32 robots on 2 cores: docs/notes/fleet-speed-and-scale.md). So 10 s up to 4
  robots on 2 cores (6 processes), 17 s at 8, 30 s at 16, 57 s at 32. It never changes the science
  of a mission whose peers all arrive; it only decides when a peer that is merely slow is taken for
  gone. In-process fleets (logical time) and experiments keep the configuration's 10 s.
The constants were measured on a 2-core machine (docs/notes/supervision-runner.md) and carry a
safety factor of 10 on top of the measured CPU time.
"""

from __future__ import annotations

import math
import os

START_FLOOR_S = 30.0
START_CPU_S = 4.0  # one process: interpreter, numpy/scipy/numba imports, field, setups (~2.5 s measured)
STEP_SAFETY = 10.0
STEP_BASE_CPU_S = 0.05
PLAN_CPU_S = 2e-6  # per MCTS build iteration and rollout step (1.9 us measured, numpy path)
GP_CPU_S = 1e-9  # per sample and grid point (a block update of the posterior on the grid)
FIT_CPU_S = 1e-9  # per n^3 (a hyperparameter fit or refit)
STEP_FLOOR_S = 5.0
PROGRESS_FLOOR_S = 15.0
REPORT_CONFIRM_S = 10.0  # comms/link.py MissionLink.confirm_report
CLOSE_S = 10.0  # closing a Zenoh session and an MCAP file
BARRIER_BASE_S = 10.0  # MissionConfig.barrier_timeout: the default up to BARRIER_PROCS_PER_CORE processes a core
BARRIER_PROCS_PER_CORE = 3.0
#: a local robot whose liveliness has been gone this long while its process runs is hung
LIVELINESS_GRACE_S = 2.0


def cores() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def barrier_timeout_for(robots: int, n_cores: int | None = None) -> float:
    """The default barrier timeout of a fleet of `robots` processes on this machine (module doc)."""
    c = cores() if n_cores is None else max(1, int(n_cores))
    return round(BARRIER_BASE_S * max(1.0, (robots + 2) / (BARRIER_PROCS_PER_CORE * c)), 1)


def _load() -> float:
    try:
        return float(os.getloadavg()[0])
    except (AttributeError, OSError):
        return 0.0


class Deadlines:
    """The deadlines of one mission (see the module docstring). `local` is how many robot
    processes run on this machine (None: all of them); `load` the load average to count (None:
    this machine's, now)."""

    def __init__(self, cfg, local: int | None = None, load: float | None = None):
        from agents.mission.robot_node import STALL_FACTOR
        from comms.protocol import JOIN_TIMEOUT_S

        self.cfg = cfg
        n_local = cfg.robots if local is None else local
        self.cores = cores()
        load_now = _load() if load is None else load
        self.contention = max(1.0, (n_local + 2 + load_now) / self.cores)
        start = START_FLOOR_S + START_CPU_S * max(1.0, (cfg.robots + 2 + load_now) / self.cores)
        self.start_s = float(cfg.start_timeout) if getattr(cfg, "start_timeout", None) else start
        steps, n = cfg.n_steps, cfg.robots * cfg.n_steps
        grid = cfg.grid_n ** 2
        cpu = STEP_BASE_CPU_S + GP_CPU_S * n * grid
        if cfg.planner == "mcts":
            cpu += PLAN_CPU_S * cfg.iterations * steps
        if cfg.gp != "true":
            cpu += FIT_CPU_S * float(n) ** 3
        self.step_s = max(STEP_FLOOR_S, STEP_SAFETY * self.contention * cpu)
        fc = cfg.fault_config
        bt = cfg.barrier_timeout
        surf = 3 * bt
        if any(r in fc.crash and t < steps for r, t in fc.restart.items()):
            surf += 2 * JOIN_TIMEOUT_S
        if fc.stall:
            surf += STALL_FACTOR * bt
        self.surfacing_s = surf
        self.progress_s = max(PROGRESS_FLOOR_S, self.step_s + surf)
        self.final_wait_s = max(bt, self.progress_s - surf - bt)
        self.remote_progress_s = cfg.epoch_steps * self.step_s + self.progress_s
        self.reconcile_s = self.remote_progress_s
        self.exit_s = self.step_s + REPORT_CONFIRM_S + CLOSE_S
        self.report_s = max(REPORT_CONFIRM_S, self.remote_progress_s)

    def as_dict(self) -> dict:
        """What summary.json records (rounded seconds)."""
        return {k: (round(v, 1) if isinstance(v, float) else v) for k, v in (
            ("start_s", self.start_s), ("step_s", self.step_s), ("surfacing_s", self.surfacing_s),
            ("progress_s", self.progress_s), ("final_wait_s", self.final_wait_s), ("reconcile_s", self.reconcile_s),
            ("exit_s", self.exit_s), ("report_s", self.report_s), ("cores", self.cores),
            ("contention", self.contention))}

    def __repr__(self) -> str:
        return "Deadlines(" + ", ".join(f"{k}={v}" for k, v in self.as_dict().items()) + ")"


def fmt_s(s: float) -> str:
    return f"{s:.0f} s" if s >= 10 or math.isclose(s, round(s)) else f"{s:.1f} s"
