#!/usr/bin/env python3
"""Probe what a real link cut does to a mission across two namespaces (root; an investigation
tool, not a test: docs/notes/fleet-across-hosts.md records what it showed).

The README's two-host layout (tools/netns.py bridge lab): host a runs the runner, the recorder and
robots 0, 1; host b runs robots 2, 3. Once robot 2's log reaches mission time `--cut-at-t T` (plus
`--cut-after S` seconds; without T, S seconds after b's robots start), b's link is
cut (its bridge port goes down: packets lost, nothing refused) for `--cut-for D` seconds, then
restored (`--cut-for 0`: never restored, a host lost for good). Everything is killed after
`--deadline` seconds. Prints one JSON document: exit codes, wall times, the mission time robot 2
had reached when the cut began (from its own log), the summary's barrier timeouts and datasets if
the runner wrote one, and the last lines of every process's stderr.

    python3 tools/cut_probe.py --cut-at-t 52 --cut-for 12 -- --budget 300 --epoch-steps 10 --barrier-timeout 2
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tools.netns import Lab  # noqa: E402

FLEET_JSON5 = '{ mode: "peer", scouting: { multicast: { enabled: false } }, listen: { endpoints: ["tcp/0.0.0.0:0"] }%s }\n'
#: Zenoh's lease is 10 s unless --lease-ms sets it (keep-alives go 4 times per lease)
LEASE_JSON5 = ', transport: { link: { tx: { lease: %d } } }'


#: the processes start in per-host directories: they import this checkout, not an installed one
ENV = dict(os.environ, PYTHONPATH=str(ROOT))


def hotspot(*args) -> list[str]:
    return [sys.executable, "-m", "agents.cli", *args]


class Tail:
    def __init__(self, p: subprocess.Popen, name: str):
        self.p, self.name, self.lines = p, name, []
        self.first_line = threading.Event()
        self.t = threading.Thread(target=self._read, daemon=True)
        self.t.start()

    def _read(self):
        for raw in self.p.stderr:
            self.lines.append((time.monotonic(), raw.decode(errors="replace").rstrip()))
            self.first_line.set()


def _last_t(log: Path) -> int:
    from logs.reader import RecordingError, read_messages

    if not log.exists():
        return -1
    try:
        return max((json.loads(m.data)["t"] for m in read_messages(log, ["/robot/2/step"])), default=-1)
    except (RecordingError, ValueError, KeyError):
        return -1


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="cut_probe.py")
    ap.add_argument("--cut-after", type=float, default=0.0, help="seconds after --cut-at-t (default 0)")
    ap.add_argument("--cut-at-t", type=int, default=None,
                    help="cut once robot 2's log shows mission time T (polled from its MCAP log)")
    ap.add_argument("--cut-for", type=float, default=12.0, help="seconds; 0 = never restored")
    ap.add_argument("--deadline", type=float, default=180.0)
    ap.add_argument("--out", default=None)
    ap.add_argument("--lease-ms", type=int, default=None, help="Zenoh's transport lease (default Zenoh's 10000)")
    ap.add_argument("mission", nargs="*", help="extra `hotspot run` flags, after --")
    a = ap.parse_args(argv)
    tmp = Path(a.out or tempfile.mkdtemp(prefix="cut-probe-"))
    report: dict = {"cut_after_s": a.cut_after, "cut_for_s": a.cut_for, "dir": str(tmp)}
    with Lab(["a", "b"]) as lab:
        for h in "ab":
            (tmp / h).mkdir(parents=True, exist_ok=True)
            (tmp / h / "fleet.json5").write_text(FLEET_JSON5 % (LEASE_JSON5 % a.lease_ms if a.lease_ms else ""))
        t0 = time.monotonic()
        run = lab.popen("a", hotspot("run", "--robots", "4", "--external", "2", "3", "--mission", "cut",
                                     "--listen", "tcp/0.0.0.0:7447", "--zenoh-config", "fleet.json5", *a.mission,
                                     "--json"), cwd=tmp / "a", stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=ENV)
        procs = {"run": Tail(run, "run")}
        stdout: list[bytes] = []
        reader = threading.Thread(target=lambda: stdout.append(run.stdout.read()), daemon=True)
        reader.start()
        for i in (2, 3):
            p = lab.popen("b", hotspot("robot", "--id", str(i), "--mission", "cut", "--connect",
                                       f"tcp/{lab.addr('a')}:7447", "--zenoh-config", "fleet.json5"),
                          cwd=tmp / "b", stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=ENV)
            procs[f"robot{i}"] = Tail(p, f"robot{i}")
        started = time.monotonic()
        log = tmp / "b" / "runs" / "cut" / "robot-2.mcap"
        if a.cut_at_t is not None:
            while _last_t(log) < a.cut_at_t:
                if time.monotonic() > started + a.deadline:
                    raise SystemExit(f"robot 2 never reached t = {a.cut_at_t}")
                time.sleep(0.2)  # polling robot 2's log for its mission time
        time.sleep(a.cut_after)  # the experiment's parameter, not a synchronisation
        cut_at = time.time()
        lab.cut("b")
        report["cut_at_wall_s"] = round(time.monotonic() - t0, 1)
        if a.cut_for > 0:
            time.sleep(a.cut_for)
            lab.restore("b")
            report["restored_at_wall_s"] = round(time.monotonic() - t0, 1)
        deadline = started + a.deadline
        ended: dict[str, float] = {}
        while time.monotonic() < deadline and any(t.p.poll() is None for t in procs.values()):
            for name, t in procs.items():
                if name not in ended and t.p.poll() is not None:
                    ended[name] = time.monotonic() - t0
            time.sleep(0.5)  # polling the processes against the probe's deadline
        for name, t in procs.items():
            if name not in ended and t.p.poll() is not None:
                ended[name] = time.monotonic() - t0
        report["timed_out"] = any(t.p.poll() is None for t in procs.values())
        for t in procs.values():
            if t.p.poll() is None:
                t.p.kill()
        for name, t in procs.items():
            t.p.wait()
            t.t.join(5)
            report[name] = {"exit": t.p.returncode,
                            "ended_at_wall_s": round(ended[name], 1) if name in ended else None,
                            "stderr_tail": [line for _, line in t.lines[-8:]]}
        reader.join(5)
    out = stdout[0] if stdout else b""
    try:
        s = json.loads(out) if out else None
    except ValueError:
        s = None
    if s:
        report["summary"] = {"barrier_timeouts": s["comms"]["barrier_timeouts"], "dataset": s.get("dataset"),
                             "robots": [{k: r.get(k) for k in ("id", "alive", "dataset_size", "dataset_digest")}
                                        for r in s["robots"]]}
    if log.exists():
        from logs.reader import open_recording

        t_at_cut = None
        for _, _, m in open_recording(log).records(["/robot/2/step"]):
            if m.publish_time / 1e9 <= cut_at:  # the wall clock of the write (log time is mission time)
                t_at_cut = json.loads(m.data).get("t")
        report["robot2_mission_time_at_cut"] = t_at_cut
    print(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
