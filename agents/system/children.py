"""The runner's child processes (robots, recorder), and a child's side of being supervised.

Runner side:
- `hotspot_command(*args)`: how a child is started: the `hotspot` console script beside
  `sys.executable` when it exists (so `ps aux | grep hotspot` finds every child), else
  `python -m agents.cli`; PYTHONPATH puts this very source tree first, so a child runs
  the runner's code whatever the working directory.
- `ProcessGroup`: every child of a mission runs in one process group of its own (not the
  terminal's: a Ctrl-C reaches the runner only, which stops the mission in order), so the whole
  mission can be signalled at once (`killpg`).
- `ParentPipe`: a pipe whose write end only the runner holds. A child gets the read end
  (`--watch-fd N`) and a thread that blocks on it: end of file means the runner has gone (also
  when it was SIGKILLed, where no cleanup of the runner's can run), and the child stops.
- `Child`: one spawned child, its stdout and stderr forwarded line by line to the runner's
  stderr by a thread that keeps the last lines (a child that fails to start is reported with its
  own one-line error).

The child's side (its name, the watch on the pipe, its streams) is comms/lifeline.py, which the
recorder (logs/) uses too.
"""

from __future__ import annotations

import collections
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

from field.errors import EnvironmentFailure, InputError

#: lines of a child's output kept for its one-line error
KEEP_LINES = 20


# ---------------------------------------------------------------------------- runner side
def hotspot_command(*args: str) -> tuple[list[str], dict]:
    """(argv, env) that start `hotspot ARGS...` with this interpreter and this source tree."""
    script = Path(sys.executable).with_name("hotspot")
    if script.is_file():
        argv = [sys.executable, str(script), *args]
    else:
        argv = [sys.executable, "-m", "agents.cli", *args]
    root = str(Path(__file__).resolve().parents[2])  # the tree holding agents/, comms/, ...
    env = dict(os.environ)
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return argv, env


def signal_name(returncode: int | None) -> str:
    """'exit 1', 'killed by SIGKILL' (Popen's negative return codes), 'running'."""
    if returncode is None:
        return "running"
    if returncode < 0:
        try:
            return f"killed by {signal.Signals(-returncode).name}"
        except ValueError:
            return f"killed by signal {-returncode}"
    if returncode > 128:
        try:
            return f"exit {returncode} ({signal.Signals(returncode - 128).name})"
        except ValueError:
            pass
    return f"exit {returncode}"


class ProcessGroup:
    """The process group(s) of a mission's children. The first child founds the group; later
    ones join it; if every member has gone by then (a group cannot be joined once empty), the
    next child founds a new one, also kept here."""

    def __init__(self):
        self.pgids: list[int] = []

    def popen(self, argv, **kw) -> subprocess.Popen:
        if self.pgids:
            try:
                return subprocess.Popen(argv, process_group=self.pgids[-1], **kw)
            except PermissionError:  # the group is gone (EPERM): found a new one
                pass
        p = subprocess.Popen(argv, process_group=0, **kw)
        self.pgids.append(p.pid)
        return p

    def signal(self, sig: int) -> None:
        for g in self.pgids:
            try:
                os.killpg(g, sig)
            except (ProcessLookupError, PermissionError):
                pass

    def alive(self) -> bool:
        """Is any process of the mission's groups still there (zombies included)?"""
        for g in self.pgids:
            try:
                os.killpg(g, 0)
                return True
            except ProcessLookupError:
                continue
            except PermissionError:
                return True
        return False


class ParentPipe:
    """A pipe whose write end stays in the runner (never inherited: PEP 446), whose read end
    every child gets; the children see end of file when the runner's process is gone."""

    def __init__(self):
        self.read_fd, self._write_fd = os.pipe()

    def close(self) -> None:
        for fd in (self.read_fd, self._write_fd):
            try:
                os.close(fd)
            except OSError:
                pass


