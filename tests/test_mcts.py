"""GP-MCTS planner (agents/planning/mcts.py): region safety, goal seeking, determinism, rollout lengths,
the boundary rules (turn-around, return)."""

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
        assert rec.outside == 0  # rollouts are truncated at the boundary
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


def test_long_rollouts_are_used_when_the_budget_is_long():
    region = Region.whole(BOX)
    rec = Recorder(region)
    MCTSPlanner().plan(np.array([-142.0, 22.0]), 0.0, rec, region, 350, np.random.default_rng(0))
    assert max(rec.sizes) > 20  # random walks of up to 349 steps, cut at the box edge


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
                                dict(c=float("nan")), dict(max_rollout=-1), dict(choice="best")])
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
