#!/usr/bin/env python3
"""Hosts that are really apart, on one machine: Linux network namespaces joined by veth pairs.

A *lab* is a set of named hosts, each a network namespace with its own address on a private
subnet; a host's processes start inside it with `ip netns exec`. Two topologies:

- ``bridge`` (default): every host's ``eth0`` is one end of a veth pair whose other end is a port
  of bridge ``br0`` in a namespace of its own (``<lab>-hub``, no address). Every host reaches
  every other one directly, at ``10.77.0.<i+1>/24``.
- ``star``: a ``center`` host (e.g. a Zenoh router) has one veth pair to each leaf host, each
  pair its own subnet ``10.77.<k>.0/24`` (center ``.1``, leaf ``.2``); the center also holds the
  service address ``10.77.255.1`` (on its loopback), and each leaf has exactly one route beyond
  its link: to that address via the center. The center does not forward (``ip_forward=0``), so
  leaves reach the center and nothing else: no leaf-to-leaf route exists.

Nothing is created in this machine's own network namespace: the veth pairs are created inside
the lab's namespaces (``ip -n NS link add ... peer ... netns NS2``), the bridge lives in the
hub namespace, and no namespace has a route out of the lab, so traffic flows only between the
lab's own addresses.

Names carry the creating process's pid: namespaces are ``hsn<pid>x<k>-<host>`` (``k`` counts the
labs that process made) and a state file ``/run/hotspot-netns/<pid>x<k>.json`` records the hosts
and the creator's start time. Everything is removed on exit, also on failure: the context manager,
an ``atexit`` hook and a SIGTERM handler (SIGINT raises KeyboardInterrupt, which unwinds the same
way) all call :meth:`Lab.down`, which kills what still runs inside the namespaces and deletes them.
After a SIGKILL nothing can run, so every :meth:`Lab.up` first removes the labs whose creator is
dead (its pid gone, or reused by a process that started later): those and nothing else.

A *cut* (:meth:`Lab.cut`) sets the far end of a host's link down (the bridge port, or the
center's side): the host keeps its address and routes, its packets are silently lost, as when a
cable is pulled or a vehicle leaves radio range; :meth:`Lab.restore` brings it back. This kernel
has no netem, so there is no delay or loss rate, only up and down.

Python::

    from tools.netns import Lab
    with Lab(["a", "b"]) as lab:                    # bridge: a = 10.77.0.1, b = 10.77.0.2
        srv = lab.popen("a", ["python3", "-m", "http.server", "8000"])
        lab.run("b", ["curl", f"http://{lab.addr('a')}:8000/"])
        lab.cut("b"); lab.restore("b")

Command line (root)::

    python3 tools/netns.py up 3                     # hosts h0 h1 h2; holds the lab until Ctrl-C
    python3 tools/netns.py up --hosts router,a,b --topology star --center router
    python3 tools/netns.py list                     # labs, their creators, hosts and addresses
    python3 tools/netns.py run [--lab LAB] h1 -- python3 -m http.server   # options before the host
    python3 tools/netns.py cut h1; python3 tools/netns.py restore h1
    python3 tools/netns.py down [LAB]               # stop a live lab (signals its creator) or remove a dead one

Bad input exits 2 with one line; a failing `ip` command exits 1 with its message.
"""

from __future__ import annotations

import argparse
import atexit
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

PREFIX = "hsn"
STATE_DIR = Path(os.environ.get("HOTSPOT_NETNS_STATE", "/run/hotspot-netns"))
HOST_RE = re.compile(r"^[a-z][a-z0-9]{0,11}$")  # the center's interface v-<host> fits IFNAMSIZ
NS_RE = re.compile(rf"^{PREFIX}(\d+)x(\d+)-([a-z][a-z0-9]{{0,11}})$")
SUBNET = "10.77"
SERVICE_ADDR = f"{SUBNET}.255.1"
TOPOLOGIES = ("bridge", "star")
HUB = "hub"

_counter = 0
_counter_lock = threading.Lock()


class NetnsError(RuntimeError):
    """A namespace operation failed (the `ip` command's own message)."""


class BadInput(ValueError):
    """A request the caller must fix (a bad host name, an unknown lab)."""


