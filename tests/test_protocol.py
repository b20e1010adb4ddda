"""The surfacing protocol's rules, one by one (comms/protocol.py), and the machine over the
in-memory network (comms/memnet.py) with hand-made peers: no robot, no GP, no clock."""

import pytest

from comms.faults import FaultModel, faults_from_dict
from comms.holdings import Holdings
from comms.memnet import MemoryNetwork
from comms.memnet import MemoryEndpoint
from comms.protocol import (JOIN_TIMEOUT_S, ROUND_KINDS, ArmDeadline, LateExchange, Merge, Publish, Record,
                            Schedule, Surfaced, SurfacingProtocol, expected_peers, in_sync, incarnation_reset,
                            late_due, reconcile_peers, reconciled, relay_elected, repairs, returned_suspects,
                            round_deadline, send_floor, sync_due, sync_repairs)
from field.box import PAPER_BOX


# ------------------------------------------------------------------ the rules
def H(top: dict, above: dict | None = None) -> Holdings:
    """Holdings from a have-vector and the seqs held above it."""
    return Holdings(dict(top), {o: frozenset(a) for o, a in (above or {}).items()})


def test_send_floor_is_the_least_any_expected_peer_holds_of_mine():
    peer_have = {1: H({0: 7}), 2: H({0: 3}, {0: {5}}), 3: H({0: 9})}
    assert send_floor(peer_have, 0, {1, 2, 3}) == 3
    assert send_floor(peer_have, 0, {1, 3}) == 7  # a peer not expected does not hold it back
    assert send_floor(peer_have, 0, {1, 4}) == -1  # one we know nothing of: everything
    assert send_floor(peer_have, 0, set()) == -1
    assert send_floor(peer_have, 0, {1, 2, 3}, resend_all=True) == -1


def test_relay_election_picks_the_lowest_heard_holder_other_than_the_two_ends():
    holders = {0: H({3: 5}), 1: H({3: 5}), 2: H({3: 4}), 3: H({3: 9})}
    assert relay_elected(0, 2, 3, [5], holders)  # 0 and 1 hold up to 5: the lowest, 0, relays
    assert not relay_elected(1, 2, 3, [5], holders)
    assert relay_elected(1, 0, 3, [5], holders)  # 0 is the addressee, so 1 relays
    assert not relay_elected(0, 2, 3, [6], holders)  # nobody but the origin holds seq 6
    assert not relay_elected(3, 2, 3, [9], holders)  # the origin is never its own relay


def test_repairs_send_own_samples_below_the_floor_and_relays_by_election():
    held = {0: [0, 1, 2, 3], 1: [0, 1], 2: [0]}
    have = H({0: 3, 1: 1, 2: 0})
    # peer 2 lost everything (a new incarnation): my own 0..1 (floor 1) and, elected, 1's 0..1
    heard = {1: H({0: 3, 1: 1, 2: 0}), 2: H({0: -1, 1: -1, 2: 0})}
    send, to = repairs(0, 3, held, heard, have, floor=1)
    assert send == {(0, 0), (0, 1), (1, 0), (1, 1)} and to == {2}
    # above the floor my data message carried them: not repeated
    assert (0, 2) not in send and (0, 3) not in send
    # the origin is never elected: robot 1 relays 0's samples to 2 (and 0 sends those at or
    # below its floor itself: a reset peer gets them twice, the price of one rule for both)
    send1, to1 = repairs(1, 3, {1: [0, 1], 0: [0, 1, 2, 3]}, {0: H({0: 3, 1: 1}), 2: H({0: -1, 1: -1, 2: 0})},
                         H({0: 3, 1: 1}), floor=1)
    assert {(o, q) for o, q in send1 if o == 0} == {(0, 0), (0, 1), (0, 2), (0, 3)} and to1 == {2}
    assert {(o, q) for o, q in send1 if o == 1} == {(1, 0), (1, 1)}  # own, at or below its floor


