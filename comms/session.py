"""Zenoh sessions for missions: peer mode, multicast scouting off, explicit endpoints.

Every process (run, robots, recorder) opens one peer session that *listens* (robots on
`tcp/127.0.0.1:0`, the mission on a fixed or free loopback port) and connects to the mission's
endpoint; Zenoh's gossip then tells the peers each other's locators and they mesh directly
(peers that do not listen cannot be reached through another peer).

`--zenoh-config FILE` (for routers, TLS or authentication across machines) is the base of every
process's configuration, passed through as written, with only the process's own endpoints laid
on top (docs/security.md):
- `connect` endpoints (a robot's `--connect`, the mission endpoint) are *added* to the file's;
- an explicit `listen` endpoint (the runner's `--listen`, a robot's `--listen`) *replaces* the
  file's listen endpoints;
- the loopback default :data:`DEFAULT_LISTEN` *yields* to the file's listen endpoints, and
  applies only when the file has none (Zenoh's own default would listen on every interface).
So one shared file with `listen: ["tls/127.0.0.1:0"]` serves the whole fleet, and the runner,
given `--listen tls/127.0.0.1:PORT`, listens where the robots are told to connect.

Who dials whom (:data:`AUTOCONNECT_STRATEGY`): when two peers learn of each other by gossip, only
the one with the greater Zenoh id dials ("greater-zid"), instead of both at once (Zenoh's default,
"always"). Two simultaneous dials make two transports for one pair, and Zenoh merges the second
into the first only if their configurations are equal; with `transport.auth.usrpwd` they never
are (the accepting side knows the peer's user name, the dialling side does not: eclipse-zenoh/zenoh
eclipse-zenoh/zenoh#2577), so the second is closed as INVALID, and when both sides close the other's link the
pair never meshes (gossip does not retry). One dial per pair removes the race. This is laid on
every configuration, a file's included, unless the file sets `scouting.gossip.autoconnect_strategy`
itself (docs/security.md).

Zenoh's receive runtime: Zenoh's TCP and TLS links set SO_LINGER to
10 s (hard-coded in zenoh-link-tcp/-tls 1.10, not a configuration key), and a link whose lease
expired is closed on a worker thread of Zenoh's RX runtime, the one that reads every transport of
the process. Towards a host that is really gone the socket still holds unacknowledged bytes (a
keep-alive at least), so that close(2) blocks its worker in the kernel for the whole 10 s
(`sk_stream_wait_close`; seen in /proc/<pid>/task/*/stack). Zenoh's RX runtime has 2 workers:
a host with two of the mission's processes cut for good froze every receipt of the healthy
processes for 10 s after the lease, long enough for their own leases to expire
(docs/notes/link-cuts.md, "Update (hold investigation)"). Every process therefore asks for one
RX worker per possible peer (at least 8) through the `ZENOH_RUNTIME` environment variable, which
Zenoh reads once, when its RX runtime starts (at the first transport). The programs set it before
a process's first session (agents/system/environment.py `size_zenoh_runtime`: this module reads
no environment variable). A `ZENOH_RUNTIME` the user set is left alone; ours, inherited by a child
process, is replaced by the child's own. (An external robot without `--config` first asks the
mission for its configuration over a session that starts the runtime before the fleet's size is
known: it gets the minimum.)

Listening on "every interface" (:func:`concrete_listen`): a listen endpoint on the unspecified
IPv4 address (`tcp/0.0.0.0:0`, as the two-host commands write it) is handed to Zenoh as one
endpoint per IPv4 address of this host's interfaces that are up (loopback last), the port and
any metadata kept. Zenoh 1.10 advertises, for an unspecified listener, the addresses of the
interfaces that are up *and running* (carrier), read once per process (zenoh-util's `IFACES`, a
lazy static: the first session of the process fixes it for every later one). A process whose
first session opened while its host's link was down therefore advertised no locator at all for
the rest of its life: nobody could dial it, it dialled only the peers that gossip and the
greater-zid rule gave it, and a fleet whose join met a cut never meshed (robots 2 and 3 of the
two-host layout never saw each other; docs/notes/link-cuts.md, "The join cut"). A concrete
address is advertised as given, carrier or not. The unspecified IPv6 address (`[::]`) is left to
Zenoh.

Channels and their quality of service (why):
- data, ack, repair, report: RELIABLE and CongestionControl.BLOCK. Surfacing data must never be
  dropped by Zenoh itself (its default, DROP, discards messages when a queue is full); the
  traffic is bursty but tiny, so blocking briefly costs nothing.
- event: RELIABLE, DROP: diagnostics; the robot's own MCAP log keeps every event anyway.
"""

