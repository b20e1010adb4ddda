"""The supervisor's rules, one test each, and its state machine fed events by hand (no process,
no clock, no network: agents/mission/supervisor.py); then in-process missions whose faults file
schedules supervision events (hang, kill, freeze, interrupt), driven through the same supervisor on
the logical clock."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from agents.mission import supervisor as sv
from agents.plan.config import MissionConfig
from agents.mission.inprocess import InProcessFleet
from agents.mission.supervisor import (EPOCHS, FINAL_SURFACING, JOINING, RECONCILIATION, REPORTING, Fail, Finish,
                                        Kill, LoseRecorder, Lost, Signal, Spawn, Stopping, Supervisor)
from field.spec import load_field

D = SimpleNamespace(start_s=45.0, progress_s=15.0, exit_s=25.0, remote_progress_s=60.0)


# ------------------------------------------------------------------------------------- the rules
def test_start_complete_needs_every_expected_robot_and_the_recorder():
    assert sv.start_complete({0, 1}, {0, 1}, True, True)
    assert not sv.start_complete({0, 1}, {0}, True, True)
    assert not sv.start_complete({0, 1}, {0, 1}, True, False)
    assert sv.start_complete({0, 1}, {0, 1, 2}, False, False)


def test_the_phase_a_robot_is_in():
    assert sv.robot_phase(False, None, 20, False) == JOINING
    assert sv.robot_phase(True, None, 20, False) == JOINING  # joined, but waiting for its fleet: no step yet
    assert sv.robot_phase(True, 7, 20, False) == EPOCHS
    assert sv.robot_phase(True, 20, 20, False) == FINAL_SURFACING
    assert sv.robot_phase(True, 20, 20, False, final_surfaced=True) == RECONCILIATION
    assert sv.robot_phase(True, 20, 20, True) == REPORTING


def test_each_deadline_belongs_to_its_phase():
    assert sv.phase_deadline(JOINING, D) == (45.0, "start")
    assert sv.phase_deadline(EPOCHS, D) == (15.0, "progress")
    assert sv.phase_deadline(FINAL_SURFACING, D) == (15.0, "progress")
    assert sv.phase_deadline(RECONCILIATION, D) == (15.0, "progress")
    assert sv.phase_deadline(RECONCILIATION, SimpleNamespace(**vars(D), reconcile_s=30.0)) == (30.0, "reconciliation")
    assert sv.phase_deadline(REPORTING, D) == (25.0, "exit")
    assert sv.phase_deadline(EPOCHS, D, external=True) == (60.0, "remote progress")


def test_hung_is_silence_past_the_phases_deadline():
    assert sv.hung(100.0, 80.0, EPOCHS, D) == 20.0
    assert sv.hung(100.0, 90.0, EPOCHS, D) is None
    assert sv.hung(100.0, 80.0, JOINING, D) is None  # 20 s waiting for its fleet is within the start deadline
    assert sv.hung(100.0, 50.0, JOINING, D) == 50.0


def test_lapsed_and_unreachable():
    assert sv.lapsed(10.0, 7.0) and not sv.lapsed(10.0, 9.0) and not sv.lapsed(10.0, None)
    assert sv.unreachable(100.0, 30.0, 60.0) and not sv.unreachable(100.0, 50.0, 60.0)
    assert not sv.unreachable(100.0, None, 60.0)


def test_accounted():
    R = sv.RobotState
    full = {"final_t": 20}
    assert sv.accounted({0: R(0, report=full), 1: R(1)}, {1}, set(), 20)
    assert not sv.accounted({0: R(0, report=full), 1: R(1)}, set(), set(), 20)
    assert sv.accounted({0: R(0, report=full), 1: R(1, crashed=True)}, set(), set(), 20)
    assert not sv.accounted({0: R(0, report=full), 1: R(1, crashed=True)}, set(), {1}, 20)  # it comes back
    # it reported early: its exit must say why first
    assert not sv.accounted({0: R(0, report={"final_t": 5}, spawned=True, running=True)}, set(), set(), 20)
    assert sv.accounted({0: R(0, report={"final_t": 5}, spawned=True, running=False)}, set(), set(), 20)


def test_restart_plan_and_restart_due():
    plan = sv.restart_plan({1: 7, 2: 3}, {1: 12, 2: 40}, 20, lambda t: [s for s in (5, 10, 15, 20) if s <= t])
    assert plan == {1: (12, 10)}  # robot 2's restart is past the budget
    assert sv.restart_plan({1: 7}, {1: 12}, 20, lambda t: [], external={1}) == {}
    assert sv.restart_plan({1: 2}, {1: 4}, 20, lambda t: [s for s in (5,) if s <= t]) == {1: (4, 0)}
    assert sv.restart_due(True, False, False, True)
    assert not sv.restart_due(True, True, False, True)  # its crashed process has not exited yet
    assert not sv.restart_due(True, False, False, False)  # the fleet is not past its surfacing yet
    assert not sv.restart_due(True, False, True, True)


def test_surfacing_over_and_planned_crash():
    assert sv.surfacing_over(0, {0, 1}, set())
    assert sv.surfacing_over(10, {0, 1}, {0, 1, 2}) and not sv.surfacing_over(10, {0, 1}, {0})
    assert sv.surfacing_over(10, set(), set())  # nobody left to hold it
    assert not sv.surfacing_over(10, set(), set(), reached=False)  # the driver's clock is not there yet
    assert sv.planned_crash(1, 0, -9, 7, {1: 7})
    assert not sv.planned_crash(1, 0, -9, 6, {1: 7})  # killed before its crash step: not the plan
    assert not sv.planned_crash(1, 1, -9, 9, {1: 7})  # a later incarnation never crashes as planned
    assert not sv.planned_crash(1, 0, 1, 7, {1: 7})


def test_who_takes_part_in_a_surfacing_and_holds_it():
    assert sv.takes_part(True, True, False)
    assert not sv.takes_part(False, True, False)  # never heard there: hung before it, or too late
    assert not sv.takes_part(True, False, False)  # heard, but its liveliness is gone (frozen, cut off)
    assert sv.takes_part(False, False, True)  # coming back before it
    # robot 2 was not heard by the time robots 0 and 1 sent their repair rounds: it holds nothing
    assert sv.surfacing_over(10, {0, 1, 2}, {0, 1}, part={0, 1})
    assert not sv.surfacing_over(10, {0, 1, 2}, {0}, part={0, 1})
    assert not sv.surfacing_over(10, {0, 1, 2}, set(), part=set())  # nobody has ended it yet


def test_a_restart_is_not_held_back_by_a_peer_frozen_or_hung_before_the_surfacing():
    """Robot 1 crashed, due back after the surfacing at t = 10; robot 2 froze (its liveliness
    gone) after being heard there, robot 3 hung before it (never heard). Once robot 0 has sent its
    repair round the restart is due, long before either is declared lost."""
    sup, _ = robot_1_crashed(4)
    for rid in (0, 2):
        sup.surfaced(rid, 10)
    sup.token(2, False, 9.0)
    assert sup.tick(9.0) == []  # nobody has ended the surfacing yet
    sup.repair_seen(0, 10)
    assert sup.tick(9.5) == [Spawn(1, 1)] and not sup.lost


def test_a_peer_heard_at_the_surfacing_holds_a_restart_until_its_repair_round():
    sup, _ = robot_1_crashed(3)
    for rid in (0, 2):
        sup.surfaced(rid, 10)
    sup.repair_seen(0, 10)
    assert sup.tick(9.0) == []
    sup.repair_seen(2, 10)
    assert sup.tick(9.5) == [Spawn(1, 1)]


def test_stop_over_and_interrupt_due():
    assert sv.stop_over(set(), set()) and sv.stop_over({1}, {1}) and not sv.stop_over({0, 1}, {1})
    assert sv.interrupt_due(12, 12) and not sv.interrupt_due(12, 11) and not sv.interrupt_due(None, 99)


def test_mission_outcome_exit_codes():
    assert sv.mission_outcome({}) == (0, "")
    code, line = sv.mission_outcome({"lost": [{"who": "robot 1", "reason": "hung", "at": 3, "detail": "x"}],
                                     "metrics": {}})
    assert code == 1 and "robot 1 (hung at t = 3: x)" in line
    assert sv.mission_outcome({"stopped_by": {"signal": "SIGINT", "t": 4}})[0] == 130
    assert sv.mission_outcome({"stopped_by": {"signal": "SIGTERM", "t": 4}})[0] == 143


# ------------------------------------------------------------------------------------- the machine
def machine(n=2, **kw) -> tuple[Supervisor, dict]:
    last = {}
    sup = Supervisor(20, n, D, surfacings=lambda t: [s for s in (5, 10, 15, 20) if s <= t], last_t=last.get, **kw)
    for a in sup.begin(0.0):
        sup.spawned(a.rid, a.inc, 0.0)
    return sup, last


def join_all(sup, now=1.0):
    for rid in sup.robots:
        sup.token(rid, True, now)
    assert sup.tick(now) == [] and sup.phase == "running"


def robot_1_crashed(n: int):
    """n robots joined; robot 1 took its planned crash at t = 7 (due back at t = 12) and its
    process exited at 8.0 s: the supervisor and what it did about the exit."""
    sup, last = machine(n=n, crash={1: 7}, restart={1: 12})
    join_all(sup)
    last[1] = 7
    return sup, sup.exited(1, -9, 8.0)


def test_a_robot_waiting_for_its_fleet_is_governed_by_the_start_deadline():
    """Joined (its token is up) but no step logged: 30 s of silence is within the start deadline
    (45 s), not past the progress deadline (15 s); past 45 s from its spawn it is hung."""
    sup, last = machine()
    join_all(sup)
    last[0] = 3
    assert sup.tick(30.0) == [Kill(0), Lost(0, "hung", "no step or surfacing for 29 s (deadline 15 s); killed", 3)]
    assert sup.tick(40.0) == []  # robot 1, still joining
    acts = sup.tick(46.0)
    assert acts[0] == Kill(1) and acts[1].reason == "hung" and "waiting for its fleet" in acts[1].detail
    assert "deadline 45 s" in acts[1].detail


def test_a_fleet_not_complete_within_the_start_deadline_fails_naming_who():
    sup, _ = machine(external={1})
    sup.token(0, True, 1.0)
    assert sup.tick(10.0) == []
    (f,) = sup.tick(50.0)
    assert isinstance(f, Fail) and "robot 1 (--external) never joined" in f.message and not f.refused


def test_an_exit_before_the_first_step_fails_the_start():
    sup, _ = machine()
    (f,) = sup.exited(0, 2, 1.0, error="bad field")
    assert f == Fail("robot 0 failed to start: bad field", refused=True)


def test_a_planned_crash_then_its_restart_after_the_fleets_surfacing():
    sup, acted = robot_1_crashed(3)
    assert acted == [] and sup.robots[1].crashed
    assert sup.tick(9.0) == []  # the surfacing at t = 10 is not over
    sup.surfaced(0, 10)
    sup.surfaced(2, 10)
    sup.repair_seen(0, 10)
    assert sup.tick(9.5) == []
    sup.repair_seen(2, 10)
    assert sup.tick(10.0) == [Spawn(1, 1)] and sup.restarted == {1: 12}
    sup.spawned(1, 1, 10.0)
    for rid in (0, 1, 2):
        sup.report(rid, {"final_t": 20, "inc": 1 if rid == 1 else 0}, 20.0)
    assert sup.tick(20.0) == [Finish()]


def crash_all(sup, last, crash):
    for rid, t in sorted(crash.items(), key=lambda kv: kv[1]):
        last[rid] = t
        sup.exited(rid, -9, float(t))


def test_with_nobody_running_a_later_restart_waits_for_the_surfacing_an_earlier_one_holds():
    """Everybody down (robots 1-3 at t = 2, robot 0 at t = 12); robot 0 is back after the
    surfacing at t = 10 (restart 13), robot 3 after the one at t = 15 (restart 16). With nobody
    running, the surfacing at 15 is not over just because nobody is there: robot 0, coming back
    first, holds it; robot 3 comes back once it has (otherwise it would be back before the surfacing
    it is planned after, and join it)."""
    crash = {0: 12, 1: 2, 2: 2, 3: 2}
    sup, last = machine(n=4, crash=crash, restart={0: 13, 3: 16})
    join_all(sup)
    crash_all(sup, last, crash)
    assert sup.tick(13.0) == [Spawn(0, 1)]
    sup.spawned(0, 1, 13.0)
    assert sup.tick(14.0) == []
    sup.repair_seen(0, 15)
    assert sup.tick(15.0) == [Spawn(3, 1)] and sup.restarted == {0: 13, 3: 16}


def test_with_nobody_running_a_restart_waits_for_the_drivers_clock():
    """Everybody down at t = 1 and only robot 3 back (restart 12, after the surfacing at t = 10):
    nobody will hold that surfacing, but in process a robot back before the loop reaches it would
    wait there in its joining phase (and be taken for hung), so it comes back once the driver's
    clock has reached it."""
    crash = {0: 1, 1: 1, 2: 1, 3: 1}
    clock = {"t": 1}
    sup, last = machine(n=4, crash=crash, restart={3: 12}, reached=lambda t: clock["t"] >= t)
    join_all(sup)
    crash_all(sup, last, crash)
    assert sup.tick(2.0) == []
    clock["t"] = 10
    assert sup.tick(10.0) == [Spawn(3, 1)]


def test_an_unplanned_death_and_a_reporter_that_does_not_exit():
    sup, last = machine()
    join_all(sup)
    last[1] = 4
    assert sup.exited(1, -9, 5.0) == [Lost(1, "died", "killed by SIGKILL", 4)]
    sup.report(0, {"final_t": 20, "inc": 0}, 6.0)
    assert sup.tick(6.0) == [Finish()]
    sup2, _ = machine(n=1)
    join_all(sup2)
    sup2.report(0, {"final_t": 20, "inc": 0}, 6.0)
    sup2.tick(6.0)
    assert Kill(0) in Supervisor.tick(sup2, 40.0) or sup2.phase == "done"


def test_an_early_report_is_lost_as_stopped_once_it_exits():
    sup, _ = machine(n=1)
    join_all(sup)
    sup.report(0, {"final_t": 9, "inc": 0}, 5.0)
    assert sup.tick(5.0) == []  # waiting for its exit to say why
    assert sup.exited(0, 143, 6.0) == [Lost(0, "stopped", "exit 143 (SIGTERM), before its budget was spent", 9)]
    assert sup.tick(6.0) == [Finish()]


def test_a_lapsed_liveliness_while_running_is_hung_and_the_recorder_too():
    sup, last = machine(record=True)
    sup.recorder_spawned()
    sup.recorder_token_event(True, 0.5)
    join_all(sup)
    sup.token(1, False, 3.0)
    last[1] = 6
    assert sup.tick(4.0) == []
    acts = sup.tick(5.5)
    assert acts[0] == Kill(1) and acts[1].reason == "hung" and "liveliness lapsed" in acts[1].detail
    sup.recorder_token_event(False, 6.0)
    (r,) = [a for a in sup.tick(8.5) if isinstance(a, LoseRecorder)]
    assert r.kill and r.reason == "hung"


def test_an_external_robot_gone_past_the_remote_deadline_is_unreachable():
    sup, last = machine(external={1})
    join_all(sup)
    sup.data_seen(1, 10, 2.0)
    sup.token(1, False, 3.0)
    last[0] = 12
    sup.progressed(0, 59.0)
    assert sup.tick(60.0) == []
    sup.progressed(0, 63.0)
    assert sup.tick(64.0) == [Lost(1, "unreachable", "its Zenoh liveliness has been gone for 61 s", 10)]


def test_a_stop_signals_every_robot_and_kills_what_cannot_stop():
    sup, last = machine(stopped=lambda rid: rid == 1)
    join_all(sup)
    last[1] = 5
    assert sup.stop("SIGINT", 2.0) == [Signal(0, "SIGTERM"), Signal(1, "SIGTERM")]
    sup.report(0, {"final_t": 5, "inc": 0}, 2.5)
    assert sup.exited(0, 130, 2.6) == []
    acts = sup.tick(3.0)
    assert acts[:2] == [Kill(1), Lost(1, "hung", "it was stopped (SIGSTOP) and could not stop in order; killed", 5)]
    assert acts[-1] == Finish()


def test_an_interrupt_in_the_faults_stops_once_the_fleet_reaches_it():
    sup, _ = machine(interrupt_at=10)
    join_all(sup)
    sup.data_seen(0, 5, 2.0)
    assert sup.tick(2.0) == []
    sup.data_seen(1, 10, 3.0)
    assert sup.tick(3.0)[:3] == [Stopping("SIGINT", 10), Signal(0, "SIGTERM"), Signal(1, "SIGTERM")]


# ------------------------------------------------------------------------------------- in process
FLEET = dict(robots=3, budget=20, epoch_steps=5, iterations=5, grid_n=20, seed=3)


def run_in_process(supervision) -> dict:
    cfg = MissionConfig(**FLEET, faults={"supervision": supervision}).validated()
    summary = InProcessFleet(cfg, load_field(cfg.field)).run(curves=False)
    summary["exit_code"] = sv.mission_outcome(summary)[0]
    return summary


def verdicts(s: dict) -> dict:
    """What both worlds must agree on: the exit code, who was lost, why and at what mission time."""
    return {"exit": s["exit_code"], "lost": [(x["id"], x["reason"], x["at"]) for x in s["lost"]],
            "stopped": (s.get("stopped_by") or {}).get("signal")}


#: (supervision entries, the verdicts both worlds give); tests/test_supervision.py runs the same
#: schedules with real processes
SCHEDULES = [
    ([{"event": "hang", "robot": 1, "t": 7}], {"exit": 1, "lost": [(1, "hung", 7)], "stopped": None}),
    ([{"event": "kill", "robot": 2, "t": 12}], {"exit": 1, "lost": [(2, "died", 12)], "stopped": None}),
    ([{"event": "freeze", "robot": 0, "t": 9}], {"exit": 1, "lost": [(0, "hung", 9)], "stopped": None}),
    ([{"event": "interrupt", "t": 10}], {"exit": 130, "lost": [], "stopped": "SIGINT"}),
]


@pytest.mark.parametrize("entries,want", SCHEDULES, ids=[e[0]["event"] for e, _ in SCHEDULES])
def test_supervision_events_in_process(entries, want):
    s = run_in_process(entries)
    assert verdicts(s) == want
    survivors = [r for r in s["robots"] if r["alive"]]
    assert survivors and len({r["dataset_digest"] for r in survivors}) == 1  # the survivors agree
    if want["stopped"]:
        assert not s["complete"] and s["stopped_by"]["t"] == 10
    else:
        lost = want["lost"][0][0]
        assert s["robots"][lost]["lost_reason"] == want["lost"][0][1] and not s["robots"][lost]["alive"]
        assert all(r["last_t"] == FLEET["budget"] for r in survivors)


def test_a_restarted_robot_waiting_for_its_restart_time_is_not_hung_in_process():
    """Back after the fleet's surfacing at t = 5, robot 1 takes no step until t = 9 (its restart
    time): its joining phase, governed by the start deadline; it restarts, nobody is lost."""
    cfg = MissionConfig(**FLEET, faults={"crash": {"1": 3}, "restart": {"1": 9}}).validated()
    s = InProcessFleet(cfg, load_field(cfg.field)).run(curves=False)
    assert s["lost"] == [] and s["robots"][1]["restarted_at"] == 9 and sv.mission_outcome(s)[0] == 0


#: restarts at the end of the budget with the fleet all down (4 robots, epochs of 2, the
#: boustrophedon): (budget, crash, restart, {robot: restarted_at})
LATE_RESTARTS = [
    # robot 0 back after the surfacing at 18, robot 3 after robot 0 has held the one at 20
    (21, {"0": 18, "1": 1, "2": 1, "3": 1}, {"0": 19, "3": 20}, {0: 19, 3: 20}),
    # everybody down at 1; robot 3 back alone once the loop has reached the surfacing at 4
    (5, {"0": 1, "1": 1, "2": 1, "3": 1}, {"3": 4}, {3: 4}),
]


@pytest.mark.parametrize("budget,crash,restart,back", LATE_RESTARTS, ids=["two-restarts-in-turn", "alone-at-the-end"])
def test_restarts_with_the_fleet_all_down_in_process(budget, crash, restart, back):
    cfg = MissionConfig(robots=4, budget=budget, epoch_steps=2, planner="bst", partition="none", grid_n=10, seed=0,
                        faults={"crash": crash, "restart": restart}).validated()
    s = InProcessFleet(cfg, load_field(cfg.field)).run(curves=False)
    assert s["lost"] == [] and sv.mission_outcome(s)[0] == 0
    assert {r["id"]: r["restarted_at"] for r in s["robots"] if r.get("restarted_at") is not None} == back
    survivors = [r for r in s["robots"] if r["alive"]]
    assert [r["id"] for r in survivors] == sorted(back) and len({r["dataset_digest"] for r in survivors}) == 1


def test_an_event_before_joining_is_refused_in_process_and_an_interrupt_needs_a_step():
    """A robot's entry at t = 0 keeps a robot process from joining (tests/test_supervision.py);
    in memory every robot joins at once, so it is refused there, never ignored."""
    from agents.plan.config import ConfigError
    from comms.faults import FaultConfigError, faults_from_dict

    cfg = MissionConfig(**FLEET, faults={"supervision": [{"event": "freeze", "robot": 1, "t": 0}]}).validated()
    with pytest.raises(ConfigError, match="robot 1's freeze at t = 0 .* needs robot processes"):
        InProcessFleet(cfg, load_field(cfg.field))
    with pytest.raises(FaultConfigError, match="t"):
        faults_from_dict({"supervision": [{"event": "interrupt", "t": 0}]})
