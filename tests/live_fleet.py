"""A fleet for the live-view tests, in its own OS process as robots are: a real in-process
mission (agents/programs/inprocess.py's robots and fault-free surfacing) whose telemetry leaves
through one `logs.viz.VizPublisher` per robot on a Zenoh session connected to ENDPOINT.

    python tests/live_fleet.py ENDPOINT MISSION ROBOTS BUDGET EPOCH_STEPS SEED [ZENOH_CONFIG]

Links i->j are reported as the fleet's comms would count them, with a fault pattern of its own
(odd surfacings drop i->j for odd i + j) so the view has drops to colour; at mid-mission each
robot reports a ``drop`` event. Prints one JSON line {sent, kinds, failures} and exits 0.
ZENOH_CONFIG (optional) is the session's Zenoh configuration file (comms/session.py). Before it
closes its session the fleet asks the runner's ``hotspot/<mission>/viz-handled`` queryable how
many payloads it has handled, until that covers what was sent (closing a session drops what its
queues still hold).
"""

from __future__ import annotations

import json
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(endpoint: str, mission: str, robots: int, budget: int, epoch_steps: int, seed: int,
         zenoh_config: str | None = None) -> int:
    from agents.programs.config import MissionConfig
    from agents.programs.inprocess import is_surfacing, make_robots, surface_all
    from comms.session import open_session
    from field.spec import load_field
    from logs.viz import VizPublisher

    cfg = MissionConfig(mission=mission, robots=robots, budget=budget, epoch_steps=epoch_steps, seed=seed).validated()
    fleet, sensors = make_robots(cfg, load_field(cfg.field))
    with open_session(None, [endpoint], zenoh_config) as session:
        pubs = [VizPublisher(session, mission, r.rid) for r in fleet]
        # every publisher sees the runner's subscriber before the first step
        matched = [threading.Event() for _ in pubs]
        listeners = [p.pub.declare_matching_listener(lambda st, e=e: st.matching and e.set())
                     for p, e in zip(pubs, matched)]
        for p, e in zip(pubs, matched):
            if not (p.pub.matching_status.matching or e.wait(30)):
                raise SystemExit(f"robot {p.rid}: the viz subscriber never matched")
        links: dict = {}
        epoch = 0
        for t in range(1, cfg.n_steps + 1):
            for r, sen in zip(fleet, sensors):
                rec = r.step(sen)
                pubs[r.rid].pose(rec["t"], rec["pos"][0], rec["pos"][1], r.heading)
            if not is_surfacing(t, cfg):
                continue
            epoch += 1
            surface_all(fleet, t)
            for r in fleet:
                into = {}
                for i in range(cfg.robots):
                    if i == r.rid:
                        continue
                    c = links.setdefault(f"{i}->{r.rid}", dict.fromkeys(
                        ("sent", "delivered", "dropped", "late", "repaired"), 0))
                    c["sent"] += 1
                    c["dropped" if epoch % 2 and (i + r.rid) % 2 else "delivered"] += 1
                    into[f"{i}->{r.rid}"] = dict(c)
                pubs[r.rid].surface(t, epoch, r, into, live=[p.rid for p in fleet if p is not r])
                if t == cfg.n_steps // 2 // cfg.epoch_steps * cfg.epoch_steps:
                    pubs[r.rid].event(t, "drop", peer=(r.rid + 1) % cfg.robots, detail={"reason": "dropout"})
        for r in fleet:
            pubs[r.rid].final(cfg.n_steps, r.x_hat())
        # Closing the session drops what its queues still hold: before closing, ask the runner
        # (its queryable ``<root>/<mission>/viz-handled``) until it has handled all we sent.
        sent = sum(p.sent for p in pubs)
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            replies = [rep.ok.payload.to_bytes() for rep in session.get(f"hotspot/{mission}/viz-handled", timeout=5)
                       if rep.ok is not None]
            if replies and int(replies[0]) >= sent:
                break
            threading.Event().wait(0.05)
        for lst in listeners:
            lst.undeclare()
        for p in pubs:
            p.close()
    print(json.dumps({"sent": sum(p.sent for p in pubs), "kinds": [p.kinds for p in pubs],
                      "failures": sum(p.failures for p in pubs),
                      "hotspot": [float(v) for v in fleet[0].x_hat()]}), flush=True)
    return 0


if __name__ == "__main__":
    a = sys.argv[1:]
    sys.exit(main(a[0], a[1], int(a[2]), int(a[3]), int(a[4]), int(a[5]), a[6] if len(a) > 6 else None))
