"""The compiled GP-MCTS search (agents/planning/mcts_kernel.py) against the numpy reference
(MCTSPlanner._search): the same plans through both paths give the same tree bit for bit, and the
planner falls back to the reference wherever the kernel does not apply."""

import math
import types

import numpy as np
import pytest

pytest.importorskip("numba", reason="numba is not installed: only the numpy reference plans")

from agents.planning import mcts_kernel  # noqa: E402
from agents.planning.mcts import MCTSParams, MCTSPlanner, _Node  # noqa: E402
from agents.planning.region import Region  # noqa: E402
from agents.planning.ucb import UCBMap  # noqa: E402
from field.box import PAPER_BOX as BOX  # noqa: E402

GENS = np.array([[-150.0, 14.0], [-135.0, 15.0], [-148.0, 30.0], [-134.0, 31.0]])


def grid(n=130):
    return types.SimpleNamespace(lon=np.linspace(BOX.lon_min, BOX.lon_max, n),
                                 lat=np.linspace(BOX.lat_min, BOX.lat_max, n))


def ucb(seed, n=130, beta=40.0):
    rng = np.random.default_rng(seed)
    g = grid(n)
    x, y = np.meshgrid(g.lon, g.lat)
    mu = np.exp(-((x + 140 + 5 * rng.random()) ** 2 + (y - 20 - 5 * rng.random()) ** 2) / 40.0).ravel()
    std = rng.uniform(0.0, 0.3, n * n)
    return UCBMap(g, mu, std, beta)


def test_pairwise_sum_is_numpys_sum():
    rng = np.random.default_rng(0)
    for n in [*range(0, 1100), 4095, 8192, 8193, 20001]:
        a = rng.standard_normal(n) * 10.0 ** rng.uniform(-3, 3, n)
        assert mcts_kernel.pairwise_sum(a, 0, n) == a.sum(), n
    a = rng.standard_normal(500)
    assert mcts_kernel.pairwise_sum(a, 7, 300) == a[7:307].sum()


def both(planner, pos, heading, reward, region, steps_left, seed, rollout_left=None):
    """The root's children (x, y, h, Q, n) and stats from the reference and from the kernel,
    on the same random numbers."""
    out = []
    for compiled in (False, True):
        p = planner.params
        root = _Node(float(pos[0]), float(pos[1]), float(heading), 0, None)
        planner._candidates(root, region, steps_left)
        assert root.unvisited, "the scenario must build a tree"
        rl = steps_left if rollout_left is None else rollout_left
        max_len = max(rl - 1 if p.max_rollout is None else min(rl - 1, p.max_rollout), 0)
        draws = planner._draw(np.random.default_rng(seed), p.iterations, max_len)
        if compiled:
            args = planner._kernel_args(reward, region)
            assert args is not None
            kids, size, depth, roll = planner._search_compiled(root, steps_left, max_len, draws, args, rl)
        else:
            kids, size, depth, roll = planner._search(root, reward, region, steps_left, max_len, draws, rl)
        out.append(([(k.x, k.y, k.h, k.Q, k.n) for k in kids], size, depth, roll))
    return out


SCENARIOS = [
    # (params, region owner or None, start, heading, steps_left)
    (MCTSParams(), None, (-142.0, 22.0), 0.3, 350),
    (MCTSParams(), None, (BOX.lon_max - 0.2, BOX.lat_max - 0.2), math.pi / 4, 120),  # a corner: turn-around
    (MCTSParams(), None, (BOX.lon_min + 0.01, 20.0), math.pi, 60),
    (MCTSParams(), 0, tuple(GENS[0]), 1.0, 200),
    (MCTSParams(), 3, (-136.0, 29.0), -2.0, 90),
    (MCTSParams(iterations=80, c=1.0), 1, tuple(GENS[1] + [2.0, 1.0]), 2.5, 150),
    (MCTSParams(max_rollout=7), None, (-140.0, 20.0), 0.0, 300),
    (MCTSParams(max_rollout=0), 2, tuple(GENS[2]), 0.0, 40),
    (MCTSParams(choice="visits"), None, (-150.0, 30.0), -1.0, 3),
    (MCTSParams(), None, (-150.0, 30.0), -1.0, 1),
    (MCTSParams(n_primitives=4, spread=1.0), 2, tuple(GENS[2] - [1.0, 2.0]), 0.5, 100),
    (MCTSParams(n_primitives=1), None, (-140.0, 20.0), 0.4, 50),
    (MCTSParams(n_primitives=7, spread=math.pi / 2, step=0.5), 1, tuple(GENS[1]), -0.7, 250),
    # the fleet's rollout readings: rollouts ending at the cell's edge, horizons of an epoch
    (MCTSParams(boundary="stop"), 0, tuple(GENS[0]), 1.0, 200),
    (MCTSParams(boundary="stop"), None, (BOX.lon_max - 0.2, BOX.lat_max - 0.2), math.pi / 4, 120),
    (MCTSParams(), 3, (-136.0, 29.0), -2.0, 90, 7),
    (MCTSParams(boundary="stop"), 1, tuple(GENS[1] + [2.0, 1.0]), 2.5, 150, 10),
    (MCTSParams(), 2, tuple(GENS[2]), 0.0, 40, 1),
]


