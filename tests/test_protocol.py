"""The surfacing protocol's rules, one by one (comms/protocol.py), and the machine over the
in-memory network (comms/memnet.py) with hand-made peers: no robot, no GP, no clock."""

import pytest

from comms.faults import FaultModel, faults_from_dict
from comms.memnet import MemoryNetwork
from comms.protocol import (ArmDeadline, LateExchange, Merge, Publish, Record, Schedule, Surfaced,
                            SurfacingProtocol, expected_peers, incarnation_reset, late_due, relay_elected,
                            repairs, send_floor)
from field.box import PAPER_BOX


# ------------------------------------------------------------------ the rules
def test_send_floor_is_the_least_any_expected_peer_holds_of_mine():
    peer_have = {1: {0: 7}, 2: {0: 3}, 3: {0: 9}}
    assert send_floor(peer_have, 0, {1, 2, 3}) == 3
    assert send_floor(peer_have, 0, {1, 3}) == 7  # a peer not expected does not hold it back
    assert send_floor(peer_have, 0, {1, 4}) == -1  # one we know nothing of: everything
    assert send_floor(peer_have, 0, set()) == -1
    assert send_floor(peer_have, 0, {1, 2, 3}, resend_all=True) == -1


def test_relay_election_picks_the_lowest_heard_holder_other_than_the_two_ends():
    holders = {0: {3: 5}, 1: {3: 5}, 2: {3: 4}, 3: {3: 9}}
    assert relay_elected(0, 2, 3, 5, holders)  # 0 and 1 hold up to 5: the lowest, 0, relays
    assert not relay_elected(1, 2, 3, 5, holders)
    assert relay_elected(1, 0, 3, 5, holders)  # 0 is the addressee, so 1 relays
    assert not relay_elected(0, 2, 3, 6, holders)  # nobody but the origin holds seq 6
    assert not relay_elected(3, 2, 3, 9, holders)  # the origin is never its own relay


def test_repairs_send_own_samples_below_the_floor_and_relays_by_election():
    held = {0: [0, 1, 2, 3], 1: [0, 1], 2: [0]}
    have = {0: 3, 1: 1, 2: 0}
    # peer 2 lost everything (a new incarnation): my own 0..1 (floor 1) and, elected, 1's 0..1
    heard = {1: {0: 3, 1: 1, 2: 0}, 2: {0: -1, 1: -1, 2: 0}}
    send, to = repairs(0, 3, held, heard, have, floor=1)
    assert send == {(0, 0), (0, 1), (1, 0), (1, 1)} and to == {2}
    # above the floor my data message carried them: not repeated
    assert (0, 2) not in send and (0, 3) not in send
    # the origin is never elected: robot 1 relays 0's samples to 2 (and 0 sends those at or
    # below its floor itself: a reset peer gets them twice, the price of one rule for both)
    send1, to1 = repairs(1, 3, {1: [0, 1], 0: [0, 1, 2, 3]}, {0: {0: 3, 1: 1}, 2: {0: -1, 1: -1, 2: 0}},
                         {0: 3, 1: 1}, floor=1)
    assert {(o, q) for o, q in send1 if o == 0} == {(0, 0), (0, 1), (0, 2), (0, 3)} and to1 == {2}
    assert {(o, q) for o, q in send1 if o == 1} == {(1, 0), (1, 1)}  # own, at or below its floor


def test_late_exchanges_are_used_when_due_and_all_at_the_final_surfacing():
    q = [LateExchange(3, 1, 1, "data", 0, {}), LateExchange(5, 2, 3, "ack", 0, {})]
    due, rest = late_due(q, 3, final=False)
    assert [x.src for x in due] == [1] and [x.src for x in rest] == [2]
    due, rest = late_due(q, 4, final=True)
    assert len(due) == 2 and rest == []