def test_late_exchanges_are_used_when_due_and_all_at_the_final_surfacing():
    q = [LateExchange(3, 1, 1, "data", 0, {}), LateExchange(5, 2, 3, "ack", 0, {})]
    due, rest = late_due(q, 3, final=False)
    assert [x.src for x in due] == [1] and [x.src for x in rest] == [2]
    due, rest = late_due(q, 4, final=True)
    assert len(due) == 2 and rest == []


def test_a_new_incarnation_resets_what_the_peer_is_known_to_hold():
    peer_inc, peer_have = {}, {1: H({0: 5, 1: 9})}
    assert not incarnation_reset(peer_inc, peer_have, 1, 0)  # first heard: nothing to reset
    assert peer_have[1] == H({0: 5, 1: 9})
    assert not incarnation_reset(peer_inc, peer_have, 1, 0)
    assert incarnation_reset(peer_inc, peer_have, 1, 1)
    assert peer_have[1] == Holdings() and peer_inc[1] == 1
    assert not incarnation_reset(peer_inc, peer_have, 1, 0)  # an older one changes nothing


def test_membership_live_or_joining_not_dead_not_suspect_except_at_the_final():
    sched = Schedule(crash={3: 10}, restart={3: 20})
    alive, joining = {1, 2, 3}, {4}
    assert expected_peers(0, alive | {0}, joining, sched, 10, set(), False) == {1, 2, 4}  # 3 is down
    assert expected_peers(0, alive, set(), sched, 25, set(), False) == {1, 2, 3}  # 3 is back
    assert expected_peers(0, alive, set(), sched, 5, {2}, False) == {1, 3}
    assert expected_peers(0, alive, set(), sched, 5, {2}, True) == {1, 2, 3}  # one more chance


def test_a_suspect_is_expected_again_only_once_its_liveliness_lapsed_and_came_back():
    assert returned_suspects({2, 3, 4}, {2, 3}, {1, 2, 4}) == {2}  # 3 is still gone; 4 never lapsed
    assert returned_suspects(set(), {2}, {2}) == set()  # not suspect: nothing to reconcile
    assert returned_suspects({2}, set(), {2}) == set()  # stalled, never lapsed: waits to be heard


def test_round_deadlines_a_restart_waits_for_a_process_start_the_final_for_a_reconciling_peer():
    assert round_deadline("ack", 2.0, False, True, True, 30.0) == 2.0
    assert round_deadline("join", 2.0, False, False, False, 30.0) == JOIN_TIMEOUT_S
    assert round_deadline("data", 2.0, True, False, False, 30.0) == JOIN_TIMEOUT_S
    assert round_deadline("data", 2.0, False, True, True, 30.0) == 30.0  # a healed partition meets
    assert round_deadline("data", 2.0, False, False, True, 30.0) == 2.0  # not at an inner surfacing
    assert round_deadline("data", 2.0, False, True, False, 30.0) == 2.0
    assert round_deadline("data", 5.0, False, True, True, 1.0) == 5.0  # never below the barrier timeout


def test_reconciliation_waits_for_every_robot_not_scheduled_down_nor_declared_lost():
    sched = Schedule(crash={3: 10, 4: 5}, restart={4: 8})
    assert reconcile_peers(0, 5, sched, 20, set()) == {1, 2, 4}  # 3 is down for good; 4 came back
    assert reconcile_peers(0, 5, sched, 20, {2}) == {1, 4}  # 2 was declared lost by the supervisor
    assert reconcile_peers(0, 1, Schedule(), 20, set()) == set()  # alone: nothing to reconcile


