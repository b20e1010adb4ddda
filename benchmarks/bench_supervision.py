"""How fast supervision sees what happens to a mission: real processes on loopback.

    python benchmarks/bench_supervision.py [--runs 3] [--json]

Each case runs the tests' small mission (3 robots, budget 150, epoch 5, 10 MCTS iterations,
--barrier-timeout 2; tests/test_supervision.py) and measures, from the moment the action was
taken (the wall clock of this script):
  * kill-robot:    SIGKILL to robot 1 at t = 20 -> the runner's "lost robot 1" line;
  * stop-robot:    SIGSTOP to robot 1 at t = 20 -> "lost robot 1" (its liveliness lapses:
                   Zenoh's 10 s lease, then LIVELINESS_GRACE_S);
  * hang-robot:    robot 1 blocks at t = 10 (a faults-file [[supervision]] hang) -> "lost robot 1" (the progress
                   deadline; measured from its last log write);
  * kill-recorder: SIGKILL to the recorder at t = 20 -> "lost the recorder";
  * sigint:        SIGINT to the runner at t = 20 -> its exit (130; summary.json written);
  * kill-runner:   SIGKILL to the runner at t = 20 -> the last of its children gone;
  * bad-recorder:  a --zenoh-config whose listen port is busy -> the runner's exit (2).
Reported: the median and the range over --runs, with the deadline that applies.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.test_supervision import CLOCK, Mission, group_alive, mission_procs, wait_for  # noqa: E402


def _line_time(m: Mission, needle: str) -> float:
    wait_for(lambda: needle in m.stderr() or m.proc.poll() is not None, what=needle, every=0.01)
    if needle not in m.stderr():
        raise RuntimeError(f"no {needle!r}:\n{m.stderr()[-2000:]}")
    return time.monotonic()


def case(name: str, tmp: Path, k: int) -> dict:
    env = None
    extra = []
    if name == "hang-robot":
        hang = tmp / f"hang{k}.toml"
        hang.write_text('[[supervision]]\nevent = "hang"\nrobot = 1\nt = 10\n')
        extra = ["--faults", str(hang)]
    busy = None
    if name == "bad-recorder":
        busy = socket.socket()
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        zc = tmp / f"z{k}.json5"
        zc.write_text('{ listen: { endpoints: ["tcp/127.0.0.1:%d"] } }' % busy.getsockname()[1])
        extra = ["--zenoh-config", str(zc)]
    t_start = time.monotonic()
    m = Mission(tmp, f"{name}{k}", *extra, env=env)
    try:
        if name == "bad-recorder":
            m.proc.wait(120)
            return {"s": time.monotonic() - t_start, "exit": m.proc.returncode}
        if name == "hang-robot":
            assert m.wait_t(1, 10)
            f = m.out / "robot-1.mcap"
            wait_for(lambda: m.last_t(1) >= 10, what="t = 10")
            t0 = f.stat().st_mtime  # its last write, on the wall clock
            t1 = _line_time(m, "lost robot 1 ")
            dt = time.time() - (time.monotonic() - t1) - t0
            m.proc.wait(120)
            return {"s": dt, "exit": m.proc.returncode}
        assert m.wait_t(CLOCK, 20)
        if name == "kill-robot":
            pid = m.pid("robot", 1)
            t0 = time.monotonic()
            os.kill(pid, signal.SIGKILL)
            t1 = _line_time(m, "lost robot 1 ")
        elif name == "stop-robot":
            pid = m.pid("robot", 1)
            t0 = time.monotonic()
            os.kill(pid, signal.SIGSTOP)
            t1 = _line_time(m, "lost robot 1 ")
        elif name == "kill-recorder":
            pid = m.pid("record")
            t0 = time.monotonic()
            os.kill(pid, signal.SIGKILL)
            t1 = _line_time(m, "lost the recorder")
        elif name == "sigint":
            t0 = time.monotonic()
            m.proc.send_signal(signal.SIGINT)
            m.proc.wait(120)
            t1 = time.monotonic()
        elif name == "kill-runner":
            m.look()
            t0 = time.monotonic()
            m.proc.send_signal(signal.SIGKILL)
            wait_for(lambda: not mission_procs(m.name) and not any(group_alive(g) for g in m.pgids), every=0.01)
            t1 = time.monotonic()
        m.proc.wait(120)
        return {"s": t1 - t0, "exit": m.proc.returncode}
    finally:
        m.kill()
        if busy is not None:
            busy.close()


CASES = ("kill-robot", "stop-robot", "hang-robot", "kill-recorder", "sigint", "kill-runner", "bad-recorder")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--cases", default=",".join(CASES))
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    from agents.plan.config import MissionConfig
    from agents.mission.deadlines import Deadlines

    d = Deadlines(MissionConfig(robots=3, budget=150, epoch_steps=5, iterations=10, barrier_timeout=2).validated())
    out = {"deadlines": d.as_dict(), "load_avg_start": os.getloadavg()[0], "cases": {}}
    with tempfile.TemporaryDirectory() as tmp:
        for name in a.cases.split(","):
            runs = [case(name, Path(tmp), k) for k in range(a.runs)]
            s = [r["s"] for r in runs]
            out["cases"][name] = {"median_s": statistics.median(s), "min_s": min(s), "max_s": max(s),
                                  "exits": sorted({r["exit"] for r in runs})}
            if not a.json:
                print(f"{name:14s} median {statistics.median(s):6.2f} s  [{min(s):.2f}, {max(s):.2f}]  "
                      f"exit {out['cases'][name]['exits']}", flush=True)
    out["load_avg_end"] = os.getloadavg()[0]
    if a.json:
        print(json.dumps(out, indent=2))
    else:
        print(f"deadlines: {d.as_dict()}; load average {out['load_avg_start']:.1f} -> {out['load_avg_end']:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