@pytest.mark.parametrize("k", range(len(SCENARIOS)))
def test_the_kernel_builds_the_reference_tree(k):
    params, owner, start, heading, steps_left, *rollout_left = SCENARIOS[k]
    region = Region.whole(BOX) if owner is None else Region(BOX, GENS, owner=owner)
    planner = MCTSPlanner(params, kernel="numba")
    for seed in range(3):
        ref, got = both(planner, np.array(start), heading, ucb(seed + 10 * k), region, steps_left, seed,
                        *rollout_left)
        assert got == ref  # exact: children's poses, Q and n; tree size, depth, rollout statistics


def test_plans_and_missions_agree(monkeypatch):
    """Whole plans (next pose and every statistic) and a short single-robot and fleet mission
    through either path give the same paths, bit for bit."""
    from agents.plan.config import MissionConfig
    from agents.mission.inprocess import simulate
    from field.spec import load_field

    reward, region = ucb(3), Region(BOX, GENS, owner=2)
    a, b = MCTSPlanner(kernel="numpy"), MCTSPlanner(kernel="numba")
    pos, h = GENS[2].copy(), 0.0
    ra, rb = np.random.default_rng(1), np.random.default_rng(1)
    for sl in range(80, 0, -1):
        pa, ha, sa = a.plan(pos, h, reward, region, sl, ra)
        pb, hb, sb = b.plan(pos, h, reward, region, sl, rb)
        assert (sa.pop("kernel"), sb.pop("kernel")) == ("numpy", "numba")
        assert np.array_equal(pa, pb) and ha == hb and sa == sb
        pos, h = pb, hb
    fld = load_field("synthetic")
    for robots, budget in ((1, 40), (3, 30)):
        paths = []
        for kernel in ("numpy", "numba"):
            cfg = MissionConfig(robots=robots, budget=budget, seed=5, partition="voronoi" if robots > 1 else "none",
                                epoch_steps=10, mission="k", mcts_kernel=kernel).validated()
            paths.append(simulate(cfg, fld, curves=False)["paths"])
        assert paths[0] == paths[1]


def test_falls_back_to_the_reference_where_the_kernel_does_not_apply():
    pos = np.array([-140.0, 20.0])
    rng = np.random.default_rng(0)
    planner = MCTSPlanner(MCTSParams(iterations=10), kernel="auto")
    whole = Region.whole(BOX)
    assert planner.plan(pos, 0.0, ucb(0), whole, 20, rng)[2]["kernel"] == "numba"
    # a plain callable reward, a non-uniform grid, a region with extra half-planes
    plain = lambda p: -np.hypot(*(p - [-135.0, 29.0]).T)  # noqa: E731
    assert planner.plan(pos, 0.0, plain, whole, 20, rng)[2]["kernel"] == "numpy"
    g = types.SimpleNamespace(lon=np.geomspace(1, 2, 20) - 157.0, lat=np.linspace(9, 35, 10))
    uneven = UCBMap(g, np.zeros(200), np.ones(200), 1.0)
    assert planner.plan(pos, 0.0, uneven, whole, 20, rng)[2]["kernel"] == "numpy"
    strip = Region(BOX, halfplanes=(np.array([[0.0, 1.0]]), np.array([25.0])))
    assert planner.plan(pos, 0.0, ucb(0), strip, 20, rng)[2]["kernel"] == "numpy"
    assert MCTSPlanner(kernel="numpy").plan(pos, 0.0, ucb(0), whole, 20, rng)[2]["kernel"] == "numpy"
    with pytest.raises(ValueError):
        MCTSPlanner(kernel="cuda")