def test_in_sync_means_the_same_have_vector_and_reconciled_needs_both_ways():
    have = H({0: 4, 1: 2, 2: -1})
    latest = {1: H({0: 4, 1: 2, 2: -1}), 2: H({0: 4, 1: 1, 2: -1}), 3: H({0: 4, 1: 2, 2: 0})}
    assert in_sync(have, latest) == {1}  # 2 lacks 1's seq 2; 3 holds more than me
    assert in_sync(H({0: 4}), {1: H({0: 4, 1: -1})}) == {1}  # an origin missing counts as -1
    # 1 holds what I hold, but has it heard me say the same? Only once it lists me
    assert not reconciled(0, have, latest, {1: set()}, {1})
    assert reconciled(0, have, latest, {1: {0}}, {1})
    assert not reconciled(0, have, latest, {1: {0}, 2: {0}}, {1, 2})  # 2 lacks a sample
    assert not reconciled(0, have, {}, {}, {1})  # never heard
    assert reconciled(0, have, {}, {}, set())


def test_equal_have_vectors_with_different_gaps_are_not_in_sync():
    """Found by the simulation under a byte budget: two survivors whose have-vectors both say
    0..1 of robot 5, one holding 3 and the other 2 above it, were taken to hold the same dataset."""
    a, b = H({5: 1}, {5: {3}}), H({5: 1}, {5: {2}})
    assert in_sync(a, {1: b}) == set() and in_sync(a, {1: H({5: 1}, {5: {3}})}) == {1}
    assert not reconciled(0, a, {1: b}, {1: {0}}, {1})
    # each lacks what the other holds above the prefix, and the sync round sends it
    assert sync_repairs(0, 6, {5: [0, 1, 3]}, {1: b}) == ({(5, 3)}, {1})


def test_relays_of_samples_held_with_gaps_are_elected_on_exactly_what_is_held():
    # 0 and 1 both hold 2, 4 and 5 of origin 3 (1 holds 3 as well); 2 lacks all of them: 0 is
    # elected for what it holds, 1 for its larger need; 2 gets every sample once from each
    holders = {0: H({3: 2}, {3: {4, 5}}), 1: H({3: 5}), 2: H({3: 1})}
    assert relay_elected(0, 2, 3, [2, 4, 5], holders) and not relay_elected(1, 2, 3, [2, 4, 5], holders)
    assert relay_elected(1, 2, 3, [2, 3, 4, 5], holders)  # 0 lacks 3: nobody lower holds it all
    send0, _ = repairs(0, 4, {3: [0, 1, 2, 4, 5]}, {2: holders[2]}, holders[0], floor=-1)
    send1, _ = repairs(1, 4, {3: [0, 1, 2, 3, 4, 5]}, {2: holders[2]}, holders[1], floor=-1)
    assert send0 | send1 == {(3, s) for s in (2, 3, 4, 5)}
    # a peer with a gap is sent only what it lacks
    send, to = repairs(0, 4, {3: [0, 1, 2, 3, 4]}, {2: H({3: 1}, {3: {3}})}, H({3: 4}), floor=-1)
    assert send == {(3, 2), (3, 4)} and to == {2}


def test_holdings_describe_a_dataset_exactly_on_the_wire_and_merge_as_unions():
    h = Holdings.of({0: [0, 1, 2, 5, 6, 9], 1: [], 2: [3]}, origins=range(3))
    assert h.wire() == [[0, 2, 5, 6, 9, 9], [1, -1], [2, -1, 3, 3]]
    assert Holdings.from_wire(h.wire()) == h
    assert Holdings.of({0: [0, 1, 2]}, origins=range(2)).wire() == [[0, 2], [1, -1]]  # gap-free: a plain have-vector
    assert [h.holds(0, s) for s in range(11)] == [s in (0, 1, 2, 5, 6, 9) for s in range(11)]
    assert h.lacking(0, range(10)) == [3, 4, 7, 8]
    m = h.merged(H({0: 4}, {0: {7, 8}}))  # fills 3..4 and 7..8: 0..9 contiguous
    assert m == H({0: 9, 1: -1, 2: -1}, {2: {3}}) and m.prefix(0) == 9
    assert Holdings() == H({0: -1}) and H({0: 1}) != H({0: 1}, {0: {3}})


