"""What a mission needs of this machine, estimated before anything starts; refused if it will not fit.

Memory, in bytes, at the end of a mission (when every buffer is full):
- a robot: its process (PROCESS_BASE_B for an interpreter of its own, `--exec-robots`: numpy,
  scipy, numba, Zenoh, ~230 MB measured; FORKED_ROBOT_BASE_B for a robot forked by the launcher,
  which shares those pages copy-on-write: 60 MB of PSS measured beside the GP in a 4-robot fleet)
  plus PER_PEER_B per peer (Zenoh's transports of a mesh; 4 -> 16 robots added < 5 MB of PSS per
  robot beyond the GP's growth) plus its GP (agents/gp/posterior.py, sized for
  C = robots * steps + 1 samples):
  - the exact path, up to E = C samples, or E = min(C, WEIGHT_MIN_N) where a large GP moves to
    weight space (agents/gp/weightspace.py: the SE kernel): the Cholesky factor 8 E^2, the
    cross-covariance factors 8 E (W + H) on a tensor grid (8 E G otherwise), and a merge's
    expanded rows, 8 m G for the m = (robots - 1) * epoch_steps rows of one surfacing;
  - past WEIGHT_MIN_N, the weight space instead: WEIGHT_STATE_B (its r x r matrices and
    temporaries for r up to MAX_RANK), whatever C is;
  - samples, weights and dataset indexes, 32 C + PER_SAMPLE_B C; about GRID_ARRAYS grid-sized
    float arrays (mean, variance, UCB map, cells);
- the runner: PROCESS_BASE_B plus the final fit on min(n, FIT_MAX_N) samples (n = robots *
  steps; fit_hyper subsamples beyond FIT_MAX_N: the kernel matrix, its factor and gradients, 8 n^2
  each, FIT_MATRICES of them) and the pooled curves' GP (a GP as above, for n samples);
- the recorder: RECORDER_BASE_B.
Robot processes add up (each its own process); `--in-process` holds every robot and the final
fit in one process. What is available: MemAvailable of /proc/meminfo, or less if this process's
cgroup sets a lower limit. ``MemoryNeed.as_dict`` is summary.json's ``memory.estimate``.
"""

from __future__ import annotations

import resource
import statistics
from pathlib import Path

from agents.gp.hyper import FIT_MAX_N
from agents.gp.weightspace import MAX_RANK, WEIGHT_MIN_N
from agents.plan.config import ConfigError

PROCESS_BASE_B = 250 * 2**20
FORKED_ROBOT_BASE_B = 80 * 2**20
PER_PEER_B = 2**19
RECORDER_BASE_B = 120 * 2**20
PER_SAMPLE_B = 600
FIT_MATRICES = 6
GRID_ARRAYS = 24
#: the weight space's state and temporaries at r = MAX_RANK: A, T and A's factor (3 x 8 r^2), the
#: variance's contraction (32 grid rows at a time: 8 x 32 r sqrt(r)) and a chunk of features (8 x 512 r)
WEIGHT_STATE_B = 3 * 8 * MAX_RANK ** 2 + 8 * 32 * MAX_RANK * 32 + 8 * 512 * MAX_RANK


def gp_bytes(cap: int, grid_n: int, kernel: str, merge_rows: int) -> tuple[int, int]:
    """A GridGP's memory at the end of a mission of ``cap`` samples, and the temporary of its
    largest merge on the exact path (see the module docstring)."""
    g = grid_n
    weight = kernel == "se" and cap > WEIGHT_MIN_N
    e = min(cap, WEIGHT_MIN_N) if weight else cap
    b = 8 * e * e + 8 * e * 2 * g + 32 * cap + 8 * GRID_ARRAYS * g * g + PER_SAMPLE_B * cap
    return b + (WEIGHT_STATE_B if weight else 0), 8 * min(merge_rows, e) * g * g