from __future__ import annotations

import json
import re
import socket
from contextlib import closing

import zenoh

from comms.errors import ZenohConfigError

#: what a process listens on when nothing else is said: loopback only, any free port
DEFAULT_LISTEN = "tcp/127.0.0.1:0"
#: gossip autoconnect: a peer dials a gossiped peer only if its own Zenoh id is the greater (see above)
AUTOCONNECT_STRATEGY = '{peer: {to_router: "always", to_peer: "greater-zid"}}'
#: how often a process dials an endpoint that is not up yet (the mission's, a router's): from
#: 0.1 s, doubling to 1 s (Zenoh's default, 1 s doubling to 4 s, let a process that started
#: before the runner listened join up to 4 s late, longer than a short mission's first surfacings)
CONNECT_RETRY = "{period_init_ms: 100, period_max_ms: 1000, period_increase_factor: 2}"

_logging_ready = False


def _init_logging():
    global _logging_ready
    if not _logging_ready:
        try:
            zenoh.init_log_from_env_or("off")  # RUST_LOG=zenoh=info to see Zenoh's own logs
        except Exception:  # already initialised in this process
            pass
        _logging_ready = True


def free_tcp_port() -> int:
    """A free loopback port for the mission's listening endpoint (bind to 0, read, release)."""
    with closing(socket.socket(socket.AF_INET, socket.SOCK_STREAM)) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def dialable(endpoint: str) -> str:
    """The endpoint a process on this host dials to reach a listener on `endpoint`: an unspecified
    address (tcp/0.0.0.0:7447, tls/[::]:7447: "every interface") becomes loopback, the rest is kept.
    Dialling 0.0.0.0 happens to reach this host on Linux, but a TLS client then checks the
    listener's certificate for the name 0.0.0.0, which no certificate lists."""
    m = re.match(r"^([a-z0-9]+)/(0\.0\.0\.0|\[::\]):(.*)$", endpoint)
    if not m:
        return endpoint
    return f"{m.group(1)}/{'127.0.0.1' if m.group(2) == '0.0.0.0' else '[::1]'}:{m.group(3)}"


_UNSPECIFIED_V4 = re.compile(r"^(tcp|tls)/0\.0\.0\.0:([0-9]+)(.*)$")


def host_ipv4_addresses() -> list[str] | None:
    """This host's IPv4 addresses on interfaces that are up (administratively: a link without
    carrier counts), non-loopback first, loopback last; None where the interfaces cannot be read
    (not Linux). Read afresh at every call (SIOCGIFCONF and SIOCGIFFLAGS)."""
    import array
    import fcntl
    import struct

    SIOCGIFCONF, SIOCGIFFLAGS, IFF_UP, IFREQ = 0x8912, 0x8913, 0x1, 40  # struct ifreq: 40 bytes (LP64)
    if struct.calcsize("P") != 8 or not hasattr(fcntl, "ioctl"):
        return None
    try:
        with closing(socket.socket(socket.AF_INET, socket.SOCK_DGRAM)) as s:
            buf = array.array("B", bytes(IFREQ * 64))
            size, _ = struct.unpack("iL", fcntl.ioctl(s.fileno(), SIOCGIFCONF,
                                                      struct.pack("iL", len(buf), buf.buffer_info()[0])))
            raw = buf.tobytes()[:size]
            addrs = []
            for i in range(0, size, IFREQ):
                name = raw[i:i + 16]
                flags = struct.unpack("H", fcntl.ioctl(s.fileno(), SIOCGIFFLAGS, name + bytes(IFREQ - 16))[16:18])[0]
                if flags & IFF_UP:
                    addrs.append(socket.inet_ntoa(raw[i + 20:i + 24]))
    except OSError:
        return None
    uniq = list(dict.fromkeys(addrs))
    return [a for a in uniq if not a.startswith("127.")] + [a for a in uniq if a.startswith("127.")]


def concrete_listen(endpoints: list[str], addresses: list[str] | None = None) -> list[str]:
    """`endpoints` with each listener on the unspecified IPv4 address replaced by one listener per
    address of this host (`addresses`, default :func:`host_ipv4_addresses`), so that Zenoh
    advertises them whether or not the link had carrier when the process's first session opened
    (module docstring). Anything else, or no address known, is kept as given."""
    addresses = host_ipv4_addresses() if addresses is None else addresses
    out: list[str] = []
    for e in endpoints:
        m = _UNSPECIFIED_V4.match(e)
        if m and addresses:
            out += [f"{m.group(1)}/{a}:{m.group(2)}{m.group(3)}" for a in addresses]
        else:
            out.append(e)
    return list(dict.fromkeys(out))