def test_sync_repairs_send_every_sample_a_heard_peer_lacks_own_or_relayed():
    held = {0: [0, 1, 2], 1: [0, 1], 2: [0]}
    latest = {1: H({0: 0, 1: 1, 2: 0}), 2: H({0: 2, 1: -1, 2: 0})}
    send, to = sync_repairs(0, 3, held, latest)
    assert send == {(0, 1), (0, 2), (1, 0), (1, 1)} and to == {1, 2}
    assert sync_repairs(0, 3, held, {2: H({0: 2, 1: 1, 2: 0})}) == (set(), set())  # it lacks nothing
    # never a peer's own samples back to it (it is their origin: it has them all)
    assert sync_repairs(0, 3, {1: [0, 1, 2]}, {1: H({1: -1})}) == (set(), set())


def test_a_sync_is_published_on_a_change_a_return_an_unanswered_peer_or_a_tick_with_a_live_laggard():
    assert sync_due(True, set(), set(), False, set())
    assert sync_due(False, {2}, set(), False, set())  # back from a cut: what I said meanwhile is gone
    assert sync_due(False, set(), {1}, False, set())  # holds what I hold, has not heard me say so
    assert sync_due(False, set(), set(), True, {3})  # a tick, and a live peer still not in sync
    assert not sync_due(False, set(), set(), True, set())  # a tick, waiting only for the absent
    assert not sync_due(False, set(), set(), False, {3})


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
            assert [r[1] for r in data.body.samples] == list(range(3 * epoch, 3 * epoch + 3))
            rep = [a for a in p.log if isinstance(a, Publish) and a.kind == "repair"][-1]
            assert rep.body.samples == [] and rep.body.to == []
    assert len({tuple(sorted(p.protocol.rows.items())) for p in peers}) == 1
    assert all(p.protocol.have == {0: 5, 1: 5, 2: 5} for p in peers)
    assert all(p.protocol.barrier_timeouts == 0 for p in peers)
    links = peers[0].protocol.stats.as_dict()
    counts = ("sent", "delivered", "dropped", "late", "repaired", "held_back")
    assert {k: {f: v[f] for f in counts} for k, v in links.items()} == {
        "1->0": {"sent": 2, "delivered": 2, "dropped": 0, "late": 0, "repaired": 0, "held_back": 0},
        "2->0": {"sent": 2, "delivered": 2, "dropped": 0, "late": 0, "repaired": 0, "held_back": 0}}
    # without a budget every byte that arrived is delivered: two data and two acks on each link
    assert all(v["bytes_delivered"] == v["bytes_offered"] > 0 for v in links.values())


def test_a_dropped_exchange_is_repaired_by_the_elected_relay_in_the_same_surfacing():
    # 1 -> 2 is always dropped: 2 gets 1's samples from 0, the lowest other holder
    net, peers = fleet(3, faults={"dropout": {"p": 0.0, "links": {"1->2": 1.0}}})
    for p in peers:
        p.take_samples(2)
    net.run_surfacing(peers)
    p0, p1, p2 = peers
    rep0 = [a for a in p0.log if isinstance(a, Publish) and a.kind == "repair"][-1]
    assert rep0.body.to == [2] and [r[:2] for r in rep0.body.samples] == [[1, 0], [1, 1]]
    assert [a for a in p1.log if isinstance(a, Publish) and a.kind == "repair"][-1].body.samples == []
    assert p2.protocol.stats.as_dict()["1->2"] == {"sent": 1, "delivered": 0, "dropped": 1, "late": 0,
                                                   "repaired": 0, "bytes_offered": 0, "bytes_delivered": 0,
                                                   "held_back": 0}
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


class CutEndpoint(MemoryEndpoint):
    @property
    def alive(self):
        return {j for j in self.net.present - {self.rid} if self.net.sees(self.rid, j, lease=True)}


