"""A mission's supervision as one pure state machine: events in, actions out.

No process, clock, file or network here. Two drivers feed it: `FleetRun`
(agents/mission/runner.py: pids, Zenoh liveliness, log sizes and the wall clock) and
`InProcessFleet` (agents/mission/inprocess.py: RobotNodes over the in-memory network and a
logical clock), so both worlds have one lifecycle: the same restarts, verdicts and exit codes.

Phases of a robot (`robot_phase`), each with the deadline that governs it (`phase_deadline`):

    joining          spawned, waiting for its fleet (no step logged yet)     start_s from its spawn
    epochs           stepping and surfacing                                  progress_s of no log change
    final surfacing  its budget is spent, the last surfacing is under way    progress_s
    reconciliation   after the final surfacing, acks and repairs go on       reconcile_s (progress_s if
                                                                             the deadlines have none)
    reporting        it reported; it must exit                               exit_s from the report

A robot on another machine (`--external`) has no log here: the runner sees its surfacings only,
so its epochs, final surfacing and reconciliation are governed by remote_progress_s, and a
liveliness gone for remote_progress_s makes it "unreachable".

The mission's own states: starting (until `start_complete`), running, stopping (a stop was
requested: every robot reports what it holds, `stop_over` says when it is done), done.

Events (methods of `Supervisor`): `spawned`, `exited`, `token` (a robot's liveliness came or
went), `recorder_token`, `report`, `progressed` (its log changed), `data_seen` (a data envelope
from it, with its mission time), `surfaced` (its data round at a surfacing was heard),
`repair_seen` (its repair round at a surfacing), `stop`, and `tick(now)` (the clock). Each returns the actions the driver must carry out:

    Spawn(rid, inc)                start the robot's incarnation inc (a restart: inc 1, recovering)
    Signal(rid, name)              send it a signal (SIGTERM: stop in order)
    Kill(rid)                      SIGKILL it (hung, or too slow to exit)
    Lost(rid, reason, detail, at)  declare it lost (reasons: summary.LOSS_REASONS)
    LoseRecorder(reason, detail)   the recorder is gone (killed first if `kill`)
    Stopping(signal, t)            the mission stops in order, as asked by a faults-file `interrupt`
    Fail(message, refused)         the mission fails before it ran (exit 2 if refused, else 1)
    Finish()                       every robot is accounted for: stop the recorder, build the summary

The rules are named functions below, each with a unit test (tests/test_supervisor.py), and the
exit code of a finished mission is `mission_outcome(summary)`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from agents.system.children import signal_name
from agents.mission.deadlines import LIVELINESS_GRACE_S, fmt_s
from agents.results.summary import LOSS_REASONS, disagreement_line
#: exit codes of a mission stopped by a signal (128 + the signal, as a shell reports it)
STOP_CODES = {"SIGINT": 130, "SIGTERM": 143}

JOINING, EPOCHS, FINAL_SURFACING, RECONCILIATION, REPORTING = (
    "joining", "epochs", "final surfacing", "reconciliation", "reporting")
PHASES = (JOINING, EPOCHS, FINAL_SURFACING, RECONCILIATION, REPORTING)


# ------------------------------------------------------------------------------------- actions
@dataclass(frozen=True)
class Spawn:
    rid: int
    inc: int = 0


@dataclass(frozen=True)
class Signal:
    rid: int
    name: str


@dataclass(frozen=True)
class Kill:
    rid: int


@dataclass(frozen=True)
class Lost:
    rid: int
    reason: str
    detail: str
    at: int | None


@dataclass(frozen=True)
class LoseRecorder:
    reason: str
    detail: str
    kill: bool = False


@dataclass(frozen=True)
class Stopping:
    """The mission stops in order (a faults-file `interrupt`, as by `signal`); Signal actions follow."""
    signal: str
    t: int


@dataclass(frozen=True)
class Fail:
    message: str
    refused: bool = False


@dataclass(frozen=True)
class Finish:
    pass


# ------------------------------------------------------------------------------------- rules
def restart_plan(crash: dict[int, int], restart: dict[int, int], n_steps: int, surfacings,
                 external=()) -> dict[int, tuple[int, int]]:
    """{robot: (T2, when)} for every restart that can happen: the robot crashes first, T2 is inside
    the budget and the robot runs here (one started elsewhere is restarted there). `when` is the
    fleet's last surfacing at or before T2 (0: none): once it is over, the robot comes back and
    joins at the next one. `surfacings(t)` lists the surfacing times up to t."""
    return {r: (t2, (list(surfacings(t2)) or [0])[-1]) for r, t2 in sorted(restart.items())
            if r in crash and t2 < n_steps and r not in set(external)}


def start_complete(need: set, tokens: set, need_recorder: bool, recorder_token: bool) -> bool:
    """The fleet is complete: every robot expected at the start has declared its liveliness, and
    the recorder too when the mission is recorded."""
    return need <= tokens and (recorder_token or not need_recorder)


def overdue(now: float, since: float | None, deadline_s: float) -> bool:
    """More than deadline_s has passed since `since` (never when `since` is None)."""
    return since is not None and now - since > deadline_s


def robot_phase(joined: bool, last_t: int | None, n_steps: int, reported: bool,
                final_surfaced: bool = False) -> str:
    """The phase a robot is in (module docstring). `last_t`: the mission time of its last logged
    step (None: none yet); `final_surfaced`: its final surfacing is over (reconciliation goes on)."""
    if reported:
        return REPORTING
    if not joined or last_t is None:
        return JOINING
    if last_t < n_steps:
        return EPOCHS
    return RECONCILIATION if final_surfaced else FINAL_SURFACING


def phase_deadline(phase: str, deadlines, external: bool = False) -> tuple[float, str]:
    """(seconds, name) of the deadline that governs a robot in `phase` (module docstring)."""
    if phase == JOINING:
        return deadlines.start_s, "start"
    if phase == REPORTING:
        return deadlines.exit_s, "exit"
    if external:
        return deadlines.remote_progress_s, "remote progress"
    if phase == RECONCILIATION and getattr(deadlines, "reconcile_s", None):
        return deadlines.reconcile_s, "reconciliation"
    return deadlines.progress_s, "progress"


def hung(now: float, progress_at: float, phase: str, deadlines, external: bool = False) -> float | None:
    """The silence (seconds) that makes a robot hung in its phase, or None: no log change (or, for
    a robot elsewhere, no surfacing heard) for longer than its phase's deadline."""
    limit, _ = phase_deadline(phase, deadlines, external)
    return now - progress_at if now - progress_at > limit else None


