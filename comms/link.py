"""A robot's connection to its mission over Zenoh: publish envelopes, receive and check them.

`MissionLink` owns one Zenoh session and everything declared on it. Received payloads are
decoded and checked (schema, bounds, mission, replay) in Zenoh's callback thread and queued; the
robot's own thread takes them out at the barrier rounds of a surfacing (comms/exchange.py). The
link never decides what a message *means*: faults and merging happen in the exchange.

Membership comes from liveliness tokens `hotspot/<m>/alive/<id>`, restricted to the mission's
configured ids (a token for any other id is ignored).
"""

from __future__ import annotations

import threading
import time
from collections import Counter, defaultdict

import zenoh

from comms import keys
from comms.messages import Envelope, Rejected, ReplayGuard, decode, encode
from comms.session import open_session, put_reliable

RECEIVED_KINDS = ("data", "ack", "repair")


class MissionLink:
    def __init__(self, mission: str, rid: int, n_robots: int, inc: int, box, t_max: int,
                 connect=None, listen=None, zenoh_config=None, key: bytes | None = None,
                 on_envelope=None, on_reject=None, on_sent=None):
        self.mission, self.rid, self.n_robots, self.inc = mission, rid, n_robots, inc
        self.box, self.t_max, self.key = box, t_max, key
        self.on_envelope, self.on_reject, self.on_sent = on_envelope, on_reject, on_sent
        self.ctr = 0
        self.cond = threading.Condition()
        self.inbox: list[Envelope] = []
        self.alive: set[int] = set()
        self.recorder_alive = False
        self.rejected: Counter = Counter()
        self.guard = ReplayGuard()
        self.bytes_sent = self.bytes_received = 0
        self.messages_sent = self.messages_received = 0
        self.session = open_session(listen or ["tcp/127.0.0.1:0"], connect, zenoh_config)
        self._decl = []
        try:
            for kind in RECEIVED_KINDS:
                self._decl.append(self.session.declare_subscriber(keys.kind_wildcard(mission, kind), self._on_sample))
            self._decl.append(self.session.liveliness().declare_subscriber(
                keys.kind_wildcard(mission, "alive"), self._on_token, history=True))
            self._decl.append(self.session.liveliness().declare_subscriber(
                keys.key(mission, "recorder/alive"), self._on_recorder, history=True))
            # Declared last: a peer that sees our token can already reach our subscribers.
            self.token = self.session.liveliness().declare_token(keys.key(mission, "alive", rid))
        except BaseException:
            self.session.close()
            raise

    # ------------------------------------------------------------------ lifecycle
    def close(self) -> None:
        try:
            self.token.undeclare()
        except Exception:
            pass
        self.session.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # ------------------------------------------------------------------ callbacks (Zenoh's thread)
    def _on_token(self, sample: zenoh.Sample) -> None:
        parsed = keys.parse_key(str(sample.key_expr))
        if not parsed or parsed[0] != self.mission or parsed[2] is None:
            return
        rid = parsed[2]
        if not 0 <= rid < self.n_robots or rid == self.rid:
            return  # ids outside the mission never count for the barrier
        with self.cond:
            if sample.kind == zenoh.SampleKind.PUT:
                self.alive.add(rid)
            else:
                self.alive.discard(rid)
            self.cond.notify_all()

    def _on_recorder(self, sample: zenoh.Sample) -> None:
        with self.cond:
            self.recorder_alive = sample.kind == zenoh.SampleKind.PUT
            self.cond.notify_all()

    def _on_sample(self, sample: zenoh.Sample) -> None:
        raw = sample.payload.to_bytes()
        key_expr = str(sample.key_expr)
        env = decode(raw, mission=self.mission, key_expr=key_expr, robots=self.n_robots,
                     bounds=self.box, t_max=self.t_max, key=self.key)
        if not isinstance(env, Rejected) and env.sender == self.rid:
            return  # our own publication looped back: not a receipt
        if not isinstance(env, Rejected):
            why = self.guard.check(env)
            if why:
                env = Rejected(why, f"sender {env.sender} inc {env.inc} ctr {env.ctr}")
        with self.cond:
            self.messages_received += 1
            self.bytes_received += len(raw)
            if isinstance(env, Rejected):
                self.rejected[env.reason] += 1
            else:
                self.inbox.append(env)
            self.cond.notify_all()
        if isinstance(env, Rejected):
            if self.on_reject:
                self.on_reject(key_expr, raw, env)
        elif self.on_envelope:
            self.on_envelope(key_expr, raw, env)

    # ------------------------------------------------------------------ sending
    def publish(self, kind: str, body: dict, t: int) -> tuple[str, bytes]:
        key_expr = keys.key(self.mission, kind, self.rid)
        self.ctr += 1
        raw = encode(kind, body, mission=self.mission, sender=self.rid, inc=self.inc, ctr=self.ctr, t=t,
                     key=self.key, key_expr=key_expr)
        put_reliable(self.session, key_expr, raw)
        self.messages_sent += 1
        self.bytes_sent += len(raw)
        if self.on_sent:
            self.on_sent(key_expr, raw)
        return key_expr, raw

    def confirm_report(self, timeout: float = 10.0) -> bool:
        """Ask the mission runner whether it holds our report (a query, answered in order after
        the report itself on the same link), so we never close before it has been delivered."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for reply in self.session.get(keys.key(self.mission, "report_ack", self.rid),
                                          timeout=max(0.1, deadline - time.monotonic())):
                if reply.ok is not None and reply.ok.payload.to_bytes() == b"ok":
                    return True
            time.sleep(0.05)  # retry backoff: the runner had not processed the report yet
        return False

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

    def take(self, select) -> list[Envelope]:
        """Remove and return the queued envelopes for which select(env) is true."""
        with self.cond:
            keep, out = [], []
            for e in self.inbox:
                (out if select(e) else keep).append(e)
            self.inbox = keep
            return out

    def peek(self, select) -> list[Envelope]:
        return [e for e in self.inbox if select(e)]

    def comms_counters(self) -> dict:
        return {"messages_sent": self.messages_sent, "messages_received": self.messages_received,
                "bytes_sent": self.bytes_sent, "bytes_received": self.bytes_received,
                "rejected": dict(self.rejected)}


def group_by_sender(envs) -> dict[int, list[Envelope]]:
    out = defaultdict(list)
    for e in envs:
        out[e.sender].append(e)
    return out