class CutNetwork(MemoryNetwork):
    """The in-memory network with a link cut between `side` and the rest: messages across it are
    lost at once (`lost`), liveliness goes only when the lease expires (`expire`)."""

    def __init__(self, *a):
        super().__init__(*a)
        self.side, self.lost, self.expired = set(), False, False

    def sees(self, a, b, lease=False):
        return (a in self.side) == (b in self.side) or not (self.expired if lease else self.lost)

    def join(self, rid, inc=0, **hooks):
        ep = CutEndpoint(self, rid, inc, **hooks)
        self.endpoints[rid] = ep
        self.present.add(rid)
        return ep

    def carry(self, src, kind, key_expr, raw):
        if kind in ROUND_KINDS:
            for rid in sorted(self.present - {src}):
                if self.sees(src, rid):
                    self.endpoints[rid].pending.append((key_expr, raw))

    def expire(self):
        self.expired = True
        for ep in self.endpoints.values():
            ep.departed |= {j for j in self.present if not self.sees(ep.rid, j, lease=True)}


def test_a_partition_longer_than_the_lease_heals_at_the_next_surfacing_and_nothing_is_lost():
    net = CutNetwork("unit", 4, PAPER_BOX, 1000)
    peers = [Peer(net, r, 4, barrier_timeout=2.0) for r in range(4)]

    def surface():
        for p in peers:
            p.take_samples(2)
        return net.run_surfacing(peers)

    surface()
    net.side, net.lost = {2, 3}, True  # the link is cut: both halves time out once, apart
    surface()
    assert all(p.protocol.suspect == ({2, 3} if p.rid < 2 else {0, 1}) for p in peers)
    assert all(p.protocol.barrier_timeouts == 1 for p in peers)
    net.expire()  # the lease: the other half's liveliness goes; each half carries on alone
    surface()
    assert all(p.protocol.lapsed == p.protocol.suspect for p in peers)
    net.lost = net.expired = False  # restored: liveliness back, nothing of the cut was buffered
    surface()
    for p in peers:
        (ev,) = [a for a in p.log if isinstance(a, Record) and a.kind == "reconcile"]
        assert ev.detail == {"peers": [0, 1] if p.rid >= 2 else [2, 3]}
        assert p.protocol.suspect == p.protocol.lapsed == p.protocol.reconciling == set()
        assert p.protocol.barrier_timeouts == 1
    # every sample of all four surfacings, everywhere
    assert all(p.protocol.have == {0: 7, 1: 7, 2: 7, 3: 7} for p in peers)
    assert len({tuple(sorted(p.protocol.rows.items())) for p in peers}) == 1


def test_the_final_surfacing_waits_longer_for_a_reconciling_peer_only():
    net, peers = fleet(2, barrier_timeout=2.0)
    p0 = peers[0]
    p0.protocol.final_wait_s = 30.0
    p0.protocol.handle(alive={1})
    p0.protocol.reconciling = {1}
    p0.take_samples(1)
    arm = [a for a in p0.protocol.begin(1, 1, True, (-150.0, 20.0), 0.0, {}) if isinstance(a, ArmDeadline)]
    assert [(a.round, a.seconds) for a in arm] == [("data", 30.0)]
    p0.protocol.handle(alive=set(), deadline=arm[0].token)  # it went away: not waited for again
    assert p0.protocol.round == "sync"  # the reconciliation waits for it, away or not
    p0.protocol.handle(gone={1})  # until the supervisor declares it lost
    assert p0.protocol.round is None


def test_a_lapse_counts_only_while_suspect():
    net, peers = fleet(2, barrier_timeout=2.0)
    p0 = peers[0].protocol
    p0.handle(alive={1})
    p0.suspect = {1}
    p0.handle(departed={1})  # its liveliness went (and came back) between two surfacings
    assert p0.lapsed == {1}
    peers[1].take_samples(1)
    peers[0].take_samples(1)
    net.run_surfacing(peers)  # reconciled, heard
    assert p0.suspect == p0.lapsed == p0.reconciling == set()
    p0.handle(departed={1})  # not suspect: a lapse of a peer we wait for anyway is no lapse
    assert p0.lapsed == set()


