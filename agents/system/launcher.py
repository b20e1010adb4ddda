"""The launcher: one process that imports a robot's code once and forks every robot of a mission.

A robot started as a fresh interpreter spends 0.7-0.9 s of CPU before its first step: importing
numpy, scipy, Zenoh and numba and loading the compiled MCTS search from numba's on-disk cache
(profiled: docs/notes/fleet-speed-and-scale.md). A 4-robot fleet on 2 cores paid that four times at
once, on its critical path. The launcher pays it once, in parallel with the runner's own start,
and then forks a robot per request (about 2 ms each); the robots share its pages copy-on-write.

Why fork is safe here: the pitfall of forking is a live Zenoh session (its runtime's threads do
not survive the fork, and the child hangs) or any other thread. The launcher never opens a
session, starts no thread, and stays single-threaded (checked before each fork); every robot
opens its own session after the fork, exactly as an exec'd robot does. Nothing else differs: a
forked robot runs `hotspot robot ...` through the same `cli.main`, with the same arguments and
file descriptors, its own process name and command line (setproctitle, so `ps aux | grep
hotspot` and `pgrep -f "robot --id 2"` find it).

Whose child: the launcher double-forks (launcher -> intermediate -> robot; the intermediate exits
at once) and the runner is a *child subreaper* (prctl PR_SET_CHILD_SUBREAPER), so the orphaned
robot is reparented to the runner: the runner waits for it, reads its exit status and its CPU
(rusage), and signals it, as it does the children it spawns itself (`Adopted`, a Popen-like
handle). The launcher is in the mission's process group, and so is every robot it forks.

Protocol (a Unix SOCK_SEQPACKET pair, one message per datagram): the runner sends
``{"entry": "agents.cli.main:main", "args": [...], "fds": [target fd numbers]}`` (the child
runs `entry` with sys.argv = [hotspot, *args], as the console script does) with the file
descriptors themselves (SCM_RIGHTS:
the child's stdout, stderr, then the runner's pass_fds, which keep their numbers in the child);
the launcher replies ``{"pid": N}`` or ``{"error": "..."}``. End of file on the socket (the runner
closed it, or has gone) ends the launcher. What it imports and calls before its first fork comes
on its command line (`--preload MODULE`, `--init MODULE:FUNCTION`): the launcher itself imports
nothing of the robots'.

`hotspot run --exec-robots` turns it off: every robot is then spawned with exec (the path the
runner falls back to wherever the launcher cannot be used: no prctl, the launcher failed or is gone).
"""

from __future__ import annotations

import argparse
import ctypes
import ctypes.util
import json
import os
import select
import signal
import socket
import sys
import threading
from pathlib import Path

from agents.system.children import LauncherGone, ProcessGroup, hotspot_command, signal_name

PR_SET_CHILD_SUBREAPER = 36
#: what a forked child runs (`hotspot ARGS...`), what the launcher imports before its first fork
#: (a robot's code), and what it calls then (load the compiled MCTS search from numba's cache)
ENTRY = "agents.cli.main:main"
PRELOAD = ("agents.cli.main", "agents.mission.robot_process", "setproctitle")
WARM = "agents.planning.mcts:warm_kernel"
WARM_LLOYD = "agents.planning.partition:warm_lloyd"
#: how long the runner waits for a fork (the launcher's imports, or numba compiling the search on
#: a fresh checkout, come before its first reply)
REPLY_S = 60.0
_MAX_FDS = 16


def enabled() -> bool:
    return sys.platform.startswith("linux")


