"""One robot's side of the surfacing protocol, as a pure state machine (no Zenoh, clock, file or thread).

At surfacing e (after every `epoch_steps` steps, and once more when the budget is spent) each
robot runs three rounds; each round is a barrier over the peers it expects (`expected_peers`):

1. data:   publish {epoch, pos, heading, own samples above the send floor}, where the floor
           (`send_floor`) is the lowest, over the expected peers, of what each is known to hold
           of my samples (the highest contiguous sequence, from its acks). Without faults this
           is exactly the epoch's new samples.
2. ack:    publish {epoch, have (after merging round 1: exactly what I hold, comms/holdings.py),
           pos}. Everyone now knows what everyone it heard holds. Under a byte budget an ack lists
           only as many runs above its prefixes as keep it within the room its receivers reserved
           (`_ack_have`): a lower bound, as every ack is.
3. repair: for every peer j heard this surfacing, publish what j still lacks (`repairs`):
           - relays: samples of an origin o other than j and me, when I am the lowest-id robot
             heard this surfacing that holds all of them (`relay_elected`). This is
             how samples of a robot whose link failed, or that died after sharing with only
             some, reach everyone in the same surfacing;
           - own samples at or below the floor (so not in my data message) that j lacks: a peer
             whose knowledge was reset (a new incarnation, `incarnation_reset`; a scheduled
             restart is forgotten before the floor is computed) or that was not expected when
             the floor was computed (a laggard).

4. sync (after the final surfacing only: the reconciliation): publish {epoch, have, synced: the
           peers last heard holding exactly what I hold, samples a peer's last sync lacked} when
           `sync_due`, until `reconciled`: every peer of `reconcile_peers` (not scheduled down,
           not declared lost by the supervisor: `gone`; away or not) was last heard holding what
           I hold and listing me; or until `reconcile_wait_s`. No injected fault touches a sync:
           it is what makes a faulty final surfacing, a stall at it, or a real cut that
           outlasts the mission survivable (docs/faults.md, "At the edges").

Why nothing is lost. Acks and syncs say exactly what their sender holds (comms/holdings.py: per
origin the highest contiguous seq and the runs held above it, which byte budgets leave: a
receiver keeps a prefix of each message in the sender's packing order), and a repair sends only
what an addressee's ack or sync shows it lacks. A sample is lost for good only if no holder is
ever heard by the peer that lacks it: the final surfacing is fault-free by default, so there
every survivor hears every survivor, gets every origin's own samples in round 1 (floors are lower
bounds) and every other sample some survivor holds in round 3 (the lowest-id holder of all that a
peer lacks of an origin and I hold is elected for its own, larger need, so someone sends each);
where a fault hits the final surfacing all the same, the reconciliation (round 4) goes on until
every peer's sync says it holds what I hold, i.e. the same dataset. Equal have-vectors alone
would not do: two robots holding seqs 0..1 and 3, and 0..1 and 2, have the same one.

Byte budgets (comms/faults.py ``[bandwidth]``) are decided by the receiver too (`admit`): on each
link and surfacing it keeps, of the data, ack and repair messages in that order, the longest prefix
of each that the link's budget still admits (an envelope's own bytes first, then its samples in the
order the sender put them, `send_order`), leaving room in the data round for the ack that follows
(`comms.sizes.ack_bound`). What is cut is counted as held back and waits: it lies above what the
receiver acks, so the sender's floor keeps it in the next data message, until it arrives or the
final surfacing carries it (after the mission, like the reconciliation that follows it,
unbudgeted unless `[bandwidth] after = true`).

Faults are decided by the receiver (comms/faults.py) from the seed, the link and the surfacing:
each peer's exchange is delivered, dropped, late by k surfacings (`LateExchange`: its data, ack
and repair are used then, or at the final surfacing, never lost), or cut by a partition, a
blackout or the range limit; one decision covers the three rounds of that link in that surfacing.
The message still crossed the network, so injected faults never make anyone wait. Scheduled
crashes and restarts (`Schedule`) are known to every robot: a robot is not waited for from its
crash time on, and at the first surfacing after its restart its peers first wait for its
liveliness and its first data message (the `join` round), then for its messages (that data round, and a restarted robot's
own first one, wait as long as the join round: a process start is slow). Only a real fault (a dead or stalled peer)
makes a round end at its deadline (`ROUND_DEADLINE`): the missing peers become suspect (not
waited for) until a message from them arrives, except at the final surfacing, where every live
peer is waited for once more. Every deadline that fires is counted and recorded.

Partitions heal (`returned_suspects`). A link cut longer than Zenoh's lease is a partition: both
sides time out once, mark the other suspect, lose its liveliness and carry on apart (what was
published meanwhile is lost: Zenoh does not buffer across a closed transport). A suspect whose
liveliness lapsed and is back is expected again from the next surfacing on, and is *reconciling*
until its ack of a surfacing is heard: the ordinary rounds then repair both ways (my data carries
every own sample above what it was last known to hold, its ack shows what it lacks of everyone
else's, the elected relays send that). At the final surfacing the data round waits longer for a
reconciling or suspect peer (`round_deadline`: `final_wait_s`, from the configuration), since the
halves ran apart and one may be a few steps behind (a peer whose transport stalled too: Zenoh
holds a session's publications while it gives up a dead link); a peer whose liveliness stays gone
is never waited for.

The machine. Inputs: `add_own(rows)` (the robot's own new samples), `begin(...)` (a surfacing
starts), `handle(envelopes, alive, deadline, departed)` (checked envelopes that arrived, the
current membership, a fired deadline's token, the peers whose liveliness went away since the last
call even if it is back now). Outputs: a list of actions, executed in order by a driver
(comms/zenoh_driver.py over Zenoh, comms/memnet.py in memory): `Publish`, `Merge` (rows for the
robot's GP, one block each), `Record` (an event for the log and the event channel), `ArmDeadline`
(the round just entered ends at its deadline unless it completes first) and `Surfaced` (the
barrier's decision: what was heard, the positions to repartition from, the counters).

The protocol keeps its own index of the samples the robot holds (it is told of every own sample
and merges every received row), so that it can compute have-vectors and repairs without asking
the robot; the robot's GP gets the same rows through `Merge`.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field, replace

import numpy as np

from comms.codec import envelope_of
from comms.holdings import Holdings, runs
from comms.sizes import ack_bound, sample_costs
from comms.spec import AckBody, Body, DataBody, RepairBody, SyncBody
from field.samples import prefix_end

#: the kinds of envelope the protocol exchanges (every robot subscribes to these)
ROUND_KINDS = ("data", "ack", "repair", "sync")
#: a scheduled restart is a process start: its peers wait this long for its liveliness
JOIN_TIMEOUT_S = 60.0
#: the rounds of one surfacing, in order ("join" only where a scheduled restart rejoins, "sync"
#: only after the final surfacing: the reconciliation)
ROUNDS = ("join", "data", "ack", "repair", "sync")


# ---------------------------------------------------------------------------- actions
@dataclass(frozen=True)
class Publish:
    """Send one envelope of `kind` with `body`, its type's dataclass (comms/spec.py; the driver
    encodes, signs and counts it)."""
    kind: str
    body: Body


@dataclass(frozen=True)
class Merge:
    """Rows [origin, seq, t, lon, lat, value] for the robot to merge (one GP block update).
    `round` is 'data' (late exchanges due now and this surfacing's data) or 'repair'."""
    rows: list
    round: str


@dataclass(frozen=True)
class Record:
    """An event for the robot's log and, if its kind is public, the mission's event channel."""
    kind: str
    link: tuple | None = None
    epoch: int | None = None
    detail: dict = field(default_factory=dict)


@dataclass(frozen=True)
class ArmDeadline:
    """The round just entered ends after `seconds` unless it completes first; the driver calls
    `handle(deadline=token)` then (a wall-clock timer over Zenoh, a logical event in memory)."""
    round: str
    seconds: float
    token: int


@dataclass(frozen=True)
class Surfaced:
    """The surfacing is over. `positions` (id -> [lon, lat], this robot's own included) are what
    the robot repartitions from (unless `final`); `info` goes to the log."""
    epoch: int
    t: int
    final: bool
    positions: dict
    info: dict


# ---------------------------------------------------------------------------- bookkeeping
class LinkStats:
    """Per directed link i->j, counted at the receiver j: exchanges sent (arrived on the wire),
    delivered, dropped (any fault), late, and samples repaired (relayed by i, new to j); the wire
    bytes of i's data, ack and repair messages that reached j (`bytes_offered`) and those a byte
    budget let through (`bytes_delivered`), and the samples it held back."""

    FIELDS = ("sent", "delivered", "dropped", "late", "repaired", "bytes_offered", "bytes_delivered", "held_back")

    def __init__(self):
        self.links: dict[str, dict[str, int]] = defaultdict(lambda: dict.fromkeys(self.FIELDS, 0))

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
class LateExchange:
    """An exchange that arrived but is used `due` surfacings later (a `late` fault decision)."""
    due: int
    src: int
    epoch: int
    kind: str
    inc: int
    body: Body


# ---------------------------------------------------------------------------- the rules
def expected_peers(me: int, alive: set, joining: set, schedule: Schedule, t: int, suspect: set,
                   final: bool) -> set:
    """Membership: the peers a round waits for. Live (liveliness) or joining (a scheduled
    restart), not me, not scheduled dead at t, not suspect; the final surfacing waits for
    suspects too (every live peer gets one more chance)."""
    exp = {j for j in (alive | joining) if j != me and not schedule.dead(j, t)}
    return exp if final else exp - suspect


def returned_suspects(suspect: set, lapsed: set, alive: set) -> set:
    """Reconciliation: the suspects whose liveliness lapsed since they became suspect and is back
    (a healed partition). They are expected again from the next surfacing on; a suspect that
    never lapsed (a stalled peer, or a cut shorter than the lease) stays suspect until heard."""
    return suspect & lapsed & alive


def round_deadline(rnd: str, barrier_timeout: float, slow_start: bool, final: bool, behind: bool,
                   final_wait_s: float) -> float:
    """The round deadline: `barrier_timeout`; a scheduled restart's join round, and the first data
    round after it, JOIN_TIMEOUT_S (a process start is slow: `slow_start`); the final data round,
    when it expects a live peer that is suspect or reconciling (`behind`: the halves of a healed
    partition ran apart, a peer's link stalled), `final_wait_s`: its last chance to catch up.
    Never shorter than `barrier_timeout`."""
    if rnd == "join" or (rnd == "data" and slow_start):
        return max(JOIN_TIMEOUT_S, barrier_timeout)
    if rnd == "data" and final and behind:
        return max(final_wait_s, barrier_timeout)
    return barrier_timeout


def send_floor(peer_have: dict[int, Holdings], me: int, peers, resend_all: bool = False) -> int:
    """Send floor: my samples above it go in my data message. The lowest, over `peers`, of the
    highest contiguous sequence of mine each is known to hold (-1: none known, or
    `resend_all`, the traffic baseline that resends everything every time)."""
    if resend_all:
        return -1
    return min((peer_have[j].prefix(me) if j in peer_have else -1 for j in peers), default=-1)


def relay_elected(me: int, addressee: int, origin: int, need, holders: dict[int, Holdings]) -> bool:
    """Relay election: I send `addressee` the samples `need` of `origin` it lacks (and I hold)
    only if I am the lowest-id robot heard this surfacing, other than the two of them, that holds
    them all. The lowest-id holder c of all of `need` is elected for its own, larger need (a
    lower-id holder of that would hold `need` too), so exactly one robot sends each of them."""
    cands = [h for h, hh in holders.items() if h not in (addressee, origin) and hh.holds_all(origin, need)]
    return bool(cands) and min(cands) == me


def repairs(me: int, n: int, held: dict[int, list[int]], heard: dict[int, Holdings],
            have: Holdings, floor: int) -> tuple[set, set]:
    """What my repair message carries: for every heard peer j and origin o != j, the samples of o
    that j's ack shows it lacks, if they are mine at or below the floor, or relayed by election.
    `held[o]` lists the sequences of origin o I hold, `have` says the same. Returns (identities,
    addressees)."""
    holders = dict(heard)
    holders[me] = have
    send, to = set(), set()
    for j, jh in heard.items():
        for o in range(n):
            if o == j:
                continue
            need = jh.lacking(o, held.get(o, ()))
            if o == me:
                need = [s for s in need if s <= floor]
            if not need:
                continue
            if o != me and not relay_elected(me, j, o, need, holders):
                continue
            send.update((o, s) for s in need)
            to.add(j)
    return send, to


def incarnation_reset(peer_inc: dict[int, int], peer_have: dict[int, Holdings], sender: int, inc: int) -> bool:
    """Incarnation reset: a newer incarnation of a peer knows only what it recovered, so forget
    what it was known to hold. Returns True if it reset."""
    old = peer_inc.get(sender)
    if old is None or inc > old:
        peer_inc[sender] = inc
        if old is not None:
            peer_have[sender] = Holdings()
            return True
    return False


def admit(budget: int | None, spent: int, fixed: int, costs: list[int], reserve: int = 0) -> tuple[int, int]:
    """Byte budget: of a message of `fixed` bytes of its own and samples costing `costs` bytes each
    (in the order sent), the receiver keeps the longest prefix that fits in what is left of the
    link's `budget` for this surfacing after `spent` bytes and a `reserve` (room for a later
    message of the same surfacing). Returns (samples kept, bytes kept); (-1, 0) when not even the
    message's own bytes fit (it is held back whole). `budget` None: everything passes."""
    if budget is None:
        return len(costs), fixed + sum(costs)
    left = budget - spent - reserve
    if fixed > left:
        return -1, 0
    room = left - fixed
    k = int(np.searchsorted(np.cumsum(costs), room, side="right")) if costs else 0
    return k, fixed + sum(costs[:k])


def reconcile_peers(me: int, n: int, schedule: Schedule, t: int, gone) -> set:
    """Reconciliation membership: the peers the reconciliation after the final surfacing (mission
    time t) waits for. Every robot but me that is not scheduled down at t and that the mission's
    supervisor has not declared lost (`gone`): a peer whose liveliness is away is waited for too
    (a cut link comes back; a dead host is declared lost, or the deadline ends the wait)."""
    return {j for j in range(n) if j != me and not schedule.dead(j, t) and j not in gone}


def in_sync(have: Holdings, latest: dict[int, Holdings]) -> set:
    """The peers last heard holding exactly what I hold (holdings describe datasets exactly:
    equal holdings are equal datasets; equal have-vectors need not be, comms/holdings.py)."""
    return {j for j, h in latest.items() if h == have}


def reconciled(me: int, have: Holdings, latest: dict[int, Holdings], synced_by: dict[int, set],
               peers: set) -> bool:
    """Reconciliation is over for me when every peer it waits for was last heard holding what I
    hold and has said that it heard the same of me (so none of them still needs my answer)."""
    ok = in_sync(have, latest)
    return all(j in ok and me in synced_by.get(j, ()) for j in peers)


def sync_repairs(me: int, n: int, held: dict[int, list[int]], latest: dict[int, Holdings]) -> tuple[set, set]:
    """What my reconciliation repair carries: for every peer j heard in the reconciliation, every
    sample of an origin other than j that I hold and its last sync shows it lacks. No relay
    election here: which holders a returning peer can reach is not known (a cut may leave any
    of them on the far side), so every holder sends and the receiver keeps the first copy."""
    send, to = set(), set()
    for j, jh in latest.items():
        for o in range(n):
            if o == j:
                continue
            need = [(o, s) for s in jh.lacking(o, held.get(o, ()))]
            if need:
                send.update(need)
                to.add(j)
    return send, to


def sync_due(changed: bool, returned: set, unanswered: set, tick: bool, waiting_live: set) -> bool:
    """Publish my sync now? When what I hold or whom I hold it with changed since my last one
    (`changed`); when a peer I wait for came back (`returned`: its liveliness reappeared, what I
    published while it was away is gone); when a peer holding what I hold has not heard me say
    so (`unanswered`); and at a tick of the reconciliation's deadline while a live peer I wait
    for is not yet in sync (`waiting_live`: a message lost across a reconnection is sent again)."""
    return changed or bool(returned) or bool(unanswered) or (tick and bool(waiting_live))


def late_due(queue: list[LateExchange], epoch: int, final: bool) -> tuple[list[LateExchange], list[LateExchange]]:
    """Late delivery: the queued exchanges due at `epoch` (all of them at the final surfacing,
    which is fault-free), and those still waiting."""
    due = [x for x in queue if final or x.due <= epoch]
    return due, [x for x in queue if not (final or x.due <= epoch)]


# ---------------------------------------------------------------------------- the machine
class SurfacingProtocol:
    """One robot's side of the protocol (see the module docstring).

    me, n_robots: ids; faults: a comms.faults.FaultModel (receiver-side decisions); schedule:
    crashes and restarts; barrier_timeout: a round's deadline in seconds; resend_all: the traffic
    baseline; last_t: mission time of the fleet's previous surfacing (a restart starts
    mid-mission); first_epoch: this incarnation's first surfacing (envelopes of earlier ones
    were not meant for it and are ignored); rejoining: a restarted robot whose first data round
    waits as long as its peers wait for it to join; final_wait_s: how long the final data round
    waits for a live peer that is suspect or reconciling (None: barrier_timeout).
    """

    def __init__(self, me: int, n_robots: int, faults, schedule: Schedule, barrier_timeout: float,
                 resend_all: bool = False, last_t: int = 0, first_epoch: int = 1, rejoining: bool = False,
                 final_wait_s: float | None = None, reconcile_wait_s: float | None = None, send_order=None):
        self.me, self.n = me, n_robots
        # send_order(seqs, known) -> seqs: the order of my samples `seqs` in a data message, given
        # the ones my peers are known to hold (`known`); None: ascending (comms/send_order.py)
        self.send_order = send_order
        # own samples that fitted in a data message's budgeted prefix on every link it went to
        # (`published`): later data messages put them after the rest (they have likely arrived,
        # although an ack may not say so: it lists runs above its prefixes only as room allows)
        self.presumed: set[int] = set()
        self.faults, self.schedule = faults, schedule
        self.barrier_timeout, self.resend_all = float(barrier_timeout), bool(resend_all)
        self.first_epoch = first_epoch
        self.rejoining = rejoining
        self.final_wait_s = self.barrier_timeout if final_wait_s is None else float(final_wait_s)
        # (a logical-time default: longer than a stall, STALL_FACTOR barrier timeouts)
        self.reconcile_wait_s = (max(self.final_wait_s, 3 * self.barrier_timeout) if reconcile_wait_s is None
                                 else float(reconcile_wait_s))
        self.gone: set[int] = set()  # peers the mission's supervisor declared lost
        self.sync: dict | None = None  # the reconciliation's state, once the final surfacing is over
        # what this robot holds: (origin, seq) -> (t, lon, lat, value), per origin the highest
        # contiguous seq (-1: none) and the seqs held above it (gaps a byte budget left)
        self.rows: dict[tuple[int, int], tuple] = {}
        self.held: dict[int, list[int]] = defaultdict(list)
        self.have: dict[int, int] = {r: -1 for r in range(n_robots)}
        self.above: dict[int, set[int]] = defaultdict(set)
        # what each peer is known to hold (from its acks that reached us; a lower bound)
        self.peer_have: dict[int, Holdings] = {j: Holdings() for j in range(n_robots) if j != me}
        self.peer_inc: dict[int, int] = {}
        self.stats = LinkStats()
        self.barrier_timeouts = 0
        self.suspect: set[int] = set()
        self.lapsed: set[int] = set()  # suspects whose liveliness went away since
        self.reconciling: set[int] = set()  # back after a lapse, not yet heard in a full exchange
        self.late: list[LateExchange] = []
        self.alive: set[int] = set()
        self.inbox: list = []
        self.last_t = last_t
        self.round: str | None = None  # None between surfacings
        self.joined = False  # this surfacing waits for a scheduled restart
        self._token = 0
        self._timed_out = False

    # ------------------------------------------------------------------ the dataset index
    def add_own(self, rows) -> None:
        """The robot's own new samples (after each step, and those a restart recovered)."""
        self._absorb(rows)

    def _absorb(self, rows) -> int:
        """Index rows [origin, seq, t, lon, lat, value]; returns how many were new."""
        new = 0
        touched = set()
        for o, s, t, lon, lat, v in rows:
            k = (int(o), int(s))
            if k in self.rows:
                continue
            self.rows[k] = (int(t), float(lon), float(lat), float(v))
            self.held[k[0]].append(k[1])
            self.above[k[0]].add(k[1])
            touched.add(k[0])
            new += 1
        for o in touched:
            old = self.have.get(o, -1)
            h = self.have[o] = prefix_end(self.rows, o, old)
            self.above[o].difference_update(range(old + 1, h + 1))
        return new

    def holdings(self) -> Holdings:
        """Exactly what this robot holds (what its acks and syncs say)."""
        return Holdings(dict(self.have), {o: frozenset(a) for o, a in self.above.items() if a})

    def sample_rows(self, keys) -> list[list]:
        """Wire rows [origin, seq, t, lon, lat, value] of the given identities, sorted."""
        return [[o, s, *self.rows[(o, s)]] for o, s in sorted(keys)]

    # ------------------------------------------------------------------ inputs
    def begin(self, epoch: int, t: int, final: bool, pos, heading: float, known_positions: dict) -> list:
        """A surfacing starts: this robot is at `pos` (facing `heading`) at mission time t and
        knows its peers' positions `known_positions` (used only by a range fault)."""
        assert self.round is None, "a surfacing is already in progress"
        self.epoch, self.t, self.final = epoch, t, final
        self.pos = [float(v) for v in pos]
        self.heading = float(heading)
        self.known = {int(k): np.asarray(v, dtype=float) for k, v in known_positions.items()}
        self.positions: dict[int, list] = {}
        self.decisions: dict[tuple[int, int], object] = {}
        self.spent: dict[tuple[int, int], int] = {}  # (src, its epoch) -> bytes its link has carried
        self.ack_room = None  # under a byte budget: my data envelope, whose ack_bound my ack keeps to
        self.joining = {j for j in range(self.n) if j != self.me and self.schedule.joins(j, t, self.last_t)}
        self.joined = bool(self.joining)
        for j in self.joining:
            self._forget_restarted(j)
        self.heard: dict[int, dict[int, int]] = {}
        out: list = []
        back = returned_suspects(self.suspect, self.lapsed, self.alive)
        if back:
            self.suspect -= back
            self.lapsed -= back
            self.reconciling |= back
            out.append(Record("reconcile", None, epoch, {"peers": sorted(back)}))
        # Late exchanges due now.
        due, self.late = late_due(self.late, epoch, final)
        self.late_rows: list = []
        late_n: dict[int, int] = defaultdict(int)
        for x in due:
            if x.inc < self.peer_inc.get(x.src, x.inc):
                continue  # an older incarnation's knowledge; its samples came again since
            if x.kind == "ack":
                self._merge_have(x.src, Holdings.from_wire(x.body.have))
            elif x.kind == "data" or self.me in x.body.to:
                self.late_rows.extend(x.body.samples)
                late_n[x.src] += len(x.body.samples)
        for src, k in sorted(late_n.items()):
            out.append(Record("late_delivered", (src, self.me), epoch, {"samples": k}))
        if self.joining:
            out += self._enter("join")
        else:
            out += self._start_data()
        return out + self._advance()

    def handle(self, envelopes=(), alive=None, deadline: int | None = None, departed=(), gone=None) -> list:
        """Feed what happened since the last call, then run as far as the barriers allow:
        `envelopes` (decoded, checked data/ack/repair/sync envelopes), `alive` (the peers whose
        liveliness is present now), `deadline` (the token of a deadline that fired), `departed`
        (peers whose liveliness went away since the last call, even if it is back now), `gone`
        (the peers the mission's supervisor has declared lost, when it changed)."""
        for e in envelopes:
            if e.type in ROUND_KINDS and e.body.epoch >= self.first_epoch:
                self.inbox.append(e)
        departed = {int(j) for j in departed}
        self.lapsed |= self.suspect & departed
        if self.sync is not None:
            self.sync["departed"] |= departed
        if alive is not None:
            self.alive = {int(j) for j in alive if j != self.me}
            self.lapsed |= self.suspect - self.alive
        if gone is not None:
            self.gone = {int(j) for j in gone if j != self.me}
        if deadline is not None and self.round is not None and deadline == self._token:
            self._timed_out = True
        return self._advance() if self.round is not None else []

    # ------------------------------------------------------------------ rounds
    def _enter(self, rnd: str) -> list:
        self.round = rnd
        self._token += 1
        self._timed_out = False
        slow = rnd == "data" and (self.rejoining or self.joined)
        if rnd == "data":
            self.rejoining = False
        secs = round_deadline(rnd, self.barrier_timeout, slow, self.final,
                              bool((self.reconciling | self.suspect) & self.expected()), self.final_wait_s)
        return [ArmDeadline(rnd, secs, self._token)]

    def expected(self) -> set:
        return expected_peers(self.me, self.alive, self.joining, self.schedule, self.t, self.suspect, self.final)

    def _seen(self, kind: str) -> set:
        return {e.sender for e in self.inbox if e.type == kind and e.body.epoch >= self.epoch}

    def _missing(self) -> set:
        if self.round == "join":
            # alive and its first data message heard: a restarted robot's subscriptions travel
            # ahead of its data on the same transport, so once its data is here, what I publish
            # next reaches it (its liveliness alone can arrive before its routes: data published
            # then was lost to it, and its peers' ack round timed out waiting for it)
            return self.joining - (self.alive & self._seen("data"))
        return self.expected() - self._seen(self.round)

    def _advance(self) -> list:
        """Close rounds while their barrier holds (or their deadline fired)."""
        out: list = []
        while self.round is not None:
            if self.round == "sync":
                return out + self._run_sync()
            missing = self._missing()
            if missing and not self._timed_out:
                break
            if missing:  # round deadline: count it, leave the missing behind
                self.barrier_timeouts += 1
                self.suspect.update(missing)
                self.lapsed -= missing  # suspect anew, liveliness present: no lapse yet
                if self.round == "join":
                    self.joining -= missing
                out.append(Record("barrier_timeout", None, self.epoch,
                                  {"round": self.round, "missing": sorted(missing)}))
            out += getattr(self, f"_close_{self.round}")()
        return out

    def _take(self, kind: str) -> dict[int, list]:
        """Remove and return the queued `kind` envelopes of this epoch or earlier (a laggard's
        older ones still carry data), per sender in id order, oldest first, so what is counted
        where never depends on arrival order. A sender heard is no longer suspect."""
        keep, took = [], []
        for e in self.inbox:
            (took if e.type == kind and e.body.epoch <= self.epoch else keep).append(e)
        self.inbox = keep
        by_sender: dict[int, list] = defaultdict(list)
        for e in sorted(took, key=lambda e: (e.sender, e.inc, e.body.epoch, e.ctr)):
            incarnation_reset(self.peer_inc, self.peer_have, e.sender, e.inc)
            by_sender[e.sender].append(e)
            self.suspect.discard(e.sender)
            self.lapsed.discard(e.sender)
        return by_sender

    def _decide(self, src: int, src_epoch: int, src_pos):
        """One fault decision per link and surfacing, shared by its three rounds."""
        key = (src, src_epoch)
        if key not in self.decisions:
            pos = None
            if self.faults.config.range is not None:
                p = src_pos if src_pos is not None else self.known.get(src, self.pos)
                pos = {src: np.asarray(p, float), self.me: np.asarray(self.pos, float)}
            self.decisions[key] = self.faults.decide(src, self.me, src_epoch, positions=pos, final=self.final)
        return self.decisions[key]

    def _forget_restarted(self, j: int) -> None:
        """Scheduled restart: robot j comes back knowing only its own samples, so what it was
        known to hold goes now, before the send floor is computed (its first message would say
        so too late: the floor of this surfacing's data is computed before anything is heard),
        with its earlier incarnation's acks still waiting as late exchanges."""
        self.peer_have[j] = Holdings()
        self.late = [x for x in self.late if not (x.src == j and x.kind == "ack")]

    def _merge_have(self, src: int, have: Holdings) -> None:
        self.peer_have[src] = self.peer_have.get(src, Holdings()).merged(have)

    def _queue_late(self, src: int, e, d, kind: str, body=None) -> None:
        self.late.append(LateExchange(e.body.epoch + d.delay, src, e.body.epoch, kind, e.inc,
                                      e.body if body is None else body))

    def _admit(self, src: int, e, out: list, reserve_ack: bool = False, reconcile: bool = False):
        """The byte budget of link src->me at e's surfacing (see `admit`; the final surfacing only
        with `[bandwidth] after`), or at the reconciliation after it (`reconcile`: a budget of its
        own, only with `after` too):
        returns e's body as far as it got through (samples cut to the prefix kept), or None if
        held back whole; counts bytes and held-back samples and records what was held back."""
        ep = (e.body.epoch, "sync") if reconcile else e.body.epoch
        budget = self.faults.budget(src, self.me, after=reconcile or self.final)
        if budget is None and reconcile:
            # not counted: how many syncs a reconciliation takes depends on timing over Zenoh, and
            # the link counters are the same in process and with processes (the budget's are not)
            return e.body
        self.stats.bump(src, self.me, "bytes_offered", len(e.raw))
        if budget is None:
            self.stats.bump(src, self.me, "bytes_delivered", len(e.raw))
            return e.body
        fixed, costs = sample_costs(e)
        reserve = ack_bound(e, self.n) if reserve_ack else 0
        k, used = admit(budget, self.spent.get((src, ep), 0), fixed, costs, reserve)
        self.spent[(src, ep)] = self.spent.get((src, ep), 0) + used
        self.stats.bump(src, self.me, "bytes_delivered", used)
        held = len(costs) - max(k, 0)
        if k < 0 or held:
            self.stats.bump(src, self.me, "held_back", held)
            out.append(Record("held_back", (src, self.me), e.body.epoch,
                              {"kind": e.type, "samples": held, "bytes": len(e.raw) - used, "budget": budget,
                               "whole": k < 0}))
        if k < 0:
            return None
        if held:
            return replace(e.body, samples=e.body.samples[:k])
        return e.body

    def _close_join(self) -> list:
        return self._start_data()

    def _start_data(self) -> list:
        """Round 1: my own samples that some expected peer lacks: above the floor, less those that
        every expected peer's acks show it holds (runs above its prefix of mine: under a byte
        budget what arrives is the prefix of a message in its send order, not of my sequence)."""
        peers = self.expected()
        self.floor = send_floor(self.peer_have, self.me, peers, self.resend_all)
        self.sent_own = sorted(s for s in self.held.get(self.me, ()) if s > self.floor)
        # what the expected peers were known to hold as the data was chosen (holdings are values)
        self.data_known = {j: self.peer_have.get(j, Holdings()) for j in peers}
        if peers and not self.resend_all:
            known = list(self.data_known.values())
            self.sent_own = [s for s in self.sent_own if not all(h.holds(self.me, s) for h in known)]
        if self.send_order is not None and len(self.sent_own) > 1:
            known = [s for s in self.held.get(self.me, ()) if s <= self.floor or s in self.presumed]
            self.sent_own = [int(s) for s in self.send_order(self.sent_own, known)]
        if self.presumed:  # a stable partition: what has likely arrived goes last
            self.sent_own = ([s for s in self.sent_own if s not in self.presumed]
                             + [s for s in self.sent_own if s in self.presumed])
        self.data_peers = sorted(self.expected())
        me, rows = self.me, self.rows
        body = DataBody(epoch=self.epoch, final=self.final, pos=list(self.pos), heading=self.heading,
                        samples=[[me, s, *rows[(me, s)]] for s in self.sent_own])
        return [Publish("data", body)] + self._enter("data")

    def published(self, kind: str, raw: bytes) -> None:
        """The driver's word that my `kind` message went out as `raw`: under a byte budget, the
        own samples of a data message that every expected peer's link admits (`admit`, as the
        receiver will decide it, the room for my ack included) are presumed delivered, and the
        ack that follows is kept within the room its receivers leave for it (`_ack_have`)."""
        if kind != "data" or not self._budgeted():
            return
        env = envelope_of(raw)
        if env is None:
            return
        self.ack_room = env  # every receiver under a budget reserves ack_bound(env) (`_admit`)
        budgets = [self.faults.budget(self.me, j, after=self.final) for j in self.data_peers]
        if not self.sent_own or not budgets or all(b is None for b in budgets):
            return
        fixed, costs = sample_costs(env)
        reserve = ack_bound(env, self.n)
        k = min(admit(b, 0, fixed, costs, reserve)[0] if b is not None else len(costs) for b in budgets)
        self.presumed.update(self.sent_own[:max(k, 0)])

    def _close_data(self) -> list:
        out: list = []
        rows = list(self.late_rows)
        got, out = self._receive_data()
        rows += got
        self.new_data = self._absorb(rows)
        if rows:
            out.append(Merge(rows, "data"))
        # Round 2: what I hold now.
        body = AckBody(epoch=self.epoch, pos=list(self.pos), have=self._ack_have())
        return out + [Publish("ack", body)] + self._enter("ack")

    def _budgeted(self) -> bool:
        """Does a byte budget apply on any link from me at this surfacing?"""
        return any(self.faults.budget(self.me, j, after=self.final) is not None for j in range(self.n) if j != self.me)

    def _ack_have(self) -> list:
        """My ack's have list: exactly what I hold (comms/holdings.py), except that under a byte
        budget it lists only as many of the runs held above the prefixes (in origin and seq order)
        as keep the ack within the room the receivers reserved for it (`ack_bound`), so the ack
        still arrives; it then says less than I hold, a lower bound as every ack is: peers may
        repair what I already hold, never skip what I lack. Syncs always say everything."""
        have = self.holdings().wire()
        if all(len(e) == 2 for e in have) or not self._budgeted():
            return have
        env = self.ack_room
        if env is None:  # the data round closed before the driver said what my data weighed
            return [e[:2] for e in have]
        room = ack_bound(env, self.n)
        runs = [(i, k) for i, e in enumerate(have) for k in range(2, len(e), 2)]

        def keep(m: int) -> list:  # the have list with the first m runs
            kept = set(runs[:m])
            return [e[:2] + [x for k in range(2, len(e), 2) if (i, k) in kept for x in e[k:k + 2]]
                    for i, e in enumerate(have)]

        lo, hi = 0, len(runs)  # the most runs that fit (the size grows with every run kept)
        while lo < hi:
            mid = (lo + hi + 1) // 2
            if ack_bound(env, self.n, keep(mid)) <= room:
                lo = mid
            else:
                hi = mid - 1
        return keep(lo)

    def _receive_data(self) -> tuple[list, list]:
        """The queued data envelopes, each decided by the link's fault: (rows delivered, records)."""
        out: list = []
        rows: list = []
        for src, envs in self._take("data").items():
            for e in envs:
                ep = e.body.epoch
                self.stats.bump(src, self.me, "sent")
                d = self._decide(src, ep, e.body.pos)
                if d.outcome == "deliver":
                    self.stats.bump(src, self.me, "delivered")
                    body = self._admit(src, e, out, reserve_ack=True)
                    if body is not None:
                        rows.extend(body.samples)
                        if ep == self.epoch:
                            self.positions[src] = e.body.pos
                elif d.outcome == "late":
                    self.stats.bump(src, self.me, "late")
                    body = self._admit(src, e, out, reserve_ack=True)
                    if body is not None:
                        self._queue_late(src, e, d, "data", body)
                    out.append(Record("late", (src, self.me), ep, {"delay": d.delay, "reason": d.reason}))
                else:
                    self.stats.bump(src, self.me, "dropped")
                    out.append(Record(d.outcome, (src, self.me), ep, {"reason": d.reason}))
        return rows, out

    def _close_ack(self) -> list:
        out = self._receive_acks()
        # Round 3: what a heard peer still lacks.
        send, to = repairs(self.me, self.n, self.held, self.heard, self.holdings(), self.floor)
        self.sent_repair = len(send)
        body = RepairBody(epoch=self.epoch, to=sorted(to), samples=self.sample_rows(send))
        return out + [Publish("repair", body)] + self._enter("repair")

    def _receive_acks(self) -> list:
        """The queued acks, each decided by the link's fault and budget: what each peer holds
        (returns the records of what a budget held back)."""
        out: list = []
        for src, envs in self._take("ack").items():
            for e in envs:
                d = self._decide(src, e.body.epoch, e.body.pos)
                if d.outcome in ("deliver", "late") and self._admit(src, e, out) is None:
                    continue
                if d.outcome == "late":
                    self._queue_late(src, e, d, "ack")
                if d.outcome != "deliver":
                    continue
                have = Holdings.from_wire(e.body.have)
                self._merge_have(src, have)
                if e.body.epoch == self.epoch:
                    self.heard[src] = have
                    self.positions.setdefault(src, e.body.pos)
                    self.reconciling.discard(src)  # a full exchange with it: repaired both ways now
        return out

    def _close_repair(self) -> list:
        out, rows = self._receive_repairs()
        new_repair = self._absorb(rows)
        if rows:
            out.append(Merge(rows, "repair"))
        self.new_repair = new_repair
        if self.final:
            return out + self._start_sync()
        return out + [self._surfaced()]

    def _receive_repairs(self) -> tuple[list, list]:
        """The queued repairs addressed to me, each decided by the link's fault: (records, rows)."""
        out: list = []
        rows: list = []
        repaired_from: dict[int, int] = {}  # src -> samples new to me that it relayed
        seen = set(self.rows)
        for src, envs in self._take("repair").items():
            for e in envs:
                d = self._decide(src, e.body.epoch, None)
                if self.me not in e.body.to:
                    continue
                body = e.body
                if d.outcome in ("deliver", "late"):
                    body = self._admit(src, e, out)
                    if body is None:
                        continue
                if d.outcome == "late":
                    self._queue_late(src, e, d, "repair", body)
                if d.outcome != "deliver":
                    continue
                rows.extend(body.samples)
                fresh = {(int(o), int(q)) for o, q, *_ in body.samples} - seen
                seen |= fresh
                if fresh:
                    repaired_from[src] = repaired_from.get(src, 0) + len(fresh)
        for src, k in sorted(repaired_from.items()):
            self.stats.bump(src, self.me, "repaired", k)
            out.append(Record("repair", (src, self.me), self.epoch, {"samples": k, "count": k}))
        return out, rows

    def _surfaced(self) -> Surfaced:
        """The surfacing is over: its account, and the machine between surfacings again."""
        positions = {int(k): v for k, v in self.positions.items()}
        info = {"epoch": self.epoch, "t": self.t, "new_data": self.new_data, "new_repair": self.new_repair,
                "heard": sorted(self.heard), "positions": {str(k): list(v) for k, v in self.positions.items()},
                "sent_own": len(self.sent_own), "sent_repair": self.sent_repair, "late_pending": len(self.late),
                "suspect": sorted(self.suspect), "reconciling": sorted(self.reconciling),
                "lapsed": sorted(self.lapsed), "alive": sorted(self.alive), "links": self.stats.as_dict(),
                "barrier_timeouts": self.barrier_timeouts}
        gaps = {str(o): [list(r) for r in runs(a)] for o, a in sorted(self.above.items()) if a}
        if gaps:  # what is held above the prefixes (only under byte budgets)
            info["above"] = gaps
        if self.sync is not None:
            info["sync"] = {k: (sorted(v) if isinstance(v, set) else v) for k, v in self.sync.items()
                            if k in ("published", "sent", "repaired", "waited_s", "complete", "missing", "peers")}
        done = Surfaced(self.epoch, self.t, self.final, positions | {self.me: list(self.pos)}, info)
        self.last_t = self.t
        self.joining = set()
        self.round = None
        return done

    # ------------------------------------------------------------------ reconciliation
    def _start_sync(self) -> list:
        """After the final surfacing's repair round: the reconciliation (module docstring). My
        first sync says what I hold and which peers' final acks showed exactly that."""
        if not reconcile_peers(self.me, self.n, self.schedule, self.t, self.gone):
            return [self._surfaced()]  # alone (or every peer down or lost): nothing to reconcile
        self.round = "sync"
        # `latest`: each peer's last sync; until a peer's first sync, a peer heard in the final
        # ack round is taken to hold what I hold (without a fault the repair round made it so),
        # so a fault-free reconciliation is one sync per robot, whatever the arrival order
        self.sync = {"latest": {}, "final_heard": set(self.heard), "synced_by": {}, "state": None,
                     "alive": set(self.alive),
                     "departed": set(), "published": 0, "repaired": 0, "waited_s": 0.0, "complete": False,
                     "missing": set(), "peers": set(), "armed": False, "sent": 0}
        return self._publish_sync() + self._run_sync()

    def _claimed(self, mine: Holdings) -> set:
        """Whom my sync lists: the peers whose last sync showed what I hold (`mine`), and those
        heard in the final ack round that have not sent a sync yet (see _start_sync)."""
        sy = self.sync
        return in_sync(mine, sy["latest"]) | (sy["final_heard"] - set(sy["latest"]))

    def _publish_sync(self, send=(), to=()) -> list:
        sy = self.sync
        mine = self.holdings()
        synced = self._claimed(mine)
        have = mine.wire()
        sy["state"] = (have, sorted(synced))
        sy["alive"] = set(self.alive)
        sy["departed"] = set()
        sy["published"] += 1
        sy["sent"] += len(send)
        body = SyncBody(epoch=self.epoch, have=have, synced=sorted(synced), to=sorted(to),
                        samples=self.sample_rows(send))
        return [Publish("sync", body)]

    def _arm_sync(self) -> list:
        self._token += 1
        self._timed_out = False
        left = self.reconcile_wait_s - self.sync["waited_s"]
        return [ArmDeadline("sync", max(min(self.barrier_timeout, left), 0.0), self._token)]

    def _run_sync(self) -> list:
        """One step of the reconciliation: take what arrived (syncs; a laggard's data, acks and
        repairs of the final surfacing), repair what a peer's sync shows it lacks, publish my
        sync when due (`sync_due`), and end once `reconciled` (or at its deadline)."""
        sy = self.sync
        out: list = []
        got, recs = self._receive_data()
        out += recs
        out += self._receive_acks()
        recs, rows = self._receive_repairs()
        out += recs
        got += rows
        fresh: dict[int, dict[int, int]] = {}
        seen = set(self.rows)
        for src, envs in self._take("sync").items():
            # no injected fault: the reconciliation is what makes them survivable; a byte budget
            # only with [bandwidth] after = true (then a sync may be cut, or held back whole)
            kept = [(x, b) for x in envs if (b := self._admit(src, x, out, reconcile=True)) is not None]
            if not kept:
                continue
            e = kept[-1][0]  # its newest (sorted by counter)
            h = Holdings.from_wire(e.body.have)
            self._merge_have(src, h)
            sy["latest"][src] = fresh[src] = self.heard[src] = h
            sy["synced_by"][src] = {int(j) for j in e.body.synced}
            for x, body in kept:
                got.extend(body.samples)
                new = {(int(o), int(q)) for o, q, *_ in body.samples} - seen
                seen |= new
                if new:
                    self.stats.bump(src, self.me, "repaired", len(new))
                    out.append(Record("repair", (src, self.me), self.epoch, {"samples": len(new), "count": len(new),
                                                                            "round": "sync"}))
        if got:
            k = self._absorb(got)
            sy["repaired"] += k
            out.append(Merge(got, "sync"))
            # what I merged changed what I hold: a peer's sync that came with it is judged on it
        send, to = sync_repairs(self.me, self.n, self.held, fresh)
        peers = reconcile_peers(self.me, self.n, self.schedule, self.t, self.gone)
        sy["peers"] = peers
        tick = self._timed_out
        if tick:
            sy["waited_s"] += max(min(self.barrier_timeout, self.reconcile_wait_s - sy["waited_s"]), 0.0)
        mine = self.holdings()
        synced = in_sync(mine, sy["latest"])
        state = (mine.wire(), sorted(self._claimed(mine)))
        returned = peers & self.alive & ((self.alive - sy["alive"]) | sy["departed"])
        unanswered = {j for j in fresh if j in synced and self.me not in sy["synced_by"][j]}
        waiting = {j for j in peers if not (j in synced and self.me in sy["synced_by"].get(j, ()))}
        if send or peers and sync_due(state != sy["state"], returned, unanswered, tick, waiting & self.alive):
            out += self._publish_sync(send, to)
        sy["missing"] = waiting
        if reconciled(self.me, mine, sy["latest"], sy["synced_by"], peers):
            sy["complete"] = True
            return out + [self._surfaced()]
        if tick and sy["waited_s"] >= self.reconcile_wait_s:
            out.append(Record("reconcile_timeout", None, self.epoch,
                              {"waiting": sorted(waiting), "waited_s": round(sy["waited_s"], 3)}))
            return out + [self._surfaced()]
        if tick:
            out.append(Record("reconcile_wait", None, self.epoch,
                              {"waiting": sorted(waiting), "away": sorted(waiting - self.alive),
                               "waited_s": round(sy["waited_s"], 3)}))
        if tick or not sy["armed"]:  # the deadline ticks every barrier timeout (each tick is logged)
            sy["armed"] = True
            out += self._arm_sync()
        return out