def _final(peers, net):
    for p in peers:
        p.take_samples(2)
    for p in peers:
        p.final = True
    return net.run_surfacing(peers)


class FinalPeer(Peer):
    final = False

    def begin_actions(self):
        self.epoch += 1
        return self.protocol.begin(self.epoch, self.t, self.final, (-150.0 + self.rid, 20.0), 0.0, {})


def test_a_fault_free_final_surfacing_reconciles_with_one_sync_each_and_no_wait():
    net = MemoryNetwork("unit", 3, PAPER_BOX, 1000)
    peers = [FinalPeer(net, r, 3) for r in range(3)]
    done = _final(peers, net)
    assert set(done) == {0, 1, 2} and net.clock == 0.0  # no deadline fired
    for p in peers:
        syncs = [a for a in p.log if isinstance(a, Publish) and a.kind == "sync"]
        assert len(syncs) == 1 and syncs[0].body.synced == sorted({0, 1, 2} - {p.rid})
        assert done[p.rid].info["sync"] == {"published": 1, "sent": 0, "repaired": 0, "waited_s": 0.0,
                                            "complete": True, "missing": [], "peers": sorted({0, 1, 2} - {p.rid})}
        assert not [a for a in p.log if isinstance(a, Publish) and a.kind == "repair" and a.body.samples]


def test_a_cut_that_outlasts_the_mission_is_reconciled_after_the_final_surfacing():
    """The halves run their final surfacings apart (the other half's liveliness gone); each
    waits in the reconciliation, ticking, until the link is back; then syncs and repairs both
    ways: every robot ends with every sample."""
    net = CutNetwork("unit", 4, PAPER_BOX, 1000)
    peers = [FinalPeer(net, r, 4, barrier_timeout=2.0) for r in range(4)]
    for p in peers:
        p.protocol.reconcile_wait_s = 60.0
        p.take_samples(2)
    net.run_surfacing(peers)
    net.side, net.lost = {2, 3}, True
    net.expire()  # the lease expired before the final surfacing: each half alone
    for p in peers:
        p.take_samples(3)
        p.final = True
    restored = {}

    def heal_when_waiting():  # the link comes back once the halves have waited 5 s (logical)
        if net.clock >= 5.0 and not restored:
            restored["at"] = net.clock
            net.lost = net.expired = False

    # drive the final surfacing by hand: the halves finish apart, then wait (logical time)
    for p in peers:
        p.execute(p.protocol.handle(p.ep.receive(), alive=p.ep.alive, departed=p.ep.take_departed()))
        p.execute(p.begin_actions())
    done = {}
    for _ in range(10_000):
        busy = [p for p in peers if p.ep.pending and p.rid not in done]
        for p in busy:
            acts = p.protocol.handle(p.ep.receive(), alive=p.ep.alive, departed=p.ep.take_departed())
            p.execute(acts)
            done.update({p.rid: a for a in acts if isinstance(a, Surfaced)})
        if busy:
            continue
        if len(done) == 4:
            break
        heal_when_waiting()
        if restored.get("at") == net.clock and not restored.get("told"):
            restored["told"] = True
            for p in peers:  # liveliness is back: every robot sees it
                acts = p.protocol.handle(alive=p.ep.alive)
                p.execute(acts)
                done.update({p.rid: a for a in acts if isinstance(a, Surfaced)})
            continue
        p = min((p for p in peers if p.rid not in done and p.ep.deadline), key=lambda p: p.ep.deadline[0])
        at = p.ep.deadline[0]
        net.clock = at
        tok = p.ep.deadline[1]
        p.ep.deadline = None
        acts = p.protocol.handle(p.ep.receive(), alive=p.ep.alive, deadline=tok, departed=p.ep.take_departed())
        p.execute(acts)
        done.update({p.rid: a for a in acts if isinstance(a, Surfaced)})
    assert len(done) == 4 and restored["at"] >= 5.0
    for p in peers:
        assert p.protocol.have == {0: 4, 1: 4, 2: 4, 3: 4}, (p.rid, p.protocol.have)
        info = done[p.rid].info["sync"]
        assert info["complete"] and info["published"] >= 2 and info["waited_s"] >= 4.0
        assert info["repaired"] == 6 and info["sent"] >= 6  # the other half's 2 x 3 samples since the cut
        waits = [a for a in p.log if isinstance(a, Record) and a.kind == "reconcile_wait"]
        assert waits and set(waits[0].detail["away"]) == ({0, 1, 2, 3} - ({0, 1} if p.rid < 2 else {2, 3}))
    assert len({tuple(sorted(p.protocol.rows.items())) for p in peers}) == 1


