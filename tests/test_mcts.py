"""GP-MCTS planner (agents/planning/mcts.py): region safety, goal seeking, determinism, rollout lengths
(the remaining budget minus the node's depth) and motion, the boundary rules (rollout redraws,
turn-around, return)."""

import math

import numpy as np
import pytest

from agents.planning.mcts import MCTSParams, MCTSPlanner
from agents.planning.region import Region
from field.box import PAPER_BOX

BOX = PAPER_BOX
GENS = np.array([[-150.0, 14.0], [-135.0, 15.0], [-148.0, 30.0], [-134.0, 31.0]])


def bump(target, scale=50.0):
    target = np.asarray(target, dtype=float)
    return lambda p: np.exp(-((p - target) ** 2).sum(axis=1) / scale)


class Recorder:
    """A reward that checks every point it is asked about and logs the batch sizes."""

    def __init__(self, region, inner=None):
        self.region, self.inner, self.sizes, self.outside = region, inner, [], 0

    def __call__(self, pts):
        self.sizes.append(len(pts))
        self.outside += int((~self.region.contains(pts)).sum())
        return np.zeros(len(pts)) if self.inner is None else self.inner(pts)


def walk(planner, region, pos, heading, reward, n, seed, steps_left=None):
    rng = np.random.default_rng(seed)
    out, modes = [], []
    for t in range(n):
        sl = (n - t) if steps_left is None else steps_left
        pos, heading, st = planner.plan(pos, heading, reward, region, sl, rng)
        out.append(pos)
        modes.append(st["mode"])
    return np.array(out), modes


def test_never_leaves_the_whole_box_over_random_plans():
    rng = np.random.default_rng(1)
    region = Region.whole(BOX)
    planner = MCTSPlanner(MCTSParams(iterations=20, max_rollout=30))
    for _ in range(150):
        # start anywhere, including a hair from the edges
        pos = np.array([rng.uniform(BOX.lon_min, BOX.lon_max), rng.uniform(BOX.lat_min, BOX.lat_max)])
        if rng.random() < 0.5:  # snap one coordinate to within 0.05 of an edge
            axis = int(rng.integers(2))
            edges = [(BOX.lon_min, BOX.lon_max), (BOX.lat_min, BOX.lat_max)][axis]
            lo_side = rng.random() < 0.5
            pos[axis] = edges[0] + rng.uniform(0, 0.05) if lo_side else edges[1] - rng.uniform(0, 0.05)
        rec = Recorder(region, bump(rng.uniform([-155, 9], [-130, 35])))
        nxt, h, st = planner.plan(pos, rng.uniform(-math.pi, math.pi), rec, region, int(rng.integers(1, 60)), rng)
        assert region.contains(nxt[None, :])[0]
        assert st["mode"] in ("mcts", "turnaround")
        assert rec.outside == 0  # rollouts are redrawn at the boundary, never cut
        assert math.isclose(np.hypot(*(nxt - pos)), 1.0, rel_tol=1e-9)


def test_never_leaves_a_voronoi_cell():
    planner = MCTSPlanner(MCTSParams(iterations=30))
    for owner in range(len(GENS)):
        region = Region(BOX, GENS, owner=owner)
        rec = Recorder(region, bump([-140.0, 22.0]))  # the peak lies outside most cells: they push at the border
        path, modes = walk(planner, region, GENS[owner], 0.3 * owner, rec, 80, seed=owner)
        assert region.contains(path).all()
        assert rec.outside == 0
        assert "return" not in modes


def test_heads_for_a_single_peak():
    target = np.array([-135.6, 29.0])
    start = np.array([-149.0, 16.0])
    reward = lambda p: -np.hypot(*(p - target).T)  # noqa: E731
    path, _ = walk(MCTSPlanner(), Region.whole(BOX), start, 0.0, reward, 12, seed=3, steps_left=40)
    d0 = np.hypot(*(start - target))
    d = np.hypot(*(path - target).T)
    assert d[-1] < d0 - 6.0  # 12 unit steps, at least half of them spent closing in
    assert np.all(np.diff(d[2:]) < 0.5)