class Child:
    """One child process of the mission: `name` says who it is in messages ('robot 2',
    'the recorder'). stdout is a pipe for the caller if `capture_stdout`, else it goes with
    stderr to our stderr, line by line, through a thread that keeps the last lines."""

    def __init__(self, name: str, args: list[str], group: ProcessGroup, pass_fds=(), capture_stdout=False,
                 launcher=None):
        self.name = name
        r, w = os.pipe()
        try:
            self.proc = None
            if launcher is not None and not capture_stdout:  # forked by the launcher (launcher.py)
                try:
                    self.proc = launcher.spawn(args, w, w, tuple(pass_fds))
                except LauncherGone as e:
                    sys.stderr.write(f"hotspot: {e}; starting {name} with exec\n")
            self.forked = self.proc is not None
            if self.proc is None:
                argv, env = hotspot_command(*args)
                self.proc = group.popen(argv, stdin=subprocess.DEVNULL,
                                        stdout=subprocess.PIPE if capture_stdout else w,
                                        stderr=w, pass_fds=tuple(pass_fds), env=env)
        except BaseException:
            os.close(r)
            raise
        finally:
            os.close(w)
        self.pid = self.proc.pid
        self.lines: collections.deque[str] = collections.deque(maxlen=KEEP_LINES)
        self._tee = threading.Thread(target=self._forward, args=(r,), name=f"tee-{self.pid}", daemon=True)
        self._tee.start()

    def _forward(self, fd: int) -> None:
        with os.fdopen(fd, "rb") as f:
            for raw in f:
                line = raw.decode(errors="replace")
                self.lines.append(line.rstrip("\n"))
                try:
                    sys.stderr.write(line)
                    sys.stderr.flush()
                except (OSError, ValueError):
                    pass

    def poll(self) -> int | None:
        return self.proc.poll()

    @property
    def returncode(self) -> int | None:
        return self.proc.returncode

    def running(self) -> bool:
        return self.proc.poll() is None

    def send(self, sig: int) -> None:
        if self.proc.poll() is None:
            try:
                self.proc.send_signal(sig)
            except ProcessLookupError:
                pass

    def kill(self) -> None:
        self.send(signal.SIGKILL)

    def wait(self, timeout: float | None = None) -> int | None:
        try:
            return self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            return None

    def drain(self, timeout: float = 2.0) -> None:
        """Wait for its output to be forwarded (after it exited)."""
        self._tee.join(timeout)

    def last_error(self) -> str:
        """Its one-line error ('hotspot: ...' as the CLI prints it), else its last line."""
        self.drain()
        lines = [l for l in self.lines if l.strip()]
        for l in reversed(lines):
            if l.startswith("hotspot:"):
                l = l[len("hotspot:"):].strip()
                return l[len("error:"):].strip() if l.startswith("error:") else l
        return lines[-1].strip() if lines else "(no output)"

    def status(self) -> str:
        return signal_name(self.proc.poll())


# ---------------------------------------------------------------------------- failures and signals
class LauncherGone(RuntimeError):
    """The launcher (agents/system/launcher.py) could not fork a child (it failed, hung or has
    gone): the child is spawned with exec instead."""


class StartFailed(EnvironmentFailure):
    """A child failed to start, or the fleet was not complete in time (exit 1, one plain line)."""


class StartRefused(InputError):
    """A child refused its input at start (it exited 2): the mission's input is bad (exit 2)."""


class NameInUse(InputError):
    """The mission's name is already live on the Zenoh network (exit 2)."""


class CutShort(Exception):
    """Raised by the second signal's handler while the runner builds the summary."""


class StopSignals:
    """SIGINT and SIGTERM while a mission runs: the first is only noted (`names`, polled by the
    supervisor: an orderly stop); the second also calls `on_second` from the handler (which may
    raise). Installed only in the main thread; the previous handlers come back on exit."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self, on_second=None):
        self.names: list[str] = []
        self.on_second = on_second
        self._old = {}

    def _handler(self, signum, frame):
        self.names.append(signal.Signals(signum).name)
        if len(self.names) >= 2 and self.on_second is not None:
            self.on_second()

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for s in self.SIGNALS:
                self._old[s] = signal.signal(s, self._handler)
        return self

    def __exit__(self, *exc):
        for s, h in self._old.items():
            signal.signal(s, h)
        self._old = {}
