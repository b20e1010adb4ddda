"""Fleets up to 32 robots: each robot publishes at most three envelopes per surfacing (data, ack,
repair), and the bytes of a surfacing stay within docs/faults.md's formula N (67 m + 8 N + 420)
(m new samples per robot per surfacing) plus what the repairs carry, at N = 4, 8 and 16.

Measured in-process (agents/mission/inprocess.py over comms/memnet.py: the same envelopes, the
same bytes and the same protocol as over Zenoh), every publication seen by the network's tap.
The formula's terms (docs/faults.md "Traffic"): a data message is ~160 bytes of envelope plus
~67 bytes per sample row, an ack ~140 bytes plus ~8 bytes per robot, a repair ~120 bytes plus
its rows. The bound checked: round bytes <= SLACK x (N (8 N + 420) + 67 R), R the sample rows
the surfacing's data and repair messages carry; without faults R = N m exactly (each robot sends
its m new samples once), so that is the formula itself.
"""

import json
from collections import defaultdict

import pytest

from agents.plan.config import MissionConfig, is_surfacing
from agents.mission.inprocess import InProcessFleet
from comms.codec import peek
from field.spec import load_field

ROUND_KINDS = ("data", "ack", "repair")
SLACK = 1.10  # the formula's "about": its constants are rounded (measured 1.01-1.06 x here)


class Tap:
    """The network's tap: every publication, by the surfacing it belongs to."""

    def __init__(self):
        self.t = 0
        self.by_t = defaultdict(list)  # t -> [(kind, sender, raw)]

    def message(self, key_expr, raw):
        kind, sender = key_expr.split("/")[2], int(key_expr.split("/")[3])
        self.by_t[self.t].append((kind, sender, raw))

    def alive(self, key_expr, present):
        pass

    def close(self):
        return {}


def run_fleet(n, budget, epoch, seed=0, faults=None, wire="json"):
    """The formula's constants are the JSON envelope's (docs/faults.md, Traffic)."""
    cfg = MissionConfig(robots=n, budget=budget, epoch_steps=epoch, seed=seed, mission=f"traffic{n}",
                        faults=faults or {}, wire=wire).validated()
    tap = Tap()
    fleet = InProcessFleet(cfg, load_field(cfg.field), tap=tap)
    fleet.start()
    for t in range(1, cfg.n_steps + 1):
        fleet.t_reached = t  # as InProcessFleet.run: the step reached (report() asks)
        fleet.step(t)
        tap.t = t
        fleet.surface(t)
        tap.t = None
    fleet.report()
    fleet.close()
    return cfg, tap


def surfacing_traffic(cfg, tap):
    """Per surfacing time: envelopes per robot by kind, round bytes, sample rows carried."""
    out = {}
    for t in range(1, cfg.n_steps + 1):
        if not is_surfacing(t, cfg):
            assert not tap.by_t.get(t), f"publications at t = {t}, not a surfacing"
            continue
        pubs = tap.by_t[t]
        per_robot = defaultdict(lambda: defaultdict(int))
        nbytes = rows = 0
        for kind, sender, raw in pubs:
            per_robot[sender][kind] += 1
            if kind in ROUND_KINDS:
                nbytes += len(raw)
                if kind in ("data", "repair"):
                    rows += len(peek(raw)["body"]["samples"])
        out[t] = {"per_robot": per_robot, "bytes": nbytes, "rows": rows}
    return out


@pytest.mark.parametrize("n, budget", [(4, 20), (8, 20), (16, 10)])
def test_three_envelopes_and_formula_bytes(n, budget):
    m = 5
    cfg, tap = run_fleet(n, budget=budget, epoch=m)
    traffic = surfacing_traffic(cfg, tap)
    assert len(traffic) == budget // m
    formula = n * (67 * m + 8 * n + 420)
    for t, s in traffic.items():
        assert set(s["per_robot"]) == set(range(n))
        for rid, kinds in s["per_robot"].items():
            assert sum(kinds[k] for k in ROUND_KINDS) <= 3, (t, rid, dict(kinds))
            assert set(kinds) <= set(ROUND_KINDS) | {"sync"}, (t, rid, dict(kinds))  # no faults: no events
            # the reconciliation after the final surfacing: one sync each, nothing to repair
            assert kinds["sync"] == (1 if t == cfg.n_steps else 0), (t, rid, dict(kinds))
        assert s["rows"] == n * m  # every new sample once, nothing repaired
        assert s["bytes"] <= SLACK * formula, (t, s["bytes"], formula)
        assert s["bytes"] >= formula / SLACK, (t, s["bytes"], formula)  # the formula is not loose either


def test_dropout_adds_only_the_repairs():
    """With 30% dropout the lost samples come again (in later data and in repairs): the round
    envelopes stay at three per robot, and the bytes within the formula for the rows carried."""
    n, m = 8, 5
    cfg, tap = run_fleet(n, budget=20, epoch=m, seed=1, faults={"dropout": 0.3})
    traffic = surfacing_traffic(cfg, tap)
    extra = 0
    for t, s in traffic.items():
        for rid, kinds in s["per_robot"].items():
            assert sum(kinds[k] for k in ROUND_KINDS) <= 3, (t, rid, dict(kinds))
        assert s["rows"] >= n * m
        extra += s["rows"] - n * m
        assert s["bytes"] <= SLACK * (n * (8 * n + 420) + 67 * s["rows"]), (t, s["bytes"], s["rows"])
    assert extra > 0  # the dropout did force repairs
