"""Deterministic simulation testing of the surfacing protocol.

Hypothesis draws random fleets (2 to 8 robots, budgets up to 30, epochs of 2 to 6 steps, the
boustrophedon planner on a small grid, so a schedule costs milliseconds) and random fault
schedules (per-link dropout, bursts, partitions and blackouts over random surfacings, delays,
range limits, crashes with and without restart, stalls; at least one robot that lives to the
end). The edges are drawn too: faults at the first surfacing and at a restart's join, and, in
half the schedules (`faulty_final = true`), at the final surfacing itself, which the
reconciliation after it (the `sync` round) must make good; a stall may fall on the final
surfacing in any schedule. Byte budgets too, in half the schedules (`[bandwidth]`: 20 bytes to
8 KiB a link and surfacing, below one sample's 27 bytes included, per-link overrides, and `after`
in half of those), with a random send order and wire format. And supervision events (the faults
file's `[[supervision]]`, in half the schedules, beside crashes and restarts): one or two robots without a
crash killed, hung or frozen after a random step, found by the same supervisor as robot processes are (on the
logical clock), and, in a quarter of the schedules, an `interrupt` (a stop requested at a random
step). Each runs in process: the real robot
nodes, protocol, decoder and fault decisions over the in-memory network, with logical deadlines.
Checked, for every schedule:

- termination: every round of every surfacing ends (the network raises if one cannot) and the
  mission reports;
- no sample lost: after the final surfacing every survivor holds exactly the samples the
  survivors took (a restarted robot's included: it recovers its own from its log) and every
  sample any survivor ever merged (what the dead had delivered to the living), value for value
  as measured;
- agreement: the survivors' datasets (and digests) are equal, and every survivor's reconciliation
  completed (nobody gave up at its deadline: in memory no peer is away for good, unless a
  supervision event lost one, which the supervisor may declare lost only after the survivors
  stopped waiting for it);
- with an interrupt, the stop instead (`check_stop`, docs/errors.md): stopped by SIGINT at or
  after its time (exit 130), every survivor's report holding its own samples and never past the
  stop, and the union of the reports losing nothing any survivor took or merged;
- with a budget kept after the mission (`after = true`) the last two give way to: no sample is
  lost to everyone (the survivors' union is still all of the above), and each survivor's
  `undelivered` (summary.json's rule) names exactly what it lacks of it;
- have-vectors never go back within an incarnation;
- a data message carries only its sender's own samples, exactly those above its send floor that
  some expected peer's acks do not show it holds (in its send order), and a repair message only samples that an addressee's last ack (this
  surfacing) lacked; under a budget an ack keeps within the room its data message reserved.

Runs repeat (`derandomize=True`). A failing schedule prints the `hotspot run --in-process`
command, with its faults file written beside it, that replays it exactly.
"""

import json
import os
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agents.plan.config import MissionConfig, n_surfacings
from agents.mission.inprocess import InProcessFleet
from agents.mission.supervisor import mission_outcome
from agents.results.summary import undelivered
from comms.faults import faults_from_dict, to_toml
from comms.holdings import Holdings
from comms.codec import decode
from comms.sizes import ack_bound
from comms.spec import WIRES
from comms.send_order import ORDERS
from field.spec import load_field

SCHEDULES = int(os.environ.get("HOTSPOT_DST_SCHEDULES", "1000"))
GRID = 10