def unavailable() -> str | None:
    """Why labs cannot be built here (None if they can): not root, no `ip`, no netns support."""
    if os.geteuid() != 0:
        return "network namespaces need root (CI runs as root)"
    if shutil.which("ip") is None:
        return "the `ip` command (iproute2) is not installed"
    p = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True)
    if p.returncode != 0:
        return f"`ip netns` does not work here: {p.stderr.strip()}"
    return None


def _ip(*args: str) -> str:
    p = subprocess.run(["ip", *args], capture_output=True, text=True)
    if p.returncode != 0:
        raise NetnsError(f"ip {' '.join(args)}: {p.stderr.strip() or 'exit ' + str(p.returncode)}")
    return p.stdout


def _in_ns(ns: str, *argv: str) -> str:
    p = subprocess.run(["ip", "netns", "exec", ns, *argv], capture_output=True, text=True)
    if p.returncode != 0:
        raise NetnsError(f"ip netns exec {ns} {' '.join(argv)}: {p.stderr.strip()}")
    return p.stdout


def _start_ticks(pid: int) -> int | None:
    """The process's start time (clock ticks since boot, /proc/<pid>/stat field 22), None if gone."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return int(stat.rsplit(")", 1)[1].split()[19])


def _namespaces() -> list[str]:
    out = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
    return [line.split()[0] for line in out.splitlines() if line.strip()]


def _pids_in(ns: str) -> list[int]:
    p = subprocess.run(["ip", "netns", "pids", ns], capture_output=True, text=True)
    return [int(x) for x in p.stdout.split()] if p.returncode == 0 else []


@dataclass
class Host:
    name: str
    ns: str
    addr: str                       # the address other hosts reach it at
    link_ns: str = ""               # where the far end of its link lives (hub or center)
    link: str = ""                  # that far end's interface name
    addrs: list[str] = field(default_factory=list)

    def cmd(self, argv) -> list[str]:
        return ["ip", "netns", "exec", self.ns, *map(str, argv)]


@dataclass
class LabState:
    """What a lab's state file says (also what `list` shows)."""
    lab: str
    pid: int
    start_ticks: int | None
    topology: str
    hosts: dict[str, Host]
    namespaces: list[str]

    def creator_alive(self) -> bool:
        ticks = _start_ticks(self.pid)
        return ticks is not None and (self.start_ticks is None or ticks == self.start_ticks)

    @staticmethod
    def load(path: Path) -> "LabState | None":
        try:
            d = json.loads(path.read_text())
            return LabState(d["lab"], d["pid"], d.get("start_ticks"), d["topology"],
                            {k: Host(**v) for k, v in d["hosts"].items()}, d["namespaces"])
        except (OSError, ValueError, KeyError, TypeError):
            return None


def _lab_of(ns: str) -> tuple[str, int] | None:
    m = NS_RE.match(ns)
    return (f"{m.group(1)}x{m.group(2)}", int(m.group(1))) if m else None


def _remove_namespaces(names: list[str]) -> None:
    """Kill whatever runs inside (it belongs to the lab), then delete. Errors are collected."""
    errors = []
    for ns in names:
        for pid in _pids_in(ns):
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
    for ns in names:
        p = subprocess.run(["ip", "netns", "delete", ns], capture_output=True, text=True)
        if p.returncode != 0 and ns in _namespaces():
            errors.append(f"{ns}: {p.stderr.strip()}")
    if errors:
        raise NetnsError("cannot delete namespaces: " + "; ".join(errors))


def labs() -> dict[str, LabState]:
    """Every lab of this harness on the machine: from state files, and from namespace names."""
    out: dict[str, LabState] = {}
    if STATE_DIR.is_dir():
        for f in STATE_DIR.glob("*.json"):
            st = LabState.load(f)
            if st is not None:
                out[st.lab] = st
    for ns in _namespaces():
        lab = _lab_of(ns)
        if lab is None:
            continue
        st = out.get(lab[0])
        if st is None:  # no state file (creator died while building): the pid is all we know
            st = out[lab[0]] = LabState(lab[0], lab[1], None, "?", {}, [])
        if ns not in st.namespaces:
            st.namespaces.append(ns)
    return out


def sweep() -> list[str]:
    """Remove the labs whose creator is dead; return their names. Live labs are never touched."""
    removed = []
    for name, st in sorted(labs().items()):
        if st.creator_alive():
            continue
        present = set(_namespaces())
        _remove_namespaces([ns for ns in st.namespaces if ns in present])
        (STATE_DIR / f"{name}.json").unlink(missing_ok=True)
        removed.append(name)
    return removed


