"""A robot's connection to its mission over Zenoh: publish envelopes, receive and check them.

`MissionLink` owns one Zenoh session and everything declared on it. Received payloads are
decoded and checked (schema, bounds, mission, replay) in Zenoh's callback thread and queued; the
robot's own thread takes them out at the barrier rounds of a surfacing. The
link never decides what a message *means*: faults and merging happen in the exchange.

Membership (`alive`, the peers a barrier waits for) comes from liveliness tokens
`hotspot/<m>/alive/<id>`, restricted to the mission's configured ids (a token for any other id is
ignored). Anyone on the network can declare a token, so with a mission key a token alone is not
enough: a peer is a member only while its token is present AND a verified (signed, fresh) `hello`
from it has been received for its current incarnation, newer than anything it sent before its
token last went away. The link publishes a signed `hello` {robot, listen} whenever a new peer
token appears; a newcomer's subscribers exist before its token, so every newcomer hears one from
every member, and the members hear the newcomer's own hello, sent when it sees their tokens.
A replayed hello fails the replay guard, or is no newer than the peer's last departure, so a
forged token plus a captured hello cannot bring back a robot that has gone. Without a key, a
token is membership (a well-formed forgery cannot be told from a real peer; docs/security.md).
"""

from __future__ import annotations

import queue
import sys
import threading
import time

import zenoh

from comms import keys
from comms.codec import Envelope, Rejected, decode, encode
from comms.replay_guard import ReplayGuard
from comms.protocol import ROUND_KINDS as RECEIVED_KINDS
from comms.session import DEFAULT_LISTEN, open_session, put_reliable
from comms.traffic import Traffic
#: (incarnation, counter) below every real one
_NEVER = (-1, -1)
#: an unconfirmed report goes out again after this long, then twice as long, up to the maximum
REPUBLISH_S = 1.0
REPUBLISH_MAX_S = 8.0


