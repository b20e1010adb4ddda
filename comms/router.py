"""`hotspot router`: a Zenoh router for fleets that meet at one place (PyPI has no zenohd).

A router-mode Zenoh session opened from Python, listening on the given endpoints, that routes
data, liveliness tokens and queries between the sessions connected to it. Missions through a
router run their processes in *client* mode (`mode: "client"` in the shared Zenoh configuration):
a client opens one link, to the router, never listens and never dials another client, so robots
need no route to each other and there is exactly one link per process. docs/security.md and
docs/notes/fleet-across-hosts.md say when to pick a router and when a peer mesh.

    hotspot router --listen tcp/0.0.0.0:7447 [--zenoh-config router.json5]

With `--zenoh-config` the file is the base (its TLS, authentication and any other settings) and
`mode` is forced to "router"; `--listen` replaces the file's listen endpoints. The router runs
until SIGINT or SIGTERM, then closes its session and exits 0.
"""

from __future__ import annotations

import signal
import sys
import threading

import zenoh

from comms.errors import ZenohConfigError
from comms.session import _zenoh_message, make_config


def router_config(listen: list[str], config_file: str | None = None):
    c = make_config(listen, None, config_file)
    c.insert_json5("mode", '"router"')
    c.insert_json5("scouting/multicast/enabled", "false")
    return c


def router_main(listen: list[str], zenoh_config: str | None = None) -> int:
    """`hotspot router --listen ENDPOINT... [--zenoh-config FILE]`: route until SIGINT or SIGTERM."""
    if not listen:
        raise ZenohConfigError("hotspot router needs at least one --listen ENDPOINT")
    cfg = router_config(listen, zenoh_config)
    stop = threading.Event()
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda *_: stop.set())
    try:
        session = zenoh.open(cfg)
    except Exception as e:  # zenoh.ZError: endpoint in use, certificate it cannot load, ...
        raise ZenohConfigError(f"cannot open the router on {', '.join(listen)}: {_zenoh_message(e)}") from None
    try:
        sys.stderr.write(f"router {session.info.zid()}: listening on {', '.join(listen)}\n")
        sys.stderr.flush()
        while not stop.wait(3600):
            pass
    finally:
        session.close()
    sys.stderr.write("router: stopped\n")
    return 0