class Lab:
    """N hosts in network namespaces (see the module docstring). Use as a context manager."""

    def __init__(self, hosts, topology: str = "bridge", center: str | None = None):
        if isinstance(hosts, int):
            if not 1 <= hosts <= 200:
                raise BadInput(f"a lab has 1 to 200 hosts, not {hosts}")
            hosts = [f"h{i}" for i in range(hosts)]
        hosts = list(hosts)
        if not hosts:
            raise BadInput("a lab needs at least one host")
        for h in hosts:
            if not HOST_RE.match(h) or h == HUB:
                raise BadInput(f"bad host name {h!r}: 1-12 characters of [a-z0-9], starting with a letter, not 'hub'")
        if len(set(hosts)) != len(hosts):
            raise BadInput(f"duplicate host names in {hosts}")
        if topology not in TOPOLOGIES:
            raise BadInput(f"unknown topology {topology!r} (one of {', '.join(TOPOLOGIES)})")
        if topology == "star":
            center = center or hosts[0]
            if center not in hosts:
                raise BadInput(f"the star's center {center!r} is not one of the hosts {hosts}")
            if len(hosts) > 250:
                raise BadInput("a star has at most 250 leaves")
        elif center is not None:
            raise BadInput("--center is for the star topology")
        global _counter
        with _counter_lock:
            _counter += 1
            k = _counter
        self.pid = os.getpid()
        self.name = f"{self.pid}x{k}"
        self.topology, self.center = topology, center
        self.hosts: dict[str, Host] = {}
        self._names = hosts
        self._namespaces: list[str] = []
        self._procs: list[subprocess.Popen] = []
        self._is_up = False
        self._old_term = None

    # ------------------------------------------------------------------ lifecycle
    def ns(self, host: str) -> str:
        return f"{PREFIX}{self.name}-{host}"

    def up(self) -> "Lab":
        why = unavailable()
        if why:
            raise NetnsError(why)
        sweep()
        atexit.register(self.down)
        self._is_up = True
        try:
            self._build()
            self._write_state()
        except BaseException:
            self.down()
            raise
        return self

    def _add_ns(self, host: str) -> str:
        ns = self.ns(host)
        _ip("netns", "add", ns)
        self._namespaces.append(ns)
        self._write_state()  # from now on a crash leaves a lab the next sweep can attribute
        _ip("-n", ns, "link", "set", "lo", "up")
        return ns

    def _build(self) -> None:
        if self.topology == "bridge":
            hub = self._add_ns(HUB)
            _ip("-n", hub, "link", "add", "br0", "type", "bridge")
            _ip("-n", hub, "link", "set", "br0", "up")
            for i, h in enumerate(self._names):
                ns = self._add_ns(h)
                addr = f"{SUBNET}.0.{i + 1}"
                self._veth(hub, f"v-{h}", ns)
                _ip("-n", hub, "link", "set", f"v-{h}", "master", "br0")
                _ip("-n", hub, "link", "set", f"v-{h}", "up")
                _ip("-n", ns, "addr", "add", f"{addr}/24", "dev", "eth0")
                _ip("-n", ns, "link", "set", "eth0", "up")
                self.hosts[h] = Host(h, ns, addr, hub, f"v-{h}", [addr])
        else:
            c = self.center
            cns = self._add_ns(c)
            _in_ns(cns, "sysctl", "-qw", "net.ipv4.ip_forward=0")
            _ip("-n", cns, "addr", "add", f"{SERVICE_ADDR}/32", "dev", "lo")
            self.hosts[c] = Host(c, cns, SERVICE_ADDR, "", "", [SERVICE_ADDR])
            for k, h in enumerate([h for h in self._names if h != c], start=1):
                ns = self._add_ns(h)
                near, far = f"{SUBNET}.{k}.1", f"{SUBNET}.{k}.2"
                self._veth(cns, f"v-{h}", ns)
                _ip("-n", cns, "addr", "add", f"{near}/24", "dev", f"v-{h}")
                _ip("-n", cns, "link", "set", f"v-{h}", "up")
                _ip("-n", ns, "addr", "add", f"{far}/24", "dev", "eth0")
                _ip("-n", ns, "link", "set", "eth0", "up")
                _ip("-n", ns, "route", "add", f"{SERVICE_ADDR}/32", "via", near)
                self.hosts[h] = Host(h, ns, far, cns, f"v-{h}", [far])
                self.hosts[c].addrs.append(near)

    @staticmethod
    def _veth(ns: str, name: str, peer_ns: str) -> None:
        # Created inside `ns`, its peer moved straight into `peer_ns` as eth0: the machine's own
        # namespace never holds either end.
        _ip("-n", ns, "link", "add", name, "type", "veth", "peer", "name", "eth0", "netns", peer_ns)

    def _write_state(self) -> None:
        STATE_DIR.mkdir(parents=True, exist_ok=True)
        d = {"lab": self.name, "pid": self.pid, "start_ticks": _start_ticks(self.pid), "topology": self.topology,
             "hosts": {k: vars(v) for k, v in self.hosts.items()}, "namespaces": self._namespaces}
        tmp = STATE_DIR / f".{self.name}.json.tmp"
        tmp.write_text(json.dumps(d, indent=1))
        os.replace(tmp, STATE_DIR / f"{self.name}.json")

    def down(self) -> None:
        """Stop every process started here, delete every namespace; safe to call twice."""
        if not self._is_up:
            return
        self._is_up = False
        try:
            atexit.unregister(self.down)
        except Exception:
            pass
        for p in self._procs:
            if p.poll() is None:
                try:
                    os.killpg(p.pid, signal.SIGKILL)
                except (ProcessLookupError, PermissionError):
                    p.kill()
        for p in self._procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                pass
        try:
            _remove_namespaces([ns for ns in self._namespaces if ns in set(_namespaces())])
        finally:
            (STATE_DIR / f"{self.name}.json").unlink(missing_ok=True)

    def __enter__(self) -> "Lab":
        if threading.current_thread() is threading.main_thread():
            self._old_term = signal.getsignal(signal.SIGTERM)
            if self._old_term in (signal.SIG_DFL, None):
                signal.signal(signal.SIGTERM, _raise_on_term)
        try:
            return self.up()
        except BaseException:
            self.__exit__(None, None, None)
            raise

    def __exit__(self, *exc) -> None:
        try:
            self.down()
        finally:
            if self._old_term is not None and threading.current_thread() is threading.main_thread():
                signal.signal(signal.SIGTERM, self._old_term)
                self._old_term = None

    # ------------------------------------------------------------------ using hosts
    def host(self, name: str) -> Host:
        try:
            return self.hosts[name]
        except KeyError:
            raise BadInput(f"no host {name!r} in lab {self.name} (hosts: {', '.join(self.hosts)})") from None

    def addr(self, name: str) -> str:
        return self.host(name).addr

    def popen(self, host: str, argv, **kw) -> subprocess.Popen:
        """Start `argv` inside `host` (its own process group, killed by down() if still running)."""
        kw.setdefault("start_new_session", True)
        p = subprocess.Popen(self.host(host).cmd(argv), **kw)
        self._procs.append(p)
        return p

    def run(self, host: str, argv, **kw) -> subprocess.CompletedProcess:
        kw.setdefault("capture_output", True)
        kw.setdefault("timeout", 60)
        return subprocess.run(self.host(host).cmd(argv), **kw)

    def cut(self, host: str) -> None:
        """Lose every packet to and from `host` (its link's far end goes down)."""
        set_link(self.host(host), "down")

    def restore(self, host: str) -> None:
        set_link(self.host(host), "up")

    def certs(self, directory, client_hosts=()) -> dict:
        """A private CA and, per host, a key and a certificate whose subjectAltName lists the host's
        addresses (and 127.0.0.1, localhost); see tools/certs.py."""
        try:
            from tools.certs import make_pki
        except ImportError:  # run as a script: tools/ itself is on sys.path
            from certs import make_pki

        hosts = {h.name: h.addrs for h in self.hosts.values()}
        hosts.update({c: [] for c in client_hosts})
        return make_pki(directory, hosts)


