"""An experiment's trials: what one is (a task any worker can run), running it, and the store of
finished ones.

A task is a plain dict (picklable, JSON-able): the method, the trial index, its seed and field,
the mission configuration overrides, whether the fleet runs in process, and what a worker needs
so that it fits nothing itself: the field's TrueGP kernel (the client's fit). `run_trial` runs
it, in this process (in-process missions) or as `hotspot run` in a process group of its own
that dies with the calling process (fleets of robot processes: Linux's parent-death signal), and
returns the numbers the statistics need. BLAS runs one thread inside (as every hotspot process),
so a trial gives the same bits on a laptop, in a pool worker or on a Dask worker.

The store (`TrialStore`) is one JSON line per finished trial in the experiment's directory
(`trials.jsonl`), appended as each finishes, keyed by method, seed, field and a hash of the
trial's configuration, each line stamped with the experiment's own hash. `--resume` keeps the
lines whose experiment hash matches (a mismatch is an error: another experiment's file) and runs
only what is missing; a trial that failed is tried again.
"""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from agents.plan.config import ConfigError, MissionConfig, fresh_mission_name

TRIALS_FILE = "trials.jsonl"


def config_hash(d: dict) -> str:
    """sha256 of a JSON-able dict in its canonical form (keys sorted)."""
    return hashlib.sha256(json.dumps(d, sort_keys=True, separators=(",", ":")).encode()).hexdigest()[:16]


def trial_key(task: dict) -> str:
    """method, seed, field and the configuration's hash: the trial's identity in the store."""
    return f"{task['method']}|{task['seed']}|{task['field']}|{config_hash(task['overrides'])}"


def make_task(method: str, trial: int, seed: int, field: str, overrides: dict, in_process: bool,
              curves: bool, out: str) -> dict:
    ov = dict(overrides, field=field, seed=seed)
    return {"method": method, "trial": trial, "seed": seed, "field": field, "overrides": ov,
            "in_process": in_process, "curves": curves, "out": out, "true_hyper": None}


def carry_kernel(tasks: list[dict]) -> dict[str, str]:
    """Fit (or read from the cache) each field's TrueGP kernel once, here, and put it in every
    task of that field, so that workers never fit their own. Returns {field: error} for the
    fields where that fails (their trials fail with that error, without running)."""
    from agents.plan.kernel_cache import fitted
    from field.spec import load_field

    fits, errors = {}, {}
    for t in tasks:
        f, kernel = t["field"], t["overrides"].get("kernel", "se")
        if (f, kernel) not in fits and f not in errors:
            try:
                fits[(f, kernel)] = fitted(load_field(f), kernel=kernel)
            except Exception as e:  # noqa: BLE001 - a trial's failure: recorded, the others go on
                errors[f] = f"{type(e).__name__}: {e}"
        if (f, kernel) in fits:
            s, ls, w = fits[(f, kernel)]
            t["true_hyper"] = [s, list(ls), w]
    return errors


def run_trial(task: dict) -> dict:
    """Run one trial (see the module docstring); raises whatever the mission raised."""
    from agents.system.environment import one_blas_thread

    with one_blas_thread():  # also this worker's cache directory (a cluster's worker is its own process)
        return _run(task)


def _run(task: dict) -> dict:
    from agents.plan.kernel_cache import prime
    from field.spec import load_field

    cfg = MissionConfig(**dict(task["overrides"], mission=fresh_mission_name())).validated()
    fld = load_field(cfg.field)
    if task.get("true_hyper") is not None:
        prime(fld, task["true_hyper"], kernel=task["overrides"].get("kernel", "se"))
    t0 = time.perf_counter()
    if task["in_process"]:
        from agents.mission.inprocess import simulate

        res = simulate(cfg, fld, curves=task["curves"])
    else:
        res = _fleet(cfg, Path(task["out"]) / "trials" / f"{task['method'].replace(' ', '_')}-{task['seed']}")
    wall = time.perf_counter() - t0
    return {"method": task["method"], "trial": task["trial"], "seed": task["seed"], "field": task["field"],
            "field_digest": fld.digest(), "key": trial_key(task), "metrics": res["metrics"],
            "curves": res.get("curves") if task["curves"] else None, "detect_times": res["detect_times"],
            "detect_times_at": res.get("detect_times_at"), "n_steps": cfg.n_steps, "wall_s": wall,
            "comms": res.get("comms")}


def _die_with_parent() -> None:
    """In the child, before exec: SIGKILL when the parent (the trial's worker) dies."""
    import ctypes

    libc = ctypes.CDLL("libc.so.6", use_errno=True)
    libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG


def _fleet(cfg: MissionConfig, out: Path) -> dict:
    """A fleet of robot processes: `hotspot run` with this configuration, in a process group of
    its own that dies with us. Returns its summary.json. The configuration goes beside the trial's
    folder; --force because a retried trial (its worker lost) finds its own partial files there."""
    out.mkdir(parents=True, exist_ok=True)
    cfg_file = out.with_name(out.name + ".config.json")
    cfg_file.write_text(cfg.to_json())
    cmd = [sys.executable, "-m", "agents.cli", "run", "--config", str(cfg_file), "--out", str(out),
           "--json", "--force"]
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True,
                         preexec_fn=_die_with_parent if sys.platform.startswith("linux") else None)
    try:
        stdout, stderr = p.communicate()
    except BaseException:
        os.killpg(p.pid, signal.SIGKILL)  # the whole group: the runner, its recorder and robots
        raise
    if p.returncode != 0:
        line = (stderr.decode(errors="replace").strip().splitlines() or ["(no message)"])[-1]
        raise RuntimeError(f"the mission exited {p.returncode}: {line}")
    return json.loads(stdout)


class TrialStore:
    """trials.jsonl of an experiment (see the module docstring)."""

    def __init__(self, directory: Path, experiment_hash: str, resume: bool):
        self.path = Path(directory) / TRIALS_FILE
        self.hash = experiment_hash
        self.done: dict[str, dict] = {}
        if resume and self.path.exists():
            for n, line in enumerate(self.path.read_text().splitlines(), 1):
                try:
                    rec = json.loads(line)
                except ValueError:
                    continue  # a line cut short by a kill: that trial runs again
                if rec.get("experiment_hash") != self.hash:
                    raise ConfigError(f"--resume: {self.path} line {n} is from another experiment "
                                      f"(configuration hash {rec.get('experiment_hash')}, this one {self.hash}); "
                                      f"use another --out or drop --resume")
                if "error" not in rec:
                    self.done[rec["key"]] = rec["result"]
        elif not resume and self.path.exists():
            self.path.unlink()  # a fresh experiment into this directory

    def add(self, key: str, result: dict | None = None, error: dict | None = None) -> None:
        rec = {"experiment_hash": self.hash, "key": key}
        rec.update({"result": result} if error is None else {"error": error})
        with open(self.path, "a") as f:
            f.write(json.dumps(rec) + "\n")
            f.flush()
            os.fsync(f.fileno())
        if error is None:
            self.done[key] = result
