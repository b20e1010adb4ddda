"""`hotspot run`: a whole mission on this machine.

    run --> recorder process (subscribes to hotspot/<m>/**, writes mission.mcap; ready first)
        --> N robot processes (spawned with exec, never forked with a live Zenoh session)
        <-- their final reports over Zenoh --> summary.json, plots, printed result

The runner opens its own peer session listening on the mission endpoint (a free loopback port by
default); robots and the recorder connect to it and mesh among themselves. It serves the
configuration as a queryable (for robots started by hand on other machines with
`hotspot robot --mission NAME --connect ENDPOINT`) and collects the robots' reports.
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

from agents.config import MissionConfig
from agents.outcome import mission_outcome, pooled_curve, truth_at
from agents.setups import build_setups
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
    setups = build_setups(cfg, field)  # fits (and caches) the TrueGP kernel once for all robots
    out = out_dir(cfg, args)
    (out / "config.json").write_text(cfg.to_json() + "\n")
    t0 = time.perf_counter()
    if getattr(args, "in_process", False):
        from agents.sim import simulate

        res = simulate(cfg, field, progress=_progress(cfg))
        summary = _summary(cfg, res, robots=[dict(r, pid=os.getpid(), alive=True) for r in res["robots"]],
                           comms=_empty_comms())
    else:
        summary = FleetRun(cfg, args, out, field).run()
    summary["wall_s"] = time.perf_counter() - t0
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    _plot(field, cfg, summary, setups, out)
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


def _plot(field, cfg, summary, setups, out: Path) -> None:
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

    def _cmd(self, *extra) -> list[str]:
        return [sys.executable, "-m", "agents.cli", *extra]

    def run(self) -> dict:
        from comms import keys
        from comms.session import free_tcp_port, open_session

        cfg = self.cfg
        endpoint = getattr(self.args, "listen", None) or f"tcp/127.0.0.1:{free_tcp_port()}"
        zcfg = getattr(self.args, "zenoh_config", None)
        session = open_session([endpoint], None, zcfg)
        decls = []
        recorder = None
        try:
            cfg_bytes = cfg.to_json().encode()
            decls.append(session.declare_queryable(keys.key(cfg.mission, "config"),
                                                   lambda q: q.reply(q.key_expr, cfg_bytes)))
            decls.append(session.declare_subscriber(keys.kind_wildcard(cfg.mission, "report"), self._on_report))
            decls.append(session.declare_queryable(keys.kind_wildcard(cfg.mission, "report_ack"), self._on_ack))
            token = session.liveliness().declare_token(keys.key(cfg.mission, "run/alive"))
            log(f"mission {cfg.mission}: listening on {endpoint}; output {self.out}")
            if cfg.record:
                recorder = self._start_recorder(session, endpoint, zcfg)
            external = set(getattr(self.args, "external", []) or [])
            for rid in range(cfg.robots):
                if rid in external:
                    log(f"  waiting for robot {rid} to join: hotspot robot --id {rid} --mission {cfg.mission} "
                        f"--connect {endpoint}")
                    continue
                self.procs[rid] = self._spawn_robot(rid, endpoint, zcfg)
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
    def _spawn_robot(self, rid: int, endpoint: str, zcfg) -> subprocess.Popen:
        cmd = self._cmd("robot", "--id", str(rid), "--mission", self.cfg.mission, "--connect", endpoint,
                        "--config", str(self.out / "config.json"), "--out", str(self.out))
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
    def _on_report(self, sample) -> None:
        from comms.messages import Rejected, decode

        env = decode(sample.payload.to_bytes(), mission=self.cfg.mission, key_expr=str(sample.key_expr),
                     robots=self.cfg.robots, bounds=self.field.box, t_max=self.cfg.n_steps)
        if isinstance(env, Rejected):
            log(f"rejected a report on {sample.key_expr}: {env.reason}")
            return
        with self.cond:
            self.reports[env.sender] = env.body
            self.cond.notify_all()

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
            p = self.procs.get(rid)
            if p is None or p.poll() is None:
                return False
        return True

    def _wait_reports(self) -> None:
        deadline = time.monotonic() + REPORT_TIMEOUT_S
        with self.cond:
            while not self._all_done():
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
        for rid in range(cfg.robots):
            rep = self.reports.get(rid)
            p = self.procs.get(rid)
            if rep:
                robots.append({"id": rid, "pid": rep["pid"], "alive": True, "samples_taken": rep["samples_taken"],
                               "dataset_size": rep["dataset_size"], "dataset_digest": rep["dataset_digest"],
                               "hotspot": rep["hotspot"], "timing": rep.get("timing")})
            else:
                robots.append({"id": rid, "pid": p.pid if p else None, "alive": False, "samples_taken": None,
                               "dataset_size": None, "dataset_digest": None, "hotspot": None})
        comms = _empty_comms()
        for rep in self.reports.values():
            c = rep["comms"]
            for k in ("messages_sent", "messages_received", "bytes_sent", "bytes_received", "barrier_timeouts"):
                comms[k] += c.get(k, 0)
            for reason, n in c.get("rejected", {}).items():
                comms["rejected"][reason] = comms["rejected"].get(reason, 0) + n
            for link, v in c.get("links", {}).items():
                comms["links"][link] = v
        comms["links"] = dict(sorted(comms["links"].items()))
        comms["recorder"] = rec_info
        paths = []
        for rid in range(cfg.robots):
            sel = rows[rows[:, 0] == rid]
            sel = sel[np.argsort(sel[:, 1])]
            paths.append([list(setups[rid].start)] + sel[:, 3:5].tolist())
        res["paths"] = paths
        return _summary(cfg, res, robots, comms)