def lapsed(now: float, gone_at: float | None, grace_s: float = LIVELINESS_GRACE_S) -> bool:
    """A local robot's liveliness has been gone longer than the grace while its process runs:
    stopped (SIGSTOP) or cut off, it is hung."""
    return overdue(now, gone_at, grace_s)


def unreachable(now: float, gone_at: float | None, remote_progress_s: float) -> bool:
    """A robot elsewhere whose liveliness has been gone for the whole remote deadline: it may come
    back and report until then."""
    return overdue(now, gone_at, remote_progress_s)


def takes_part(heard: bool, present: bool, coming: bool) -> bool:
    """A live robot takes part in a surfacing, and so holds back a restart planned after it, when
    it is coming back before it, or when its data round there was heard (`heard`) and its
    liveliness is still present (`present`). One never heard there by the time the surfacing's
    first repair round was (hung or frozen before it, or too late for peers who stopped waiting at
    their barrier), or whose liveliness is gone (frozen, cut off: whatever it still has to send
    reaches nobody), does not: a newcomer ignores an earlier surfacing's rounds (comms/protocol.py
    `first_epoch`), so nothing is gained by waiting for it, and waiting until the supervisor
    declares it lost could hold the restart past the mission's end."""
    return coming or heard and present


def surfacing_over(t: int, live: set, repaired: set, reached: bool = True, part=None) -> bool:
    """The fleet's mission has reached t and every robot taking part in the surfacing at t has
    published its repair round (nothing of it is left for a newcomer to hear); t = 0 (no surfacing)
    is over. `live` counts a robot still to come back before t (it will take part), so that a fleet
    with nobody running does not count a later surfacing as over before an earlier restart has held
    it; `reached` is the driver's clock (in process, a robot back before its fleet reaches t would
    wait there). `part` (default: `live`) are the live robots that take part in it (`takes_part`):
    once some robot has published its repair round there, only they hold it."""
    if t == 0:
        return True
    if not reached:
        return False
    part = live if part is None else part
    return live <= repaired or bool(repaired) and part <= repaired


