"""The surfacing protocol: three barrier rounds that move exactly what each robot lacks.

At surfacing e (after every `epoch_steps` steps, and once more when the budget is spent) each
robot runs three rounds; each round is a barrier over the peers it expects (see below):

1. data:   publish {epoch, pos, heading, own samples above `floor`}, where `floor` is the lowest,
           over the expected peers, of `peer_have[j][me]`: the highest contiguous sequence of my
           samples j is known to hold (from j's acks). Without faults this is exactly the
           epoch's new samples.
2. ack:    publish {epoch, have (after merging round 1), pos}. Everyone now knows what everyone
           it heard holds.
3. repair: for every peer j heard this surfacing, publish what j still lacks:
           - relays: samples of an origin o other than j and me, when I am the lowest-id robot
             heard this surfacing that holds all of them (contiguously). This is how samples of a
             robot whose link failed, or that died after sharing with only some, still reach
             everyone in the same surfacing;
           - own samples at or below `floor` (so not in my data message) that j lacks: a peer
             whose knowledge was reset (a restarted robot, a new incarnation) or that was not
             expected when I computed `floor` (a laggard).

Why nothing is lost. Every copy of a sample extends its holder's contiguous prefix (an origin
sends from `floor + 1`, and `floor` never exceeds what a peer really holds; a relay sends from the
peer's acked prefix), so `have` vectors describe datasets exactly. A sample is dropped for good
only if no holder is ever heard by the peer that lacks it: the final surfacing is fault-free by
default, so there every survivor hears every survivor, gets every origin's own samples in round
1 (floors are lower bounds) and every other sample some survivor holds in round 3. After it every
survivor holds the union of what the survivors measured and what the dead had shared.

Faults. Injected faults are receiver-side (comms/faults.py): from the seed, the link and the
surfacing, each peer's exchange is delivered, dropped, late by k surfacings (its data, ack and
repair are queued and used then, or at the final surfacing, never lost), or cut by a partition,
a blackout or the range limit. One decision covers all three rounds of that link in that
surfacing. The message still crossed Zenoh, so injected faults never make anyone wait on a clock.
Scheduled crashes and restarts (`crash`/`restart` in the faults) are known to every robot: a
robot is not waited for from its crash time on, and at the first surfacing after its restart time
its peers wait for its liveliness token before they publish (so it cannot miss their messages),
then for its messages. Only real faults (a dead or stopped peer) make anyone wait, bounded by the
barrier timeout; a peer that times out is `suspect` (not waited for) until a message from it
arrives, except at the final surfacing, where every live peer is waited for once more. Every
timeout is counted and is an event.

Traffic: without faults each sample crosses the network once per surfacing, in one broadcast
(received by N-1 peers); acks add N integers per robot; repairs add bytes only where a fault lost
something. The resend-everything baseline (`HOTSPOT_RESEND_ALL=1`, for measurements only) sends
every own sample at every surfacing: O(N t) per surfacing instead of O(N m); see docs/faults.md.
"""

from __future__ import annotations

import os
import time
from collections import defaultdict
from dataclasses import dataclass

import numpy as np

from comms.link import MissionLink

#: a scheduled restart is a process start: its peers wait this long for its liveliness token
JOIN_TIMEOUT_S = 60.0
#: environment switch for the resend-everything baseline (traffic measurements only)
RESEND_ALL_ENV = "HOTSPOT_RESEND_ALL"


def resend_all_from_env() -> bool:
    return os.environ.get(RESEND_ALL_ENV, "") not in ("", "0")


class LinkStats:
    """Per directed link i->j, counted at the receiver j: exchanges sent (arrived on the wire),
    delivered, dropped (any fault), late, and samples repaired (relayed by i, new to j)."""

    def __init__(self):
        self.links: dict[str, dict[str, int]] = defaultdict(
            lambda: {"sent": 0, "delivered": 0, "dropped": 0, "late": 0, "repaired": 0})

    def bump(self, src: int, dst: int, what: str, n: int = 1) -> None:
        self.links[f"{src}->{dst}"][what] += n

    def as_dict(self) -> dict:
        return {k: dict(v) for k, v in sorted(self.links.items())}


