"""The supervisor's deadlines and the memory estimate, in process (agents/programs/deadlines.py,
agents/programs/resources.py): what they decide needs no robot process."""

import pytest


def test_deadlines_scale_with_the_mission():
    from agents.programs.config import MissionConfig
    from agents.programs.deadlines import Deadlines

    def d(**kw):
        return Deadlines(MissionConfig(**kw).validated(), load=0.0)

    base = d(robots=4)
    assert d(robots=32).start_s > base.start_s
    assert d(robots=4, barrier_timeout=30).progress_s >= base.progress_s + 3 * 20
    assert d(robots=4, faults={"crash": {"1": 20}, "restart": {"1": 40}}).surfacing_s >= base.surfacing_s + 120
    assert d(robots=16, gp="opt").step_s > 10 * d(robots=16).step_s
    assert d(robots=4, start_timeout=7).start_s == 7
    assert base.exit_s > base.step_s


def test_the_memory_estimate_refuses_what_will_not_fit():
    from agents.programs.config import ConfigError, MissionConfig
    from agents.programs.resources import check_memory

    big = MissionConfig(robots=1, budget=100_000).validated()
    with pytest.raises(ConfigError, match=r"needs about \d+ GiB of memory \(1 robot\(s\) in this process x "
                                          r"74\.\d GiB of GP buffers"):
        check_memory(big, in_process=True, available=16 * 2**30)
    need = check_memory(MissionConfig(robots=4, budget=130).validated(), available=16 * 2**30)
    assert need.total_b < 2 * 2**30  # the paper's fleet: about 1.2 GiB in five processes
    check_memory(big, in_process=True, available=700 * 2**30)  # fits where there is room
