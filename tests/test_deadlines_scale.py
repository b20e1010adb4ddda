"""The barrier timeout of a fleet of processes scales with the processes per core
(agents/programs/deadlines.py barrier_timeout_for); in process and when given, it does not."""

from agents.programs.cli import build_parser, config_from_args
from agents.programs.deadlines import Deadlines, barrier_timeout_for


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
    from agents.programs.deadlines import cores

    c = cores()
    assert quiet == 30 + 4 * max(1, 6 / c) and loaded == 30 + 4 * max(1, 26 / c)


def test_the_final_wait_ends_well_inside_the_progress_deadline():
    """A robot whose final data round waits the whole final wait for a suspect peer (then the ack
    and repair rounds) writes its log again before the supervisor's progress deadline: it is
    never killed as hung for waiting (a forged liveliness token made exactly that happen)."""
    for bt in (0.5, 1.0, 2.0, 10.0, 30.0):
        for robots in (2, 4, 16):
            for load in (0.0, 8.0, 40.0):
                _, cfg = _cfg(*["--robots", str(robots), "--barrier-timeout", str(bt)])
                d = Deadlines(cfg, load=load)
                longest_silence = max(d.final_wait_s, bt) + 2 * bt
                margin = min(2 * bt, d.step_s)
                assert longest_silence <= d.progress_s - margin + 1e-9, (bt, robots, load, d)
                assert d.final_wait_s >= bt