def _raise_on_term(signum, frame):
    raise SystemExit(128 + signum)


def set_link(h: Host, state: str) -> None:
    if not h.link_ns:
        raise BadInput(f"host {h.name} is the star's center: cut a leaf instead")
    _ip("-n", h.link_ns, "link", "set", h.link, state)


# ---------------------------------------------------------------------- command line

def _find_lab(lab: str | None) -> LabState:
    live = {k: v for k, v in labs().items() if v.creator_alive() and v.hosts}
    if lab is not None:
        if lab not in live:
            raise BadInput(f"no live lab {lab!r} (live: {', '.join(live) or 'none'})")
        return live[lab]
    if len(live) != 1:
        raise BadInput(f"{len(live)} live labs ({', '.join(live) or 'none'}): name one with --lab")
    return next(iter(live.values()))


def _host_of(lab: str | None, host: str) -> Host:
    st = _find_lab(lab)
    if host not in st.hosts:
        raise BadInput(f"no host {host!r} in lab {st.lab} (hosts: {', '.join(st.hosts)})")
    return st.hosts[host]


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        sys.exit(2)


def main(argv=None) -> int:
    p = _Parser(prog="netns.py", description="Hosts in network namespaces on this machine (root).")
    sub = p.add_subparsers(dest="cmd", required=True, parser_class=_Parser)
    u = sub.add_parser("up", help="build a lab and hold it until SIGINT/SIGTERM, then remove it")
    u.add_argument("n", nargs="?", type=int, default=None, help="number of hosts h0..h(N-1)")
    u.add_argument("--hosts", default=None, help="comma-separated host names instead of N")
    u.add_argument("--topology", choices=TOPOLOGIES, default="bridge")
    u.add_argument("--center", default=None, help="the star's center host (default: the first)")
    sub.add_parser("list", help="labs on this machine")
    d = sub.add_parser("down", help="stop a live lab (SIGTERM to its creator); remove dead labs")
    d.add_argument("lab", nargs="?", default=None)
    for name in ("run", "cut", "restore"):
        s = sub.add_parser(name)
        s.add_argument("host")
        s.add_argument("--lab", default=None)
        if name == "run":
            s.add_argument("argv", nargs=argparse.REMAINDER)
    a = p.parse_args(argv)
    try:
        return _dispatch(a)
    except BadInput as e:
        sys.stderr.write(f"netns.py: error: {e}\n")
        return 2
    except NetnsError as e:
        sys.stderr.write(f"netns.py: {e}\n")
        return 1