@st.composite
def schedules(draw):
    n = draw(st.integers(2, 8))
    epoch = draw(st.integers(2, 6))
    budget = draw(st.integers(epoch, 30))
    # the boustrophedon ignores cells: no partition to compute (tests/test_faults_e2e.py has them)
    cfg = dict(robots=n, epoch_steps=epoch, budget=budget, seed=draw(st.integers(0, 2**20)), planner="bst",
               partition="none", grid_n=GRID, mission="m-dst")
    n_surf = n_surfacings(MissionConfig(**cfg).validated())
    # the edges too: the first surfacing (the fleet's first exchange), a restart's join, and,
    # with faulty_final, the final surfacing and its reconciliation
    f = {"faulty_final": draw(st.booleans())}
    inner = list(range(1, n_surf + 1 if f["faulty_final"] else n_surf))
    robots = st.integers(0, n - 1)
    if draw(st.booleans()):
        links = draw(st.dictionaries(st.tuples(robots, robots).filter(lambda l: l[0] != l[1]),
                                     st.floats(0, 1), max_size=4))
        f["dropout"] = {"p": draw(st.floats(0, 0.9)), "links": {f"{i}->{j}": p for (i, j), p in links.items()}}
    if draw(st.booleans()):
        f["burst"] = {"p_gb": draw(st.floats(0, 1)), "p_bg": draw(st.floats(0.05, 1)),
                      "loss_good": draw(st.floats(0, 0.3)), "loss_bad": draw(st.floats(0.5, 1))}
    if inner and draw(st.booleans()):
        parts = []
        for _ in range(draw(st.integers(1, 2))):
            a = draw(st.sampled_from(inner))
            b = draw(st.sampled_from([e for e in inner if e >= a]))
            k = draw(st.integers(2, 3))
            label = draw(st.lists(st.integers(0, k), min_size=n, max_size=n))  # label k: in no group
            groups = [[r for r in range(n) if label[r] == g] for g in range(k)]
            parts.append({"groups": [g for g in groups if g] or [[0]], "epochs": [a, b]})
        f["partitions"] = parts
    if inner and draw(st.booleans()):
        f["blackout"] = {str(r): (sorted(draw(st.sets(st.sampled_from(inner), min_size=1)))
                                  if draw(st.booleans()) else draw(st.floats(0, 0.6)))
                         for r in draw(st.sets(robots, min_size=1, max_size=n))}
    if draw(st.booleans()):
        f["delay"] = {"k": draw(st.integers(1, 3)), "p": draw(st.floats(0, 1))}
    if draw(st.booleans()):
        f["range"] = draw(st.floats(0.5, 40))
    steps = MissionConfig(**cfg).validated().n_steps
    crashers = draw(st.sets(robots, max_size=n))
    crash, restart = {}, {}
    for r in sorted(crashers):
        crash[str(r)] = draw(st.integers(1, steps))
        if crash[str(r)] < steps - 1 and draw(st.booleans()):
            restart[str(r)] = draw(st.integers(crash[str(r)] + 1, steps - 1))
    # supervision events (the faults file's [[supervision]]): a robot without a crash killed,
    # hung or frozen after a step, so that the supervisor, not the schedule, finds it gone
    others = [r for r in range(n) if str(r) not in crash]
    sup = []
    if others and draw(st.booleans()):
        for r in sorted(draw(st.sets(st.sampled_from(others), min_size=1, max_size=2))):
            sup.append({"event": draw(st.sampled_from(("kill", "hang", "freeze"))), "robot": r,
                        "t": draw(st.integers(1, steps))})
    dead_for_good = [r for r in crash if r not in restart]
    if len(dead_for_good) + len(sup) >= n:  # somebody must live to report
        if sup:
            sup.pop()
        else:
            del crash[dead_for_good[0]]
    if crash:
        f["crash"], f["restart"] = crash, restart
    if draw(st.integers(0, 3)) == 0:  # a stop requested mid-mission (or at its last step)
        sup.append({"event": "interrupt", "t": draw(st.integers(1, steps))})
    if sup:
        f["supervision"] = sup
    if draw(st.booleans()):  # a byte budget, down to less than one sample
        bw = {"bytes": draw(st.integers(20, 8192)), "after": draw(st.booleans())}
        links = draw(st.dictionaries(st.tuples(robots, robots).filter(lambda l: l[0] != l[1]),
                                     st.integers(20, 8192), max_size=3))
        if links:
            bw["links"] = {f"{i}->{j}": b for (i, j), b in links.items()}
        f["bandwidth"] = bw
    cfg["send_order"] = draw(st.sampled_from(ORDERS))
    cfg["wire"] = draw(st.sampled_from(WIRES))
    if draw(st.booleans()):  # a stall is a real fault: at the final surfacing too, always
        every = list(range(1, n_surf + 1))
        f["stall"] = {str(r): sorted(draw(st.sets(st.sampled_from(every), min_size=1, max_size=2)))
                      for r in draw(st.sets(robots, min_size=1, max_size=2))}
    cfg["faults"] = faults_from_dict(f).to_dict()
    return cfg