class Schedule:
    """The scheduled crashes and restarts of a mission (mission times, from the faults config)."""

    def __init__(self, crash: dict[int, int] | None = None, restart: dict[int, int] | None = None):
        self.crash, self.restart = dict(crash or {}), dict(restart or {})

    def dead(self, j: int, t: int) -> bool:
        """Robot j is down at a surfacing at mission time t (it crashes at step T, before T's surfacing)."""
        tc = self.crash.get(j)
        if tc is None or t < tc:
            return False
        tr = self.restart.get(j)
        return tr is None or t <= tr

    def joins(self, j: int, t: int, prev_t: int) -> bool:
        """Surfacing t (the previous one was at prev_t) is the first after robot j's restart."""
        tr = self.restart.get(j)
        return tr is not None and prev_t <= tr < t


@dataclass
class Late:
    """An exchange that arrived but is used `due` surfacings later (a `late` fault decision)."""
    due: int
    src: int
    epoch: int
    kind: str
    inc: int
    body: dict


class Surfacer:
    def __init__(self, robot, link: MissionLink, faults, n_robots: int, barrier_timeout: float,
                 on_event=None, schedule: Schedule | None = None, last_t: int = 0,
                 resend_all: bool | None = None, rejoining: bool = False):
        self.robot, self.link, self.faults = robot, link, faults
        self.n, self.me = n_robots, robot.rid
        self.barrier_timeout = barrier_timeout
        self.on_event = on_event or (lambda kind, **kw: None)
        if schedule is None:
            cfg = getattr(faults, "config", None)
            schedule = Schedule(getattr(cfg, "crash", {}), getattr(cfg, "restart", {}))
        self.schedule = schedule
        self.resend_all = resend_all_from_env() if resend_all is None else resend_all
        # What each peer is known to hold (from its acks that reached us; a lower bound).
        self.peer_have: dict[int, dict[int, int]] = {j: {} for j in range(n_robots) if j != self.me}
        self.peer_inc: dict[int, int] = {}
        self.stats = LinkStats()
        self.barrier_timeouts = 0
        self.suspect: set[int] = set()  # peers left behind after a timeout, until heard again
        self.joining: set[int] = set()  # peers restarting at this surfacing (scheduled)
        self.late: list[Late] = []
        self.last_t = last_t  # mission time of the previous surfacing
        self.t, self.final = last_t, False
        # A restarted robot may reach its first surfacing before the fleet: it waits for the fleet
        # there as the fleet waits for it (JOIN_TIMEOUT_S), not the barrier timeout.
        self.rejoining = rejoining

    # ------------------------------------------------------------------ membership
    def _expected(self) -> set[int]:
        """Peers to wait for now (called under the link's lock): live (token) or joining, not
        scheduled dead, not suspect (the final surfacing waits for suspects too)."""
        exp = {j for j in (self.link.alive | self.joining)
               if j != self.me and not self.schedule.dead(j, self.t)}
        return exp if self.final else exp - self.suspect

    def _note_inc(self, e) -> None:
        """A new incarnation of a peer knows only what it recovered: forget what it held."""
        old = self.peer_inc.get(e.sender)
        if old is None or e.inc > old:
            if old is not None:
                self.peer_have[e.sender] = {}
            self.peer_inc[e.sender] = e.inc

    def _wait_joiners(self, epoch: int) -> None:
        if not self.joining:
            return
        ok = self.link.wait_for(lambda: self.joining <= self.link.alive, max(JOIN_TIMEOUT_S, self.barrier_timeout))
        if not ok:
            with self.link.cond:
                missing = sorted(self.joining - self.link.alive)
            self.barrier_timeouts += 1
            self.suspect.update(missing)
            self.joining -= set(missing)
            self.on_event("barrier_timeout", epoch=epoch, detail={"round": "join", "missing": missing})

    # ------------------------------------------------------------------ barrier
    def _barrier(self, kind: str, epoch: int, timeout: float | None = None) -> dict[int, list]:
        """Wait until every expected peer has published `kind` for `epoch` (or later); return the
        queued `kind` messages of `epoch` or earlier (a laggard's older ones still carry data),
        per sender (in id order), oldest first."""

        def seen():
            return {e.sender for e in self.link.inbox if e.type == kind and e.body.get("epoch", -1) >= epoch}

        ok = self.link.wait_for(lambda: self._expected() <= seen(), timeout or self.barrier_timeout)
        if not ok:
            with self.link.cond:
                missing = sorted(self._expected() - seen())
            self.barrier_timeouts += 1
            self.suspect.update(missing)
            self.on_event("barrier_timeout", epoch=epoch, detail={"round": kind, "missing": missing})
        envs = self.link.take(lambda e: e.type == kind and e.body.get("epoch", -1) <= epoch)
        by_sender: dict[int, list] = defaultdict(list)
        # sender order, then oldest first: what is counted where never depends on arrival order
        for e in sorted(envs, key=lambda e: (e.sender, e.inc, e.body["epoch"], e.ctr)):
            self._note_inc(e)
            by_sender[e.sender].append(e)
            self.suspect.discard(e.sender)  # heard: wait for it again (so a laggard can catch up)
        return by_sender

    # ------------------------------------------------------------------ helpers
    def _merge_have(self, src: int, have: dict[int, int]) -> None:
        ph = self.peer_have.setdefault(src, {})
        for o, s in have.items():
            if s > ph.get(o, -1):
                ph[o] = s

    def _late(self, src: int, e, d, kind: str) -> None:
        self.late.append(Late(e.body["epoch"] + d.delay, src, e.body["epoch"], kind, e.inc, e.body))

    # ------------------------------------------------------------------ the rounds
    def surface(self, epoch: int, t: int, final: bool) -> dict:
        r = self.robot
        self.t, self.final = t, final
        positions = {}
        decisions: dict[tuple[int, int], object] = {}
        self.joining = {j for j in range(self.n) if j != self.me and self.schedule.joins(j, t, self.last_t)}

        def decide(src: int, src_epoch: int, src_pos):
            key = (src, src_epoch)
            if key not in decisions:
                pos = None
                if self.faults.config.range is not None:
                    p = src_pos if src_pos is not None else r.known_positions.get(src, r.pos)
                    pos = {src: np.asarray(p, float), self.me: r.pos}
                decisions[key] = self.faults.decide(src, self.me, src_epoch, positions=pos, final=final)
            return decisions[key]

        # Late exchanges due now (all of them at the final surfacing, which is fault-free).
        due = [x for x in self.late if final or x.due <= epoch]
        self.late = [x for x in self.late if not (final or x.due <= epoch)]
        late_rows = []
        late_n: dict[int, int] = defaultdict(int)
        for x in due:
            if x.inc < self.peer_inc.get(x.src, x.inc):
                continue  # an older incarnation's knowledge; its samples came again since
            if x.kind == "ack":
                self._merge_have(x.src, {int(o): int(s) for o, s in x.body["have"]})
            elif x.kind == "data" or self.me in x.body["to"]:
                late_rows.extend(x.body["samples"])
                late_n[x.src] += len(x.body["samples"])
        for src, k in sorted(late_n.items()):
            self.on_event("late_delivered", link=[src, self.me], epoch=epoch, detail={"samples": k})

        self._wait_joiners(epoch)

        # 1. data: my own samples that some expected peer lacks.
        with self.link.cond:
            live = self._expected()
        floor = -1 if self.resend_all else min((self.peer_have[j].get(self.me, -1) for j in live), default=-1)
        mine = [k for k in r.samples if k[0] == self.me and k[1] > floor]
        self.link.publish("data", {"epoch": epoch, "final": final, "pos": r.pos.tolist(), "heading": r.heading,
                                   "samples": r.sample_rows(mine)}, t)
        rows = list(late_rows)
        first_wait = max(JOIN_TIMEOUT_S, self.barrier_timeout) if self.rejoining else None
        self.rejoining = False
        for src, envs in self._barrier("data", epoch, first_wait).items():
            for e in envs:
                ep = e.body["epoch"]
                self.stats.bump(src, self.me, "sent")
                d = decide(src, ep, e.body["pos"])
                if d.outcome == "deliver":
                    self.stats.bump(src, self.me, "delivered")
                    rows.extend(e.body["samples"])
                    if ep == epoch:
                        positions[src] = e.body["pos"]
                elif d.outcome == "late":
                    self.stats.bump(src, self.me, "late")
                    self._late(src, e, d, "data")
                    self.on_event("late", link=[src, self.me], epoch=ep, detail={"delay": d.delay, "reason": d.reason})
                else:
                    self.stats.bump(src, self.me, "dropped")
                    self.on_event(d.outcome, link=[src, self.me], epoch=ep, detail={"reason": d.reason})
        new_data = r.merge(rows)

        # 2. ack: what I hold now.
        self.link.publish("ack", {"epoch": epoch, "have": sorted([o, s] for o, s in r.have.items()),
                                  "pos": r.pos.tolist()}, t)
        heard: dict[int, dict[int, int]] = {}
        for src, envs in self._barrier("ack", epoch).items():
            for e in envs:
                d = decide(src, e.body["epoch"], e.body["pos"])
                if d.outcome == "late":
                    self._late(src, e, d, "ack")
                if d.outcome != "deliver":
                    continue
                have = {int(o): int(s) for o, s in e.body["have"]}
                self._merge_have(src, have)
                if e.body["epoch"] == epoch:
                    heard[src] = have
                    positions.setdefault(src, e.body["pos"])

        # 3. repair: what a heard peer still lacks (relays, and own samples not in my data).
        holders = dict(heard)
        holders[self.me] = dict(r.have)
        send = set()
        to = set()
        for j, jh in heard.items():
            for o in range(self.n):
                if o == j:
                    continue
                need = [k for k in r.samples if k[0] == o and k[1] > jh.get(o, -1)]
                if o == self.me:
                    need = [k for k in need if k[1] <= floor]
                if not need:
                    continue
                if o != self.me:
                    top = max(s for _, s in need)
                    cands = [h for h, hh in holders.items() if h not in (j, o) and hh.get(o, -1) >= top]
                    if not cands or min(cands) != self.me:
                        continue
                send.update(need)
                to.add(j)
        self.link.publish("repair", {"epoch": epoch, "samples": r.sample_rows(send), "to": sorted(to)}, t)
        rows = []
        repaired_from: dict[int, int] = {}  # src -> samples new to me that it relayed
        seen = set(r.samples)
        for src, envs in self._barrier("repair", epoch).items():
            for e in envs:
                d = decide(src, e.body["epoch"], None)
                if self.me not in e.body["to"]:
                    continue
                if d.outcome == "late":
                    self._late(src, e, d, "repair")
                if d.outcome != "deliver":
                    continue
                rows.extend(e.body["samples"])
                fresh = {(int(o), int(q)) for o, q, *_ in e.body["samples"]} - seen
                seen |= fresh
                if fresh:
                    repaired_from[src] = repaired_from.get(src, 0) + len(fresh)
        new_repair = r.merge(rows)
        # Every message of this surfacing is in: the exchange proper ends here. The GP's block
        # update (deferred until read) and the repartition below are the robot's own work.
        delivered_ns = time.time_ns()
        for src, n in sorted(repaired_from.items()):
            self.stats.bump(src, self.me, "repaired", n)
            self.on_event("repair", link=[src, self.me], epoch=epoch, detail={"samples": n, "count": n})

        # Partition from the positions this robot knows (stale where it heard nothing).
        if not final:
            r.repartition({int(k): v for k, v in positions.items()} | {self.me: r.pos}, t)
        self.last_t = t
        self.joining = set()
        return {"epoch": epoch, "t": t, "new_data": new_data, "new_repair": new_repair, "delivered_ns": delivered_ns,
                "heard": sorted(heard), "positions": {str(k): list(v) for k, v in positions.items()},
                "sent_own": len(mine), "sent_repair": len(send), "late_pending": len(self.late),
                "suspect": sorted(self.suspect), "links": self.stats.as_dict(),
                "barrier_timeouts": self.barrier_timeouts, "comms": self.link.comms_counters()}