class MissionLink:
    #: envelope format of what this link publishes (comms/spec.py WIRES); it reads both
    wire = "json"

    def __init__(self, mission: str, rid: int, n_robots: int, inc: int, box, t_max: int,
                 connect=None, listen=None, zenoh_config=None, key: bytes | None = None,
                 on_envelope=None, on_reject=None, on_sent=None):
        self.mission, self.rid, self.n_robots, self.inc = mission, rid, n_robots, inc
        self.box, self.t_max, self.key = box, t_max, key
        self.on_envelope, self.on_reject, self.on_sent = on_envelope, on_reject, on_sent
        self.ctr = 0
        self.t = 0  # mission time of our last publication (a hello carries it)
        self.cond = threading.Condition()
        self.inbox: list[Envelope] = []
        self.alive: set[int] = set()  # members: what barriers wait for (see module docstring)
        self.departed: set[int] = set()  # members gone since the driver last looked (back or not)
        self.recorder_alive = False
        self.lost: set[int] = set()  # robots the mission's runner declared lost (its lost/<id> tokens)
        self.guard = ReplayGuard()
        self.traffic = Traffic()
        # membership state, all under self.cond
        self._tokens: set[int] = set()                 # peers whose liveliness token is present
        self._hello: dict[int, tuple[int, int]] = {}   # newest verified hello (inc, ctr) per peer
        self._member_inc: dict[int, int] = {}          # incarnation a member was admitted in
        self._floor: dict[int, tuple[int, int]] = {}   # (inc, ctr) a peer's next hello must exceed
        self._top: dict[tuple[int, int], int] = {}     # (peer, inc) -> highest verified ctr
        self._send_lock = threading.Lock()
        self._hellos: queue.SimpleQueue = queue.SimpleQueue()
        self._closed = False
        self.listen = [e for e in (listen or []) if e] or ([] if zenoh_config else [DEFAULT_LISTEN])
        # (the programs sized Zenoh's RX runtime for the other robots, the runner and the recorder)
        self.session = open_session(self.listen, connect, zenoh_config)
        self._decl = []
        self._hello_thread = None
        try:
            kinds = RECEIVED_KINDS + (("hello",) if key is not None else ())
            for kind in kinds:
                self._decl.append(self.session.declare_subscriber(keys.kind_wildcard(mission, kind), self._on_sample))
            if key is not None:
                # Hellos are published from their own thread, never from Zenoh's callback thread.
                self._hello_thread = threading.Thread(target=self._hello_loop, name=f"hello-{rid}", daemon=True)
                self._hello_thread.start()
            self._decl.append(self.session.liveliness().declare_subscriber(
                keys.kind_wildcard(mission, "alive"), self._on_token, history=True))
            self._decl.append(self.session.liveliness().declare_subscriber(
                keys.key(mission, "recorder/alive"), self._on_recorder, history=True))
            self._decl.append(self.session.liveliness().declare_subscriber(
                keys.kind_wildcard(mission, "lost"), self._on_lost, history=True))
            # Declared last: a peer that sees our token can already reach our subscribers.
            self.token = self.session.liveliness().declare_token(keys.key(mission, "alive", rid))
        except BaseException:
            self._stop_hellos()
            self.session.close()
            raise

    # ------------------------------------------------------------------ lifecycle
    def close(self) -> None:
        self._stop_hellos()
        try:
            self.session.close()  # its liveliness token and subscribers go with it
        except zenoh.ZError as e:
            # after a cut, closing the links of peers that are gone can outlast Zenoh's own close
            # timeout (their sockets linger): what the robot had to say was said, so say so and end
            sys.stderr.write(f"robot {self.rid}: its Zenoh session did not close in time ({str(e).split(' at ')[0]}); "
                             f"ending anyway\n")

    def wake(self) -> None:
        """Wake whoever waits on the link (a robot that is stopping looks at its stop flag)."""
        with self.cond:
            self.cond.notify_all()

    def _stop_hellos(self) -> None:
        with self.cond:
            self._closed = True
        if self._hello_thread is not None:
            self._hellos.put(None)
            self._hello_thread.join(timeout=5)
            self._hello_thread = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # ------------------------------------------------------------------ membership
    def _member(self, j: int) -> bool:
        """Called under the lock: is peer j one the barriers wait for?"""
        if j not in self._tokens:
            return False
        if self.key is None:
            return True
        h = self._hello.get(j)
        return (h is not None and h > self._floor.get(j, _NEVER)
                and h[0] == self.guard.incarnation(j))

    def _refresh(self, j: int) -> None:
        """Called under the lock after anything that may change j's membership."""
        if self._member(j):
            self.alive.add(j)
            self._member_inc[j] = self._hello[j][0] if self.key is not None else 0
        else:
            self.alive.discard(j)
        self.cond.notify_all()

    # ------------------------------------------------------------------ callbacks (Zenoh's thread)
    def _on_token(self, sample: zenoh.Sample) -> None:
        parsed = keys.parse_key(str(sample.key_expr))
        if not parsed or parsed[0] != self.mission or parsed[2] is None:
            return
        rid = parsed[2]
        if not 0 <= rid < self.n_robots or rid == self.rid:
            return  # ids outside the mission never count for the barrier
        appeared = False
        with self.cond:
            if sample.kind == zenoh.SampleKind.PUT:
                appeared = rid not in self._tokens
                self._tokens.add(rid)
            else:
                self._tokens.discard(rid)
                inc = self._member_inc.pop(rid, None)
                if inc is not None and self.key is not None:
                    # Whatever it said before going counts for nothing when it comes back.
                    floor = (inc, self._top.get((rid, inc), -1))
                    self._floor[rid] = max(self._floor.get(rid, _NEVER), floor)
            was = rid in self.alive
            self._refresh(rid)
            if was and rid not in self.alive:
                self.departed.add(rid)
        if appeared and self.key is not None:
            self._hellos.put(rid)  # tell the newcomer (and everyone) who we are, signed

    def _hello_loop(self) -> None:
        while True:
            item = self._hellos.get()
            if item is None:
                return
            with self.cond:
                if self._closed:
                    return
            try:
                self.publish("hello", {"robot": self.rid, "listen": [e[:256] for e in self.listen[:16]]}, self.t)
            except Exception as e:
                with self.cond:
                    if not self._closed:  # else the session closed under us: nothing left to announce
                        sys.stderr.write(f"robot {self.rid}: cannot publish its hello: {e}\n")
                return

    def _on_recorder(self, sample: zenoh.Sample) -> None:
        with self.cond:
            self.recorder_alive = sample.kind == zenoh.SampleKind.PUT
            self.cond.notify_all()

    def _on_lost(self, sample: zenoh.Sample) -> None:
        """The runner's verdict that a robot is lost (a `lost/<id>` token: the reconciliation
        after the final surfacing stops waiting for it). A token is a verdict only while present."""
        parsed = keys.parse_key(str(sample.key_expr))
        if not parsed or parsed[0] != self.mission or parsed[2] is None or not 0 <= parsed[2] < self.n_robots:
            return
        with self.cond:
            if sample.kind == zenoh.SampleKind.PUT:
                self.lost.add(parsed[2])
            else:
                self.lost.discard(parsed[2])
            self.cond.notify_all()

    def _on_sample(self, sample: zenoh.Sample) -> None:
        raw = sample.payload.to_bytes()
        key_expr = str(sample.key_expr)
        env = decode(raw, mission=self.mission, key_expr=key_expr, robots=self.n_robots,
                     bounds=self.box, t_max=self.t_max, key=self.key)
        if not isinstance(env, Rejected) and env.sender == self.rid:
            return  # our own publication looped back: not a receipt
        with self.cond:
            # Zenoh may run callbacks of different subscribers concurrently: the guard's state
            # and the membership tables change under the lock only.
            if not isinstance(env, Rejected):
                why = self.guard.check(env)
                if why:
                    env = Rejected(why, f"sender {env.sender} inc {env.inc} ctr {env.ctr}")
            if isinstance(env, Rejected):
                self.traffic.received(raw, rejected=env.reason)
            else:
                self.traffic.received(raw, epoch=env.body.epoch if env.type in RECEIVED_KINDS else None)
                j = env.sender
                self._top[(j, env.inc)] = max(self._top.get((j, env.inc), -1), env.ctr)
                if env.type == "hello":
                    self._hello[j] = max(self._hello.get(j, _NEVER), (env.inc, env.ctr))
                else:
                    self.inbox.append(env)
                self._refresh(j)  # a newer incarnation voids an older hello
            self.cond.notify_all()
        if isinstance(env, Rejected):
            if self.on_reject:
                self.on_reject(key_expr, raw, env)
        elif self.on_envelope:
            self.on_envelope(key_expr, raw, env)

    # ------------------------------------------------------------------ sending
    def publish(self, kind: str, body: dict, t: int) -> tuple[str, bytes]:
        key_expr = keys.key(self.mission, kind, self.rid)
        with self._send_lock:  # the hello thread publishes too: one counter, one order
            self.ctr += 1
            self.t = max(self.t, t)
            raw = encode(kind, body, mission=self.mission, sender=self.rid, inc=self.inc, ctr=self.ctr, t=t,
                         key=self.key, key_expr=key_expr, wire=self.wire)
            put_reliable(self.session, key_expr, raw)
            self.traffic.sent(raw)
        if self.on_sent:
            self.on_sent(key_expr, raw)
        return key_expr, raw

    def confirm_report(self, timeout: float = 10.0, republish=None) -> int | None:
        """Ask the mission runner whether it holds our report (a query, answered in order after
        the report itself on the same link), so we never close before it has been delivered.
        Its "no" means "not received yet", never "go away": while unconfirmed, `republish()` sends
        the report again every REPUBLISH_S (doubling up to REPUBLISH_MAX_S: a report published
        while the link was cut is gone for good). Returns how many times the report went out
        when the runner confirmed it, None if it had not within `timeout` seconds."""
        now = time.monotonic()
        deadline, tries = now + timeout, 1
        every, again = REPUBLISH_S, now + REPUBLISH_S
        while time.monotonic() < deadline:
            for reply in self.session.get(keys.key(self.mission, "report_ack", self.rid),
                                          timeout=max(0.1, min(every, deadline - time.monotonic()))):
                if reply.ok is not None and reply.ok.payload.to_bytes() == b"ok":
                    return tries
            now = time.monotonic()
            if republish is not None and now >= again and now < deadline:
                republish()
                tries += 1
                every = min(2 * every, REPUBLISH_MAX_S)
                again = now + every
            time.sleep(0.05)  # retry backoff: the runner had not processed the report yet
        return None

    # ------------------------------------------------------------------ waiting
    def wait_for(self, predicate, timeout: float) -> bool:
        """Block until predicate() (called under the lock) holds or `timeout` seconds pass."""
        deadline = time.monotonic() + timeout
        with self.cond:
            while not predicate():
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self.cond.wait(left)
            return True

    def comms_counters(self, upto: int | None = None) -> dict:
        with self.cond:
            return self.traffic.counters(upto)

    @property
    def rejected(self):
        return self.traffic.rejected

    @property
    def messages_received(self) -> int:
        return self.traffic.counters()["messages_received"]