def set_subreaper(on: bool) -> bool:
    """Make this process the reaper of its orphaned descendants (Linux >= 3.4)."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        return libc.prctl(PR_SET_CHILD_SUBREAPER, 1 if on else 0, 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


# ---------------------------------------------------------------------------- runner side
class Adopted:
    """A Popen-like handle on a robot the launcher forked and the runner adopted (its parent
    since the intermediate exited): poll, wait, returncode, send_signal, kill."""

    def __init__(self, pid: int):
        self.pid = pid
        self.returncode: int | None = None
        self._lock = threading.Lock()

    def poll(self) -> int | None:
        with self._lock:
            if self.returncode is None:
                try:
                    pid, status = os.waitpid(self.pid, os.WNOHANG)
                except ChildProcessError:  # reaped elsewhere: its status is lost
                    self.returncode = 255
                    return self.returncode
                if pid == self.pid:
                    self.returncode = os.waitstatus_to_exitcode(status)
            return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        """Its exit code; raises subprocess.TimeoutExpired after `timeout` seconds."""
        import subprocess

        if self.poll() is not None:
            return self.returncode
        try:
            fd = os.pidfd_open(self.pid)
        except (OSError, AttributeError):
            fd = None
        if fd is not None:
            try:
                ready, _, _ = select.select([fd], [], [], timeout)
            finally:
                os.close(fd)
            if not ready:
                raise subprocess.TimeoutExpired(f"pid {self.pid}", timeout)
        elif timeout is not None:  # no pidfd (an old kernel): poll it
            import time

            end = time.monotonic() + timeout
            while self.poll() is None:
                if time.monotonic() > end:
                    raise subprocess.TimeoutExpired(f"pid {self.pid}", timeout)
                time.sleep(0.01)
            return self.returncode
        with self._lock:
            if self.returncode is None:
                try:
                    _, status = os.waitpid(self.pid, 0)
                    self.returncode = os.waitstatus_to_exitcode(status)
                except ChildProcessError:
                    self.returncode = 255
            return self.returncode

    def send_signal(self, sig: int) -> None:
        if self.poll() is None:
            os.kill(self.pid, sig)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


class Launcher:
    """The runner's handle on its launcher process."""

    def __init__(self, proc, sock: socket.socket):
        self.proc, self.sock = proc, sock
        self._lock = threading.Lock()
        self.gone = False

    @classmethod
    def start(cls, group: ProcessGroup, warm: bool) -> "Launcher | None":
        """Start the launcher in the mission's process group `group`; `warm`: load the compiled
        MCTS search too. None where it cannot be used."""
        if not enabled() or not set_subreaper(True):
            return None
        ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        _, env = hotspot_command()
        argv = [sys.executable, "-m", "agents.system.launcher", "--sock-fd", str(theirs.fileno())]
        for mod in PRELOAD:
            argv += ["--preload", mod]
        if warm:
            argv += ["--init", WARM, "--init", WARM_LLOYD]
        import subprocess

        try:
            proc = group.popen(argv, stdin=subprocess.DEVNULL,
                               stdout=subprocess.DEVNULL, pass_fds=(theirs.fileno(),), env=env)
        except OSError:
            ours.close()
            set_subreaper(False)
            return None
        finally:
            theirs.close()
        return cls(proc, ours)

    def spawn(self, args: list[str], out_fd: int, err_fd: int, pass_fds=()) -> Adopted:
        """Fork `hotspot ARGS...` with stdout on `out_fd`, stderr on `err_fd` and `pass_fds`
        at their numbers; raises LauncherGone if the launcher cannot."""
        fds = [out_fd, err_fd, *pass_fds]
        msg = json.dumps({"entry": ENTRY, "args": list(args), "fds": [1, 2, *pass_fds]}).encode()
        with self._lock:
            if self.gone:
                raise LauncherGone("the launcher has gone")
            try:
                self.sock.settimeout(REPLY_S)
                socket.send_fds(self.sock, [msg], fds)
                reply = self.sock.recv(4096)
            except OSError as e:  # timeout included
                self._lost()
                raise LauncherGone(f"the launcher did not fork: {e}") from None
            if not reply:
                self._lost()
                raise LauncherGone(f"the launcher has gone ({self.status()})")
        rep = json.loads(reply)
        if "pid" not in rep:
            raise LauncherGone(f"the launcher could not fork: {rep.get('error')}")
        return Adopted(int(rep["pid"]))

    def status(self) -> str:
        return signal_name(self.proc.poll())

    def _lost(self) -> None:
        self.gone = True
        if self.proc.poll() is None:
            self.proc.kill()

    def close(self) -> None:
        """End the launcher (end of file on its socket) and reap it; again: nothing."""
        import subprocess

        self.gone = True
        self.sock.close()
        if self.proc.returncode is not None:
            return
        try:
            self.proc.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


def start_for_mission(cfg, in_process: bool, external=(), fork: bool = True) -> tuple:
    """(process group, launcher or None) for a mission of robot processes; the launcher where
    robots are spawned here (not in process, not all external) and `fork` (False: every robot
    exec'd, `hotspot run --exec-robots`). The MCTS search (and, for a
    Lloyd fleet, the compiled Lloyd iteration) is compiled into numba's on-disk cache first if it
    is not there (a fresh checkout), the one place a mission of processes does it, so that no
    robot compiles it; a warm cache is read from its index files,
    without importing numba here."""
    group = ProcessGroup()
    if in_process:
        return group, None
    warm = cfg.planner == "mcts" and cfg.mcts_kernel != "numpy"
    if warm:
        from agents.system.numba_cache import cached

        if not cached():
            from agents.planning.mcts import warm_kernel

            warm_kernel()
    if warm and cfg.partition == "voronoi" and cfg.robots > 1 and cfg.generators == "lloyd":
        from agents.system.numba_cache import LLOYD_FUNCTIONS, LLOYD_MODULE, cached

        if not cached(LLOYD_MODULE, LLOYD_FUNCTIONS):  # likewise the compiled Lloyd iteration
            from agents.planning.partition import warm_lloyd

            warm_lloyd()
    if cfg.robots <= len(set(external)) or not fork:
        return group, None
    return group, Launcher.start(group, warm)


# ---------------------------------------------------------------------------- launcher side
def _call(spec: str):
    """Call "module:function" (a console script's form) and return what it returns."""
    import importlib

    mod, _, fn = spec.partition(":")
    return getattr(importlib.import_module(mod), fn)()


