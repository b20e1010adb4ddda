"""`hotspot router`: a Zenoh router for fleets that meet at one place (docs/hosts.md)."""

from __future__ import annotations

from agents.system.environment import size_zenoh_runtime

OUT = None


def add_parser(sub, command) -> None:
    ro = command(sub, "router", help="a Zenoh router (router-mode session) for fleets that meet at one place")
    ro.add_argument("--listen", action="append", required=True, help="endpoint to listen on (repeatable)")
    ro.add_argument("--zenoh-config", default=None, help="base Zenoh configuration (TLS, auth); mode is forced")


def main(a) -> int:
    size_zenoh_runtime(None)
    from comms.router import router_main

    return router_main(a.listen, a.zenoh_config)
