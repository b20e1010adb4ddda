"""A fleet of robot processes shows its progress on stderr (agents/mission/progress.py): each
robot's last surfacing heard, the fleet's mission time and surfacings; off with --json or when
stderr is not a terminal unless --progress is given."""

import io
import re
import subprocess
from types import SimpleNamespace

from agents.plan.options import RunOptions
from agents.mission.progress import FleetProgress, enabled
from tests.conftest import hotspot_cmd

CFG = SimpleNamespace(n_steps=23, epoch_steps=10)


def test_lines_name_each_robots_surfacing_and_draw_only_changes():
    s = io.StringIO()
    p = FleetProgress(CFG, tty=False, stream=s)
    p.update({0: (0, "run"), 1: (0, "run")})
    p.update({0: (0, "run"), 1: (0, "run")})  # unchanged: no line
    p.update({0: (20, "run"), 1: (10, "run")})
    p.update({0: (23, "done"), 1: (20, "lost")})
    lines = s.getvalue().splitlines()
    assert lines[0] == "  mission time 0/23, surfacings 0/3, robots 0:0 1:0"
    assert re.fullmatch(r"  mission time 10/23, surfacings 1/3, robots 0:20 1:10, ~\d+ s left", lines[1])
    assert lines[2] == "  mission time 23/23, surfacings 3/3, robots 0:done 1:lost" and len(lines) == 3


def test_a_terminal_line_is_rewritten_in_place_and_ended():
    s = io.StringIO()
    p = FleetProgress(CFG, tty=True, stream=s)
    p.update({0: (10, "run")})
    p.close()
    assert s.getvalue().startswith("\r  mission time 10/23") and s.getvalue().endswith("\n")


def test_off_unless_asked_when_stderr_is_not_a_terminal():
    # pytest's stderr is not a terminal
    assert enabled(RunOptions(progress=False, json=False))[0] is False
    assert enabled(RunOptions(progress=True, json=True))[0] is True
    assert FleetProgress.for_options(CFG, RunOptions(progress=False, json=False)) is None


def test_a_fleet_of_processes_shows_every_robots_progress(tmp_path):
    p = subprocess.run(hotspot_cmd("run", "--robots", "2", "--budget", "10", "--epoch-steps", "5", "--iterations",
                                   "10", "--grid", "30", "--seed", "1", "--progress", "--json",
                                   "--out", str(tmp_path / "m")),
                       capture_output=True, text=True, timeout=240)
    assert p.returncode == 0, p.stderr[-2000:]
    lines = [ln for ln in p.stderr.splitlines() if ln.startswith("  mission time ")]
    assert lines, p.stderr[-2000:]
    times = [int(re.match(r"  mission time (\d+)/10", ln).group(1)) for ln in lines]
    assert times == sorted(times)  # the fleet's time never goes back
    assert lines[-1].startswith("  mission time 10/10, surfacings 2/2, robots 0:done 1:done"), lines
    assert p.stdout.lstrip().startswith("{")  # --json's stdout stays the summary alone
