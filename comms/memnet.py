"""An in-memory network for in-process fleets: the same envelopes, decoder and faults as Zenoh.

A `MemoryNetwork` stands in for one mission's Zenoh key space. Each robot holds a
`MemoryEndpoint` (the in-memory twin of comms/link.py's `MissionLink`): `publish` encodes the
envelope exactly as over Zenoh (same counter, same bytes) and queues it for every other robot
present; on delivery the receiver decodes and checks it with the same decoder and replay guard,
counts it, and hands it to its protocol, whose receiver-side fault decisions are the real ones
(comms/faults.py). Robots subscribe to the round kinds (data, ack, repair) only, as over Zenoh;
reports go to the mission runner (`reports`), and an optional `tap` sees every publication (the
in-process recorder writes mission.mcap from it).

Time is logical. Delivery takes no time; a round's deadline (`ArmDeadline`) is a timer at
`now + seconds` on the network's clock, and it fires only when nothing else can happen (no
message in flight): the network then moves its clock to the earliest timer. So a deadline fires
exactly where a real one would, when a peer truly stays silent (a stalled or dead robot), and
never otherwise; runs are deterministic and take no wall-clock time waiting.

`run_surfacing(participants)` drives one surfacing of the whole fleet: every participant begins
(a stalled one only after a delay, `stall_s`, on the logical clock), then messages are delivered
in rounds, each receiver taking everything queued for it as one batch (in id order), until every
participant has surfaced (after the final surfacing: reconciled). `declare_lost(rid)` is the
supervisor's verdict that a robot is lost: the reconciliation stops waiting for it. A participant is anything with `rid`, `protocol` (a
comms.protocol.SurfacingProtocol), `begin_actions()` and `execute(actions)`.
"""

from __future__ import annotations

from comms import keys
from comms.codec import Rejected, decode, encode
from comms.replay_guard import ReplayGuard
from comms.protocol import ROUND_KINDS, ArmDeadline, Surfaced
from comms.traffic import Traffic


class MemoryEndpoint:
    """One robot's connection to a MemoryNetwork (the interface of MissionLink the robot uses)."""

    #: envelope format of what this endpoint publishes (comms/spec.py WIRES); it reads both
    wire = "json"

    def __init__(self, net: "MemoryNetwork", rid: int, inc: int, on_envelope=None, on_reject=None, on_sent=None):
        self.net, self.rid, self.inc = net, rid, inc
        self.on_envelope, self.on_reject, self.on_sent = on_envelope, on_reject, on_sent
        self.ctr = 0
        self.guard = ReplayGuard()
        self.traffic = Traffic()
        self.pending: list[tuple[str, bytes]] = []  # delivered to us, not yet handed to the protocol
        self.deadline: tuple[float, int] | None = None  # (logical time, token)
        self.departed: set[int] = set()  # peers gone since the protocol last looked

    def take_departed(self) -> set[int]:
        out, self.departed = self.departed, set()
        return out

    @property
    def alive(self) -> set[int]:
        return self.net.present - {self.rid}

    @property
    def gone(self) -> set[int]:
        """The peers the mission's supervisor declared lost (MemoryNetwork.declare_lost)."""
        return self.net.declared_lost - {self.rid}

    def publish(self, kind: str, body: dict, t: int) -> tuple[str, bytes]:
        key_expr = keys.key(self.net.mission, kind, self.rid)
        self.ctr += 1
        raw = encode(kind, body, mission=self.net.mission, sender=self.rid, inc=self.inc, ctr=self.ctr, t=t,
                     wire=self.wire)
        self.traffic.sent(raw)
        if self.on_sent:
            self.on_sent(key_expr, raw)
        self.net.carry(self.rid, kind, key_expr, raw)
        return key_expr, raw

    def arm(self, action: ArmDeadline) -> None:
        self.deadline = (self.net.clock + action.seconds, action.token)

    def receive(self) -> list:
        """Decode and check what was delivered since the last call; return the accepted envelopes."""
        out = []
        for key_expr, raw in self.pending:
            env = decode(raw, mission=self.net.mission, key_expr=key_expr, robots=self.net.n_robots,
                         bounds=self.net.box, t_max=self.net.t_max)
            if not isinstance(env, Rejected):
                why = self.guard.check(env)
                if why:
                    env = Rejected(why, f"sender {env.sender} inc {env.inc} ctr {env.ctr}")
            if isinstance(env, Rejected):
                self.traffic.received(raw, rejected=env.reason)
                if self.on_reject:
                    self.on_reject(key_expr, raw, env)
                continue
            self.traffic.received(raw, epoch=env.body.epoch)  # only round kinds reach an endpoint (`carry`)
            if self.on_envelope:
                self.on_envelope(key_expr, raw, env)
            out.append(env)
        self.pending = []
        return out

    def comms_counters(self, upto: int | None = None) -> dict:
        return self.traffic.counters(upto)

    def close(self) -> None:
        self.net.leave(self.rid)