class Observer:
    """A tap on the in-memory network: checks every data and repair message against its
    sender's protocol state at the moment it is published."""

    def __init__(self, cfg, box):
        self.cfg, self.box = cfg, box
        self.fleet = None
        self.problems: list[str] = []
        self.data: dict[tuple[int, int, int], object] = {}  # (sender, inc, epoch) -> its data envelope

    def alive(self, key, present):
        pass

    def message(self, key_expr, raw):
        env = decode(raw, mission=self.cfg.mission, robots=self.cfg.robots, bounds=self.box, t_max=self.cfg.n_steps)
        assert not hasattr(env, "reason"), f"a robot published an invalid envelope: {env}"
        if env.type == "data":
            self.data[(env.sender, env.inc, env.body.epoch)] = env
        bw = self.cfg.fault_config.bandwidth
        if env.type == "ack" and bw is not None:
            # under a budget an ack keeps to the room its data message left for it (runs trimmed)
            data = self.data.get((env.sender, env.inc, env.body.epoch))
            if (data is not None and (bw.after or not data.body.final)
                    and len(raw) > ack_bound(data, self.cfg.robots)):
                self.problems.append(f"robot {env.sender}'s ack at surfacing {env.body.epoch} is {len(raw)} "
                                     f"bytes, more than the {ack_bound(data, self.cfg.robots)} reserved for it")
        if env.type not in ("data", "repair", "sync"):
            return
        p = self.fleet.nodes[env.sender].protocol
        ids = [(s[0], s[1]) for s in env.body.samples]
        if env.type == "data":
            held_by_all = {s for s in p.held.get(p.me, ()) if p.data_known and all(
                h.holds(p.me, s) for h in p.data_known.values())}
            want = [(p.me, s) for s in sorted(p.held.get(p.me, ())) if s > p.floor and s not in held_by_all]
            if sorted(ids) != want or ids != [(p.me, s) for s in p.sent_own]:
                self.problems.append(f"robot {p.me}'s data at surfacing {p.epoch} carries {ids}, not its own "
                                     f"samples above its floor {p.floor} that a peer lacks ({want})")
        else:  # a repair, or a sync's repairs: only what an addressee's last ack (or sync) lacked
            for o, s in ids:
                if not any(o != j and not p.heard[j].holds(o, s) for j in env.body.to):
                    self.problems.append(f"robot {p.me}'s {env.type} at surfacing {p.epoch} sends ({o}, {s}), which "
                                         f"no addressee {env.body.to} lacked by its last ack")
        if env.type == "sync" and Holdings.from_wire(env.body.have).merged(mine := p.holdings()) != mine:
            self.problems.append(f"robot {p.me}'s sync says it holds {env.body.have}, more than it holds")

    def close(self):
        return {}