def interrupt_due(interrupt_at: int | None, fleet_t: int) -> bool:
    """A faults-file `interrupt` at mission time T stops the mission once the fleet has reached T."""
    return interrupt_at is not None and fleet_t >= interrupt_at


def restart_due(crashed: bool, running: bool, lost: bool, fleet_past: bool) -> bool:
    """A crashed robot comes back once its process has exited and the fleet is past its last
    surfacing at or before the restart time; a lost robot never does."""
    return crashed and not running and not lost and fleet_past


@dataclass
class RobotState:
    """What the supervisor knows of one robot (its current incarnation)."""

    rid: int
    external: bool = False
    inc: int = 0
    spawned: bool = False  # a process of this incarnation was started (always False for external)
    running: bool = False
    spawned_at: float = 0.0
    joined: bool = False  # this incarnation's liveliness token was seen
    progress_at: float = 0.0
    seen_t: int = 0  # mission time of its last data envelope heard
    reported_at: float | None = None
    report: dict | None = None  # this incarnation's report
    exit_code: int | None = None
    crashed: bool = False  # its planned crash happened
    killed_after_report: bool = False
    final_surfaced: bool = False


def accounted(robots: dict, lost: set, pending_restart: set, n_steps: int) -> bool:
    """Every robot has reported (and, if it stopped short of its budget, exited, so that its exit
    says why), was lost, or crashed as planned and is not coming back."""
    for rid, r in robots.items():
        if rid in lost:
            continue
        if r.report is not None:
            if r.report["final_t"] < n_steps and r.spawned and r.running:
                return False
            continue
        if r.crashed and rid not in pending_restart:
            continue
        return False
    return True


def stop_over(running: set, killing: set) -> bool:
    """Stopping is over when no local robot runs any more but those being killed now."""
    return running <= killing


def planned_crash(rid: int, inc: int, code: int | None, last_t: int | None, crash: dict) -> bool:
    """An exit is the faults' planned crash: the first incarnation, SIGKILL, at or after its crash step."""
    return rid in crash and inc == 0 and code == -9 and last_t is not None and last_t >= crash[rid]


def mission_outcome(summary: dict) -> tuple[int, str]:
    """(exit code, one line or '') of a mission from its summary: 130/143 stopped by a signal,
    1 degraded (something unplanned was lost, or the survivors' datasets differ: `agreement`),
    0 as configured (docs/errors.md)."""
    lost = summary.get("lost") or []
    what = "; lost " + ", ".join(_loss_text(x) for x in lost) if lost else ""
    stop = summary.get("stopped_by")
    if stop:
        cut = ", cut short by a second signal" if stop.get("cut_short") else ""
        return STOP_CODES.get(stop["signal"], 1), (f"interrupted by {stop['signal']} at t = {stop.get('t')}{cut}: "
                                                   f"summary.json is marked incomplete{what}")
    differ = disagreement_line(summary.get("agreement"))
    if lost:
        sci = "the survivors' science" if summary.get("metrics") is not None else "no science (no survivor)"
        return 1, f"mission degraded{what}; summary.json has {sci}" + (f"; {differ}" if differ else "")
    if differ:  # exit 0 needs every survivor holding every sample any survivor took
        return 1, f"mission degraded: {differ}; summary.json has the science of their union"
    return 0, ""


def _loss_text(x: dict) -> str:
    at = f" at t = {x['at']}" if x.get("at") is not None else ""
    return f"{x['who']} ({x['reason']}{at}: {x['detail']})"