def _dispatch(a) -> int:
    if a.cmd == "up":
        if (a.n is None) == (a.hosts is None):
            raise BadInput("give either N or --hosts")
        hosts = a.hosts.split(",") if a.hosts else a.n
        why = unavailable()
        if why:
            raise BadInput(why)
        stop = threading.Event()
        signal.signal(signal.SIGTERM, lambda *_: stop.set())
        signal.signal(signal.SIGINT, lambda *_: stop.set())
        with Lab(hosts, a.topology, a.center) as lab:
            for h in lab.hosts.values():
                print(f"{h.name} {h.ns} {h.addr}", flush=True)
            print(f"lab {lab.name} up ({lab.topology}); Ctrl-C or `netns.py down {lab.name}` removes it",
                  file=sys.stderr, flush=True)
            while not stop.wait(3600):
                pass
        print(f"lab {lab.name} removed", file=sys.stderr)
        return 0
    if a.cmd == "list":
        for name, st in sorted(labs().items()):
            state = "live" if st.creator_alive() else "dead creator"
            print(f"lab {name} pid {st.pid} ({state}) {st.topology}: "
                  + ", ".join(f"{h.name}={h.addr}" for h in st.hosts.values()))
        return 0
    if a.cmd == "down":
        if a.lab is None:
            for name in sweep():
                print(f"removed {name} (its creator was dead)")
            return 0
        st = labs().get(a.lab)
        if st is None:
            raise BadInput(f"no lab {a.lab!r}")
        if st.creator_alive():
            os.kill(st.pid, signal.SIGTERM)
            deadline = time.monotonic() + 30
            while time.monotonic() < deadline and a.lab in labs():
                time.sleep(0.1)  # polling the creator's cleanup, with a deadline
            if a.lab in labs():
                raise NetnsError(f"lab {a.lab} still present 30 s after SIGTERM to pid {st.pid}")
        else:
            sweep()
        print(f"removed {a.lab}")
        return 0
    h = _host_of(a.lab, a.host)
    if a.cmd == "run":
        argv = a.argv[1:] if a.argv[:1] == ["--"] else a.argv
        if not argv:
            raise BadInput("run HOST -- COMMAND...")
        return subprocess.call(h.cmd(argv))
    set_link(h, "down" if a.cmd == "cut" else "up")
    return 0


if __name__ == "__main__":
    sys.exit(main())