def test_deterministic_for_a_seed_and_sensitive_to_it():
    region = Region(BOX, GENS, owner=0)
    reward = bump([-140.0, 20.0])
    a, ma = walk(MCTSPlanner(), region, GENS[0], 1.0, reward, 25, seed=7)
    b, mb = walk(MCTSPlanner(), region, GENS[0], 1.0, reward, 25, seed=7)
    c, _ = walk(MCTSPlanner(), region, GENS[0], 1.0, lambda p: np.zeros(len(p)), 25, seed=8)
    np.testing.assert_array_equal(a, b)
    assert ma == mb
    assert not np.allclose(a, c)


@pytest.mark.parametrize("steps_left,max_rollout,bound", [(1, None, 1), (2, None, 2), (3, None, 3), (200, 4, 5)])
def test_rollout_lengths_are_honoured(steps_left, max_rollout, bound):
    region = Region.whole(BOX)
    rec = Recorder(region, bump([-140.0, 20.0]))
    planner = MCTSPlanner(MCTSParams(iterations=40, max_rollout=max_rollout))
    _, _, st = planner.plan(np.array([-142.0, 22.0]), 0.0, rec, region, steps_left, np.random.default_rng(0))
    # one reward call per iteration: the rollout is evaluated as one batch, not step by step
    assert len(rec.sizes) == 40
    # a rollout from depth d has steps_left - d steps plus the node itself
    assert max(rec.sizes) <= bound
    assert st["rollout_len_max"] <= bound - 1
    assert max(rec.sizes) == bound  # and the full length is actually used away from the edges


class Batches(Recorder):
    """A Recorder that also keeps every batch of points."""

    def __init__(self, region, inner=None):
        super().__init__(region, inner)
        self.batches = []

    def __call__(self, pts):
        self.batches.append(np.array(pts, copy=True))
        return super().__call__(pts)


@pytest.mark.parametrize("owner", [None, 0, 3])
def test_rollouts_last_the_remaining_budget_inside_the_region(owner):
    """Section V: a rollout from depth d has steps_left - d steps; boundary redraws keep it inside."""
    region = Region.whole(BOX) if owner is None else Region(BOX, GENS, owner=owner)
    start = np.array([-142.0, 22.0]) if owner is None else GENS[owner]
    rec = Recorder(region, bump([-140.0, 20.0]))
    steps_left = 350
    _, _, st = MCTSPlanner().plan(start, 0.7, rec, region, steps_left, np.random.default_rng(owner or 0))
    assert rec.outside == 0
    sizes = np.array(rec.sizes)
    # the first iterations expand the root's children (depth 1): steps_left - 1 steps + the node
    n_root = int(np.sum(np.cumsum(sizes == steps_left) == np.arange(1, len(sizes) + 1)))
    assert n_root >= 3
    # every later one starts at depth 1..max_depth and still runs to the end of the budget
    assert sizes.min() >= steps_left + 1 - st["max_depth"]
    assert st["rollout_len_max"] == steps_left - 1
    assert st["boundary_redraws"] > 0  # 349-step walks in a 26 x 26 box (or a cell) meet its edge
    assert st["rollout_mean_len"] == pytest.approx(sizes.mean() - 1)


@pytest.mark.parametrize("kernel", ["numpy", "auto"])
def test_an_epoch_horizon_caps_the_rollouts(kernel):
    """rollout_left = E: a rollout from depth d has E - d steps (the epoch's remaining steps),
    whatever the mission's budget; the tree may still grow below it."""
    region = Region(BOX, GENS, owner=0)
    rec = Recorder(region, bump([-140.0, 20.0]))
    _, _, st = MCTSPlanner(kernel=kernel).plan(GENS[0], 0.7, rec, region, 300, np.random.default_rng(1),
                                               rollout_left=8)
    assert st["rollout_len_max"] == 7
    if kernel == "numpy":
        assert max(rec.sizes) == 8 and rec.outside == 0


