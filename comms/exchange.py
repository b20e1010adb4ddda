"""The surfacing protocol: three barrier rounds that move exactly what each robot lacks.

At surfacing e (after every `epoch_steps` steps, and once more when the budget is spent) each
robot runs three rounds; each round is a barrier over the peers it believes alive:

1. data:   publish {epoch, pos, heading, own samples that some live peer lacks}. The "lacks" comes
           from the peers' last acks (`peer_have[j][me]`): the highest contiguous sequence of my
           samples j is known to hold. Without faults this is exactly the epoch's new samples.
2. ack:    publish {epoch, have (after merging round 1), pos}. Everyone now knows what everyone
           it heard holds.
3. repair: publish the samples a heard peer still lacks, of origins other than itself and me
           (relays), when I am the lowest-id robot heard this surfacing that holds them. This is
           how samples of a robot whose link failed, or that died after sharing with only some,
           still reach everyone in the same surfacing.

Receiver-side faults (comms/faults.py) decide, from the seed, the link and the surfacing, what
becomes of each peer's exchange: delivered, dropped, late by k surfacings (merged then, not
lost), cut by a partition, a blackout or the range limit. One decision covers all three rounds of
that link in that surfacing. The message still crossed Zenoh, so injected faults never make
anyone wait on a clock; only real faults (a dead or stopped peer) do, bounded by the barrier
timeout, and every timeout is counted.

Traffic: without faults each sample crosses the network once per surfacing, as one broadcast
(received by N-1 peers); repairs add bytes only where a fault lost something. The resend-
everything alternative grows with the dataset: O(N t) per surfacing instead of O(N m).
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np

from comms.link import MissionLink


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


class Surfacer:
    def __init__(self, robot, link: MissionLink, faults, n_robots: int, barrier_timeout: float,
                 on_event=None):
        self.robot, self.link, self.faults = robot, link, faults
        self.n, self.me = n_robots, robot.rid
        self.barrier_timeout = barrier_timeout
        self.on_event = on_event or (lambda kind, **kw: None)
        # What each peer is known to hold (from its last ack that reached us).
        self.peer_have: dict[int, dict[int, int]] = {j: {} for j in range(n_robots) if j != self.me}
        self.stats = LinkStats()
        self.barrier_timeouts = 0
        self.suspect: set[int] = set()  # peers left behind after a timeout, until heard again
        self.late: list[tuple[int, int, list]] = []  # (due epoch, src, sample rows)

    # ------------------------------------------------------------------ barrier
    def _expected(self) -> set[int]:
        return (self.link.alive - self.suspect) - {self.me}

    def _barrier(self, kind: str, epoch: int) -> dict[int, object]:
        """Wait until every expected peer has published `kind` for `epoch` (or later)."""

        def done():
            seen = {e.sender for e in self.link.inbox if e.type == kind and e.body.get("epoch", -1) >= epoch}
            return self._expected() <= seen

        ok = self.link.wait_for(done, self.barrier_timeout)
        if not ok:
            with self.link.cond:
                seen = {e.sender for e in self.link.inbox if e.type == kind and e.body.get("epoch", -1) >= epoch}
                missing = sorted(self._expected() - seen)
            self.barrier_timeouts += 1
            self.suspect.update(missing)
            self.on_event("barrier_timeout", epoch=epoch, detail={"round": kind, "missing": missing})
        envs = self.link.take(lambda e: e.type == kind and e.body.get("epoch", -1) <= epoch)
        # Keep only the newest message per sender; older ones (a laggard catching up) still carry data.
        by_sender: dict[int, list] = defaultdict(list)
        for e in envs:
            by_sender[e.sender].append(e)
            self.suspect.discard(e.sender)
        return by_sender

    # ------------------------------------------------------------------ the rounds
    def surface(self, epoch: int, t: int, final: bool) -> dict:
        r = self.robot
        positions = {}
        decisions: dict[int, object] = {}

        def decide(src: int, src_epoch: int, src_pos):
            key = (src, src_epoch)
            if key not in decisions:
                pos = None
                if src_pos is not None:
                    pos = {src: np.asarray(src_pos, float), self.me: r.pos}
                decisions[key] = self.faults.decide(src, self.me, src_epoch, positions=pos, final=final)
            return decisions[key]

        # 1. data: my own samples that some live peer lacks.
        live = [j for j in self.peer_have if j in self.link.alive] or list(self.peer_have)
        floor = min((self.peer_have[j].get(self.me, -1) for j in live), default=-1)
        mine = [k for k in r.samples if k[0] == self.me and k[1] > floor]
        self.link.publish("data", {"epoch": epoch, "final": final, "pos": r.pos.tolist(), "heading": r.heading,
                                   "samples": r.sample_rows(mine)}, t)
        rows = []
        for src, envs in self._barrier("data", epoch).items():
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
                    self.late.append((ep + d.delay, src, e.body["samples"]))
                    self.on_event("late", link=[src, self.me], epoch=ep, detail={"delay": d.delay, "reason": d.reason})
                else:
                    self.stats.bump(src, self.me, "dropped")
                    self.on_event(d.outcome if d.outcome != "drop" else "drop", link=[src, self.me], epoch=ep,
                                  detail={"reason": d.reason})
        due = [x for x in self.late if x[0] <= epoch]
        self.late = [x for x in self.late if x[0] > epoch]
        for due_epoch, src, late_rows in due:
            rows.extend(late_rows)
            self.on_event("late_delivered", link=[src, self.me], epoch=epoch, detail={"samples": len(late_rows)})
        new_data = r.merge(rows)

        # 2. ack: what I hold now.
        self.link.publish("ack", {"epoch": epoch, "have": sorted([o, s] for o, s in r.have.items()),
                                  "pos": r.pos.tolist()}, t)
        heard: dict[int, dict[int, int]] = {}
        for src, envs in self._barrier("ack", epoch).items():
            e = max(envs, key=lambda e: e.body["epoch"])
            if decide(src, e.body["epoch"], e.body["pos"]).outcome != "deliver":
                continue
            have = {int(o): int(s) for o, s in e.body["have"]}
            self.peer_have[src] = have
            if e.body["epoch"] == epoch:
                heard[src] = have
                positions.setdefault(src, e.body["pos"])

        # 3. repair: relay what a heard peer lacks, where I am the lowest-id holder I know of.
        holders = dict(heard)
        holders[self.me] = dict(r.have)
        send = set()
        to = set()
        for j, jh in heard.items():
            for o in range(self.n):
                if o in (j, self.me):
                    continue
                need = [k for k in r.samples if k[0] == o and k[1] > jh.get(o, -1)]
                if not need:
                    continue
                top = max(s for _, s in need)
                cands = [h for h, hh in holders.items() if h not in (j, o) and hh.get(o, -1) >= top]
                if cands and min(cands) == self.me:
                    send.update(need)
                    to.add(j)
        self.link.publish("repair", {"epoch": epoch, "samples": r.sample_rows(send), "to": sorted(to)}, t)
        rows = []
        repaired_from: dict[int, int] = {}  # src -> samples new to me that it relayed
        seen = set(r.samples)
        for src, envs in self._barrier("repair", epoch).items():
            for e in envs:
                if decide(src, e.body["epoch"], None).outcome == "deliver" and self.me in e.body["to"]:
                    rows.extend(e.body["samples"])
                    fresh = {(int(o), int(q)) for o, q, *_ in e.body["samples"]} - seen
                    seen |= fresh
                    if fresh:
                        repaired_from[src] = len(fresh)
        new_repair = r.merge(rows)
        for src, n in sorted(repaired_from.items()):
            self.stats.bump(src, self.me, "repaired", n)
            self.on_event("repair", link=[src, self.me], epoch=epoch, detail={"samples": n, "count": n})

        # Partition from the positions this robot knows (stale where it heard nothing).
        if not final:
            r.repartition({int(k): v for k, v in positions.items()} | {self.me: r.pos}, t)
        return {"epoch": epoch, "t": t, "new_data": new_data, "new_repair": new_repair,
                "heard": sorted(heard), "positions": {str(k): list(v) for k, v in positions.items()}}
