"""The memory estimate of large fleets: a GP past the weight space's threshold costs O(n), not O(n^2)."""
import pytest

from agents.gp.weightspace import WEIGHT_MIN_N
from agents.plan.config import ConfigError, MissionConfig
from agents.system.resources import MemoryNeed, check_memory, memory_report

GIB = 2**30


def test_64_robots_at_budget_130_fit_this_machine_in_process_and_as_processes():
    cfg = MissionConfig(robots=64, budget=130).validated()
    inproc = check_memory(cfg, in_process=True, available=24 * GIB)
    procs = check_memory(cfg, available=24 * GIB, forked=True)
    assert inproc.weight_space and procs.weight_space and inproc.capacity == 64 * 130 + 1 > WEIGHT_MIN_N
    # each GP: no 8 n^2 factor (0.52 GiB at n = 8,321), the exact path's up to the threshold only
    assert procs.gp_b < 8 * WEIGHT_MIN_N ** 2 + 64 * 2**20 < 8 * inproc.capacity ** 2 / 4
    assert inproc.total_b < 12 * GIB and procs.total_b < 20 * GIB
    # the final fit: a subsample, not 6 matrices of 8,320^2
    assert inproc.fit_b < 1 * GIB


def test_small_fleets_keep_the_exact_estimate():
    need = MemoryNeed(MissionConfig(robots=4, budget=130).validated(), in_process=True)
    cap = 4 * 130 + 1
    assert not need.weight_space and need.gp_b > 8 * cap * cap
    # a kernel the weight space does not take (product Matern) is estimated on the exact path
    mat = MemoryNeed(MissionConfig(robots=64, budget=130, kernel="matern52").validated(), in_process=True)
    assert not mat.weight_space and mat.gp_b > 8 * mat.capacity ** 2
    with pytest.raises(ConfigError, match="needs about"):
        check_memory(MissionConfig(robots=64, budget=130, kernel="matern52").validated(), in_process=True,
                     available=24 * GIB)


def test_the_memory_report_sums_what_the_robots_said():
    need = MemoryNeed(MissionConfig(robots=2, budget=20).validated(), forked=True)
    rep = memory_report(need, {"robots": [{"timing": {"max_rss_bytes": 100.0, "gp_state_bytes": 10.0}},
                                          {"timing": {"max_rss_bytes": 300.0, "gp_state_bytes": 30.0}}]})
    assert rep["robot_max_rss_b"] == {"max": 300, "median": 200, "sum": 400}
    assert rep["gp_state_b"]["sum"] == 40 and rep["estimate"]["total_b"] == need.total_b
    assert rep["runner_max_rss_b"] > 0