def _become(entry: str, args: list[str], fds: list[int], targets: list[int], named_fd: int) -> None:
    """In the forked robot: put the received descriptors at their numbers, take the robot's
    names, close `named_fd` (the launcher replies once it is closed: a child is findable by its
    command line as soon as the runner knows its pid), and run `hotspot ARGS...` (`entry`,
    "module:function", with sys.argv set); never returns."""
    code = 1
    try:
        import fcntl

        lo = max([*fds, *targets, named_fd, 2]) + 1  # above every number in play: no dup2 clobbers one
        high = [fcntl.fcntl(fd, fcntl.F_DUPFD_CLOEXEC, lo) for fd in fds]
        named = fcntl.fcntl(named_fd, fcntl.F_DUPFD_CLOEXEC, lo)
        for fd in (*fds, named_fd):
            os.close(fd)
        named_fd = named
        for h, t in zip(high, targets):
            os.dup2(h, t)  # inheritable, as pass_fds are
        for h in high:
            os.close(h)
        null = os.open(os.devnull, os.O_RDONLY)
        os.dup2(null, 0)
        os.close(null)
        script = str(Path(sys.executable).with_name("hotspot"))
        sys.argv = [script, *args]
        try:
            import setproctitle

            setproctitle.setproctitle(" ".join([sys.executable, script, *args]))
        except ImportError:
            pass
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        os.close(named_fd)
        code = int(_call(entry) or 0)  # a robot's main ends the process itself (os._exit)
    except SystemExit as e:
        code = e.code if isinstance(e.code, int) else 2
    except BaseException as e:  # noqa: BLE001 - the child must never return into the launcher
        try:
            sys.stderr.write(f"hotspot: internal error: {type(e).__name__}: {e}\n")
        except (OSError, ValueError):
            pass
    finally:
        for s in (sys.stdout, sys.stderr):
            try:
                s.flush()
            except (OSError, ValueError):
                pass
        os._exit(code)


def _fork(sock: socket.socket, req: dict, fds: list[int]) -> dict:
    if threading.active_count() != 1:  # a thread at fork time would be lost in the child
        return {"error": f"{threading.active_count()} threads in the launcher"}
    r, w = os.pipe()  # the intermediate says the robot's pid on it
    named_r, named_w = os.pipe()  # closed by the robot once it has its names (or by its death)
    try:
        pid1 = os.fork()
    except OSError as e:
        for fd in (r, w, named_r, named_w):
            os.close(fd)
        return {"error": f"fork: {e}"}
    if pid1 == 0:  # the intermediate: fork the robot, say its pid, exit (the runner adopts it)
        try:
            os.close(r)
            os.close(named_r)
            pid2 = os.fork()
            if pid2 == 0:
                os.close(w)
                sock.close()
                _become(req["entry"], req["args"], fds, req["fds"], named_w)
            os.write(w, str(pid2).encode())
        finally:
            os._exit(0)
    os.close(w)
    os.close(named_w)
    data = b""
    try:
        while chunk := os.read(r, 64):
            data += chunk
        while os.read(named_r, 64):
            pass
    finally:
        os.close(r)
        os.close(named_r)
        os.waitpid(pid1, 0)  # once it is reaped, the robot's parent is the runner
    return {"pid": int(data)} if data else {"error": "the intermediate process failed to fork"}


def serve(sock_fd: int, preload=(), init=()) -> int:
    import importlib

    from comms.lifeline import set_process_name

    set_process_name("hotspot-launch")
    sock = socket.socket(fileno=sock_fd)
    for mod in preload:  # a robot's imports, once (the reason this process exists)
        try:
            importlib.import_module(mod)
        except ImportError:  # setproctitle: optional (the robots keep the launcher's command line)
            pass
    for spec in init:
        _call(spec)
    while True:
        try:
            msg, fds, _, _ = socket.recv_fds(sock, 65536, _MAX_FDS)
        except (OSError, InterruptedError):
            return 0
        if not msg:
            for fd in fds:
                os.close(fd)
            return 0  # the runner closed its end, or has gone
        try:
            req = json.loads(msg)
            if (len(req.get("fds", ())) != len(fds) or not isinstance(req.get("args"), list)
                    or ":" not in str(req.get("entry"))):
                reply = {"error": "malformed request"}
            else:
                reply = _fork(sock, req, fds)
        except ValueError:
            reply = {"error": "malformed request"}
        finally:
            for fd in fds:
                os.close(fd)
        try:
            sock.send(json.dumps(reply).encode())
        except OSError:
            return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m agents.system.launcher",
                                description="Fork the robots of a mission for its runner (not for direct use).")
    p.add_argument("--sock-fd", type=int, required=True, help="the runner's end of the socket pair")
    p.add_argument("--preload", action="append", default=[], metavar="MODULE", help="import before the first fork")
    p.add_argument("--init", action="append", default=[], metavar="MODULE:FUNCTION",
                   help="call before the first fork (after --preload)")
    a = p.parse_args(argv)
    try:
        return serve(a.sock_fd, a.preload, a.init)
    except Exception as e:  # one line (the runner then starts its robots with exec)
        sys.stderr.write(f"hotspot: the launcher failed: {type(e).__name__}: {' '.join(str(e).split())}\n")
        return 1


if __name__ == "__main__":
    code = main()
    sys.stdout.flush()
    os._exit(code)  # no interpreter teardown (numba's costs 0.5 s)