# ------------------------------------------------------------------------------------- the machine
@dataclass
class Supervisor:
    """One mission's supervision (module docstring). `n_steps` the budget; `deadlines` an
    agents.mission.deadlines.Deadlines (or anything with its attributes); `crash` and `restart`
    the faults' schedule; `surfacings(t)` the surfacing times up to t; `schedule_dead(rid, t)`
    whether rid is scheduled down at t (comms.protocol.Schedule.dead); `reached(t)` whether the
    driver's mission clock has reached t (None: always; a robot process paces itself); `record` whether a
    recorder takes part; `last_t(rid)` the driver's answer to "the mission time of rid's last
    logged step" (None: none), asked only when a verdict needs it; `stopped(rid)` whether rid's
    process is stopped (SIGSTOP)."""

    n_steps: int
    robots_n: int
    deadlines: object
    crash: dict = field(default_factory=dict)
    restart: dict = field(default_factory=dict)
    surfacings: object = None
    schedule_dead: object = None
    reached: object = None
    external: set = field(default_factory=set)
    record: bool = False
    last_t: object = None
    stopped: object = None
    log: object = None
    interrupt_at: int | None = None

    def __post_init__(self):
        self.robots = {rid: RobotState(rid, rid in self.external) for rid in range(self.robots_n)}
        plan = restart_plan(self.crash, self.restart, self.n_steps, self.surfacings or (lambda t: []),
                            self.external)
        self.pending_restart = {r: t2 for r, (t2, _) in plan.items()}
        self.restart_when = {r: w for r, (_, w) in plan.items()}
        self.restarted: dict[int, int] = {}
        self.tokens: set[int] = set()
        self.gone_at: dict[int, float] = {}
        self.lost: dict[int, dict] = {}
        self.recorder_running = False
        self.recorder_token = False
        self.recorder_gone_at: float | None = None
        self.recorder_lost: dict | None = None
        self.repaired_at: dict[int, set[int]] = {}
        self.heard_at: dict[int, set[int]] = {}  # surfacing time -> robots whose data round there was heard
        self.phase = "starting"  # -> running -> (stopping) -> done
        self.started_at = 0.0
        self.stop_began: float | None = None
        self.stop_signal: str | None = None
        self.schedule_dead = self.schedule_dead or (lambda rid, t: False)
        self.reached = self.reached or (lambda t: True)
        self._coming: set[int] = set()  # restarted in this pass, not yet spawned by the driver
        self.last_t = self.last_t or (lambda rid: None)
        self.stopped = self.stopped or (lambda rid: False)
        self.log = self.log or (lambda msg: None)

    # ------------------------------------------------------------------ events
    def begin(self, now: float) -> list:
        """The mission starts: the recorder (if any) and every local robot are spawned."""
        self.started_at = now
        return [Spawn(rid) for rid, r in sorted(self.robots.items()) if not r.external]

    def spawned(self, rid: int, inc: int, now: float) -> None:
        r = self.robots[rid]
        r.inc, r.spawned, r.running, r.spawned_at, r.joined = inc, True, True, now, False
        r.progress_at, r.exit_code, r.report, r.reported_at, r.killed_after_report = now, None, None, None, False
        r.final_surfaced = False

    def recorder_spawned(self) -> None:
        self.recorder_running = True

    def token(self, rid: int, present: bool, now: float) -> None:
        if present:
            self.tokens.add(rid)
            self.gone_at.pop(rid, None)
            r = self.robots[rid]
            r.joined = True
            r.progress_at = now
        else:
            self.tokens.discard(rid)
            self.gone_at[rid] = now

    def recorder_token_event(self, present: bool, now: float) -> None:
        self.recorder_token = present
        self.recorder_gone_at = None if present else now

    def report(self, rid: int, body: dict, now: float) -> None:
        r = self.robots[rid]
        if body.get("inc", 0) != r.inc and not r.external:
            return  # an earlier incarnation's
        r.report, r.reported_at = body, now

    def progressed(self, rid: int, now: float) -> None:
        self.robots[rid].progress_at = now

    def data_seen(self, rid: int, t: int, now: float) -> None:
        r = self.robots[rid]
        r.seen_t = max(r.seen_t, t)
        if r.external:
            r.progress_at = now

    def surfaced(self, rid: int, t: int) -> None:
        """Its data round of the surfacing at t was heard: it takes part in that surfacing."""
        self.heard_at.setdefault(t, set()).add(rid)

    def repair_seen(self, rid: int, t: int) -> None:
        """Its last round of the surfacing at t was heard (at the final one: it is reconciling)."""
        self.repaired_at.setdefault(t, set()).add(rid)
        if t >= self.n_steps:
            self.robots[rid].final_surfaced = True

    def stop(self, signal_name_: str, now: float) -> list:
        """A stop was requested (a signal, or a faults-file `interrupt`): every running robot is
        asked to stop in order; no restart happens any more."""
        if self.phase == "stopping":
            return []
        self.phase, self.stop_began, self.stop_signal = "stopping", now, signal_name_
        self.pending_restart.clear()
        return [Signal(rid, "SIGTERM") for rid, r in sorted(self.robots.items()) if r.running]

    def exited(self, rid: int, code: int | None, now: float, error: str = "") -> list:
        """Robot rid's process exited with `code` (negative: killed by that signal)."""
        r = self.robots[rid]
        r.running, r.exit_code = False, code
        if rid in self.lost or self.phase == "stopping":
            return []
        if r.report is not None:
            if r.report["final_t"] < self.n_steps:  # it stopped early, and nobody asked it to
                return self._lose(rid, "stopped", f"{signal_name(code) if code else 'exit 0'}, before its budget "
                                                  f"was spent", at=r.report["final_t"])
            if code not in (0, None):
                self.log(f"  robot {rid} reported, then ended with {signal_name(code)}: {error}")
            return []
        last_t = self.last_t(rid)
        if planned_crash(rid, r.inc, code, last_t, self.crash):
            r.crashed = True  # the planned crash
            return []
        if self.phase == "starting" and not last_t:  # it never took a step: a failure to start
            return [self._start_failed(f"robot {rid}", code, error)]
        why = signal_name(code)
        if code is not None and code > 0:
            why += f": {error}"
        return self._lose(rid, "died", why, at=self._at(rid, last_t))

    def recorder_exited(self, code: int | None, now: float, error: str = "", stopping: bool = False) -> list:
        self.recorder_running = False
        if stopping or self.recorder_lost is not None:
            return []
        if self.phase == "starting":
            return [self._start_failed("the recorder", code, error)]
        if self.phase == "stopping":
            return []
        why = signal_name(code)
        if code and code > 0:
            why += f": {error}"
        return [self.lose_recorder("died", why)]

    # ------------------------------------------------------------------ the clock
    def tick(self, now: float, starting_detail=None) -> list:
        """The clock: apply every deadline. `starting_detail(rid)` (driver) says why a robot that
        never joined is missing ('not started', 'still starting', its exit and error)."""
        acts: list = []
        if self.phase == "starting":
            acts += self._check_start(now, starting_detail or (lambda who: "not started"))
        if self.phase == "running" and interrupt_due(self.interrupt_at, self.fleet_t()):
            acts += [Stopping("SIGINT", self.fleet_t())] + self.stop("SIGINT", now)
        if self.phase == "running":
            acts += self._check_progress(now)
            acts += self.check_recorder(now)
            acts += self._maybe_restart(now)
        if self.phase == "stopping":
            acts += self._check_stop(now)
            if stop_over({rid for rid, r in self.robots.items() if r.running},
                         {a.rid for a in acts if isinstance(a, Kill)}):
                self.phase = "done"
                acts.append(Finish())
        elif self.phase == "running" and accounted(self.robots, set(self.lost), set(self.pending_restart),
                                                   self.n_steps):
            self.phase = "done"
            acts.append(Finish())
        return acts

    def _check_start(self, now: float, detail) -> list:
        need = {rid for rid in self.robots if not self.schedule_dead(rid, 0)}
        if start_complete(need, self.tokens, self.record, self.recorder_token):
            self.phase = "running"
            for r in self.robots.values():
                r.progress_at = now
            return []
        if not overdue(now, self.started_at, self.deadlines.start_s):
            return []
        parts = []
        for rid in sorted(need - self.tokens):
            if self.robots[rid].external:
                parts.append(f"robot {rid} (--external) never joined")
            else:
                parts.append(f"robot {rid} did not come up ({detail(rid)})")
        if self.record and not self.recorder_token:
            parts.append(f"the recorder did not come up ({detail('recorder')})")
        self.phase = "done"
        return [Fail(f"the fleet was not complete within {fmt_s(self.deadlines.start_s)} "
                     f"(see --start-timeout): {'; '.join(parts)}")]

    def _check_progress(self, now: float) -> list:
        d = self.deadlines
        acts = []
        for rid, r in sorted(self.robots.items()):
            rep = r.report
            if r.external and rep is not None and rep["final_t"] < self.n_steps and rid not in self.lost:
                acts += self._lose(rid, "stopped", "it reported before its budget was spent (stopped where it runs)",
                                   at=rep["final_t"])
            if rid in self.lost or r.crashed or rep is not None:
                if (r.reported_at is not None and r.running and overdue(now, r.reported_at, d.exit_s)
                        and not r.killed_after_report):
                    self.log(f"  robot {rid} did not exit within {fmt_s(d.exit_s)} of its report; killing it")
                    acts.append(Kill(rid))
                    r.killed_after_report = True
                continue
            if r.external:
                if rid not in self.tokens and rid in self.gone_at:
                    if unreachable(now, self.gone_at[rid], d.remote_progress_s):
                        acts += self._lose(rid, "unreachable", f"its Zenoh liveliness has been gone for "
                                                              f"{fmt_s(now - self.gone_at[rid])}", at=r.seen_t)
                else:
                    phase = EPOCHS if r.joined else JOINING
                    silent = hung(now, r.progress_at, phase, d, external=True)
                    if silent is not None:
                        limit, _ = phase_deadline(phase, d, external=True)
                        acts += self._lose(rid, "hung", f"no surfacing heard for {fmt_s(silent)} "
                                                        f"(deadline {fmt_s(limit)})", at=r.seen_t)
                continue
            if not r.running:
                continue  # its exit is an event of its own
            if not r.joined:  # a restarted incarnation that has not declared its token yet
                if overdue(now, r.spawned_at, d.start_s):
                    acts += self._hung(rid, f"did not rejoin within {fmt_s(d.start_s)} of its restart")
                continue
            gone = self.gone_at.get(rid)
            if rid not in self.tokens and lapsed(now, gone):
                acts += self._hung(rid, f"its Zenoh liveliness lapsed {fmt_s(now - gone)} ago while its process kept "
                                        f"running (stopped, or cut off)")
                continue
            if now - r.progress_at <= d.progress_s:
                continue  # silent for less than the shortest deadline but joining's (cheap path)
            last_t = self.last_t(rid)
            phase = robot_phase(True, last_t, self.n_steps, False, r.final_surfaced)
            limit, name = phase_deadline(phase, d)
            if phase == JOINING:  # waiting for its fleet: the start deadline, counted from its spawn
                if overdue(now, r.spawned_at, limit):
                    acts += self._hung(rid, f"still waiting for its fleet {fmt_s(now - r.spawned_at)} after it started "
                                            f"(deadline {fmt_s(limit)})", at=last_t)
            elif hung(now, r.progress_at, phase, d) is not None:
                acts += self._hung(rid, f"no step or surfacing for {fmt_s(now - r.progress_at)} "
                                        f"(deadline {fmt_s(limit)})", at=last_t)
        return acts

    def check_recorder(self, now: float) -> list:
        """The recorder's liveliness gone past the grace while its process runs: hung."""
        if (not self.recorder_running or self.recorder_lost is not None or self.recorder_token
                or self.recorder_gone_at is None):
            return []
        if lapsed(now, self.recorder_gone_at):
            return [self.lose_recorder("hung", f"its Zenoh liveliness lapsed {fmt_s(now - self.recorder_gone_at)} "
                                                f"ago while its process kept running (stopped, or cut off); killed",
                                        kill=True)]
        return []

    def _fleet_past(self, t: int) -> bool:
        """The fleet's surfacing at t is over: a robot coming back before t (restarted, or due to be
        after an earlier surfacing) takes part in it too."""
        coming = self._coming | {r for r in self.pending_restart if self.restart_when[r] < t}
        live = {rid for rid, r in self.robots.items()
                if rid not in self.lost and (r.external or r.running or rid in coming)
                and not self.schedule_dead(rid, t)}
        heard = self.heard_at.get(t, set())
        part = {rid for rid in live if takes_part(rid in heard, rid in self.tokens, rid in coming)}
        return surfacing_over(t, live, self.repaired_at.get(t, set()), self.reached(t), part)

    def _maybe_restart(self, now: float) -> list:
        acts = []
        self._coming = set()
        for rid, t2 in sorted(self.pending_restart.items(), key=lambda kv: (self.restart_when[kv[0]], kv[0])):
            r = self.robots[rid]
            if rid in self.lost:
                del self.pending_restart[rid]
                continue
            if not restart_due(r.crashed, r.running, False, self._fleet_past(self.restart_when[rid])):
                continue
            del self.pending_restart[rid]
            self.log(f"  restarting robot {rid} (crashed at t = {self.crash.get(rid)}, {signal_name(r.exit_code)}) "
                     f"after the fleet's surfacing at t = {self.restart_when[rid]}; it resumes at t = {t2}")
            r.crashed = False
            self.restarted[rid] = t2
            self._coming.add(rid)
            acts.append(Spawn(rid, r.inc + 1))
        self._coming = set()
        return acts

    def _check_stop(self, now: float) -> list:
        """Stopping: a local robot that cannot stop (stopped by SIGSTOP, its liveliness lapsed, or
        still running after the exit deadline) is killed and lost as hung."""
        acts = []
        d = self.deadlines
        for rid, r in sorted(self.robots.items()):
            if not r.running or rid in self.lost or r.report is not None:
                continue
            gone = self.gone_at.get(rid)
            if self.stopped(rid):
                acts += self._hung(rid, "it was stopped (SIGSTOP) and could not stop in order")
            elif rid not in self.tokens and r.joined and lapsed(now, gone):
                acts += self._hung(rid, f"its Zenoh liveliness lapsed {fmt_s(now - gone)} ago while it was stopping")
            elif overdue(now, self.stop_began, d.exit_s):
                acts += self._hung(rid, f"it did not stop within {fmt_s(d.exit_s)} of SIGTERM")
        if overdue(now, self.stop_began, d.exit_s):
            left = [rid for rid, r in sorted(self.robots.items())
                    if r.running and not any(isinstance(a, Kill) and a.rid == rid for a in acts)]
            if left:
                self.log(f"  {', '.join(f'robot {rid}' for rid in left)} did not exit within "
                         f"{fmt_s(d.exit_s)}; killing")
                acts += [Kill(rid) for rid in left]
        return acts

    # ------------------------------------------------------------------ verdicts
    def _start_failed(self, who: str, code: int | None, line: str) -> Fail:
        self.phase = "done"
        if code == 2:
            return Fail(f"{who} failed to start: {line}", refused=True)
        return Fail(f"{who} failed to start ({signal_name(code)}): {line}")

    def _at(self, rid: int, last_t: int | None) -> int:
        """The mission time a verdict names: the robot's last logged step, else its last surfacing heard."""
        return last_t if last_t is not None else self.robots[rid].seen_t

    def _hung(self, rid: int, detail: str, at=-1) -> list:
        at = self.last_t(rid) if at == -1 else at
        return [Kill(rid)] + self._lose(rid, "hung", detail + "; killed", at=self._at(rid, at))

    def _lose(self, rid: int, reason: str, detail: str, at: int | None) -> list:
        assert reason in LOSS_REASONS, reason
        self.lost[rid] = {"at": at, "reason": reason, "detail": detail}
        self.pending_restart.pop(rid, None)
        return [Lost(rid, reason, detail, at)]

    def lose_recorder(self, reason: str, detail: str, kill: bool = False, at: int | None = None) -> LoseRecorder:
        self.recorder_lost = {"at": at, "reason": reason, "detail": detail}
        return LoseRecorder(reason, detail, kill)

    # ------------------------------------------------------------------ what the summary says
    def fleet_t(self) -> int:
        """The furthest mission time heard from any robot (its surfacings' data envelopes)."""
        return max((r.seen_t for r in self.robots.values()), default=0)