class MemoryNeed:
    def __init__(self, cfg, local_robots: int | None = None, in_process: bool = False, forked: bool = False):
        n_local = cfg.robots if local_robots is None else local_robots
        cap = cfg.robots * cfg.n_steps + 1
        g = cfg.grid_n
        kernel = getattr(cfg, "kernel", "se")
        self.capacity = cap
        self.weight_space = kernel == "se" and cap > WEIGHT_MIN_N
        merge_rows = (cfg.robots - 1) * cfg.epoch_steps
        self.gp_b, merge_b = gp_bytes(cap, g, kernel, merge_rows)
        n = cap - 1
        nf = min(n, FIT_MAX_N)
        curves, curves_tmp = gp_bytes(n, g, kernel, n)
        self.fit_b = FIT_MATRICES * 8 * nf * nf + curves + curves_tmp
        self.robot_base_b = FORKED_ROBOT_BASE_B if forked else PROCESS_BASE_B
        if in_process:  # one robot at a time merges: one temporary
            self.processes = 1
            self.per_robot_b = self.gp_b
            self.total_b = PROCESS_BASE_B + n_local * self.gp_b + merge_b + self.fit_b
        else:
            self.processes = n_local + 1 + (1 if cfg.record else 0)
            self.per_robot_b = self.robot_base_b + PER_PEER_B * (cfg.robots - 1) + self.gp_b + merge_b
            self.total_b = (n_local * self.per_robot_b + PROCESS_BASE_B + self.fit_b
                            + (RECORDER_BASE_B if cfg.record else 0))
        self.n_local, self.in_process = n_local, in_process

    def as_dict(self) -> dict:
        return {"total_b": int(self.total_b), "per_robot_b": int(self.per_robot_b), "gp_b": int(self.gp_b),
                "final_fit_b": int(self.fit_b), "robots_here": self.n_local, "processes": self.processes,
                "gp_capacity": self.capacity, "weight_space": self.weight_space}


def available_bytes() -> int | None:
    """MemAvailable, capped by this process's cgroup v2 limit; None if unknown."""
    avail = None
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                avail = int(line.split()[1]) * 1024
                break
    except (OSError, ValueError):
        return None
    try:
        cg = Path("/proc/self/cgroup").read_text().strip().split("\n")[0].split("::", 1)[1]
        base = Path("/sys/fs/cgroup") / cg.lstrip("/")
        limit = (base / "memory.max").read_text().strip()
        if limit != "max":
            used = int((base / "memory.current").read_text().strip())
            room = int(limit) - used
            avail = room if avail is None else min(avail, room)
    except (OSError, ValueError, IndexError):
        pass
    return avail


def gib(b: float) -> str:
    for unit, size in (("TiB", 2**40), ("GiB", 2**30), ("MiB", 2**20)):
        if b >= size:
            return f"{b / size:.3g} {unit}"
    return f"{b / 2**10:.3g} KiB"


def check_memory(cfg, local_robots: int | None = None, in_process: bool = False, available: int | None = None,
                 forked: bool = False) -> MemoryNeed:
    """Raise ConfigError (exit 2) with the estimate if the mission will not fit in memory.
    forked: the robots are forked by the launcher (agents/system/launcher.py), sharing its pages."""
    need = MemoryNeed(cfg, local_robots, in_process, forked)
    avail = available_bytes() if available is None else available
    need.available_b = avail
    if avail is not None and need.total_b > avail:
        if in_process:
            how = f"{need.n_local} robot(s) in this process x {gib(need.gp_b)} of GP buffers"
        else:
            how = f"{need.n_local} robot processes x {gib(need.per_robot_b)}"
        raise ConfigError(
            f"--budget {cfg.budget} with {cfg.robots} robot(s) needs about {gib(need.total_b)} of memory ({how}, "
            f"each GP sized for {need.capacity} samples; the final fit {gib(need.fit_b)}), but this machine has "
            f"{gib(avail)} available: lower --budget or --robots")
    return need


def check_robot_memory(cfg, available: int | None = None) -> None:
    """One robot process (`hotspot robot` started by hand): its own share only."""
    need = MemoryNeed(cfg, local_robots=1)
    one = need.per_robot_b
    avail = available_bytes() if available is None else available
    if avail is not None and one > avail:
        raise ConfigError(f"this robot of a {cfg.robots}-robot mission with --budget {cfg.budget} needs about {gib(one)} "
                          f"of memory (its GP sized for {need.capacity} samples), but this machine has {gib(avail)} "
                          f"available")


def memory_report(need: MemoryNeed | None, summary: dict) -> dict:
    """summary.json's ``memory``: the estimate the mission was admitted on, and what it used:
    the runner's peak RSS (in process: the whole fleet), the robots' peak RSS (each robot
    process's own, from its report; a forked robot's RSS counts the pages it shares with the
    launcher and its siblings) and their GPs' state at the end (``GridGP.state_bytes``)."""
    tim = [r.get("timing") or {} for r in summary.get("robots") or []]
    rss = [t["max_rss_bytes"] for t in tim if isinstance(t.get("max_rss_bytes"), (int, float))]
    gp = [t["gp_state_bytes"] for t in tim if isinstance(t.get("gp_state_bytes"), (int, float))]
    out = {"estimate": None if need is None else need.as_dict() | {"available_b": getattr(need, "available_b", None)},
           "runner_max_rss_b": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024}
    if need is not None and not need.in_process:
        out["robot_max_rss_b"] = {"max": int(max(rss)), "median": int(statistics.median(rss)),
                                  "sum": int(sum(rss))} if rss else None
    out["gp_state_b"] = {"max": int(max(gp)), "median": int(statistics.median(gp)), "sum": int(sum(gp))} if gp else None
    return out