class MemoryNetwork:
    """One mission's key space in memory (see the module docstring)."""

    def __init__(self, mission: str, n_robots: int, box, t_max: int, tap=None):
        keys.validate_mission_name(mission)
        self.mission, self.n_robots, self.box, self.t_max = mission, n_robots, box, t_max
        self.tap = tap  # tap(key_expr, raw): every publication, in order
        self.endpoints: dict[int, MemoryEndpoint] = {}
        self.present: set[int] = set()
        self.reports: dict[int, bytes] = {}
        self.declared_lost: set[int] = set()  # robots the supervisor declared lost (their peers stop waiting)
        self.clock = 0.0

    def join(self, rid: int, inc: int = 0, **hooks) -> MemoryEndpoint:
        """Robot `rid` (incarnation `inc`) comes up: subscribed, then present (its liveliness)."""
        ep = MemoryEndpoint(self, rid, inc, **hooks)
        self.endpoints[rid] = ep
        self.present.add(rid)
        if self.tap:
            self.tap.alive(keys.key(self.mission, "alive", rid), True)
        return ep

    def leave(self, rid: int) -> None:
        """Robot `rid` is gone (crashed or finished): its liveliness goes, nothing reaches it."""
        if rid in self.present:
            self.present.discard(rid)
            for ep in self.endpoints.values():
                if ep.rid != rid:
                    ep.departed.add(rid)
            if self.tap:
                self.tap.alive(keys.key(self.mission, "alive", rid), False)

    def declare_lost(self, rid: int) -> None:
        """The supervisor's verdict that robot `rid` is lost (over Zenoh: a `lost/<id>` liveliness
        token of the runner): the reconciliation after the final surfacing stops waiting for it."""
        self.declared_lost.add(rid)

    def carry(self, src: int, kind: str, key_expr: str, raw: bytes) -> None:
        if self.tap:
            self.tap.message(key_expr, raw)
        if kind == "report":
            self.reports[src] = raw
            return
        if kind not in ROUND_KINDS:
            return  # events: nobody but the recorder subscribes
        for rid in sorted(self.present - {src}):
            self.endpoints[rid].pending.append((key_expr, raw))

    # ------------------------------------------------------------------ one surfacing
    def run_surfacing(self, participants, stall_s: dict[int, float] | None = None) -> dict[int, Surfaced]:
        """Drive one surfacing of every participant to its end (see the module docstring).
        `stall_s[rid]`: that participant begins this many logical seconds late."""
        stall_s = stall_s or {}
        self.clock = 0.0
        parts = {p.rid: p for p in participants}
        done: dict[int, Surfaced] = {}
        waiting = {rid: stall_s[rid] for rid in parts if stall_s.get(rid, 0.0) > 0.0}
        started: set[int] = set()

        def run(p, actions):
            p.execute(actions)
            for a in actions:
                if isinstance(a, Surfaced):
                    done[p.rid] = a
                    self.endpoints[p.rid].deadline = None

        def start(rid):
            p = parts[rid]
            ep = self.endpoints[rid]
            run(p, p.protocol.handle(ep.receive(), alive=ep.alive, departed=ep.take_departed(), gone=ep.gone))
            run(p, p.begin_actions())
            started.add(rid)

        for rid in sorted(parts):
            if rid not in waiting:
                start(rid)
        guard = 0
        while len(done) < len(parts):
            guard += 1
            if guard > 1_000_000:
                raise RuntimeError("in-memory surfacing does not terminate (a protocol bug)")
            busy = sorted(rid for rid in started - done.keys() if self.endpoints[rid].pending)
            if busy:
                for rid in busy:
                    p, ep = parts[rid], self.endpoints[rid]
                    run(p, p.protocol.handle(ep.receive(), alive=ep.alive, departed=ep.take_departed(),
                                             gone=ep.gone))
                continue
            # Quiescent: the earliest timer fires (a round deadline, or a stalled robot waking up).
            timers = [(ep.deadline[0], 0, rid) for rid, ep in self.endpoints.items()
                      if rid in started and rid not in done and ep.deadline is not None]
            timers += [(at, 1, rid) for rid, at in waiting.items()]
            if not timers:
                raise RuntimeError(f"in-memory surfacing is stuck: robots {sorted(parts.keys() - done.keys())} "
                                   f"wait with no deadline (a protocol bug)")
            at, what, rid = min(timers)
            self.clock = max(self.clock, at)
            if what == 1:
                del waiting[rid]
                start(rid)
            else:
                p, ep = parts[rid], self.endpoints[rid]
                token = ep.deadline[1]
                ep.deadline = None
                run(p, p.protocol.handle(ep.receive(), alive=ep.alive, deadline=token,
                                         departed=ep.take_departed(), gone=ep.gone))
        return done