def run_schedule(cfg_kw: dict, field) -> None:
    cfg = MissionConfig(**cfg_kw).validated()
    obs = Observer(cfg, field.box)
    fleet = InProcessFleet(cfg, field, tap=obs)
    obs.fleet = fleet
    taken: dict[tuple[int, int], tuple] = {}  # every sample measured, as measured
    merged: dict[tuple[int, int], set] = {}  # (rid, inc) -> every identity it ever held
    have_seen: dict[tuple[int, int], dict] = {}  # (rid, inc) -> its last have-vector
    problems = obs.problems
    fleet.start()
    for t in range(1, cfg.n_steps + 1):
        if fleet.interrupted:  # as InProcessFleet.run: a stop ends the loop at the step reached
            break
        fleet.t_reached = t  # as InProcessFleet.run: the step reached (report() asks)
        for node, rec in fleet.step(t):
            taken[(node.rid, rec["seq"])] = (rec["t"], *rec["pos"], rec["measurement"])
        fleet.surface(t)
        for rid, node in fleet.nodes.items():
            key = (rid, node.inc)
            merged.setdefault(key, set()).update(node.robot.samples)
            prev = have_seen.get(key, {})
            if any(node.protocol.have.get(o, -1) < h for o, h in prev.items()):
                problems.append(f"robot {rid}'s have-vector went back at t = {t}: {prev} -> {node.protocol.have}")
            have_seen[key] = dict(node.protocol.have)
            if node.protocol.have != node.robot.have:
                problems.append(f"robot {rid}'s protocol index and its dataset disagree at t = {t}")
    survivors = sorted(r for r in fleet.nodes if r not in fleet.stuck)  # hung or frozen ones never report
    if not survivors and fleet.interrupted:  # a stop ends the restarts: it may leave nobody
        fleet.report()
        fleet.close()
        if fleet.sup.phase != "done" or mission_outcome({"stopped_by": fleet.stopped_by(), "lost": []})[0] != 130:
            raise AssertionError(f"a stop that left nobody did not end the mission with 130\n{replay_command(cfg)}")
        return
    assert survivors, "the schedule left nobody to report"
    incs = {r: fleet.nodes[r].inc for r in survivors}
    reports = fleet.report()
    fleet.close()
    assert sorted(reports) == survivors
    finals = {rid: {(o, s): (tt, x, y, v) for o, s, tt, x, y, v in reports[rid]["samples"]} for rid in survivors}
    # what a survivor's last incarnation ever held (an earlier incarnation's merges died with it)
    expected_ids = set().union(*(merged[(r, incs[r])] for r in survivors))
    expected_ids |= {k for k in taken if k[0] in survivors}
    kept_after = cfg.fault_config.bandwidth is not None and cfg.fault_config.bandwidth.after
    stop_at = cfg.fault_config.interrupt_at
    if stop_at is not None or fleet.interrupted:
        check_stop(cfg, fleet, reports, finals, expected_ids, taken, problems)
    elif kept_after:  # the reconciliation was budgeted: nothing lost to all, and what each lacks named
        union = set().union(*(set(finals[r]) for r in survivors))
        if union != expected_ids:
            problems.append(f"samples lost to every survivor: {sorted(expected_ids - union)[:8]}")
        for rid in survivors:
            named = {(int(o), s) for o, runs in undelivered(set(finals[rid]), union).items()
                     for a, b in runs for s in range(a, b + 1)}
            if named != expected_ids - set(finals[rid]):
                problems.append(f"robot {rid}'s undelivered does not name what it lacks")
    for rid in survivors if stop_at is None else ():
        got = finals[rid]
        if kept_after:
            if not set(got) <= expected_ids:
                problems.append(f"robot {rid} holds samples nobody took: {sorted(set(got) - expected_ids)[:8]}")
        elif set(got) != expected_ids:
            problems.append(f"robot {rid} ends with {len(got)} samples; missing {sorted(expected_ids - set(got))[:8]}, "
                            f"extra {sorted(set(got) - expected_ids)[:8]}")
        wrong = [k for k, v in got.items() if taken.get(k) != v]
        if wrong:
            problems.append(f"robot {rid} holds samples that differ from what was measured: {wrong[:5]}")
    if stop_at is None and not kept_after and len({reports[r]["dataset_digest"] for r in survivors}) != 1:
        problems.append("the survivors' dataset digests differ")
    # reconciled, not given up on: nobody is away for good (unless supervision lost one: a hung
    # robot may be declared lost only after the survivors gave up waiting for it)
    for rid in survivors if not (kept_after or cfg.fault_config.supervision) else ():
        info = fleet.nodes[rid].last_surfaced.info.get("sync")
        if len(survivors) > 1 and not (info and info["complete"]):
            problems.append(f"robot {rid}'s reconciliation did not complete: {info}")
    if problems:
        raise AssertionError("\n".join(problems[:10]) + "\n" + replay_command(cfg))


