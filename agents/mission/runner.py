"""`hotspot run`: a whole mission on this machine, supervised.

    run --> recorder process (subscribes to hotspot/<m>/**, writes mission.mcap)
        --> N robot processes (forked by the launcher, which never opens a Zenoh session, or exec'd:
            agents/system/launcher.py)
        <-- their final reports over Zenoh --> summary.json, plots, printed result

The runner opens its own peer session listening on the mission endpoint (a free loopback port by
default); robots and the recorder connect to it and mesh among themselves. It serves the
configuration as a queryable (for robots started by hand on other machines with
`hotspot robot --mission NAME --connect ENDPOINT`) and collects the robots' reports.

Supervision (docs/errors.md has the exit codes, docs/DESIGN.md's Supervision section the rules):
every decision is the pure supervisor's (agents/mission/supervisor.py); `FleetRun` is its
process driver, turning exits, Zenoh liveliness, reports, data and repair envelopes, log sizes and
the wall clock into its events, and its actions into spawns, signals and kills:
- before anything starts: the output directory is locked and must be empty unless --force
  (agents/mission/outdir.py); a mission whose name is already live on the Zenoh network
  (liveliness) is refused; the memory the mission needs must fit (agents/system/resources.py);
- the children run in a process group of their own and hold the read end of a pipe whose write
  end only the runner has (agents/system/children.py): when the runner goes, SIGKILL
  included, they see end of file and stop, finishing their files;
- liveness, not a fixed timeout (agents/mission/deadlines.py): a child's exit is seen within
  POLL_S, a lapsed Zenoh liveliness within the lease (10 s); a local robot silent past the
  deadline of its phase (joining: `start_s` from its spawn; its epochs and final surfacing:
  `progress_s` of an unchanged log), or whose liveliness lapsed while its process runs, is hung:
  it is killed and reported, and the mission goes on with the survivors (their barriers wait for
  live members only: membership comes from liveliness). A child that exits before the fleet is
  complete, or a fleet that is not complete within `start_s`, fails the mission at once with the
  child's own one-line error;
- SIGINT or SIGTERM: an orderly stop (robots finish their step, report what they hold and
  finish their logs; the recorder finishes its file), then summary.json marked incomplete and
  exit 130 or 143; a second signal kills every child at once (every file stays recoverable: logs
  are flushed after every step) and the summary is written without science;
- the summary says who was lost, when and why (`robots[].lost_at`, `lost_reason`,
  `lost_detail`; `lost` for the recorder too), and the mission exits 1 after writing it.

Crash and restart: a robot with `crash` in the faults kills itself (agents/mission/robot_process.py);
for a robot with `restart = T2` (T2 inside the budget) the runner watches the mission time `t` of
the data envelopes on `hotspot/<m>/data/*` and, once the crashed process has exited and the fleet
has reached T2 (its last surfacing at or before T2: the fleet only speaks at surfacings, and at the
first surfacing after T2 it waits for the newcomer), starts `hotspot robot --id ID --inc 1
--recover` for it. The summary says, per robot, whether it crashed or restarted, how many of its
samples its own logs hold, and how many of them are in the survivors' (identical) final dataset.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import zenoh

from agents.mission.deadlines import CLOSE_S, Deadlines, fmt_s
from agents.mission.outdir import OutputDir, log_file
from agents.mission.robot_node import file_log_states, last_logged_t, surfacing_times
from agents.mission.supervisor import (Fail, Finish, Kill, LoseRecorder, Lost, Signal, Spawn, Stopping, Supervisor,
                                        mission_outcome)
from agents.plan.config import MissionConfig, is_surfacing, n_surfacings
from agents.plan.options import RunOptions
from agents.plan.setups import build_setups
from agents.results.mission_plot import mission_png
from agents.results.summary import fleet_summary, stopped_summary
from agents.system.children import (Child, CutShort, NameInUse, ParentPipe, ProcessGroup, StartFailed,
                                      StartRefused, StopSignals)
from agents.system.launcher import start_for_mission
from agents.system.resources import check_memory, memory_report
from agents.system.warmup import preload_summary
from comms import keys
from comms.codec import Rejected, decode
from comms.faults import to_toml
from comms.protocol import Schedule
from comms.session import dialable, free_tcp_port, open_session
from field.spec import load_field
from logs.mission_files import CONFIG, FAULTS, MISSION_PNG, MISSION_RECORDING, SUMMARY
from logs.reader import RecordingError, open_recording
from logs.viz import VizSubscriber

#: at the end, connected viewers get this long (counted from the final state's publication, the
#: mission PNG being drawn meanwhile) to take what the server still queues for them; a viewer that
#: unsubscribes ends it sooner. Local viewers take the final messages (a few kB) in milliseconds.
LIVE_LINGER_S = 0.3
#: how often the supervisor looks at its children (exits, logs, liveliness)
POLL_S = 0.2


def log(msg: str) -> None:
    sys.stderr.write(msg + "\n")
    sys.stderr.flush()


def run_mission(cfg: MissionConfig, opts: RunOptions, started=None) -> int:
    """`hotspot run`: returns the exit code (0 as configured, 1 degraded, 130/143 stopped).
    `started`: (process group, launcher or None) from `launcher.start_for_mission`, which the CLI
    calls before importing this module, so that the launcher's imports overlap ours."""
    in_process = opts.in_process
    external = set(opts.external)
    group, launcher = started if started is not None else start_for_mission(cfg, in_process, external,
                                                                            fork=not opts.exec_robots)
    try:
        return _run_mission(cfg, opts, in_process, external, group, launcher)
    finally:
        if launcher is not None:
            launcher.close()


