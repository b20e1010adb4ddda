"""Fleet curves from what the fleet holds (agents/results/outcome.py): the combined GP as the
reporting robot held it after each surfacing, constant between surfacings."""

import numpy as np
import pytest

from agents.results.outcome import held_times


def rows(*spec):
    """(origin, seq, t) -> sample rows at made-up positions."""
    return np.array([[o, s, t, -140.0 + o, 20.0 + s, 0.5] for o, s, t in spec], dtype=float)


def test_held_times_by_hand():
    r = rows((0, 0, 1), (0, 1, 10), (1, 0, 11), (1, 1, 25))
    # epochs of 10 over 25 steps: surfacings at 10, 20 and the budget's end 25
    assert held_times(r, 25, 10).tolist() == [10, 10, 20, 25]
    # robot 0's records: it held (1, 0) from t = 20 on and (1, 1) never (the last step counts)
    surf = [{"t": 10, "have": {"0": 1, "1": -1}}, {"t": 20, "have": {"0": 1, "1": 0}}]
    assert held_times(r, 25, 10, surf).tolist() == [10, 10, 20, 25]
    # a lost exchange: robot 1's seq 0 reached robot 0 only at the final surfacing
    late = [{"t": 10, "have": {"0": 1, "1": -1}}, {"t": 20, "have": {"0": 1, "1": -1}},
            {"t": 25, "have": {"0": 1, "1": 1}}]
    assert held_times(r, 25, 10, late).tolist() == [10, 10, 25, 25]


def test_held_times_count_the_runs_held_above_a_prefix():
    """Under a byte budget a robot may hold (1, 1) but not (1, 0): its /surface record says so in
    `above`, and the sample counts from that surfacing, not from when the prefix reaches it."""
    r = rows((0, 0, 1), (1, 0, 11), (1, 1, 12), (1, 2, 13))
    surf = [{"t": 20, "have": {"0": 0, "1": -1}, "above": {"1": [[1, 2]]}}, {"t": 25, "have": {"0": 0, "1": 2}}]
    assert held_times(r, 25, 10, surf).tolist() == [20, 25, 20, 20]
    assert held_times(r, 25, 10, [dict(surf[0], above={}), surf[1]]).tolist() == [20, 25, 25, 25]


def test_fleet_curves_change_only_at_surfacings():
    from agents.plan.config import MissionConfig
    from agents.mission.inprocess import simulate
    from field.spec import load_field

    fld = load_field("synthetic")
    cfg = MissionConfig(robots=3, budget=25, epoch_steps=10, seed=1, mission="c").validated()
    s = simulate(cfg, fld)
    assert s["curves_basis"].startswith("combined GP held by robot 0")
    for k in ("terminal_regret_pct", "rmse_pct", "distance_pct"):
        c = np.array(s["curves"][k])
        for a, b in ((0, 9), (9, 19), (19, 24)):  # t = 1..9 (the prior), 10..19, 20..24
            assert np.all(c[a:b] == c[a]), (k, a)
    assert s["metrics"]["rmse_pct@1-25"] == np.mean(s["curves"]["rmse_pct"])
    c = np.array(s["curves"]["avg_cumulative_regret_pct"])
    assert np.all(np.diff(c) != 0)  # the path's regret moves every step: it is not a model's


def _rebuilt(fleet, cfg, fld):
    """The summary again from the same reports and logs, the curves rebuilt from the dataset."""
    from agents.results.summary import fleet_summary

    return fleet_summary(cfg, fld, fleet.setups, fleet.reports, {0: None}, dict(fleet.crash), fleet.restarted,
                         {}, fleet.log_states, {}, curves=True,
                         supervision={"lost": dict(fleet.sup.lost), "stopped_by": None})


@pytest.mark.parametrize("gp,planner", [("true", "mcts"), ("adapt", "mcts"), ("opt", "mcts"), ("true", "bst")])
def test_lone_robot_curves_off_its_own_gp_equal_the_rebuilt_ones(gp, planner):
    """A lone robot's curves, read off its GP after every step, are the pooled curves of its
    dataset bit for bit (TrueGP, AdaptGP with a refit every step, OptGP, BST)."""
    from agents.plan.config import MissionConfig
    from agents.mission.inprocess import InProcessFleet
    from field.spec import load_field

    fld = load_field("synthetic")
    cfg = MissionConfig(robots=1, budget=40, gp=gp, planner=planner, iterations=10, grid_n=40, seed=3,
                        mission="own").validated()
    fleet = InProcessFleet(cfg, fld)
    s = fleet.run(curves=True)
    assert fleet.own_curve.curves(cfg.n_steps) is s["curves"]  # the lone robot's own were used
    again = _rebuilt(fleet, cfg, fld)
    assert again["curves"] == s["curves"]
    assert again["metrics"] == s["metrics"]
    assert len(s["curves"]["rmse_pct"]) == 40 and len(set(s["curves"]["rmse_pct"])) > 10


def test_lone_robot_restarted_rebuilds_its_curves():
    """A lone robot that crashed and came back holds a GP recovered from its log: its curves are
    rebuilt from the dataset, as a fleet's."""
    from agents.plan.config import MissionConfig
    from agents.mission.inprocess import InProcessFleet
    from field.spec import load_field

    fld = load_field("synthetic")
    cfg = MissionConfig(robots=1, budget=30, iterations=10, grid_n=40, seed=3, mission="own",
                        faults={"crash": {"0": 12}, "restart": {"0": 15}}).validated()
    fleet = InProcessFleet(cfg, fld)
    s = fleet.run(curves=True)
    assert fleet.own_curve.curves(cfg.n_steps) is None
    assert len(s["curves"]["rmse_pct"]) == 30
    assert _rebuilt(fleet, cfg, fld)["curves"] == s["curves"]