@pytest.mark.parametrize("kernel", ["numpy", "auto"])
def test_stopping_rollouts_end_at_their_first_exit(kernel):
    """boundary="stop": no redraws; a rollout ends at the last position before it would leave
    the cell, so in a cell rollouts are shorter than the budget; the points stay inside."""
    region = Region(BOX, GENS, owner=3)
    rec = Batches(region)
    planner = MCTSPlanner(MCTSParams(boundary="stop"), kernel=kernel)
    _, _, st = planner.plan(GENS[3], 2.0, rec, region, 350, np.random.default_rng(2))
    assert st["boundary_redraws"] == 0
    assert st["rollout_len_max"] < 349
    redraw = MCTSPlanner(kernel=kernel).plan(GENS[3], 2.0, Recorder(region), region, 350, np.random.default_rng(2))[2]
    assert redraw["boundary_redraws"] > 0 and redraw["rollout_mean_len"] > st["rollout_mean_len"]
    if kernel == "numpy":
        assert rec.outside == 0
        for pts in rec.batches:  # each rollout's next free step would have left the cell
            d = np.diff(pts, axis=0)
            np.testing.assert_allclose(np.hypot(d[:, 0], d[:, 1]), 1.0, rtol=1e-9)


def test_a_robot_s_epoch_horizon_runs_to_the_next_surfacing():
    from agents.plan.config import MissionConfig
    from agents.plan.setups import make_robots
    from field.spec import load_field

    fld = load_field("synthetic")
    for horizon, want in (("mission", {1: 25, 9: 17, 10: 16, 11: 15, 25: 1}),
                          ("epoch", {1: 10, 9: 2, 10: 1, 11: 10, 21: 5, 25: 1})):
        cfg = MissionConfig(robots=2, budget=25, epoch_steps=10, rollout_horizon=horizon, mission="h").validated()
        robot = make_robots(cfg, fld)[0][0]
        assert {t: robot.rollout_left(t) for t in want} == want


def test_rollout_steps_are_motion_primitives():
    """Each rollout step moves `step` with a turn of one primitive offset, or pi + one after a
    boundary redraw that found no forward primitive inside (the tree's turn-around rule)."""
    region = Region(BOX, GENS, owner=1)
    rec = Batches(region)
    p = MCTSParams(iterations=30)
    MCTSPlanner(p).plan(GENS[1] + [3.0, -2.0], 2.0, rec, region, 200, np.random.default_rng(5))
    offs = p.offsets
    turns_seen = set()
    for pts in rec.batches:
        d = np.diff(pts, axis=0)
        np.testing.assert_allclose(np.hypot(d[:, 0], d[:, 1]), p.step, rtol=1e-9)
        h = np.arctan2(d[:, 1], d[:, 0])
        turn = np.remainder(np.diff(h) + math.pi, 2 * math.pi) - math.pi  # in [-pi, pi)
        fwd = np.abs(turn[:, None] - offs).min(axis=1) < 1e-7
        back = np.abs(np.remainder(turn[:, None] - offs, 2 * math.pi) - math.pi).min(axis=1) < 1e-7
        assert np.all(fwd | back)
        turns_seen.update(np.round(turn[fwd], 6).tolist())
    assert len(turns_seen) == len(offs)  # all five primitives appear


def test_a_rollout_ends_only_where_nothing_stays_inside():
    """A diamond |dx| + |dy| <= 1.2 around the start with two primitives at +-pi/2: the root's two
    children lie inside, but from either every primitive (forward or turned around) leaves it,
    so each rollout is its node alone (the only case in which a rollout ends early)."""
    pos = np.array([-140.0, 20.0])
    A = np.array([[1.0, 1.0], [1.0, -1.0], [-1.0, 1.0], [-1.0, -1.0]])
    region = Region(BOX, halfplanes=(A, A @ pos + 1.2))
    rec = Recorder(region)
    p = MCTSParams(n_primitives=2, spread=math.pi / 2, iterations=20)
    nxt, h, st = MCTSPlanner(p).plan(pos, 0.0, rec, region, 30, np.random.default_rng(0))
    assert rec.outside == 0
    assert rec.sizes == [1] * 20
    assert st["rollout_len_max"] == 0 and st["boundary_redraws"] == 0
    assert region.contains(nxt[None, :])[0] and st["tree_size"] == 3


