"""The launcher (agents/system/launcher.py): robots forked from one pre-imported process, adopted
by the runner, with the same file descriptors, exit codes and science as exec'd robots."""

import json
import os
import subprocess
import sys

import pytest

from agents.system.children import Child, LauncherGone, ProcessGroup
from agents.system.launcher import Launcher, set_subreaper
from tests.conftest import hotspot_cmd

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="prctl and pidfd are Linux's")


@pytest.fixture
def launcher():
    group = ProcessGroup()
    la = Launcher.start(group, warm=False)
    assert la is not None
    try:
        yield la, group
    finally:
        la.close()
        set_subreaper(False)


def read_all(fd: int) -> str:
    with os.fdopen(fd, "rb") as f:
        return f.read().decode()


def test_a_forked_child_gets_its_exit_code_its_streams_and_its_fds_at_their_numbers(launcher, tmp_path):
    la, group = launcher
    keep_r, keep_w = os.pipe()  # stands for the runner's ParentPipe: its read end goes to the child
    try:
        r, w = os.pipe()
        # bad input in the child: argparse's exit 2 and its message reach us
        p = la.spawn(["robot", "--id", "x"], w, w)
        os.close(w)
        assert p.wait(timeout=60) == 2
        assert "invalid int value: 'x'" in read_all(r)
        # a passed descriptor is open in the child at its number (else "--watch-fd N is not an open
        # file descriptor"): the child gets past it, to the missing configuration
        r, w = os.pipe()
        missing = tmp_path / "nope.json"
        p = la.spawn(["robot", "--id", "0", "--mission", "m", "--config", str(missing), "--watch-fd", str(keep_r)],
                     w, w, (keep_r,))
        os.close(w)
        assert p.wait(timeout=60) == 2
        err = read_all(r)
        assert "is not an open file descriptor" not in err and str(missing) in err, err
    finally:
        os.close(keep_r)
        os.close(keep_w)


def test_the_runner_adopts_what_the_launcher_forks_and_sees_it_killed(launcher):
    la, group = launcher
    r, w = os.pipe()
    # a robot that waits for a configuration nobody serves: it blocks until killed
    p = la.spawn(["robot", "--id", "0", "--mission", "m", "--connect", "tcp/127.0.0.1:9"], w, w)
    os.close(w)
    with open(f"/proc/{p.pid}/stat") as f:
        ppid = int(f.read().rsplit(")", 1)[1].split()[1])
    assert ppid == os.getpid()  # reparented to us, the subreaper, once the intermediate exited
    assert os.getpgid(p.pid) == group.pgids[0] == la.proc.pid  # in the mission's group, which the launcher founded
    with open(f"/proc/{p.pid}/cmdline", "rb") as f:
        assert b"robot --id 0 --mission m" in f.read()  # its own command line (setproctitle)
    assert p.poll() is None
    with pytest.raises(subprocess.TimeoutExpired):
        p.wait(timeout=0.2)
    p.kill()
    assert p.wait(timeout=30) == -9
    assert p.poll() == -9
    os.close(r)


def test_a_child_falls_back_to_exec_when_the_launcher_has_gone(launcher):
    la, group = launcher
    la.proc.kill()
    la.proc.wait()
    with pytest.raises(LauncherGone):
        la.spawn(["robot", "--help"], 1, 2)
    c = Child("robot 0", ["robot", "--id", "x"], group, launcher=la)
    assert not c.forked
    assert c.wait(timeout=60) == 2
    assert "invalid int value" in c.last_error()


FLEET = ["--robots", "3", "--budget", "24", "--epoch-steps", "6", "--iterations", "15", "--seed", "3"]


def test_forked_and_execd_fleets_have_the_same_science(tmp_path):
    """Same seed, same configuration: the launcher changes how robots start, not what they do."""
    out = {}
    for how, flags in (("forked", []), ("exec", ["--exec-robots"])):
        p = subprocess.run(hotspot_cmd("run", *FLEET, *flags, "--out", str(tmp_path / how), "--json"),
                           capture_output=True, timeout=300)
        assert p.returncode == 0, p.stderr.decode()[-2000:]
        out[how] = json.loads(p.stdout)
    for how, s in out.items():
        assert [r["started"] for r in s["robots"]] == [how] * 3
    a, b = out["forked"], out["exec"]
    assert a["hotspot"] == b["hotspot"] and a["metrics"] == b["metrics"] and a["curves"] == b["curves"]
    assert [r["dataset_digest"] for r in a["robots"]] == [r["dataset_digest"] for r in b["robots"]]
    assert a["comms"]["barrier_timeouts"] == b["comms"]["barrier_timeouts"] == 0


def test_a_launcher_that_fails_says_so_in_one_line():
    import socket

    ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    try:
        p = subprocess.run([sys.executable, "-m", "agents.system.launcher", "--sock-fd", str(theirs.fileno()),
                            "--init", "agents.no_such_module:f"], pass_fds=(theirs.fileno(),), capture_output=True,
                           timeout=60, text=True)
    finally:
        ours.close()
        theirs.close()
    assert p.returncode == 1
    assert p.stderr.strip().splitlines() == ["hotspot: the launcher failed: ModuleNotFoundError: "
                                             "No module named 'agents.no_such_module'"], p.stderr


@pytest.mark.parametrize("pidfd", [True, False], ids=["pidfd", "no-pidfd"])
def test_an_adopted_childs_wait_times_out_then_sees_its_signal(monkeypatch, pidfd):
    """Adopted.wait with pidfd_open and without it (kernels before 5.3: it polls waitpid):
    a timeout raises TimeoutExpired while the child lives; after SIGKILL it returns -9."""
    from agents.system.launcher import Adopted

    if not pidfd:
        monkeypatch.delattr(os, "pidfd_open", raising=False)
    p = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    child = Adopted(p.pid)  # our own child, as an adopted robot is: waitpid reaches it
    try:
        with pytest.raises(subprocess.TimeoutExpired):
            child.wait(timeout=0.2)
        assert child.poll() is None
        child.kill()
        assert child.wait(timeout=30) == -9 and child.returncode == -9
    finally:
        if child.returncode is None:
            p.kill()
            child.wait()
        p.returncode = child.returncode  # reaped through Adopted: Popen must not wait for it again
