"""A mission's output directory: checked, locked while the mission writes it, cleared on --force.

- `--out` must be a directory we can create and write; a file there, or a parent we cannot
  create, is bad input (exit 2, one line).
- The lock: `hotspot.lock` in the directory, held with flock(2) for as long as the runner or any
  of its children lives (the children inherit the locked file description), and holding the
  runner's pid, its start time, the mission and the children's process groups as JSON. A second
  mission into the same directory finds the lock held and is refused (exit 2, naming the
  mission and pid that hold it). A lock file left by a process that is gone (SIGKILL) is not
  held: it is taken over, and the runner says whose it was.
- A directory holding anything but the lock is refused unless `--force`, which first removes the
  files a mission writes (`MISSION_FILES`: summary, configuration, recordings of every robot id
  and incarnation, the picture) and leaves anything else where it is.
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import socket
import time
from pathlib import Path

from field.errors import InputError

LOCK_NAME = "hotspot.lock"
#: what a mission writes in its directory (globs); --force removes these first
MISSION_FILES = ("summary.json", "config.json", "faults.toml", "mission.mcap", "mission.png", "links.png",
                 "robot-*.mcap")


def log_file(out: Path, rid: int) -> Path:
    """Robot rid's log of its current incarnation: `robot-<id>.mcap`."""
    return Path(out) / f"robot-{rid}.mcap"


def kept_log_file(out: Path, rid: int, inc: int) -> Path:
    """The log of robot rid's incarnation inc once a later one has started: `robot-<id>.inc<k>.mcap`."""
    return Path(out) / f"robot-{rid}.inc{inc}.mcap"


def log_paths(out: Path, rid: int) -> list[Path]:
    """Every log of robot rid: earlier incarnations (robot-<id>.inc<k>.mcap) first."""
    return sorted(Path(out).glob(f"robot-{rid}.inc*.mcap"), key=lambda p: int(p.name.split(".inc")[1][:-5])) \
        + [log_file(out, rid)]


def rotate_log(out: Path, rid: int, inc: int) -> Path:
    """A restart (incarnation inc) keeps the previous log aside: robot-<id>.mcap becomes
    robot-<id>.inc<inc-1>.mcap (if it is there); returns the kept file's path."""
    cur, prev = log_file(out, rid), kept_log_file(out, rid, inc - 1)
    if cur.exists():
        os.replace(cur, prev)
    return prev


class OutputError(InputError):
    """An --out that cannot be used (exit 2): a file, not writable, in use, not empty."""


def _start_time(pid: int) -> int | None:
    """The process's start time in clock ticks since boot (/proc/PID/stat field 22), to tell a
    pid from a later process that reuses it."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        return int(stat.rsplit(")", 1)[1].split()[19])
    except (OSError, ValueError, IndexError):
        return None


def check_out_dir(path: Path, flag: str = "--out") -> Path:
    """Create the directory (and its parents) or raise OutputError with one line."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise OutputError(f"{flag} {path}: exists and is not a directory")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise OutputError(f"{flag} {path}: cannot create the directory: {e.strerror}") from None
    if not os.access(path, os.W_OK | os.X_OK):
        raise OutputError(f"{flag} {path}: the directory is not writable")
    return path


