"""Ask a running mission for its configuration over Zenoh (`hotspot robot` without --config).

The mission runner serves `hotspot/<mission>/config` as a queryable; a robot on another machine
connects to the runner's endpoint and queries it, so the whole fleet runs one configuration.
"""

from __future__ import annotations

import time

from comms import keys
from comms.errors import MissionUnreachable
from comms.session import DEFAULT_LISTEN, open_session


def fetch_config(mission: str, connect, zenoh_config=None, timeout: float = 60.0) -> str:
    keys.validate_mission_name(mission)
    deadline = time.monotonic() + timeout
    with open_session([DEFAULT_LISTEN], connect, zenoh_config) as s:
        while time.monotonic() < deadline:
            for reply in s.get(keys.key(mission, "config"), timeout=min(5.0, max(0.1, deadline - time.monotonic()))):
                if reply.ok is not None:
                    return reply.ok.payload.to_bytes().decode()
            time.sleep(0.2)  # retry backoff: the mission's session may not be reachable yet
    raise MissionUnreachable(f"no mission {mission!r} answered on {', '.join(connect) or 'the default endpoints'} "
                             f"within {timeout:.0f} s: is it running, and is --connect its endpoint "
                             f"(the runner prints 'listening on ...')?")
