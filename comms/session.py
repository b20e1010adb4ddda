"""Zenoh sessions for missions: peer mode, multicast scouting off, explicit endpoints.

Every process (run, robots, recorder) opens one peer session that *listens* (robots on
`tcp/127.0.0.1:0`, the mission on a fixed or free loopback port) and connects to the mission's
endpoint; Zenoh's gossip then tells the peers each other's locators and they mesh directly
(peers that do not listen cannot be reached through another peer). `--zenoh-config FILE`
replaces all of this with the user's own configuration, passed through unchanged, for routers,
TLS or authentication across machines.

Channels and their quality of service (why):
- data, ack, repair, report: RELIABLE and CongestionControl.BLOCK. Surfacing data must never be
  dropped by Zenoh itself (its default, DROP, discards messages when a queue is full); the
  traffic is bursty but tiny, so blocking briefly costs nothing.
- event: RELIABLE, DROP: diagnostics; the robot's own MCAP log keeps every event anyway.
"""

from __future__ import annotations

import json
import socket
from contextlib import closing

import zenoh

_logging_ready = False


def _init_logging():
    global _logging_ready
    if not _logging_ready:
        try:
            zenoh.init_log_from_env_or("error")
        except Exception:  # already initialised in this process
            pass
        _logging_ready = True


def free_tcp_port() -> int:
    """A free loopback port for the mission's listening endpoint (bind to 0, read, release)."""
    with closing(socket.socket(socket.AF_INET, socket.SOCK_STREAM)) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def make_config(listen: list[str] | None = None, connect: list[str] | None = None,
                config_file: str | None = None) -> zenoh.Config:
    """A peer configuration with explicit endpoints, or the user's file unchanged."""
    _init_logging()
    if config_file:
        return zenoh.Config.from_file(config_file)
    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("listen/endpoints", json.dumps(list(listen or ["tcp/127.0.0.1:0"])))
    if connect:
        c.insert_json5("connect/endpoints", json.dumps(list(connect)))
        # Keep retrying the mission endpoint rather than failing at once if it is not up yet.
        c.insert_json5("connect/timeout_ms", "-1")
    return c


def open_session(listen=None, connect=None, config_file=None) -> zenoh.Session:
    return zenoh.open(make_config(listen, connect, config_file))


def reliable_publisher(session: zenoh.Session, key: str):
    return session.declare_publisher(
        key, congestion_control=zenoh.CongestionControl.BLOCK, reliability=zenoh.Reliability.RELIABLE
    )


def put_reliable(session: zenoh.Session, key: str, payload: bytes) -> None:
    session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)