def check_stop(cfg, fleet, reports, finals, expected_ids, taken, problems) -> None:
    """A stop requested mid-mission (docs/errors.md, 130): the mission stops once the fleet has
    reached the interrupt's time, after that step (in process), summary.json says
    `stopped_by` SIGINT at the step reached and the exit is 130; every survivor reported what it
    held there, its own samples all included, so the union of the reports (the summary's
    science) loses nothing any survivor took or merged; the survivors may differ (stopped between
    surfacings)."""
    stop_at = cfg.fault_config.interrupt_at
    stopped = fleet.stopped_by()
    if stopped is None or stop_at is None:
        problems.append(f"an interrupt at t = {stop_at}, but the mission stopped by {stopped}")
        return
    code, _ = mission_outcome({"stopped_by": stopped, "lost": []})
    if code != 130 or stopped["t"] < stop_at:
        problems.append(f"the interrupt at t = {stop_at} stopped the mission at t = {stopped['t']}, exit {code}")
    union = set().union(*(set(f) for f in finals.values()))
    if union != expected_ids:
        problems.append(f"samples lost to the stop's union: {sorted(expected_ids - union)[:8]}, "
                        f"extra {sorted(union - expected_ids)[:8]}")
    for rid, got in finals.items():
        own = {k for k in taken if k[0] == rid}
        if not own <= set(got):
            problems.append(f"robot {rid} stopped without its own samples {sorted(own - set(got))[:8]}")
        if reports[rid]["final_t"] > max(stopped["t"], fleet.restarted.get(rid, 0)):
            problems.append(f"robot {rid} reported t = {reports[rid]['final_t']}, past the stop at {stopped['t']}")
        wrong = [k for k, v in got.items() if taken.get(k) != v]
        if wrong:
            problems.append(f"robot {rid} holds samples that differ from what was measured: {wrong[:5]}")


def replay_command(cfg: MissionConfig) -> str:
    """The command that replays this schedule, its faults file written beside it."""
    d = Path(tempfile.mkdtemp(prefix="hotspot-dst-"))
    faults = d / "faults.toml"
    faults.write_text(to_toml(cfg.fault_config))
    return (f"replay: hotspot run --in-process --robots {cfg.robots} --budget {cfg.budget} --epoch-steps "
            f"{cfg.epoch_steps} --seed {cfg.seed} --planner {cfg.planner} --grid {cfg.grid_n} --faults {faults} "
            f"--send-order {cfg.send_order} --wire {cfg.wire} --mission {cfg.mission} --out {d / 'run'}")


@pytest.fixture(scope="module")
def field():
    return load_field("synthetic")


