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

from agents.programs.config import MissionConfig, is_surfacing
from agents.programs.robot_node import file_records, log_paths, log_state, robot_topics, surfacing_times
from agents.programs.setups import build_setups
from agents.programs.summary import fleet_summary
from comms.protocol import Schedule
from field.spec import load_field

REPORT_TIMEOUT_S = 600.0
#: at the end, the live view waits this long for connected viewers to take the final state
LIVE_LINGER_S = 2.0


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
    view = _live_view(cfg, field, getattr(args, "live", None), getattr(args, "live_wait", 0.0))
    try:
        out = out_dir(cfg, args)
        (out / "config.json").write_text(cfg.to_json() + "\n")
        if cfg.faults:  # the faults as a file of their own: `--faults out/faults.toml` replays them
            from comms.faults import faults_from_dict, to_toml

            (out / "faults.toml").write_text(to_toml(faults_from_dict(cfg.faults)))
        t0 = time.perf_counter()
        if getattr(args, "in_process", False):
            from agents.programs.inprocess import InProcessFleet

            fleet = InProcessFleet(cfg, field, out, view=view)
            summary = fleet.run(progress=_progress(cfg))
        else:
            fleet = FleetRun(cfg, args, out, field, view=view)
            summary = fleet.run()
        summary["wall_s"] = time.perf_counter() - t0
        (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
        if view is not None:
            view.final(cfg.n_steps, summary["hotspot"], summary["true_hotspot"], summary["metrics"])
    finally:
        if view is not None:
            view.close(linger=LIVE_LINGER_S)
    _plot(cfg, field, fleet.reports, summary, out)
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


def _live_view(cfg: MissionConfig, field, where: str | None, wait_s: float = 0.0):
    """The Foxglove live view of `hotspot run --live [HOST:]PORT`, serving from this process
    (logs/live.py); None without --live. A port in use raises LiveError (exit 2). With
    `--live-wait S`, the mission starts once a viewer has subscribed to every channel (or after
    S seconds), so it misses nothing."""
    if not where:
        return None
    from logs.live import LiveView, parse_endpoint
    from logs.view import FieldInfo

    host, port = parse_endpoint(where)
    view = LiveView(host, port, FieldInfo.from_field(field, cfg.grid_n), name=cfg.mission)
    view.add_robots(range(cfg.robots))
    log(f"live: Foxglove WebSocket at {view.url} (Foxglove: Open connection, {view.url})")
    if wait_s > 0:
        n = len(view.sink.channels)
        log(f"live: waiting up to {wait_s:g} s for a viewer to subscribe to all {n} channels")
        if not view.wait_for_subscriptions(n, wait_s):
            log("live: no viewer on every channel yet; the mission starts anyway")
    view.start(0)
    return view


def _plot(cfg, field, reports: dict, summary: dict, out: Path) -> None:
    """mission.png (agents/programs/mission_plot.py), from the lowest-id survivor's report."""
    from agents.programs.mission_plot import mission_png

    try:
        mission_png(out / "mission.png", cfg, field, reports[min(reports)], summary)
    except (OSError, ValueError) as e:  # a picture never fails a mission that ran: say why it is missing
        log(f"mission.png not written: {type(e).__name__}: {e}")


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
    ff = s.get("final_fit") or {}
    if ff and not ff["converged"]:
        print(f"  warning: the final hyperparameter fit did not converge ({ff['message']}); its best point is used")
    if "dataset" in s:
        d = s["dataset"]
        print(f"  survivors' datasets {'agree' if d['agree'] else 'DIFFER'}: {d['size']} samples")
    c = s["comms"]
    print(f"  comms: {c['messages_sent']} messages / {c['bytes_sent']} bytes sent, rejected {c['rejected']}, "
          f"barrier timeouts {c['barrier_timeouts']}")
    print(f"  wrote {out}/summary.json")


class FleetRun:
    """Spawn the recorder and the robots, collect their reports, build the summary."""

    def __init__(self, cfg: MissionConfig, args, out: Path, field, view=None):
        self.cfg, self.args, self.out, self.field, self.view = cfg, args, out, field, view
        self.reports: dict[int, dict] = {}
        self.cond = threading.Condition()
        self.procs: dict[int, subprocess.Popen] = {}
        from agents.programs.robot_process import read_key

        self.key = read_key(getattr(args, "key_file", None))
        self.old_pids: dict[int, list[int]] = {}
        from comms.faults import faults_from_dict

        fc = faults_from_dict(cfg.faults)
        self.crash = dict(fc.crash)
        self.schedule = Schedule(fc.crash, fc.restart)
        # restarts that can happen: the robot crashes first and comes back inside the budget
        self.pending_restart = {r: t2 for r, t2 in fc.restart.items() if r in fc.crash and t2 < cfg.n_steps}
        # the fleet's last surfacing at or before T2 (0: none): once it is over, the robot comes back
        # and rejoins at the next one
        self.restart_when = {r: (surfacing_times(cfg, t2) or [0])[-1] for r, t2 in self.pending_restart.items()}
        self.restarted: dict[int, int] = {}
        self.repaired_at: dict[int, set[int]] = {}  # surfacing time -> robots whose repair round was heard
        self._spawn_args = None

    def _cmd(self, *extra) -> list[str]:
        return [sys.executable, "-m", "agents.programs.cli", *extra]

    def run(self) -> dict:
        from comms import keys
        from comms.session import dialable, free_tcp_port, open_session

        cfg = self.cfg
        if cfg.planner == "mcts" and cfg.mcts_kernel != "numpy":
            # compile the MCTS search once, into numba's on-disk cache, so that the robots load it
            # instead of each compiling it at once on a fresh checkout (agents/planning/mcts.py)
            from agents.planning.mcts import warm_kernel

            warm_kernel()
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
                decls.append(session.declare_subscriber(keys.kind_wildcard(cfg.mission, "repair"), self._on_repair))
            viz = None
            if self.view is not None:
                from logs.viz import VizSubscriber

                viz = VizSubscriber(session, cfg.mission, cfg.robots, self.view, self.field.grid(cfg.grid_n).shape)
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
            if viz is not None:
                viz.close()  # drains what the robots published
            token.undeclare()
        finally:
            self._reap()
            rec_info = self._stop_recorder(recorder)
            session.close()  # undeclares the queryables and subscribers with it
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
        if self.view is not None:
            cmd += ["--viz"]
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
            log(f"  the recorder (exit {proc.returncode}) did not report what it recorded: {out[-200:]!r}")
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

    def _on_repair(self, sample) -> None:
        """Follow the fleet's surfacings (for restarts): who has sent its last round, and when;
        checked envelopes only."""
        from comms.messages import Rejected

        env = self._decode(sample)
        if isinstance(env, Rejected):
            return
        with self.cond:
            self.repaired_at.setdefault(env.t, set()).add(env.sender)
            self.cond.notify_all()

    def _surfacing_over(self, t: int) -> bool:
        """Called under self.cond: every robot that takes part in the surfacing at time t (not
        scheduled down, process still running) has published its repair round, so nothing of it
        is left for a newcomer to hear (a restart then joins only at the next surfacing)."""
        if t == 0:
            return True
        live = {r for r, p in self.procs.items() if p.poll() is None and not self.schedule.dead(r, t)}
        return live <= self.repaired_at.get(t, set())

    def _maybe_restart(self) -> None:
        """Called under self.cond: start the new incarnation of every robot whose time has come."""
        for rid, t2 in sorted(self.pending_restart.items()):
            p = self.procs.get(rid)
            if p is None or p.poll() is None or not self._surfacing_over(self.restart_when[rid]):
                continue  # the crashed process has not exited yet, or the fleet is not there yet
            del self.pending_restart[rid]
            log(f"  restarting robot {rid} (crashed at t = {self.crash.get(rid)}, exit {p.returncode}) "
                f"after the fleet's surfacing at t = {self.restart_when[rid]}; it resumes at t = {t2}")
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
        pids = {rid: p.pid for rid, p in self.procs.items()}
        return fleet_summary(self.cfg, self.field, build_setups(self.cfg, self.field), self.reports, pids,
                             self.crash, self.restarted, self.old_pids, self._log_states, rec_info)

    def _log_states(self, rid: int) -> list[dict]:
        """Per log file of robot `rid` (every incarnation): its incarnation, the seqs of its own
        /sample records, and the `exchange` of its last /robot/<id>/surface record."""
        from logs.reader import RecordingError

        out = []
        for n, f in enumerate(log_paths(self.out, rid)):
            if not f.exists():
                continue
            try:
                records = file_records(f, robot_topics(rid))[0]
            except RecordingError as e:
                log(f"  cannot read {f}: {e}")
                records = []
            out.append(dict(log_state(records, rid), inc=n))
        return out
