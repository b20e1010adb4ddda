"""What a mission needs of this machine, estimated before anything starts; refused if it will not fit.

Memory, in bytes, at the end of a mission (when every buffer is full):
- a robot: PROCESS_BASE_B (interpreter, numpy, scipy, numba, Zenoh: ~230 MB measured) plus its
  GP (agents/gp/posterior.py, preallocated for C = robots * steps + 1 samples): the Cholesky
  factor 8 C^2, the cross-covariance factors 8 C (W + H) on a tensor grid (8 C G otherwise),
  samples and weights 32 C; about 24 grid-sized float arrays (mean, variance, UCB map, cells);
  PER_SAMPLE_B per sample for the robot's and the protocol's dataset indexes;
- the runner: PROCESS_BASE_B plus the final fit on n = robots * steps samples (the kernel
  matrix, its factor and gradients: 8 n^2 each, FIT_MATRICES of them) and the pooled curves'
  GP (8 n^2);
- the recorder: RECORDER_BASE_B.
Robot processes add up (each its own process); `--in-process` holds every robot and the final
fit in one process. What is available: MemAvailable of /proc/meminfo, or less if this process's
cgroup sets a lower limit.
"""

from __future__ import annotations

from pathlib import Path

PROCESS_BASE_B = 250 * 2**20
RECORDER_BASE_B = 120 * 2**20
PER_SAMPLE_B = 600
FIT_MATRICES = 6
GRID_ARRAYS = 24


class MemoryNeed:
    def __init__(self, cfg, local_robots: int | None = None, in_process: bool = False):
        n_local = cfg.robots if local_robots is None else local_robots
        cap = cfg.robots * cfg.n_steps + 1
        g = cfg.grid_n
        self.capacity = cap
        self.gp_b = 8 * cap * cap + 8 * cap * 2 * g + 32 * cap + 8 * GRID_ARRAYS * g * g + PER_SAMPLE_B * cap
        n = cap - 1
        self.fit_b = (FIT_MATRICES + 1) * 8 * n * n
        if in_process:
            self.processes = 1
            self.total_b = PROCESS_BASE_B + n_local * self.gp_b + self.fit_b
        else:
            self.processes = n_local + 1 + (1 if cfg.record else 0)
            self.total_b = (n_local * (PROCESS_BASE_B + self.gp_b) + PROCESS_BASE_B + self.fit_b
                            + (RECORDER_BASE_B if cfg.record else 0))
        self.n_local, self.in_process = n_local, in_process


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


def check_memory(cfg, local_robots: int | None = None, in_process: bool = False, available: int | None = None) -> MemoryNeed:
    """Raise ConfigError (exit 2) with the estimate if the mission will not fit in memory."""
    from agents.plan.config import ConfigError

    need = MemoryNeed(cfg, local_robots, in_process)
    avail = available_bytes() if available is None else available
    if avail is not None and need.total_b > avail:
        if in_process:
            how = f"{need.n_local} robot(s) in this process x {gib(need.gp_b)} of GP buffers"
        else:
            how = f"{need.n_local} robot processes x {gib(PROCESS_BASE_B + need.gp_b)}"
        raise ConfigError(
            f"--budget {cfg.budget} with {cfg.robots} robot(s) needs about {gib(need.total_b)} of memory ({how}, "
            f"each GP sized for {need.capacity} samples; the final fit {gib(need.fit_b)}), but this machine has "
            f"{gib(avail)} available: lower --budget or --robots")
    return need


def check_robot_memory(cfg, available: int | None = None) -> None:
    """One robot process (`hotspot robot` started by hand): its own share only."""
    from agents.plan.config import ConfigError

    need = MemoryNeed(cfg, local_robots=1)
    one = PROCESS_BASE_B + need.gp_b
    avail = available_bytes() if available is None else available
    if avail is not None and one > avail:
        raise ConfigError(f"this robot of a {cfg.robots}-robot mission with --budget {cfg.budget} needs about {gib(one)} "
                          f"of memory (its GP sized for {need.capacity} samples), but this machine has {gib(avail)} "
                          f"available")