@settings(max_examples=SCHEDULES, derandomize=True, deadline=None, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(cfg=schedules())
def test_random_fleets_under_random_faults_lose_nothing_and_agree(cfg, field):
    run_schedule(cfg, field)


def test_a_dead_robots_gapped_samples_under_a_budget_reach_every_survivor(field):
    """Found by the simulation: 7 robots, robots 0, 2, 3, 4 dead at t = 1, robot 1 at the last
    step; 115 bytes a link, newest first. Survivors 5 and 6 held different samples of robot 1
    with equal have-vectors (gaps above the prefix), so each took the other to be in sync; acks
    and syncs now name the runs held above the prefix (comms/holdings.py)."""
    run_schedule({"robots": 7, "epoch_steps": 5, "budget": 23, "seed": 0, "planner": "bst", "partition": "none",
                  "grid_n": GRID, "mission": "m-dst", "send_order": "newest", "wire": "binary",
                  "faults": {"faulty_final": False, "dropout": {"p": 0.5, "links": {}},
                             "crash": {"0": 1, "1": 23, "2": 1, "3": 1, "4": 1},
                             "bandwidth": {"after": False, "bytes": 115}}}, field)


def test_gaps_that_an_oldest_order_leaves_under_a_budget_are_reconciled(field):
    """Found by the simulation: 7 robots, all but robot 5 dead at t = 1, robots 0 and 3 back at
    t = 2 and 6, robot 5 dead at the last step; 471 bytes a link, oldest first, every other
    exchange lost. Own samples presumed delivered go last in a data message, so survivors 0 and
    3 held different gaps of robot 5's samples behind equal have-vectors."""
    run_schedule({"robots": 7, "epoch_steps": 6, "budget": 24, "seed": 6, "planner": "bst", "partition": "none",
                  "grid_n": GRID, "mission": "m-dst", "send_order": "oldest", "wire": "json",
                  "faults": {"faulty_final": False,
                             "burst": {"p_gb": 1.0, "p_bg": 1.0, "loss_good": 0.0, "loss_bad": 1.0},
                             "crash": {"0": 1, "1": 1, "2": 1, "3": 1, "4": 1, "5": 24, "6": 1},
                             "restart": {"0": 2, "3": 6}, "bandwidth": {"after": False, "bytes": 471}}}, field)


def test_a_restart_held_back_by_a_frozen_peer_past_the_mission_reconciles(field):
    """Found by the simulation: 8 robots, 9 steps; robot 1 crashes at 1 and is due back at 8,
    robot 6 is frozen after step 7. The supervisor restarts robot 1 only once robot 6 is declared
    lost, after the final surfacing, so robot 1 reports alone and its sample (1, 0) is in no other
    survivor's dataset (the mission then exits 1: the survivors disagree)."""
    run_schedule({"robots": 8, "epoch_steps": 2, "budget": 9, "seed": 0, "planner": "bst", "partition": "none",
                  "grid_n": GRID, "mission": "m-dst", "send_order": "oldest", "wire": "binary",
                  "faults": {"faulty_final": False, "crash": {"0": 1, "1": 1, "2": 1, "3": 9, "4": 1, "5": 1},
                             "restart": {"0": 2, "1": 8}, "supervision": [{"event": "freeze", "t": 7, "robot": 6}]}},
                 field)


@pytest.mark.parametrize("stop_at", [1, 4, 9, 12])
def test_an_interrupt_beside_a_restart_and_a_hang_loses_nothing_reported(field, stop_at):
    """A stop requested before, between and after robot 1's crash (t = 2) and restart (t = 5),
    with robot 2 hung after t = 3 and every other exchange at risk: exit 130 at the step reached,
    and the reports' union holds every sample a survivor took or merged (`check_stop`)."""
    run_schedule({"robots": 3, "epoch_steps": 3, "budget": 12, "seed": 1, "planner": "bst", "partition": "none",
                  "grid_n": GRID, "mission": "m-dst", "send_order": "oldest", "wire": "binary",
                  "faults": {"dropout": {"p": 0.3, "links": {}}, "crash": {"1": 2}, "restart": {"1": 5},
                             "supervision": [{"event": "interrupt", "t": stop_at},
                                             {"event": "hang", "robot": 2, "t": 3}]}}, field)


def test_a_stop_before_the_only_restart_leaves_nobody_and_ends_with_130(field):
    """Found by the simulation: 2 robots, robot 0 crashes at 1 (back at 2), robot 1 is killed
    after step 1, and an interrupt at 1 stops the mission: no restart after a stop
    (docs/errors.md), so nobody reports; the mission still ends, stopped, exit 130."""
    run_schedule({"robots": 2, "epoch_steps": 2, "budget": 3, "seed": 0, "planner": "bst", "partition": "none",
                  "grid_n": GRID, "mission": "m-dst", "send_order": "oldest", "wire": "binary",
                  "faults": {"faulty_final": False, "crash": {"0": 1}, "restart": {"0": 2},
                             "supervision": [{"event": "kill", "t": 1, "robot": 1}, {"event": "interrupt", "t": 1}]}},
                 field)


def test_the_replay_command_replays_the_schedule(field, tmp_path):
    """A schedule's printed command runs the same mission through the CLI."""
    import subprocess
    import sys

    cfg = MissionConfig(robots=3, budget=12, epoch_steps=3, seed=5, planner="bst", grid_n=GRID, mission="m-dst",
                        faults={"dropout": {"p": 0.5, "links": {}}, "crash": {"1": 5}, "restart": {"1": 8},
                                "stall": {"2": [2]}}).validated()
    cmd = replay_command(cfg).removeprefix("replay: hotspot ").split()
    p = subprocess.run([sys.executable, "-m", "agents.cli", *cmd, "--json"], capture_output=True, timeout=120)
    assert p.returncode == 0, p.stderr.decode()[-2000:]
    s = json.loads(p.stdout)
    assert s["config"]["faults"] == cfg.to_dict()["faults"] and s["config"]["grid_n"] == GRID
    assert s["robots"][1]["restarted_at"] == 8 and s["comms"]["barrier_timeouts"] >= 1  # the stall
    run_schedule(dict(json.loads(cfg.to_json())), field)  # and the harness agrees with it