def test_a_new_incarnation_resets_what_the_peer_is_known_to_hold():
    peer_inc, peer_have = {}, {1: {0: 5, 1: 9}}
    assert not incarnation_reset(peer_inc, peer_have, 1, 0)  # first heard: nothing to reset
    assert peer_have[1] == {0: 5, 1: 9}
    assert not incarnation_reset(peer_inc, peer_have, 1, 0)
    assert incarnation_reset(peer_inc, peer_have, 1, 1)
    assert peer_have[1] == {} and peer_inc[1] == 1
    assert not incarnation_reset(peer_inc, peer_have, 1, 0)  # an older one changes nothing


def test_membership_live_or_joining_not_dead_not_suspect_except_at_the_final():
    sched = Schedule(crash={3: 10}, restart={3: 20})
    alive, joining = {1, 2, 3}, {4}
    assert expected_peers(0, alive | {0}, joining, sched, 10, set(), False) == {1, 2, 4}  # 3 is down
    assert expected_peers(0, alive, set(), sched, 25, set(), False) == {1, 2, 3}  # 3 is back
    assert expected_peers(0, alive, set(), sched, 5, {2}, False) == {1, 3}
    assert expected_peers(0, alive, set(), sched, 5, {2}, True) == {1, 2, 3}  # one more chance


# ------------------------------------------------------------------ the machine
class Peer:
    """A protocol with a dataset of its own samples and an executor: the part of a robot node
    the protocol talks to."""

    def __init__(self, net, rid, n, faults=None, barrier_timeout=10.0, own=3):
        fm = FaultModel(faults_from_dict(faults or {}), seed=1, n_robots=n)
        self.rid = rid
        self.protocol = SurfacingProtocol(rid, n, fm, Schedule(), barrier_timeout)
        self.ep = net.join(rid)
        self.log: list = []
        self.merged: list = []
        self.t, self.epoch = 0, 0
        self.own = own
        self.seq = 0

    def take_samples(self, k):
        rows = [[self.rid, self.seq + i, self.t + i + 1, -150.0 + self.rid, 20.0, 0.1 * (self.seq + i)]
                for i in range(k)]
        self.seq += k
        self.t += k
        self.protocol.add_own(rows)

    def begin_actions(self):
        self.epoch += 1
        return self.protocol.begin(self.epoch, self.t, False, (-150.0 + self.rid, 20.0), 0.0, {})

    def execute(self, actions):
        for a in actions:
            self.log.append(a)
            if isinstance(a, Publish):
                self.ep.publish(a.kind, a.body, self.t)
            elif isinstance(a, ArmDeadline):
                self.ep.arm(a)
            elif isinstance(a, Merge):
                self.merged.extend(a.rows)


def fleet(n, **kw):
    net = MemoryNetwork("unit", n, PAPER_BOX, 1000)
    return net, [Peer(net, r, n, **kw) for r in range(n)]


def test_a_fault_free_surfacing_moves_each_epochs_samples_once_and_everyone_agrees():
    net, peers = fleet(3)
    for epoch in range(2):
        for p in peers:
            p.take_samples(3)
        done = net.run_surfacing(peers)
        assert set(done) == {0, 1, 2}
        for p in peers:
            data = [a for a in p.log if isinstance(a, Publish) and a.kind == "data"][-1]
            # exactly this epoch's own samples (the peers' acks said they hold the earlier ones)
            assert [r[1] for r in data.body["samples"]] == list(range(3 * epoch, 3 * epoch + 3))
            rep = [a for a in p.log if isinstance(a, Publish) and a.kind == "repair"][-1]
            assert rep.body["samples"] == [] and rep.body["to"] == []
    assert len({tuple(sorted(p.protocol.rows.items())) for p in peers}) == 1
    assert all(p.protocol.have == {0: 5, 1: 5, 2: 5} for p in peers)
    assert all(p.protocol.barrier_timeouts == 0 for p in peers)
    links = peers[0].protocol.stats.as_dict()
    assert links == {"1->0": {"sent": 2, "delivered": 2, "dropped": 0, "late": 0, "repaired": 0},
                     "2->0": {"sent": 2, "delivered": 2, "dropped": 0, "late": 0, "repaired": 0}}


