"""The supervisor's deadlines and the memory estimate, in process (agents/mission/deadlines.py,
agents/system/resources.py): the barrier timeout of a fleet of processes scales with the
processes per core (barrier_timeout_for; in process and when given, it does not), every deadline
with the mission, and what will not fit is refused before anything starts."""

import pytest

from agents.cli.main import build_parser
from agents.cli.mission_flags import config_from_args
from agents.mission.deadlines import Deadlines, barrier_timeout_for


def test_barrier_timeout_for():
    assert [barrier_timeout_for(n, 2) for n in (1, 4, 8, 16, 32)] == [10.0, 10.0, 16.7, 30.0, 56.7]
    assert barrier_timeout_for(32, 16) == 10.0
    assert barrier_timeout_for(4, 1) == 20.0


def _cfg(*argv):
    a = build_parser().parse_args(["run", *argv])
    return a, config_from_args(a)


def test_cli_default_scales_for_processes_only():
    _, cfg = _cfg("--robots", "16")
    assert cfg.barrier_timeout == barrier_timeout_for(16)
    _, cfg = _cfg("--robots", "16", "--in-process")
    assert cfg.barrier_timeout == 10.0
    _, cfg = _cfg("--robots", "16", "--barrier-timeout", "3")
    assert cfg.barrier_timeout == 3.0
    _, cfg = _cfg("--robots", "4")
    assert cfg.barrier_timeout == barrier_timeout_for(4)


def test_surfacing_deadline_follows_the_barrier():
    _, small = _cfg("--robots", "4", "--barrier-timeout", "10")
    _, big = _cfg("--robots", "32")
    assert Deadlines(big, load=0).surfacing_s == 3 * big.barrier_timeout
    assert Deadlines(big, load=0).progress_s > Deadlines(small, load=0).progress_s


def test_start_deadline_counts_the_load():
    _, cfg = _cfg("--robots", "4")
    quiet, loaded = Deadlines(cfg, load=0).start_s, Deadlines(cfg, load=20).start_s
    from agents.mission.deadlines import cores

    c = cores()
    assert quiet == 30 + 4 * max(1, 6 / c) and loaded == 30 + 4 * max(1, 26 / c)


def test_the_final_wait_ends_well_inside_the_progress_deadline():
    """A robot whose final data round waits the whole final wait for a suspect peer (then the ack
    and repair rounds, then the reconciliation) writes its log again before the supervisor's
    progress deadline: it is never killed as hung for waiting (a forged liveliness token, and a
    real cut under load, made exactly that happen). Every wait's end is written and flushed
    (robot_node.WAIT_ENDS), so the longest silence is the longest single wait."""
    from agents.mission.robot_node import WAIT_ENDS

    assert {"barrier_timeout", "reconcile_wait"} <= set(WAIT_ENDS)
    for bt in (0.5, 1.0, 2.0, 10.0, 30.0):
        for robots in (2, 4, 16):
            for load in (0.0, 8.0, 40.0):
                _, cfg = _cfg(*["--robots", str(robots), "--barrier-timeout", str(bt)])
                d = Deadlines(cfg, load=load)
                longest_silence = max(d.final_wait_s, bt)
                margin = min(d.surfacing_s + bt, d.step_s)
                assert longest_silence <= d.progress_s - margin + 1e-9, (bt, robots, load, d)
                assert d.final_wait_s >= bt


def test_the_report_and_the_reconciliation_share_the_runners_patience():
    """A robot republishes its report for report_s less what its reconciliation already waited
    for peers (a host cut for good kept its robots up for both in a row), never less than the
    confirmation deadline."""
    from types import SimpleNamespace

    from agents.mission.deadlines import REPORT_CONFIRM_S
    from agents.mission.robot_process import report_limit

    final = lambda waited: SimpleNamespace(info={"sync": {"waited_s": waited}})  # noqa: E731
    assert report_limit(40.0, None) == 40.0
    assert report_limit(40.0, SimpleNamespace(info={})) == 40.0  # a lone robot: no reconciliation
    assert report_limit(40.0, final(0.0)) == 40.0
    assert report_limit(40.0, final(12.0)) == 28.0
    assert report_limit(40.0, final(40.0)) == REPORT_CONFIRM_S


def test_deadlines_scale_with_the_mission():
    from agents.plan.config import MissionConfig
    from agents.mission.deadlines import Deadlines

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
    from agents.plan.config import ConfigError, MissionConfig
    from agents.system.resources import check_memory

    # (a product Matern kernel: its GP stays on the exact path, 8 n^2 bytes; an SE GP of this size
    # is held in weight space and fits, tests/test_fleet_memory.py)
    big = MissionConfig(robots=1, budget=100_000, kernel="matern52").validated()
    with pytest.raises(ConfigError, match=r"needs about \d+ GiB of memory \(1 robot\(s\) in this process x "
                                          r"74\.\d GiB of GP buffers"):
        check_memory(big, in_process=True, available=16 * 2**30)
    need = check_memory(MissionConfig(robots=4, budget=130).validated(), available=16 * 2**30)
    assert need.total_b < 2 * 2**30  # the paper's fleet: about 1.2 GiB in five processes
    check_memory(big, in_process=True, available=700 * 2**30)  # fits where there is room