def test_the_reconciliation_ends_at_its_deadline_or_when_the_missing_peer_is_declared_lost():
    net = MemoryNetwork("unit", 3, PAPER_BOX, 1000)
    peers = [FinalPeer(net, r, 3, barrier_timeout=2.0) for r in range(3)]
    for p in peers:
        p.protocol.reconcile_wait_s = 5.0
    net.leave(2)  # robot 2 is gone (not scheduled): 0 and 1 wait for it, then give up
    done = _final(peers[:2], net)
    assert net.clock == pytest.approx(5.0)
    for p in peers[:2]:
        info = done[p.rid].info["sync"]
        assert not info["complete"] and info["missing"] == [2] and info["waited_s"] == pytest.approx(5.0)
        (end,) = [a for a in p.log if isinstance(a, Record) and a.kind == "reconcile_timeout"]
        assert end.detail == {"waiting": [2], "waited_s": 5.0}
    # the same, but the supervisor declares 2 lost after a first tick: no more waiting
    net = MemoryNetwork("unit", 3, PAPER_BOX, 1000)
    peers = [FinalPeer(net, r, 3, barrier_timeout=2.0) for r in range(3)]
    net.leave(2)
    net.declare_lost(2)
    done = _final(peers[:2], net)
    assert net.clock == 0.0 and all(done[r].info["sync"]["complete"] for r in (0, 1))


def test_a_byte_budget_keeps_a_prefix_counts_the_rest_and_the_rest_comes_later():
    """JSON envelopes here (the endpoint's default): a data envelope ~130 bytes of its own, an ack
    ~140, a sample ~40. A budget of 360 bytes leaves room for the ack and two samples of five."""
    budget = {"bandwidth": {"bytes": 360, "links": {"0->2": 5000}}}
    net, peers = fleet(3, faults=budget)
    for p in peers:
        p.take_samples(5)
    net.run_surfacing(peers)
    p0, p1, p2 = peers
    l1 = p1.protocol.stats.as_dict()["0->1"]
    assert 0 < l1["held_back"] < 5 and l1["bytes_delivered"] <= 360 < l1["bytes_offered"]
    assert p2.protocol.stats.as_dict()["0->2"]["held_back"] == 0  # its override admits everything
    assert p1.protocol.have[0] < 4 and p2.protocol.have[0] == 4  # 1 lacks some of 0's samples, 2 none
    held = [a for a in p1.log if isinstance(a, Record) and a.kind == "held_back" and a.link == (0, 1)]
    assert held and held[0].detail["kind"] == "data" and held[0].detail["budget"] == 360
    # the next surfacing's data starts where robot 1's ack left off: nothing is skipped
    for p in peers:
        p.take_samples(1)
    before = p1.protocol.have[0]
    net.run_surfacing(peers)
    data = [a for a in p0.log if isinstance(a, Publish) and a.kind == "data"][-1]
    assert data.body.samples[0][1] == before + 1  # the floor: what robot 1 acknowledged
    assert p1.protocol.have[0] > before