def check_out_file(path, flag: str = "--out") -> Path:
    """A file we are about to write: its directory must exist and be writable, and it must not
    be a directory (OutputError, one line)."""
    path = Path(path)
    if path.is_dir():
        raise OutputError(f"{flag} {path}: is a directory, expected a file name")
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise OutputError(f"{flag} {path}: the directory {parent} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise OutputError(f"{flag} {path}: the directory {parent} is not writable")
    if path.exists() and not os.access(path, os.W_OK):
        raise OutputError(f"{flag} {path}: the file is not writable")
    return path


class OutputDir:
    """The locked output directory of one mission (see the module docstring)."""

    def __init__(self, path, mission: str, force: bool = False, flag: str = "--out"):
        self.path = check_out_dir(Path(path), flag)
        self.lock_path = self.path / LOCK_NAME
        self.mission, self.force, self.flag = mission, force, flag
        self.fd: int | None = None
        self.notes: list[str] = []
        self.pgids: list[int] = []

    # ------------------------------------------------------------------ the lock
    def acquire(self) -> "OutputDir":
        for _ in range(5):
            try:
                fd = os.open(self.lock_path, os.O_RDWR | os.O_CREAT, 0o644)
            except OSError as e:
                raise OutputError(f"{self.flag} {self.path}: cannot create {LOCK_NAME}: {e.strerror}") from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as e:
                holder = _read(fd)
                os.close(fd)
                if e.errno in (errno.EWOULDBLOCK, errno.EAGAIN):
                    raise OutputError(f"{self.flag} {self.path} is in use by mission {holder.get('mission', '?')} "
                                      f"(pid {holder.get('pid', '?')}, lock {self.lock_path}): wait for it to end, "
                                      f"or choose another {self.flag}") from None
                raise OutputError(f"{self.flag} {self.path}: cannot lock {LOCK_NAME}: {e.strerror}") from None
            try:  # the file we locked must still be the one at the path (a releaser unlinks it)
                same = os.fstat(fd).st_ino == os.stat(self.lock_path).st_ino
            except FileNotFoundError:
                same = False
            if not same:
                os.close(fd)
                continue
            old = _read(fd)
            if old:
                self.notes.append(f"took over the lock of mission {old.get('mission', '?')} (pid {old.get('pid', '?')}, "
                                  f"no longer running) in {self.path}")
            self.fd = fd
            self._write()
            break
        else:
            raise OutputError(f"{self.flag} {self.path}: could not take {LOCK_NAME} (it keeps changing)")
        try:
            self._check_contents()
        except BaseException:
            self.release()
            raise
        return self

    def _write(self) -> None:
        doc = {"pid": os.getpid(), "start": _start_time(os.getpid()), "mission": self.mission,
               "host": socket.gethostname(), "since": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "pgids": self.pgids}
        data = (json.dumps(doc) + "\n").encode()
        os.lseek(self.fd, 0, os.SEEK_SET)
        os.ftruncate(self.fd, 0)
        os.write(self.fd, data)

    def add_group(self, pgid: int) -> None:
        """Record a process group of the mission's children in the lock (for whoever finds it)."""
        if self.fd is not None and pgid not in self.pgids:
            self.pgids.append(pgid)
            self._write()

    def release(self) -> None:
        if self.fd is None:
            return
        try:
            os.unlink(self.lock_path)
        except OSError:
            pass
        os.close(self.fd)
        self.fd = None

    def __enter__(self):
        return self.acquire()

    def __exit__(self, *exc):
        self.release()

    # ------------------------------------------------------------------ contents
    def mission_files(self) -> list[Path]:
        found = set()
        for pattern in MISSION_FILES:
            found.update(p for p in self.path.glob(pattern) if p.is_file() or p.is_symlink())
        return sorted(found)

    def _check_contents(self) -> None:
        others = sorted(p.name for p in self.path.iterdir() if p.name != LOCK_NAME)
        if not others:
            return
        if not self.force:
            shown = ", ".join(others[:4]) + (f" and {len(others) - 4} more" if len(others) > 4 else "")
            raise OutputError(f"{self.flag} {self.path} is not empty ({shown}): choose a new directory, or add "
                              f"--force to replace the files of the mission there")
        removed = []
        for f in self.mission_files():
            try:
                f.unlink()
                removed.append(f.name)
            except OSError as e:
                raise OutputError(f"--force: cannot remove {f}: {e.strerror}") from None
        if removed:
            self.notes.append(f"--force: removed {len(removed)} file(s) of an earlier mission from {self.path}")


def _read(fd: int) -> dict:
    try:
        os.lseek(fd, 0, os.SEEK_SET)
        data = os.read(fd, 4096)
        doc = json.loads(data) if data.strip() else {}
        return doc if isinstance(doc, dict) else {}
    except (OSError, ValueError):
        return {}