def make_config(listen: list[str] | None = None, connect: list[str] | None = None,
                config_file: str | None = None) -> zenoh.Config:
    """A peer configuration with explicit endpoints, or the user's file with our endpoints on top.

    Raises ZenohConfigError (one line) for a file Zenoh cannot read or parse, or a bad endpoint.
    """
    _init_logging()
    listen = [e for e in (listen or []) if e]
    connect = [e for e in (connect or []) if e]
    if config_file:
        return _file_config(config_file, listen, connect)
    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("scouting/gossip/autoconnect_strategy", AUTOCONNECT_STRATEGY)
    _insert(c, "listen/endpoints", concrete_listen(listen or [DEFAULT_LISTEN]))
    if connect:
        _insert(c, "connect/endpoints", connect)
        # Keep retrying the mission endpoint rather than failing at once if it is not up yet.
        c.insert_json5("connect/timeout_ms", "-1")
        c.insert_json5("connect/retry", CONNECT_RETRY)
    return c


def _zenoh_message(e: Exception) -> str:
    """Zenoh's error text on one line, without the Rust source location it appends."""
    msg = " ".join(str(e).split())
    return re.sub(r" at /\S+:\d+\.?$", "", msg)


def _insert(c: zenoh.Config, path: str, endpoints: list[str]) -> None:
    try:
        c.insert_json5(path, json.dumps(list(endpoints)))
    except Exception as e:  # zenoh.ZError: a malformed endpoint string
        raise ZenohConfigError(f"bad Zenoh endpoint in {endpoints}: {_zenoh_message(e)}") from None


def _endpoints(c: zenoh.Config, path: str, mode: str) -> list[str]:
    """The file's endpoints at `path` for this mode (Zenoh allows a list or a per-mode object)."""
    v = json.loads(c.get_json(path))
    if isinstance(v, dict):
        v = v.get(mode) or []
    return list(v or [])


def _file_config(path: str, listen: list[str], connect: list[str]) -> zenoh.Config:
    try:
        c = zenoh.Config.from_file(str(path))
    except Exception as e:  # zenoh.ZError: unreadable file, bad JSON5, unknown key
        raise ZenohConfigError(f"cannot load Zenoh config {path}: {_zenoh_message(e)}") from None
    mode = json.loads(c.get_json("mode")) or "peer"
    if json.loads(c.get_json("scouting/gossip/autoconnect_strategy")) is None:
        c.insert_json5("scouting/gossip/autoconnect_strategy", AUTOCONNECT_STRATEGY)
    default_listen = json.loads(zenoh.Config().get_json("listen/endpoints"))
    file_listen = [] if json.loads(c.get_json("listen/endpoints")) == default_listen \
        else _endpoints(c, "listen/endpoints", mode)
    own = [e for e in listen if e != DEFAULT_LISTEN]
    if own:
        _insert(c, "listen/endpoints", concrete_listen(own))
    elif not file_listen and mode != "client":
        _insert(c, "listen/endpoints", [DEFAULT_LISTEN])
    elif file_listen and concrete_listen(file_listen) != file_listen:
        _insert(c, "listen/endpoints", concrete_listen(file_listen))
    if connect:
        have = _endpoints(c, "connect/endpoints", mode)
        _insert(c, "connect/endpoints", have + [e for e in connect if e not in have])
        if json.loads(c.get_json("connect/retry")) is None:
            c.insert_json5("connect/retry", CONNECT_RETRY)
    return c


def open_session(listen=None, connect=None, config_file=None) -> zenoh.Session:
    """Open a Zenoh session (see make_config); ZenohConfigError (one line) if Zenoh refuses it."""
    cfg = make_config(listen, connect, config_file)
    try:
        return zenoh.open(cfg)
    except Exception as e:  # zenoh.ZError: e.g. a TLS listener whose certificate cannot be loaded
        where = f" with {config_file}" if config_file else ""
        raise ZenohConfigError(f"cannot open a Zenoh session{where} (listen {listen or 'default'}, "
                         f"connect {connect or []}): {_zenoh_message(e)}") from None


def put_reliable(session: zenoh.Session, key: str, payload: bytes) -> None:
    session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)