def _run_mission(cfg: MissionConfig, opts: RunOptions, in_process: bool, external: set, group, launcher) -> int:
    need = check_memory(cfg, local_robots=cfg.robots - len(external), in_process=in_process,
                        forked=launcher is not None)
    field = load_field(cfg.field)  # bad field specs fail here, before any process starts
    build_setups(cfg, field)  # bad starts fail here; fits (and caches) the TrueGP kernel once for all robots
    lock = OutputDir(Path(opts.out) if opts.out else Path("runs") / cfg.mission, cfg.mission,
                     force=opts.force).acquire()
    fleet = None
    try:
        for note in lock.notes:
            log(note)
        out = lock.path
        # in-process, the view limits the robots' poses; a fleet of processes limits them at each robot
        view = _live_view(cfg, field, opts.live, opts.live_wait, opts.live_rate if in_process else 0.0)
        try:
            (out / CONFIG).write_text(cfg.to_file_json() + "\n")
            if cfg.faults:  # the faults as a file of their own: `--faults out/faults.toml` replays them
                (out / FAULTS).write_text(to_toml(cfg.faults))
            t0 = time.perf_counter()
            if in_process:
                # local: 2.6 ms of CPU a fleet of processes never needs
                from agents.mission.inprocess import InProcessFleet

                fleet = InProcessFleet(cfg, field, out, view=view)
                with StopSignals(on_second=_interrupt) as signals:
                    summary = fleet.run(progress=_progress(cfg, opts), should_stop=lambda: bool(signals.names))
                    stopped = signals.names[0] if signals.names else None
                if stopped:
                    summary["stopped_by"] = {"signal": stopped, "t": fleet.t_reached, "cut_short": False}
                    summary["complete"] = False
            else:
                fleet = FleetRun(cfg, opts, out, field, view=view, outdir=lock, group=group, launcher=launcher)
                summary = fleet.supervise()
            summary["wall_s"] = time.perf_counter() - t0
            summary["memory"] = memory_report(need, summary)
            if view is not None:  # the live view's own account (the final state goes out after this)
                summary["live"] = {**view.stats(), "telemetry": getattr(fleet, "viz_stats", None)}
            code, line = mission_outcome(summary)
            summary["exit_code"] = code
            (out / SUMMARY).write_text(json.dumps(summary, indent=2) + "\n")
            final_at = None
            if view is not None and summary.get("hotspot") is not None:
                view.final(cfg.n_steps, summary["hotspot"], summary["true_hotspot"], summary["metrics"])
                final_at = time.monotonic()
            if summary.get("metrics") is not None and fleet.reports:
                _plot(cfg, field, fleet.reports, summary, out)  # viewers take the final state meanwhile
        finally:
            if view is not None:
                view.close(linger=0.0 if final_at is None else max(0.0, LIVE_LINGER_S - (time.monotonic() - final_at)))
    finally:
        lock.release()
    if opts.json:
        sys.stdout.write(json.dumps(summary, indent=2) + "\n")
    elif summary.get("metrics") is not None:
        print_summary(summary, out)
    else:
        print(f"mission {summary['mission']}: no science (nobody reported); wrote {out / SUMMARY}")
    if line:
        log(f"hotspot: {line}")
    return code


def _interrupt() -> None:
    raise KeyboardInterrupt


def _starting(child: Child | None) -> str:
    if child is None:
        return "not started"
    if child.running():
        if _stopped(child.pid):
            return "its process is stopped (SIGSTOP)"
        return "still starting: a loaded machine may need a longer --start-timeout"
    return f"{child.status()}: {child.last_error()}"


def _stopped(pid: int) -> bool:
    """Is the process stopped (SIGSTOP: state T in /proc/PID/stat)?"""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] in ("T", "t")
    except (OSError, IndexError):
        return False