def test_contains_xy_is_contains():
    rng = np.random.default_rng(4)
    pts = rng.uniform([-160.0, 5.0], [-125.0, 40.0], size=(4000, 2))
    # points exactly on the box's edges and on the bisector between two generators
    pts[:50, 0] = BOX.lon_min
    pts[50:100, 1] = BOX.lat_max
    mid = 0.5 * (GENS[0] + GENS[1])
    pts[100] = mid
    for region in [Region.whole(BOX), *(Region(BOX, GENS, owner=o) for o in range(4)),
                   Region(BOX, halfplanes=(np.array([[1.0, 1.0]]), np.array([-120.0])))]:
        np.testing.assert_array_equal(region.contains_xy(pts[:, 0].copy(), pts[:, 1].copy()), region.contains(pts))


def test_return_mode_when_outside_the_cell():
    region = Region(BOX, GENS, owner=3)  # top right cell
    pos = np.array([-152.0, 12.0])  # deep in cell 0
    assert not region.contains(pos[None, :])[0]
    anchor = region.anchor
    assert region.contains(anchor[None, :])[0]
    planner = MCTSPlanner()
    path, modes = walk(planner, region, pos, 0.0, bump([-140.0, 20.0]), 40, seed=0)
    assert modes[0] == "return"
    d0 = np.hypot(*(pos - anchor))
    assert math.isclose(np.hypot(*(path[0] - anchor)), d0 - 1.0, rel_tol=1e-9)
    # it gets back in and then plans normally, never leaving again
    first_in = int(np.argmax(region.contains(path)))
    assert region.contains(path[first_in:]).all()
    assert set(modes[first_in + 1:]) <= {"mcts", "turnaround"}


def test_turnaround_at_a_box_corner():
    region = Region.whole(BOX)
    pos = np.array([BOX.lon_max - 0.2, BOX.lat_max - 0.2])
    heading = math.pi / 4  # straight into the corner: every forward primitive leaves the box
    nxt, h, st = MCTSPlanner().plan(pos, heading, bump([-130.0, 34.9]), region, 50, np.random.default_rng(0))
    assert st["mode"] == "turnaround"
    assert region.contains(nxt[None, :])[0]
    assert math.cos(h - heading) < 0  # heading back out of the corner


def test_stats_are_consistent():
    region = Region.whole(BOX)
    p = MCTSParams(iterations=50)
    _, _, st = MCTSPlanner(p).plan(np.array([-140.0, 20.0]), 0.0, bump([-135.0, 25.0]), region, 100, np.random.default_rng(2))
    assert st["iterations"] == 50
    assert 2 <= st["tree_size"] <= 51
    assert 1 <= st["max_depth"] <= st["tree_size"] - 1
    assert 0.0 < st["best_value"] <= 1.0
    assert st["mode"] == "mcts"


def test_visits_choice_is_a_valid_primitive():
    region = Region.whole(BOX)
    pos = np.array([-140.0, 20.0])
    nxt, h, _ = MCTSPlanner(MCTSParams(choice="visits")).plan(pos, 0.5, bump([-135.0, 25.0]), region, 30, np.random.default_rng(0))
    offsets = MCTSParams().offsets
    assert np.min(np.abs(np.remainder(h - 0.5 - offsets + math.pi, 2 * math.pi) - math.pi)) < 1e-9
    np.testing.assert_allclose(nxt, pos + [math.cos(h), math.sin(h)], atol=1e-12)


@pytest.mark.parametrize("kw", [dict(n_primitives=0), dict(iterations=0), dict(step=0.0), dict(spread=-1.0),
                                dict(c=float("nan")), dict(max_rollout=-1), dict(choice="best"),
                                dict(boundary="bounce")])
def test_bad_params_raise(kw):
    with pytest.raises(ValueError):
        MCTSParams(**kw)


def test_bad_plan_input_raises():
    region = Region.whole(BOX)
    planner, rng = MCTSPlanner(), np.random.default_rng(0)
    with pytest.raises(ValueError):
        planner.plan(np.array([-140.0, 20.0]), 0.0, bump([0, 0]), region, 0, rng)
    with pytest.raises(ValueError):
        planner.plan(np.array([np.nan, 20.0]), 0.0, bump([0, 0]), region, 5, rng)
