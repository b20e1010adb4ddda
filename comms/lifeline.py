"""A supervised process's lifeline to the runner that started it (agents/system/children.py).

- `set_process_name(name)`: the kernel's process name (prctl PR_SET_NAME through ctypes, at most
  15 bytes: `hotspot-robot3`, `hotspot-record`), what `ps -e`, `top` and `pgrep` show.
- `watch_parent(fd, on_gone)`: a thread blocks on the read end of a pipe whose write end only
  the runner holds; end of file means the runner's process has gone (SIGKILL included), and
  `on_gone()` is called.
- `quiet_std_streams()`: a supervised child's stdout and stderr are pipes to the runner; once
  the runner has gone, writing to them fails (EPIPE); the child must still finish its files, so
  such writes are dropped instead of raising.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys
import threading

PR_SET_NAME = 15


def set_process_name(name: str) -> None:
    """The kernel's name of this process (15 bytes at most; nothing happens where prctl is missing)."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        libc.prctl(PR_SET_NAME, ctypes.c_char_p(name.encode()[:15]), 0, 0, 0)
    except (OSError, AttributeError):
        pass


def watch_parent(fd: int | None, on_gone) -> None:
    """Call `on_gone()` (from a daemon thread) once the pipe `fd` from the runner reaches end of
    file: the runner's process has gone. Nothing if fd is None (a process started by hand)."""
    if fd is None:
        return
    try:
        os.fstat(fd)
    except OSError:
        from comms.errors import CommsInputError

        raise CommsInputError(f"--watch-fd {fd} is not an open file descriptor") from None

    def run():
        while True:
            try:
                data = os.read(fd, 64)
            except InterruptedError:
                continue
            except OSError:
                data = b""
            if not data:
                on_gone()
                return

    threading.Thread(target=run, name="watch-parent", daemon=True).start()


class _Quiet:
    """A text stream that drops what it cannot write once its reader has gone."""

    def __init__(self, stream):
        self._s = stream
        self._broken = False

    def write(self, text):
        if not self._broken:
            try:
                return self._s.write(text)
            except (OSError, ValueError):
                self._broken = True
        return len(text)

    def flush(self):
        if not self._broken:
            try:
                self._s.flush()
            except (OSError, ValueError):
                self._broken = True

    def __getattr__(self, name):
        return getattr(self._s, name)


def quiet_std_streams() -> None:
    if not isinstance(sys.stdout, _Quiet):
        sys.stdout = _Quiet(sys.stdout)
    if not isinstance(sys.stderr, _Quiet):
        sys.stderr = _Quiet(sys.stderr)