def _progress(cfg, opts: RunOptions):
    """An in-process mission's progress on stderr (mission time, surfacings, time left): on a
    terminal one line rewritten in place; elsewhere only with --progress, one line per surfacing
    (logs keep every line); never with --json unless --progress is given."""
    asked = opts.progress
    tty = sys.stderr.isatty()
    if not asked and (opts.json or not tty):
        return None
    total, t0 = n_surfacings(cfg), time.monotonic()

    def cb(t, n):
        done = t // cfg.epoch_steps + (t == n and n % cfg.epoch_steps != 0)
        if not tty and t % cfg.epoch_steps and t != n:
            return
        left = (time.monotonic() - t0) / t * (n - t)
        line = f"  mission time {t}/{n}, surfacings {done}/{total}, ~{left:.0f} s left"
        sys.stderr.write(f"\r{line} " + ("\n" if t == n else "") if tty else line + "\n")
        sys.stderr.flush()
    return cb


def _live_view(cfg: MissionConfig, field, where: str | None, wait_s: float = 0.0, pose_hz: float = 0.0):
    """The Foxglove live view of `hotspot run --live [HOST:]PORT`, serving from this process
    (logs/live.py); None without --live. A port in use raises LiveError (exit 2). With
    `--live-wait S`, the mission starts once a viewer has subscribed to every channel (or after
    S seconds), so it misses nothing."""
    if not where:
        return None
    from logs.live import LiveView, parse_endpoint  # local: 10.5 ms of CPU, with --live only
    from logs.view import FieldInfo

    host, port = parse_endpoint(where)
    view = LiveView(host, port, FieldInfo.from_field(field, cfg.grid_n), name=cfg.mission, pose_hz=pose_hz,
                    keep_pose=lambda t: is_surfacing(t, cfg))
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
    """mission.png (agents/results/mission_plot.py), from the lowest-id survivor's report."""
    alive = [r["id"] for r in summary["robots"] if r["alive"] and r["id"] in reports] or sorted(reports)
    try:
        mission_png(out / MISSION_PNG, cfg, field, reports[min(alive)], summary)
    except (OSError, ValueError) as e:  # a picture never fails a mission that ran: say why it is missing
        log(f"{MISSION_PNG} not written: {type(e).__name__}: {e}")


def print_summary(s: dict, out: Path) -> None:
    m = s["metrics"]
    print(f"mission {s['mission']}: hotspot ({s['hotspot'][0]:.2f}, {s['hotspot'][1]:.2f}), "
          f"true ({s['true_hotspot'][0]:.2f}, {s['true_hotspot'][1]:.2f})")
    print(f"  terminal regret {m['terminal_regret_pct']:.2f}%  avg cumulative regret "
          f"{m['avg_cumulative_regret_pct']:.2f}%  RMSE {m['rmse_pct']:.2f}%  distance {m['distance_pct']:.2f}% (at T)")
    avg = {k.split("@")[0]: v for k, v in m.items() if "@1-" in k}
    if avg:  # the basis of the paper's Tables I, II and VI
        print(f"  mission averages (t = 1..T): terminal regret {avg['terminal_regret_pct']:.2f}%  avg cumulative "
              f"regret {avg['avg_cumulative_regret_pct']:.2f}%  RMSE {avg['rmse_pct']:.2f}%  "
              f"distance {avg['distance_pct']:.2f}%")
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
        if "lost_reason" in r:
            print(f"  robot {r['id']}: LOST at t = {r['lost_at']} ({r['lost_reason']}: {r['lost_detail']}); "
                  f"{r['samples_in_dataset']} of its samples in the survivors' dataset")
    ff = s.get("final_fit") or {}
    if ff and not ff["converged"]:
        print(f"  warning: the final hyperparameter fit did not converge ({ff['message']}); its best point is used")
    if "dataset" in s:
        d = s["dataset"]
        how = "agree" if d["agree"] else "DIFFER (the science uses their union)"
        print(f"  survivors' datasets {how}: {d['size']} samples")
    c = s["comms"]
    print(f"  comms: {c['messages_sent']} messages / {c['bytes_sent']} bytes sent, rejected {c['rejected']}, "
          f"barrier timeouts {c['barrier_timeouts']}")
    if not s.get("complete", True):
        print(f"  INCOMPLETE: stopped by {s['stopped_by']['signal']} at t = {s['stopped_by'].get('t')}")
    print(f"  wrote {out / SUMMARY}")


class _Robot:
    """What the process driver holds of one robot (its current incarnation); what the supervisor
    knows of it is agents/mission/supervisor.py's RobotState."""

    def __init__(self, rid: int, external: bool):
        self.rid, self.external = rid, external
        self.child: Child | None = None
        self.log_size = -1
        self.exit_seen = False


