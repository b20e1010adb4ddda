"""The Robot state machine and in-process missions (agents/robot.py, agents/mission/inprocess.py)."""

import numpy as np
import pytest

from agents.plan.config import MissionConfig, is_surfacing
from agents.mission.inprocess import InProcessFleet, simulate
from agents.plan.setups import make_robots
from agents.robot import digest_of
from field.spec import load_field


@pytest.fixture(scope="module")
def field():
    return load_field("synthetic")


def small(**kw):
    base = dict(robots=2, budget=12, epoch_steps=4, iterations=10, grid_n=40, mission="unit")
    base.update(kw)
    return MissionConfig(**base).validated()


def test_merge_is_idempotent_and_tracks_contiguous_have(field):
    robots, sensors = make_robots(small(), field)
    a, b = robots
    for _ in range(3):
        a.step(sensors[0])
    rows = a.sample_rows()
    assert b.merge(rows) == 3
    assert b.merge(rows) == 0  # duplicates merge silently
    assert b.have[a.rid] == 2
    assert b.digest() == a.digest()  # b now holds exactly a's three samples
    # a gap: seq 0 and 2 only -> contiguous have stays at 0
    c = make_robots(small(), field)[0][1]
    c.merge([rows[0], rows[2]])
    assert c.have[a.rid] == 0


def test_block_merge_equals_sequential_posterior(field):
    robots, sensors = make_robots(small(), field)
    a, b = robots
    for _ in range(5):
        a.step(sensors[0])
    rows = a.sample_rows()
    b.merge(rows)
    robots2, _ = make_robots(small(), field)
    b2 = robots2[1]
    for r in rows:
        b2.merge([r])
    np.testing.assert_allclose(b.gp.mean, b2.gp.mean, atol=1e-10)
    np.testing.assert_allclose(b.gp.std, b2.gp.std, atol=1e-10)


def test_digest_covers_the_rows_not_only_their_identities():
    a = {(0, 1): (2, -150.0, 20.0, 0.5), (1, 0): (1, -140.0, 15.0, 0.25)}
    assert digest_of(a) == digest_of(dict(reversed(list(a.items()))))  # order does not matter
    assert digest_of(a) != digest_of({**a, (0, 1): (2, -150.0, 20.0, 0.5000001)})  # a value does
    assert digest_of(a) != digest_of({**a, (0, 1): (3, -150.0, 20.0, 0.5)})  # a time does
    assert digest_of(a) != digest_of({(0, 2): a[(0, 1)], (1, 0): a[(1, 0)]})  # an identity does


def test_fleet_stays_in_its_cells_and_ends_identical(field):
    cfg = small(robots=3, budget=20, epoch_steps=5)
    fleet = InProcessFleet(cfg, field)
    fleet.start()
    for t in range(1, cfg.n_steps + 1):
        regions = {rid: n.robot.region for rid, n in fleet.nodes.items()}
        for node, rec in fleet.step(t):
            if rec["action"] != "return":  # 'return' = outside its new cell, heading back in
                assert regions[node.rid].contains(node.robot.pos[None, :])[0]
        fleet.surface(t)
    robots = [n.robot for n in fleet.nodes.values()]
    assert len({r.digest() for r in robots}) == 1
    assert all(len(r.samples) == 3 * cfg.n_steps for r in robots)
    assert all(n.protocol.have == n.robot.have for n in fleet.nodes.values())  # the index is the robot's


def test_same_seed_same_result_and_other_seed_differs(field):
    a = simulate(small(robots=2, seed=3), field)
    b = simulate(small(robots=2, seed=3), field)
    c = simulate(small(robots=2, seed=4), field)
    assert a["hotspot"] == b["hotspot"] and a["metrics"] == b["metrics"]
    assert [r["dataset_digest"] for r in a["robots"]] == [r["dataset_digest"] for r in b["robots"]]
    assert a["paths"] != c["paths"]


def test_single_robot_curves_cover_every_step(field):
    res = simulate(small(robots=1, budget=15), field)
    for k, v in res["curves"].items():
        assert len(v) == 15 and all(np.isfinite(v))
    keys = {"terminal_regret_pct", "avg_cumulative_regret_pct", "rmse_pct", "distance_pct"}
    assert set(res["metrics"]) == keys | {f"{k}@1-15" for k in keys}  # values at T and mission averages
    for k in keys:
        assert res["metrics"][f"{k}@1-15"] == np.mean(res["curves"][k])
    assert res["curves_basis"] == "the robot's own GP at each mission time"