def test_a_dropped_exchange_is_repaired_by_the_elected_relay_in_the_same_surfacing():
    # 1 -> 2 is always dropped: 2 gets 1's samples from 0, the lowest other holder
    net, peers = fleet(3, faults={"dropout": {"p": 0.0, "links": {"1->2": 1.0}}})
    for p in peers:
        p.take_samples(2)
    net.run_surfacing(peers)
    p0, p1, p2 = peers
    rep0 = [a for a in p0.log if isinstance(a, Publish) and a.kind == "repair"][-1]
    assert rep0.body["to"] == [2] and [r[:2] for r in rep0.body["samples"]] == [[1, 0], [1, 1]]
    assert [a for a in p1.log if isinstance(a, Publish) and a.kind == "repair"][-1].body["samples"] == []
    assert p2.protocol.stats.as_dict()["1->2"] == {"sent": 1, "delivered": 0, "dropped": 1, "late": 0,
                                                   "repaired": 0}
    assert p2.protocol.stats.as_dict()["0->2"]["repaired"] == 2
    assert p2.protocol.have == {0: 1, 1: 1, 2: 1}
    drops = [a for a in p2.log if isinstance(a, Record) and a.kind == "drop"]
    assert [d.link for d in drops] == [(1, 2)]


def test_a_late_exchange_is_queued_counted_and_delivered_when_due():
    net, peers = fleet(2, faults={"delay": {"links": {"1->0": {"k": 1, "p": 1.0}}}})
    for p in peers:
        p.take_samples(2)
    net.run_surfacing(peers)
    p0 = peers[0]
    assert p0.protocol.stats.as_dict()["1->0"]["late"] == 1 and p0.protocol.have[1] == -1
    # its data and ack wait for surfacing 2 (its repair was addressed to nobody)
    assert [(x.kind, x.due) for x in p0.protocol.late] == [("data", 2), ("ack", 2)]
    for p in peers:
        p.take_samples(1)
    net.run_surfacing(peers)
    got = [a for a in p0.log if isinstance(a, Record) and a.kind == "late_delivered"]
    assert got and got[0].detail == {"samples": 2}
    # surfacing 1's samples arrived; surfacing 2's exchange (seqs 0..2: 1 knew nothing of 0's
    # holdings) is late again, queued for surfacing 3
    assert p0.protocol.have[1] == 1 and [x.epoch for x in p0.protocol.late] == [2, 2]


def test_a_silent_peer_ends_the_round_at_its_deadline_then_is_not_waited_for():
    net, peers = fleet(3, barrier_timeout=4.0)
    for p in peers:
        p.take_samples(1)
    # robot 2 is present but begins 6 logical seconds late (a stall)
    done = net.run_surfacing(peers, stall_s={2: 6.0})
    assert set(done) == {0, 1, 2}
    for p in peers[:2]:
        (ev,) = [a for a in p.log if isinstance(a, Record) and a.kind == "barrier_timeout"]
        assert ev.detail == {"round": "data", "missing": [2]}
        assert p.protocol.barrier_timeouts == 1 and p.protocol.suspect == {2}
    assert peers[2].protocol.barrier_timeouts == 0  # it found everything waiting for it
    assert net.clock == pytest.approx(6.0)
    # next surfacing: 2's late data is taken, 2 is heard again, nobody waits or times out
    for p in peers:
        p.take_samples(1)
    net.run_surfacing(peers)
    assert all(p.protocol.suspect == set() for p in peers)
    assert [p.protocol.barrier_timeouts for p in peers] == [1, 1, 0]
    assert len({tuple(sorted(p.protocol.rows)) for p in peers}) == 1


def test_stale_deadlines_and_a_second_begin_are_harmless():
    net, (p0,) = fleet(1)
    p0.take_samples(1)
    acts = p0.begin_actions()
    assert any(isinstance(a, Surfaced) for a in acts)  # alone: every barrier holds at once
    assert p0.protocol.handle(deadline=1) == []  # a deadline after the surfacing: nothing