class FleetRun:
    """Spawn and supervise the recorder and the robots, collect their reports, build the summary.

    `supervise()` returns the summary in every case the mission ran (degraded, stopped)."""

    def __init__(self, cfg: MissionConfig, opts: RunOptions, out: Path, field, view=None, outdir=None, group=None,
                 launcher=None):
        self.cfg, self.opts, self.out, self.field, self.view = cfg, opts, out, field, view
        self.launcher = launcher  # forks the robots (launcher.py); None: each robot is exec'd
        self.viz_stats: dict | None = None  # the live view's telemetry counts (logs/viz.py), once drained
        self.outdir = outdir
        self.reports: dict[int, dict] = {}
        self.cond = threading.Condition()
        self.key = None
        if opts.key_file:
            from comms.keyfile import read_key_file  # local: 1.2 ms of CPU, with --key-file only

            self.key = read_key_file(opts.key_file)
        self.old_pids: dict[int, list[int]] = {}
        fc = cfg.fault_config
        self.crash = dict(fc.crash)
        self.schedule = Schedule(fc.crash, fc.restart)
        self._spawn_args = None
        self.external = set(opts.external)  # checked once, by the CLI (options.check_external)
        self.deadlines = Deadlines(cfg, local=cfg.robots - len(self.external))
        self.robots = {rid: _Robot(rid, rid in self.external) for rid in range(cfg.robots)}
        # every decision is the supervisor's (agents/mission/supervisor.py); this class drives it
        self.sup = Supervisor(cfg.n_steps, cfg.robots, self.deadlines, crash=fc.crash, restart=fc.restart,
                              surfacings=lambda t: surfacing_times(cfg, t), schedule_dead=self.schedule.dead,
                              external=self.external, record=cfg.record, last_t=self._log_last_t,
                              stopped=self._robot_stopped, log=log, interrupt_at=fc.interrupt_at)
        self.interrupted: str | None = None  # a faults-file interrupt stopped the mission
        self.group = group if group is not None else ProcessGroup()
        self.pipe: ParentPipe | None = None
        self.recorder: Child | None = None
        self.rec_stopping = False
        self.lost_tokens: dict = {}  # rid -> its lost/<id> liveliness token (the verdict, for the robots)
        self.signals: StopSignals | None = None
        self.stop_t: int | None = None
        self.cut_short = False
        self.in_summary = False
        self.t_started = time.monotonic()
        from agents.mission.progress import FleetProgress  # local: 1.7 ms of CPU an in-process mission never needs

        self.progress = FleetProgress.for_options(cfg, opts)  # on stderr (agents/mission/progress.py)

    # the supervisor's state, as the summary and the tests read it
    @property
    def lost(self) -> dict:
        return self.sup.lost

    @property
    def recorder_lost(self) -> dict | None:
        return self.sup.recorder_lost

    @property
    def restarted(self) -> dict:
        return self.sup.restarted

    @property
    def phase(self) -> str:
        return self.sup.phase

    def supervise(self) -> dict:
        cfg = self.cfg
        # (numba's cache of the compiled kernels is warm: agents/system/warmup.py saw to it)
        zcfg = self.opts.zenoh_config
        router = self.opts.connect
        if router:  # router topology: every process of the mission connects to the router, we too
            endpoint = router
            session = open_session([self.opts.listen] if self.opts.listen else None, [router], zcfg)
        else:
            endpoint = self.opts.listen or f"tcp/127.0.0.1:{free_tcp_port()}"
            session = open_session([endpoint], None, zcfg)  # RX runtime sized by the CLI (environment.py)
        local = dialable(endpoint)  # what our own children dial: never 0.0.0.0 (a TLS name check fails)
        self.session = session  # the lost/<id> verdicts are liveliness tokens on it (_lose)
        rec_info: dict = {}
        viz = None
        try:
            self._refuse_live_name(session)
            cfg_bytes = cfg.to_json().encode()
            live = session.liveliness()
            self._decls = [  # kept for the session's life (it undeclares them when it closes)
                session.declare_queryable(keys.key(cfg.mission, "config"), lambda q: q.reply(q.key_expr, cfg_bytes)),
                session.declare_subscriber(keys.kind_wildcard(cfg.mission, "report"), self._on_report),
                session.declare_queryable(keys.kind_wildcard(cfg.mission, "report_ack"), self._on_ack),
                session.declare_subscriber(keys.kind_wildcard(cfg.mission, "data"), self._on_data),
                live.declare_subscriber(keys.kind_wildcard(cfg.mission, "alive"), self._on_token, history=True),
                live.declare_subscriber(keys.key(cfg.mission, "recorder/alive"), self._on_rec_token, history=True)]
            # repair rounds: when a surfacing is over (restarts), and who is reconciling after the final one
            self._decls.append(session.declare_subscriber(keys.kind_wildcard(cfg.mission, "repair"), self._on_repair))
            if self.view is not None:
                viz = VizSubscriber(session, cfg.mission, cfg.robots, self.view, self.field.grid(cfg.grid_n).shape)
            token = session.liveliness().declare_token(keys.key(cfg.mission, "run/alive"))
            log(f"mission {cfg.mission}: {'joined the router at' if router else 'listening on'} {endpoint}; "
                f"output {self.out}")
            self._spawn_args = (local, zcfg)
            self.pipe = ParentPipe()
            with StopSignals(on_second=self._cut_short) as self.signals:
                try:
                    self.t_started = time.monotonic()  # the start deadline counts from the first spawn
                    if cfg.record:
                        self._start_recorder(local, zcfg)
                    for rid in sorted(self.external):
                        log(f"  waiting for robot {rid} to join: hotspot robot --id {rid} --mission {cfg.mission} "
                            f"--connect {endpoint}")
                    with self.cond:
                        self._execute(self.sup.begin(self.t_started))
                    d = self.deadlines
                    log(f"  supervising: children in process group {self.group.pgids[0] if self.group.pgids else '-'}; "
                        f"deadlines: start {fmt_s(d.start_s)}, progress {fmt_s(d.progress_s)}, "
                        f"exit {fmt_s(d.exit_s)}")
                    try:
                        self._supervise()
                    finally:
                        if self.progress is not None:
                            self.progress.close()
                    self._reap()  # before undeclaring: robots confirm their report through our queryable
                    if viz is not None:
                        viz.close()  # drains what the robots published
                        self.viz_stats = viz.stats()
                        viz = None
                    token.undeclare()
                finally:
                    self._reap(final=True)
                    rec_info = self._stop_recorder()
                    if self.launcher is not None:
                        self.launcher.close()  # before the sweep below, which is for what did not end
                    if self.group.alive():  # nothing of the mission outlives the runner's supervision
                        self.group.signal(signal.SIGKILL)
                    self.pipe.close()
                self.in_summary = True
                try:
                    if self.cut_short or not self.signals.names and not self.interrupted and not self._anyone_reported():
                        return self._minimal_summary(rec_info)
                    return self._build_summary(rec_info)
                except CutShort:
                    return self._minimal_summary(rec_info)
        finally:
            if viz is not None:
                viz.close()
            session.close()  # undeclares the queryables and subscribers with it

    def _anyone_reported(self) -> bool:
        with self.cond:
            return bool(self.reports)

    def _refuse_live_name(self, session) -> None:
        """Two missions of one name on one Zenoh network would destroy each other's data."""
        live = sorted({str(r.ok.key_expr) for r in session.liveliness().get(keys.mission_wildcard(self.cfg.mission),
                                                                             timeout=2.0) if r.ok is not None})
        if live:
            raise NameInUse(f"mission {self.cfg.mission} is already live on this Zenoh network "
                           f"({', '.join(k.split('/', 2)[2] for k in live[:4])}): choose another --mission")

    # ---------------------------------------------------------------- processes
    def _child_fds(self) -> tuple:
        fds = [self.pipe.read_fd]
        if self.outdir is not None and self.outdir.fd is not None:
            fds.append(self.outdir.fd)  # the output directory stays locked while any child lives
        return tuple(fds)

    def _started(self, child: Child) -> Child:
        if self.outdir is not None:
            for g in self.group.pgids:
                self.outdir.add_group(g)
        return child

    def _spawn_robot(self, rid: int, inc: int = 0) -> Child:
        endpoint, zcfg = self._spawn_args
        args = ["robot", "--id", str(rid), "--mission", self.cfg.mission, "--connect", endpoint,
                "--config", str(self.out / CONFIG), "--out", str(self.out),
                "--watch-fd", str(self.pipe.read_fd)]
        if inc:
            args += ["--inc", str(inc), "--recover"]
        if zcfg:
            args += ["--zenoh-config", zcfg]
        if self.opts.key_file:
            args += ["--key-file", self.opts.key_file]
        if self.view is not None:  # the robots rate-limit their poses themselves (the view then shows all it gets)
            args += ["--viz", "--viz-rate", f"{float(self.opts.live_rate):g}"]
        # Robots' stdout goes to our stderr: with --json, stdout carries the summary only.
        child = self._started(Child(f"robot {rid}", args, self.group, pass_fds=self._child_fds(),
                                    launcher=self.launcher))
        r = self.robots[rid]
        r.child, r.exit_seen, r.log_size = child, False, -1
        self.sup.spawned(rid, inc, time.monotonic())
        return child

    def _start_recorder(self, endpoint, zcfg) -> None:
        args = ["record", "--connect", endpoint, "--mission", self.cfg.mission,
                "--out", str(self.out / MISSION_RECORDING), "--watch-fd", str(self.pipe.read_fd),
                "--compression", self.cfg.compression]
        if zcfg:
            args += ["--zenoh-config", zcfg]
        self.recorder = self._started(Child("the recorder", args, self.group, pass_fds=self._child_fds(),
                                            capture_stdout=True))
        self.sup.recorder_spawned()

    def _stop_recorder(self) -> dict:
        """Stop the recorder (it finishes its file) and return what it says it recorded. A
        recorder that cannot finish (stopped, or hung: no exit within CLOSE_S) is killed and
        lost; a lost recorder's file is read back instead."""
        proc = self.recorder
        if proc is None:
            return {}
        now = time.monotonic()
        if self.recorder_lost is None and proc.running():
            with self.cond:
                acts = self.sup.check_recorder(now)
                if not acts and _stopped(proc.pid):
                    acts = [self.sup.lose_recorder("hung", "it was stopped (SIGSTOP) when asked to finish its file; "
                                                            "killed", kill=True)]
                self._execute(acts)
        self.rec_stopping = True
        proc.send(signal.SIGINT)
        out = b""
        try:
            out, _ = proc.proc.communicate(timeout=CLOSE_S)
        except subprocess.TimeoutExpired:  # it is stuck; its file is flushed every 0.5 s
            proc.kill()
            if self.recorder_lost is None:
                self._execute([self.sup.lose_recorder("hung", f"it did not finish its file within {fmt_s(CLOSE_S)} "
                                                              f"of being asked; killed")])
            try:
                out, _ = proc.proc.communicate(timeout=CLOSE_S)
            except subprocess.TimeoutExpired:
                out = b""
        if self.recorder_lost is not None:
            return dict(self._recording_info(), lost=True)
        try:
            return json.loads(out.decode().strip().splitlines()[-1])
        except (ValueError, IndexError):
            if not self.cut_short and self.phase != "starting":
                log(f"  the recorder ({proc.status()}) did not report what it recorded: {out[-200:]!r}")
            return self._recording_info()

    def _recording_info(self) -> dict:
        """What mission.mcap holds, read with the tolerant reader (a recorder that was killed)."""
        f = self.out / MISSION_RECORDING
        try:
            rec = open_recording(f)
            n = sum(c for _, c in rec.channels.values())
            return {"recorded": n, "file": str(f), "complete_file": rec.report.complete}
        except (RecordingError, OSError) as e:
            return {"recorded": None, "file": str(f), "error": str(e)}

    def _reap(self, final: bool = False) -> None:
        """Wait for every robot process to exit; one that outlives the exit deadline is killed."""
        limit = self.deadlines.exit_s
        for rid, r in sorted(self.robots.items()):
            p = r.child
            if p is None or p.poll() is not None:
                continue
            if p.wait(timeout=POLL_S if final else limit) is None:
                if not final:
                    log(f"robot {rid} did not exit within {fmt_s(limit)}; killing it")
                p.kill()
                p.wait()

    # ---------------------------------------------------------------- signals
    def _cut_short(self) -> None:
        """The second SIGINT/SIGTERM (from the signal handler): every child dies now."""
        self.cut_short = True
        self.group.signal(signal.SIGKILL)
        if self.in_summary:
            raise CutShort()

    def _begin_stop(self, now: float) -> None:
        sig = self.signals.names[0]
        self.stop_t = self._fleet_t()
        second = "a second Ctrl-C" if sig == "SIGINT" else "a second signal"
        log(f"hotspot: {sig}: stopping the mission at t = {self.stop_t}: every robot finishes its step and reports "
            f"what it holds; {second} stops it at once")
        self._execute(self.sup.stop(sig, now))

    # ---------------------------------------------------------------- liveliness and envelopes
    def _on_token(self, sample) -> None:
        parsed = keys.parse_key(str(sample.key_expr))
        if not parsed or parsed[2] is None or not 0 <= parsed[2] < self.cfg.robots:
            return
        rid = parsed[2]
        with self.cond:
            self.sup.token(rid, sample.kind == zenoh.SampleKind.PUT, time.monotonic())
            self.cond.notify_all()

    def _on_rec_token(self, sample) -> None:
        with self.cond:
            self.sup.recorder_token_event(sample.kind == zenoh.SampleKind.PUT, time.monotonic())
            self.cond.notify_all()

    def _decode(self, sample):
        """Check an envelope as a robot would (schema, bounds, mission, signature with a key)."""
        return decode(sample.payload.to_bytes(), mission=self.cfg.mission, key_expr=str(sample.key_expr),
                      robots=self.cfg.robots, bounds=self.field.box, t_max=self.cfg.n_steps, key=self.key)

    def _on_report(self, sample) -> None:
        env = self._decode(sample)
        if isinstance(env, Rejected):
            log(f"rejected a report on {sample.key_expr}: {env.reason}")
            return
        with self.cond:
            self.reports[env.sender] = env.body.as_dict()  # the results read reports as records
            self.sup.report(env.sender, self.reports[env.sender], time.monotonic())
            self.cond.notify_all()

    def _on_data(self, sample) -> None:
        """A robot surfaced (progress, for robots whose logs are elsewhere; the fleet's time)."""
        env = self._decode(sample)
        if isinstance(env, Rejected):
            return
        with self.cond:
            self.sup.data_seen(env.sender, env.t, time.monotonic())
            self.sup.surfaced(env.sender, env.t)  # data rounds are published at surfacings only

    def _on_repair(self, sample) -> None:
        """Follow the fleet's surfacings (for restarts): who has sent its last round, and when;
        checked envelopes only."""
        env = self._decode(sample)
        if isinstance(env, Rejected):
            return
        with self.cond:
            self.sup.repair_seen(env.sender, env.t)
            self.cond.notify_all()

    def _on_ack(self, query) -> None:
        parsed = keys.parse_key(str(query.key_expr))
        with self.cond:
            ok = parsed is not None and parsed[2] in self.reports
        query.reply(query.key_expr, b"ok" if ok else b"no")

    # ---------------------------------------------------------------- supervision
    def _supervise(self) -> None:
        """Until every robot is accounted for: turn exits, liveliness and log progress into the
        supervisor's events, and carry out its actions."""
        while True:
            with self.cond:
                self.cond.wait(POLL_S)
                now = time.monotonic()
                acts = []
                if self.signals.names and self.phase != "stopping":
                    self._begin_stop(now)
                before = self.phase
                for rid, r in sorted(self.robots.items()):
                    if r.child is None or r.exit_seen or r.child.poll() is None:
                        continue
                    r.exit_seen = True
                    acts += self.sup.exited(rid, r.child.returncode, now, error=r.child.last_error())
                rec = self.recorder
                if rec is not None and not self.rec_stopping and self.sup.recorder_running and rec.poll() is not None:
                    acts += self.sup.recorder_exited(rec.returncode, now, error=rec.last_error())
                if self._execute(acts):
                    return
                for rid, r in sorted(self.robots.items()):  # a step or a surfacing writes to the log
                    st = self.sup.robots[rid]
                    if r.child is None or not st.running or not st.joined:
                        continue
                    try:
                        size = log_file(self.out, rid).stat().st_size
                    except OSError:
                        size = -1
                    if size != r.log_size:
                        r.log_size = size
                        self.sup.progressed(rid, now)
                acts = self.sup.tick(now, starting_detail=self._starting_detail)
                if self.progress is not None and self.phase != "starting":
                    self.progress.update({rid: (st.seen_t, "lost" if rid in self.sup.lost else
                                                "done" if st.report is not None else "run")
                                          for rid, st in self.sup.robots.items()})
                if before == "starting" and self.phase == "running":
                    preload_summary()  # the final fit's and mission.png's imports while the robots fly
                if self._execute(acts):
                    return

    def _starting_detail(self, who) -> str:
        return _starting(self.recorder if who == "recorder" else self.robots[who].child)

    def _robot_stopped(self, rid: int) -> bool:
        c = self.robots[rid].child
        return c is not None and _stopped(c.pid)

    def _execute(self, actions) -> bool:
        """Carry out the supervisor's actions; True once it says the mission is over."""
        done = False
        for a in actions:
            if isinstance(a, Spawn):
                r = self.robots[a.rid]
                if a.inc:
                    self.old_pids.setdefault(a.rid, []).append(r.child.pid)
                self._spawn_robot(a.rid, inc=a.inc)
            elif isinstance(a, Signal):
                c = self.robots[a.rid].child
                if c is not None and c.running():
                    c.send(getattr(signal, a.name))
            elif isinstance(a, Kill):
                c = self.robots[a.rid].child
                if c is not None:
                    c.kill()
            elif isinstance(a, Lost):
                self._declare_lost(a.rid)
                log(f"hotspot: lost robot {a.rid} at t = {a.at}: {a.reason}: {a.detail}; the mission goes on with "
                    f"the others")
            elif isinstance(a, LoseRecorder):
                if a.kill and self.recorder is not None:
                    self.recorder.kill()
                self.sup.recorder_lost["at"] = self._fleet_t()
                log(f"hotspot: lost the recorder at t = {self.recorder_lost['at']}: {a.reason}: {a.detail}; "
                    f"the mission goes on unrecorded (mission.mcap keeps what it had)")
            elif isinstance(a, Stopping):
                self.interrupted, self.stop_t = a.signal, self._fleet_t()
                log(f"hotspot: the faults file's interrupt at t = {a.t}: stopping the mission at t = {self.stop_t}: "
                    f"every robot finishes its step and reports what it holds")
            elif isinstance(a, Fail):
                self._abort()
                raise StartRefused(a.message) if a.refused else StartFailed(a.message)
            elif isinstance(a, Finish):
                done = True
        return done

    def _abort(self) -> None:
        """Stop every child now: SIGTERM, then SIGKILL for what is left after a short while."""
        self.group.signal(signal.SIGTERM)
        deadline = time.monotonic() + min(5.0, self.deadlines.exit_s)
        for c in [r.child for r in self.robots.values() if r.child is not None] + [self.recorder]:
            if c is not None and c.wait(timeout=max(0.0, deadline - time.monotonic())) is None:
                c.kill()
        self.group.signal(signal.SIGKILL)

    def _declare_lost(self, rid: int) -> None:
        """Tell the robots: a `lost/<id>` liveliness token for as long as the session lives, so
        the survivors' reconciliation after the final surfacing stops waiting for it
        (comms/protocol.py `reconcile_peers`; a robot cut off that comes back sees it too)."""
        session = getattr(self, "session", None)
        if session is None or rid in self.lost_tokens:
            return
        try:
            self.lost_tokens[rid] = session.liveliness().declare_token(keys.key(self.cfg.mission, "lost", rid))
        except Exception as e:  # noqa: BLE001 - the verdict stands; only the survivors' wait is longer
            log(f"  cannot declare robot {rid} lost on Zenoh ({type(e).__name__}: {e}); its peers wait for it "
                f"until their reconciliation deadline")

    # ---------------------------------------------------------------- mission time
    def _log_last_t(self, rid: int) -> int | None:
        """The mission time of robot rid's last step in its current log (read tolerantly)."""
        return last_logged_t(log_file(self.out, rid), rid)

    def _fleet_t(self) -> int:
        """The fleet's mission time now: the furthest any robot has come."""
        ts = [r.seen_t for r in self.sup.robots.values()]
        for rid, r in self.robots.items():
            if not r.external:
                t = self._log_last_t(rid)
                if t is not None:
                    ts.append(t)
        return max(ts, default=0)

    # ---------------------------------------------------------------- summary
    def _supervision(self) -> dict:
        last_t = {}
        for rid, r in self.robots.items():
            rep = self.reports.get(rid)
            if rep is not None:
                last_t[rid] = rep["final_t"]
            else:
                last_t[rid] = self.sup.robots[rid].seen_t if r.external else self._log_last_t(rid)
        stopped = None
        names = list(self.signals.names) if self.signals is not None else []
        if self.interrupted:
            names.insert(0, self.interrupted)
        if names:
            stopped = {"signal": names[0], "t": self.stop_t if self.stop_t is not None else self._fleet_t(),
                       "cut_short": self.cut_short or len(names) > 1}
            if self.stop_t is None:
                stopped["during"] = "the summary"
        started = {rid: "external" if r.external else None if r.child is None else
                   "forked" if r.child.forked else "exec" for rid, r in self.robots.items()}
        return {"stopped_by": stopped, "lost": dict(self.lost), "recorder_lost": self.recorder_lost,
                "last_t": last_t, "deadlines": self.deadlines.as_dict(), "pgids": list(self.group.pgids),
                "started": started}

    def _build_summary(self, rec_info: dict) -> dict:
        pids = {rid: (r.child.pid if r.child is not None else None) for rid, r in self.robots.items()}
        crash = {rid: t for rid, t in self.crash.items() if rid not in self.lost}
        return fleet_summary(self.cfg, self.field, build_setups(self.cfg, self.field), dict(self.reports), pids,
                             crash, self.restarted, self.old_pids, self._log_states, rec_info,
                             supervision=self._supervision())

    def _minimal_summary(self, rec_info: dict) -> dict:
        pids = {rid: (r.child.pid if r.child is not None else None) for rid, r in self.robots.items()}
        return stopped_summary(self.cfg, self.field, dict(self.reports), pids, rec_info, self._supervision())

    def _log_states(self, rid: int) -> list[dict]:
        """Per log file of robot `rid` (every incarnation): its incarnation, the seqs of its own
        /sample records, and the `exchange` of its last /robot/<id>/surface record."""
        return file_log_states(self.out, rid, on_error=log)
