"""`hotspot run`: a whole mission on this machine.

    run --> recorder process (subscribes to hotspot/<m>/**, writes mission.mcap; ready first)
        --> N robot processes (spawned with exec, never forked with a live Zenoh session)
        <-- their final reports over Zenoh --> summary.json, plots, printed result

The runner opens its own peer session listening on the mission endpoint (a free loopback port by
default); robots and the recorder connect to it and mesh among themselves. It serves the
configuration as a queryable (for robots started by hand on other machines with
`hotspot robot --mission NAME --connect ENDPOINT`) and collects the robots' reports.

Crash and restart (issue 4): a robot with `crash` in the faults kills itself (agents/programs/robot_process.py);
for a robot with `restart = T2` (T2 inside the budget) the runner watches the mission time `t` of
the data envelopes on `hotspot/<m>/data/*` and, once the crashed process has exited and the fleet
has reached T2 (its last surfacing at or before T2: the fleet only speaks at surfacings, and at the
first surfacing after T2 it waits for the newcomer), starts `hotspot robot --id ID --inc 1
--recover` for it. The summary says, per robot, whether it crashed or restarted, how many of its
samples its own logs hold, and how many of them are in the survivors' (identical) final dataset.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from agents.programs.config import MissionConfig
from agents.programs.outcome import mission_outcome, pooled_curve, truth_at
from agents.programs.setups import build_setups
from field.spec import load_field

REPORT_TIMEOUT_S = 600.0


def log(msg: str) -> None:
    sys.stderr.write(msg + "\n")
    sys.stderr.flush()


def out_dir(cfg: MissionConfig, args) -> Path:
    p = Path(args.out) if getattr(args, "out", None) else Path("runs") / cfg.mission
    p.mkdir(parents=True, exist_ok=True)
    return p


def run_mission(cfg: MissionConfig, args) -> int:
    field = load_field(cfg.field)  # bad field specs fail here, before any process starts
    build_setups(cfg, field)  # bad starts fail here; fits (and caches) the TrueGP kernel once for all robots
    out = out_dir(cfg, args)
    (out / "config.json").write_text(cfg.to_json() + "\n")
    t0 = time.perf_counter()
    if getattr(args, "in_process", False):
        from agents.programs.inprocess import simulate

        res = simulate(cfg, field, progress=_progress(cfg))
        summary = _summary(cfg, res, robots=[dict(r, pid=os.getpid(), alive=True) for r in res["robots"]],
                           comms=_empty_comms())
    else:
        summary = FleetRun(cfg, args, out, field).run()
    summary["wall_s"] = time.perf_counter() - t0
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    _plot(field, cfg, summary, out)
    if getattr(args, "json", False):
        sys.stdout.write(json.dumps(summary, indent=2) + "\n")
    else:
        print_summary(summary, out)
    return 0


def _progress(cfg):
    def cb(t, n):
        if t == n or t % max(1, n // 10) == 0:
            log(f"  t = {t}/{n}")
    return cb


def _empty_comms() -> dict:
    return {"messages_sent": 0, "messages_received": 0, "bytes_sent": 0, "bytes_received": 0, "links": {},
            "rejected": {}, "barrier_timeouts": 0}


def _summary(cfg, res, robots, comms) -> dict:
    return {
        "config": json.loads(cfg.to_json()),
        "mission": cfg.mission,
        "hotspot": res["hotspot"],
        "true_hotspot": res["true_hotspot"],
        "metrics": res["metrics"],
        "detect_times": res["detect_times"],
        "robots": robots,
        "comms": comms,
        "curves": res.get("curves"),
        "paths": res.get("paths"),
    }


def _plot(field, cfg, summary, out: Path) -> None:
    try:
        from field.plot import plot_field

        paths = [np.array(p) for p in (summary.get("paths") or []) if p]
        plot_field(field, out / "mission.png", paths=paths, hotspot=summary["hotspot"],
                   title=f"{cfg.mission}: {cfg.robots} robot(s), {cfg.planner}, {cfg.partition}")
    except Exception as e:  # a plot never fails a mission
        log(f"plot skipped: {e}")


def print_summary(s: dict, out: Path) -> None:
    m = s["metrics"]
    print(f"mission {s['mission']}: hotspot ({s['hotspot'][0]:.2f}, {s['hotspot'][1]:.2f}), "
          f"true ({s['true_hotspot'][0]:.2f}, {s['true_hotspot'][1]:.2f})")
    print(f"  terminal regret {m['terminal_regret_pct']:.2f}%  avg cumulative regret "
          f"{m['avg_cumulative_regret_pct']:.2f}%  RMSE {m['rmse_pct']:.2f}%  distance {m['distance_pct']:.2f}%")
    print(f"  detect times (1..{len(s['detect_times'])} hotspots): {s['detect_times']}")
    links = s["comms"].get("links") or {}
    if links:
        print("  link      sent  delivered  dropped  late  repaired")
        for k, v in links.items():
            print(f"  {k:8s} {v['sent']:5d} {v['delivered']:10d} {v['dropped']:8d} {v['late']:5d} {v['repaired']:9d}")
    for r in s["robots"]:
        if "crashed_at" in r:
            back = f", restarted at t = {r['restarted_at']}" if "restarted_at" in r else ", not restarted"
            print(f"  robot {r['id']}: crashed at t = {r['crashed_at']}{back}; {r.get('samples_logged')} samples "
                  f"in its logs, {r['samples_in_dataset']} in the survivors' dataset")
    if "dataset" in s:
        d = s["dataset"]
        print(f"  survivors' datasets {'agree' if d['agree'] else 'DIFFER'}: {d['size']} samples")
    c = s["comms"]
    print(f"  comms: {c['messages_sent']} messages / {c['bytes_sent']} bytes sent, rejected {c['rejected']}, "
          f"barrier timeouts {c['barrier_timeouts']}")
    print(f"  wrote {out}/summary.json")


class FleetRun:
    """Spawn the recorder and the robots, collect their reports, build the summary."""

    def __init__(self, cfg: MissionConfig, args, out: Path, field):
        self.cfg, self.args, self.out, self.field = cfg, args, out, field
        self.reports: dict[int, dict] = {}
        self.cond = threading.Condition()
        self.procs: dict[int, subprocess.Popen] = {}
        from agents.programs.robot_process import read_key

        self.key = read_key(getattr(args, "key_file", None))
        self.old_pids: dict[int, list[int]] = {}
        from comms.faults import faults_from_dict

        fc = faults_from_dict(cfg.faults)
        self.crash = dict(fc.crash)
        # restarts that can happen: the robot crashes first and comes back inside the budget
        self.pending_restart = {r: t2 for r, t2 in fc.restart.items() if r in fc.crash and t2 < cfg.n_steps}
        from agents.programs.inprocess import is_surfacing

        # the fleet's last surfacing at or before T2 (0: none): from there, its next one is the rejoin
        self.restart_when = {r: max([s for s in range(1, t2 + 1) if is_surfacing(s, cfg)], default=0)
                             for r, t2 in self.pending_restart.items()}
        self.restarted: dict[int, int] = {}
        self.fleet_t = 0  # highest mission time seen on a data envelope
        self._spawn_args = None

    def _cmd(self, *extra) -> list[str]:
        return [sys.executable, "-m", "agents.programs.cli", *extra]

    def run(self) -> dict:
        from comms import keys
        from comms.session import dialable, free_tcp_port, open_session

        cfg = self.cfg
        zcfg = getattr(self.args, "zenoh_config", None)
        router = getattr(self.args, "connect", None)
        if router:  # router topology: every process of the mission connects to the router, we too
            endpoint = router
            session = open_session([self.args.listen] if self.args.listen else None, [router], zcfg)
        else:
            endpoint = getattr(self.args, "listen", None) or f"tcp/127.0.0.1:{free_tcp_port()}"
            session = open_session([endpoint], None, zcfg)
        local = dialable(endpoint)  # what our own children dial: never 0.0.0.0 (a TLS name check fails)
        decls = []
        recorder = None
        try:
            cfg_bytes = cfg.to_json().encode()
            decls.append(session.declare_queryable(keys.key(cfg.mission, "config"),
                                                   lambda q: q.reply(q.key_expr, cfg_bytes)))
            decls.append(session.declare_subscriber(keys.kind_wildcard(cfg.mission, "report"), self._on_report))
            decls.append(session.declare_queryable(keys.kind_wildcard(cfg.mission, "report_ack"), self._on_ack))
            if self.pending_restart:
                decls.append(session.declare_subscriber(keys.kind_wildcard(cfg.mission, "data"), self._on_data))
            token = session.liveliness().declare_token(keys.key(cfg.mission, "run/alive"))
            log(f"mission {cfg.mission}: {'joined the router at' if router else 'listening on'} {endpoint}; "
                f"output {self.out}")
            if cfg.record:
                recorder = self._start_recorder(session, local, zcfg)
            external = set(getattr(self.args, "external", []) or [])
            for rid in external:
                self.pending_restart.pop(rid, None)  # a robot started elsewhere is restarted there
            self._spawn_args = (local, zcfg)
            for rid in range(cfg.robots):
                if rid in external:
                    log(f"  waiting for robot {rid} to join: hotspot robot --id {rid} --mission {cfg.mission} "
                        f"--connect {endpoint}")
                    continue
                self.procs[rid] = self._spawn_robot(rid, local, zcfg)
            self._wait_reports()
            self._reap()  # before undeclaring: robots confirm their report through our queryable
            token.undeclare()
        finally:
            self._reap()
            for d in decls:
                try:
                    d.undeclare()
                except Exception:
                    pass
            rec_info = self._stop_recorder(recorder)
            session.close()
        return self._build_summary(rec_info)

    # ---------------------------------------------------------------- processes
    def _spawn_robot(self, rid: int, endpoint: str, zcfg, inc: int = 0) -> subprocess.Popen:
        cmd = self._cmd("robot", "--id", str(rid), "--mission", self.cfg.mission, "--connect", endpoint,
                        "--config", str(self.out / "config.json"), "--out", str(self.out))
        if inc:
            cmd += ["--inc", str(inc), "--recover"]
        if zcfg:
            cmd += ["--zenoh-config", zcfg]
        if getattr(self.args, "key_file", None):
            cmd += ["--key-file", self.args.key_file]
        # Robots' stdout goes to our stderr: with --json, stdout carries the summary only.
        return subprocess.Popen(cmd, stdout=sys.stderr, stderr=sys.stderr, stdin=subprocess.DEVNULL)

    def _start_recorder(self, session, endpoint, zcfg):
        from comms import keys

        ready = threading.Event()
        sub = session.liveliness().declare_subscriber(
            keys.key(self.cfg.mission, "recorder/alive"), lambda s: ready.set(), history=True)
        cmd = self._cmd("record", "--connect", endpoint, "--mission", self.cfg.mission,
                        "--out", str(self.out / "mission.mcap"))
        if zcfg:
            cmd += ["--zenoh-config", zcfg]
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=sys.stderr, stdin=subprocess.DEVNULL)
        if not ready.wait(60):
            proc.kill()
            raise RuntimeError("the mission recorder did not come up within 60 s")
        sub.undeclare()
        return proc

    def _stop_recorder(self, proc) -> dict:
        if proc is None:
            return {}
        proc.send_signal(signal.SIGINT)
        try:
            out, _ = proc.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, _ = proc.communicate()
        try:
            return json.loads(out.decode().strip().splitlines()[-1])
        except (ValueError, IndexError):
            return {}

    def _reap(self) -> None:
        for rid, p in self.procs.items():
            if p.poll() is not None:
                continue
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                log(f"robot {rid} did not exit; killing it")
                p.kill()
                p.wait()

    # ---------------------------------------------------------------- reports
    def _decode(self, sample):
        """Check an envelope as a robot would (schema, bounds, mission, signature with a key)."""
        from comms.messages import decode

        return decode(sample.payload.to_bytes(), mission=self.cfg.mission, key_expr=str(sample.key_expr),
                      robots=self.cfg.robots, bounds=self.field.box, t_max=self.cfg.n_steps, key=self.key)

    def _on_report(self, sample) -> None:
        from comms.messages import Rejected

        env = self._decode(sample)
        if isinstance(env, Rejected):
            log(f"rejected a report on {sample.key_expr}: {env.reason}")
            return
        with self.cond:
            self.reports[env.sender] = env.body
            self.cond.notify_all()

    def _on_data(self, sample) -> None:
        """Follow the fleet's mission time (for restarts), from checked envelopes only."""
        from comms.messages import Rejected

        env = self._decode(sample)
        if isinstance(env, Rejected):
            return
        with self.cond:
            if env.t > self.fleet_t:
                self.fleet_t = env.t
                self.cond.notify_all()

    def _maybe_restart(self) -> None:
        """Called under self.cond: start the new incarnation of every robot whose time has come."""
        for rid, t2 in sorted(self.pending_restart.items()):
            p = self.procs.get(rid)
            if self.fleet_t < self.restart_when[rid] or p is None or p.poll() is None:
                continue  # not yet, or the crashed process has not exited yet
            del self.pending_restart[rid]
            log(f"  restarting robot {rid} (crashed at t = {self.crash.get(rid)}, exit {p.returncode}) "
                f"at fleet time {self.fleet_t}; it resumes at t = {t2}")
            self.old_pids.setdefault(rid, []).append(p.pid)
            self.procs[rid] = self._spawn_robot(rid, *self._spawn_args, inc=1)
            self.restarted[rid] = t2

    def _on_ack(self, query) -> None:
        from comms import keys

        parsed = keys.parse_key(str(query.key_expr))
        with self.cond:
            ok = parsed is not None and parsed[2] in self.reports
        query.reply(query.key_expr, b"ok" if ok else b"no")

    def _all_done(self) -> bool:
        """Every robot has reported or its process has exited (crashed robots never report)."""
        for rid in range(self.cfg.robots):
            if rid in self.reports:
                continue
            if rid in self.pending_restart:
                return False  # crashed, and coming back
            p = self.procs.get(rid)
            if p is None or p.poll() is None:
                return False
        return True

    def _wait_reports(self) -> None:
        deadline = time.monotonic() + REPORT_TIMEOUT_S
        with self.cond:
            while not self._all_done():
                self._maybe_restart()
                if time.monotonic() > deadline:
                    raise RuntimeError(f"mission did not finish within {REPORT_TIMEOUT_S:.0f} s")
                self.cond.wait(0.2)  # also re-checks child processes that exited without reporting

    def _build_summary(self, rec_info: dict) -> dict:
        cfg = self.cfg
        alive = sorted(self.reports)
        if not alive:
            raise RuntimeError("no robot reported: every robot died")
        base = self.reports[alive[0]]
        rows = np.array(base["samples"], dtype=float).reshape(-1, 6)
        tv = truth_at(self.field, rows[:, 3:5])
        setups = build_setups(cfg, self.field)
        setup0 = setups[0]
        init = setup0.true_hyper
        res = mission_outcome(self.field, rows, tv, init, setup0.noise_std, cfg.grid_n, cfg.detect_radius)
        res["curves"] = pooled_curve(self.field, rows, tv, setup0.true_hyper, cfg.n_steps, cfg.grid_n)
        robots = []
        by_origin = {rid: int(np.sum(rows[:, 0] == rid)) for rid in range(cfg.robots)}
        dead_incs = {}  # rid -> log states of incarnations that never reported
        for rid in range(cfg.robots):
            rep = self.reports.get(rid)
            p = self.procs.get(rid)
            if rep:
                entry = {"id": rid, "pid": rep["pid"], "alive": True, "samples_taken": rep["samples_taken"],
                         "dataset_size": rep["dataset_size"], "dataset_digest": rep["dataset_digest"],
                         "hotspot": rep["hotspot"], "timing": rep.get("timing"), "inc": rep.get("inc", 0)}
            else:
                entry = {"id": rid, "pid": p.pid if p else None, "alive": False, "samples_taken": None,
                         "dataset_size": None, "dataset_digest": None, "hotspot": None}
            entry["samples_in_dataset"] = by_origin[rid]
            if rid in self.crash:
                entry["crashed_at"] = self.crash[rid]
                states = self._log_states(rid)
                entry["samples_logged"] = len(set().union(*(st["seqs"] for st in states))) if states else None
                dead_incs[rid] = [st for st in states if not (rep and st["inc"] == rep.get("inc", 0))]
            if rid in self.restarted:
                entry["restarted_at"] = self.restarted[rid]
                entry["previous_pids"] = self.old_pids.get(rid, [])
            robots.append(entry)
        comms = _empty_comms()
        for rep in self.reports.values():
            c = rep["comms"]
            for k in ("messages_sent", "messages_received", "bytes_sent", "bytes_received", "barrier_timeouts"):
                comms[k] += c.get(k, 0)
            for k in ("event_messages", "event_bytes"):
                comms[k] = comms.get(k, 0) + c.get(k, 0)
            for reason, n in c.get("rejected", {}).items():
                comms["rejected"][reason] = comms["rejected"].get(reason, 0) + n
            for link, v in c.get("links", {}).items():
                comms["links"][link] = dict(v)
        # Incarnations that died count up to their last surfacing, from their own logs.
        for rid, states in dead_incs.items():
            for st in states:
                c = st["exchange"]
                for k in ("messages_sent", "messages_received", "bytes_sent", "bytes_received"):
                    comms[k] += (c.get("comms") or {}).get(k, 0)
                comms["barrier_timeouts"] += c.get("barrier_timeouts", 0)
                for link, v in (c.get("links") or {}).items():
                    cur = comms["links"].setdefault(link, dict.fromkeys(v, 0))
                    for f, n in v.items():
                        cur[f] = cur.get(f, 0) + n
        comms["links"] = dict(sorted(comms["links"].items()))
        comms["recorder"] = rec_info
        paths = []
        for rid in range(cfg.robots):
            sel = rows[rows[:, 0] == rid]
            sel = sel[np.argsort(sel[:, 1])]
            paths.append([list(setups[rid].start)] + sel[:, 3:5].tolist())
        res["paths"] = paths
        summary = _summary(cfg, res, robots, comms)
        digests = {r["dataset_digest"] for r in robots if r["alive"]}
        summary["dataset"] = {"size": int(len(rows)), "agree": len(digests) == 1,
                              "by_origin": {str(k): v for k, v in by_origin.items()}}
        return summary

    def _log_states(self, rid: int) -> list[dict]:
        """Per log file of robot `rid` (every incarnation): its incarnation, the seqs of its own
        /sample records, and the `exchange` of its last /robot/<id>/surface record."""
        from logs.reader import RecordingError, read_messages

        out = []
        files = sorted(self.out.glob(f"robot-{rid}.inc*.mcap")) + [self.out / f"robot-{rid}.mcap"]
        for n, f in enumerate(files):
            if not f.exists():
                continue
            st = {"file": f.name, "inc": n, "seqs": set(), "exchange": {}}
            try:
                for m in read_messages(f, [f"/robot/{rid}/sample", f"/robot/{rid}/surface"]):
                    obj = json.loads(m.data)
                    if m.topic.endswith("/sample"):
                        st["seqs"].add(int(obj["seq"]))
                    else:
                        st["exchange"] = obj.get("exchange") or {}
            except (RecordingError, ValueError) as e:
                log(f"  cannot read {f}: {e}")
            out.append(st)
        return out

