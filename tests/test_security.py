"""Bad input, mission isolation and authentication with real processes (docs/security.md).

A rogue Zenoh peer joins a running mission on its fixed endpoint and, driven by the robots' own
messages (each surfacing's first data message triggers a batch), publishes malformed, out-of-
bounds and forged messages under the mission's key space and declares forged liveliness tokens.
The mission must end with the same science as the same seed without the rogue, and every
rejection must be counted by reason: each injected message is rejected once by every live robot
(a replay by every live robot but its sender, which drops its own messages silently). The
expected reason of each injected message is what `decode` says about it (itself tested in
test_messages.py); replays are the replay guard's.

With a mission key the rogue also replays captured envelopes, forges unsigned and wrongly
signed ones, and, once robot 2 has died, declares a token for id 2 with a forged hello and
replays of 2's real hellos: nobody may wait for it (barrier_timeouts == 0), which without a key
is exactly what such a token achieves. Robot 2 dies a *real* death (SIGKILL by the test, right
after its surfacing-2 repair, before it can say anything at surfacing 3): a scheduled `--crash`
would not do, since the exchange knows the schedule and never waits for a robot it knows is down.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import os
import queue
import signal
import subprocess
import sys
import threading
import uuid
from collections import Counter
from functools import partial
from pathlib import Path

import pytest
import zenoh

from agents.plan.config import MissionConfig
from comms import codec, keys, wire_binary
from comms.keyfile import read_key_file
from comms.link import MissionLink
from comms.codec import Rejected, encode
from comms.spec import MAX_BYTES
from comms.session import DEFAULT_LISTEN, free_tcp_port, make_config, open_session, put_reliable
from field.box import PAPER_BOX
from tests.conftest import hotspot_cmd, proc_argv
from tools.certs import make_pki, tls_config as _tls_config, write_users

# a bug in the decoder fails the test that finds it, not hides as a counted rejection
decode = partial(codec.decode, strict=True)

N = 3
BUDGET = 20
FLEET = ["--robots", str(N), "--budget", str(BUDGET), "--epoch-steps", "5", "--iterations", "15"]
SEED = 7
T_MAX = MissionConfig(robots=N, budget=BUDGET, epoch_steps=5, mission="x").validated().n_steps
WAIT_S = 120.0  # an upper bound on events that come within seconds; never a sleep
needs_proc = pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="kills a robot found through /proc")


# ---------------------------------------------------------------------------- missions

def mission_name(tag: str) -> str:
    return f"{tag}-{uuid.uuid4().hex[:8]}"


def start(out, *args) -> subprocess.Popen:
    return subprocess.Popen(hotspot_cmd("run", *FLEET, *args, "--out", str(out), "--json"),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL)


def finish(proc: subprocess.Popen, code: int = 0) -> tuple[dict, str]:
    """The mission's summary and stderr; it exits `code` (1: a robot was killed, an unplanned loss)."""
    out, err = proc.communicate(timeout=300)
    err = err.decode(errors="replace")
    assert proc.returncode == code, err[-3000:]
    return json.loads(out), err


def run(out, *args) -> dict:
    return finish(start(out, *args))[0]


def science(s: dict) -> tuple:
    return (s["hotspot"], s["metrics"], s["detect_times"], [r["dataset_digest"] for r in s["robots"]])


def live_ids(s: dict) -> list[int]:
    return [r["id"] for r in s["robots"] if r["alive"]]


@pytest.fixture(scope="module")
def key_file(tmp_path_factory):
    p = tmp_path_factory.mktemp("key") / "mission.key"
    p.write_text(os.urandom(32).hex() + "\n")
    p.chmod(0o600)
    return p


@pytest.fixture(scope="module")
def solo(tmp_path_factory):
    """The reference: the same seed, no rogue, no key."""
    return run(tmp_path_factory.mktemp("solo") / "m", "--seed", str(SEED))


@pytest.fixture(scope="module")
def kill_solo(tmp_path_factory, key_file):
    """The reference of the kill runs: robot 2 killed during its surfacing 2, key, no rogue."""
    s, _, _ = run_with_rogue(tmp_path_factory.mktemp("kill") / "m", mission_name("kill"), "--seed", str(SEED),
                             "--key-file", str(key_file), malformed_batches=False, kill=2)
    assert not s["robots"][2]["alive"], "the reference run must lose robot 2 as the rogue runs do"
    return s


def child_pid(parent: int, rid: int) -> int:
    """The pid of the robot process `rid` the mission runner `parent` spawned (Linux /proc)."""
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/stat") as f:
                ppid = int(f.read().rsplit(")", 1)[1].split()[1])
            if ppid != parent:
                continue
            argv = proc_argv(d)
        except (OSError, ValueError, IndexError):
            continue
        if "robot" in argv and argv[argv.index("--id") + 1] == str(rid):
            return int(d)
    raise AssertionError(f"no robot {rid} among the children of {parent}")


# ---------------------------------------------------------------------------- the rogue

def _env(type_, body, *, mission, sender, t=5, inc=0, ctr=1, v=1, **extra) -> dict:
    d = {"type": type_, "v": v, "mission": mission, "sender": sender, "inc": inc, "ctr": ctr, "t": t,
         "body": body}
    d.update(extra)
    return d


def _raw(d: dict, **kw) -> bytes:
    return json.dumps(d, sort_keys=True, separators=(",", ":"), **kw).encode()


def _sign(raw: bytes, key: bytes, key_expr: str) -> bytes:
    """Sign canonical bytes as comms/codec.py does, with a key of the rogue's choosing."""
    mac = hmac.new(key, b"hotspot-swarm/sig/v1\x00" + key_expr.encode() + b"\x00" + raw, hashlib.sha256).hexdigest()
    return raw[:-1] + b',"sig":"' + mac.encode() + b'"}'


def data_body(epoch=1, samples=None, pos=(-140.0, 20.0)) -> dict:
    return {"epoch": epoch, "final": False, "pos": list(pos), "heading": 0.5,
            "samples": [[0, 0, 1, -140.0, 20.0, 0.3]] if samples is None else samples}


def malformed(m: str, epoch: int) -> list[tuple[str, bytes]]:
    """(key, payload) pairs that must never get past any robot, with or without a key."""
    k = lambda kind, rid: keys.key(m, kind, rid)  # noqa: E731
    good = _env("data", data_body(epoch), mission=m, sender=0)
    ack = _env("ack", {"epoch": epoch, "pos": [-140.0, 20.0], "have": [[0, 3], [1, 2]]}, mission=m, sender=1)
    rep = _env("repair", {"epoch": epoch, "samples": [], "to": [1]}, mission=m, sender=2)

    def mut(d, **changes):
        d = json.loads(json.dumps(d))
        for path, v in changes.items():
            *head, last = path.split("__")
            tgt = d
            for h in head:
                tgt = tgt[h]
            if v is KeyError:
                del tgt[last]
            else:
                tgt[last] = v
        return d

    out = [
        (k("data", 0), b'{"type":"data","v":1,'),                                   # truncated JSON
        (k("data", 1), b"\xff\xfe\x00garbage"),                                      # not UTF-8
        (k("ack", 0), b'{"type":"ack","type":"data"}'),                              # duplicate key
        (k("ack", 1), b"[1, 2, 3]"),                                                  # not an object
        (k("data", 0), _raw(mut(good, ctr=KeyError))),                               # missing field
        (k("data", 0), _raw(mut(good, sender="0"))),                                 # wrong type
        (k("data", 0), _raw(mut(good, inc=-1))),                                     # negative incarnation
        (k("data", 0), _raw(mut(good, ctr=2**70))),                                  # not 64-bit
        (k("data", 0), _raw(mut(good, extra="x"))),                                  # unknown field
        (k("data", 0), _raw(mut(good, type="command"))),                             # unknown type
        (k("data", 0), _raw(mut(good, v=2))),                                        # unknown version
        (k("data", 0), _raw(mut(good, mission="another-mission"))),                  # other mission
        (k("data", 99), _raw(mut(good, sender=99))),                                 # sender outside the mission
        (k("ack", N), _raw(mut(ack, sender=N))),                                     # first id beyond the fleet
        (k("data", 1), _raw(good)),                                                  # sender 0 on robot 1's key
        (k("data", 2), _raw(mut(ack, sender=2))),                                    # an ack on a data key
        (k("data", 0), _raw(mut(good, body__pos="here"))),                           # wrong types in the body
        (k("data", 0), _raw(mut(good, body__final=1))),
        (k("data", 0), _raw(mut(good, body__samples=[[0, 0, 1, -140.0, 20.0]]))),
        (k("data", 0), _raw(mut(good, body__heading=float("nan")), allow_nan=True)),  # NaN
        (k("data", 0), _raw(mut(good, body__pos=[float("-inf"), 20.0]), allow_nan=True)),
        (k("data", 0), _raw(good).replace(b"0.3]", b"1e999]")),                      # overflows to inf
        (k("data", 0), _raw(mut(good, body__samples=[[0, 0, 1, 0.0, 0.0, 0.3]]))),   # outside the box
        (k("data", 0), _raw(mut(good, body__pos=[-140.0, 80.0]))),
        (k("data", 0), _raw(mut(good, body__samples=[[7, 0, 1, -140.0, 20.0, 0.3]]))),  # origin not a robot
        (k("data", 0), _raw(mut(good, t=T_MAX + 1))),                                # impossible times
        (k("data", 0), _raw(mut(good, body__samples=[[0, 0, 9, -140.0, 20.0, 0.3]]))),  # sample after message
        (k("data", 0), _raw(mut(good, body__epoch=10**6))),
        (k("ack", 1), _raw(mut(ack, body__have=[[0, 3], [0, 4]]))),                  # origin listed twice
        (k("repair", 2), _raw(mut(rep, body__to=[7]))),                              # repair for a non-robot
        (k("repair", 2), _raw(mut(rep, body__samples="all"))),
    ]
    if epoch == 1:
        out.append((k("data", 0), b"{" + b" " * MAX_BYTES + b"}"))                   # oversized
    return out


def forged(m: str, epoch: int, captured: list[tuple[str, bytes]]) -> list[tuple[str, bytes]]:
    """Well-formed forgeries a keyed mission must refuse: unsigned, wrongly signed, altered, moved."""
    wrong = b"not-the-mission-key-0123456789ab"
    out = []
    for rid in range(N):
        kx = keys.key(m, "data", rid)
        d = _raw(_env("data", data_body(epoch), mission=m, sender=rid, ctr=10**6))
        out += [(kx, d), (kx, _sign(d, wrong, kx))]
        out.append((kx, d[:-1] + b',"sig":"zz"}'))                                   # malformed sig
    for kx, raw in captured[-2:]:
        if wire_binary.is_binary(raw):  # one bit of the body flipped (the MAC is the last 32 bytes)
            i = len(raw) - wire_binary.SIG_LEN - 1
            out.append((kx, raw[:i] + bytes([raw[i] ^ 1]) + raw[i + 1:]))           # altered, sig kept
        else:
            out.append((kx, raw.replace(b'"ctr":', b'"ctr":1', 1)))                 # altered, sig kept
        parsed = keys.parse_key(kx)
        other = keys.key(m, parsed[1], (parsed[2] + 1) % N)
        out.append((other, raw))                                                     # moved to another key
    return out


class Rogue:
    """A hostile peer on the mission's endpoint. Everything it does is driven by what it hears:
    the first data message of each surfacing (but the final one) triggers a batch."""

    def __init__(self, mission: str, endpoint: str, *, key: bytes | None = None, malformed_batches=True,
                 kill: int | None = None, forge_token: bool = False):
        self.m, self.key = mission, key
        self.malformed_batches = malformed_batches
        self.crashed = kill if forge_token else None
        self.kill, self.kill_pid, self.killed = kill, None, False
        self.kill_top: int | None = None  # highest seq in kill's surfacing-2 data
        self.kill_holds: dict[int, int] = {}  # survivor -> highest seq of kill's it acked at surfacing 2
        self.cond = threading.Condition()
        self.tokens: set[int] = set()
        self.gone: set[int] = set()
        self.epochs_done: set[int] = set()
        self.acks: dict[int, set[int]] = {}
        self.captured: list[tuple[str, bytes, dict]] = []   # real envelopes (key, raw, parsed)
        self.replayed: set[bytes] = set()
        self.mine: set[bytes] = set()                       # digests of what we published
        self.injected: list[tuple[str, bytes, int | None]] = []  # (key, raw, exempt receiver)
        self.hello_replays = 0
        self.forged_token = None
        self.fake_tokens: list = []
        self.errors: list[str] = []
        self.q: queue.SimpleQueue = queue.SimpleQueue()
        self.session = open_session([DEFAULT_LISTEN], [endpoint])
        self.decls = [
            self.session.liveliness().declare_subscriber(keys.kind_wildcard(mission, "alive"), self._on_token,
                                                         history=True),
            self.session.declare_subscriber(keys.mission_wildcard(mission), self._on_msg),
        ]
        self.worker = threading.Thread(target=self._work, daemon=True)
        self.worker.start()

    # -- hearing (Zenoh's threads) ----------------------------------------------------------
    def _on_token(self, s):
        parsed = keys.parse_key(str(s.key_expr))
        if not parsed or parsed[2] is None:
            return
        put = s.kind == zenoh.SampleKind.PUT
        with self.cond:
            (self.tokens.add if put else self.tokens.discard)(parsed[2])
            if not put:
                self.gone.add(parsed[2])
            self.cond.notify_all()
        self.q.put(("check", None))

    def _on_msg(self, s):
        raw, kx = s.payload.to_bytes(), str(s.key_expr)
        if hashlib.sha256(raw).digest() in self.mine:
            return  # our own publication looped back
        parsed = keys.parse_key(kx)
        if not parsed or parsed[1] not in ("data", "ack", "repair", "hello"):
            return
        env = decode(raw, mission=self.m, key_expr=kx, robots=N, bounds=PAPER_BOX, t_max=T_MAX)
        if isinstance(env, Rejected):
            return
        with self.cond:
            self.captured.append((kx, raw, {"type": env.type, "sender": env.sender, "body": env.body.as_dict()}))
        # Robot `kill` is SIGKILLed once every other robot's surfacing-2 ack says it holds the
        # samples of kill's surfacing-2 data: it always dies having shared exactly those, and
        # every survivor merged them in surfacing 2, whatever the machine's load. (Stopping it
        # as that data went out was racy: its Zenoh could be stopped before the data had left
        # for every peer, which then merged it a surfacing late.) It cannot have shared more:
        # its surfacing 2 ends only with the survivors' repairs, and surfacing 3 is 5 steps on.
        if env.type == "data" and env.sender == self.kill and env.body.epoch == 2:
            self.kill_top = max(int(r[1]) for r in env.body.samples)
        if env.type == "ack" and env.body.epoch == 2 and env.sender != self.kill:
            self.kill_holds[env.sender] = dict((int(o), int(q)) for o, q in env.body.have).get(self.kill, -1)
        if (self.kill is not None and not self.killed and self.kill_top is not None
                and all(self.kill_holds.get(j, -1) >= self.kill_top for j in range(N) if j != self.kill)):
            os.kill(self.kill_pid, signal.SIGKILL)
            self.killed = True
        if env.type == "data" and not env.body.final:
            self.q.put(("batch", env.body.epoch))
        if env.type == "ack":
            with self.cond:
                self.acks.setdefault(env.body.epoch, set()).add(env.sender)
            self.q.put(("check", None))
        if env.type == "hello" and self.forged_token is not None:
            self.q.put(("replay_hello", (kx, raw, env.sender)))  # a fresh hello, heard by every member

    # -- acting (one thread, in the order heard) ----------------------------------------------
    def put(self, kx: str, raw: bytes, exempt: int | None = None, counted: bool = True) -> None:
        self.mine.add(hashlib.sha256(raw).digest())
        put_reliable(self.session, kx, raw)
        if counted:
            self.injected.append((kx, raw, exempt))

    def _work(self):
        while True:
            what, arg = self.q.get()
            if what == "stop":
                return
            try:
                if what == "batch":
                    self._batch(arg)
                elif what == "check":
                    self._check_crash()
                elif what == "replay_hello":
                    kx, raw, sender = arg
                    self.put(kx, raw, exempt=sender)
            except Exception as e:  # surfaced by the test, never swallowed
                self.errors.append(repr(e))

    def _batch(self, epoch: int) -> None:
        with self.cond:
            if epoch in self.epochs_done:
                return
            self.epochs_done.add(epoch)
            old = [(kx, raw, p) for kx, raw, p in self.captured
                   if p["type"] != "hello" and p["body"]["epoch"] < epoch and raw not in self.replayed]
            real = [(kx, raw) for kx, raw, p in self.captured if p["type"] != "hello"]
        if epoch == 1 and self.malformed_batches:
            # forged tokens: an id far outside, the first id beyond the fleet, non-canonical ids,
            # and a duplicate of a real robot's (Zenoh keeps one key alive while any holds it)
            self.fake_tokens = [self.session.liveliness().declare_token(f"hotspot/{self.m}/alive/{x}")
                                for x in ("99", str(N), "01", "-1", "1")]
        if epoch == 2 and self.malformed_batches and self.fake_tokens:
            self.fake_tokens.pop().undeclare()  # robot 1's real token must keep it a member
        if self.malformed_batches:
            for kx, raw in malformed(self.m, epoch):
                self.put(kx, raw)
            if self.key is not None:
                for kx, raw in forged(self.m, epoch, real):
                    self.put(kx, raw)
            for kx, raw, p in old:  # replays of real envelopes of earlier surfacings
                self.replayed.add(raw)
                self.put(kx, raw, exempt=p["sender"])
            # malformed reports for the runner (logged by it, not counted by robots)
            self.put(keys.key(self.m, "report", 0), b"{not json", counted=False)
            self.put(keys.key(self.m, "report", 1), _raw(_env("report", {"alive": True}, mission=self.m,
                                                                sender=1)), counted=False)
            if self.key is not None:  # a well-formed report, unsigned: without a key it would count
                rk = keys.key(self.m, "report", 2)
                body = {"samples_taken": 1, "dataset_size": 1, "dataset_digest": "ab", "hotspot": [-140.0, 20.0],
                        "final_t": 5, "alive": True, "samples": [[2, 0, 1, -140.0, 20.0, 9.0]], "pid": 1,
                        "inc": 0, "comms": {}, "timing": {},
                        "fits_not_converged": 0, "cells": {"generators": None, "ids": [2]},
                        "hyper": {"signal_std": 0.2, "lengthscales": [5.0, 5.0], "noise_std": 0.01}}
                self.put(rk, _raw(_env("report", body, mission=self.m, sender=2, ctr=10**6 + epoch)),
                         counted=False)

    def _check_crash(self) -> None:
        """Once both survivors have acked surfacing 3 (so they have seen 2 go), bring '2' back."""
        j = self.crashed
        with self.cond:
            ready = (j is not None and self.forged_token is None and j in self.gone and j not in self.tokens
                     and {0, 1} <= self.acks.get(3, set()))
            hellos = [(kx, raw) for kx, raw, p in self.captured if p["type"] == "hello" and p["sender"] == j]
        if not ready:
            return
        self.forged_token = self.session.liveliness().declare_token(keys.key(self.m, "alive", j))
        if self.key is None:
            return
        hk = keys.key(self.m, "hello", j)
        h = _raw(_env("hello", {"robot": j, "listen": ["tcp/127.0.0.1:1"]}, mission=self.m, sender=j,
                      t=15, ctr=10**6))
        self.put(hk, h)                                                   # unsigned
        self.put(hk, _sign(h, b"guessed-key-guessed-key-guessed!", hk))  # wrongly signed
        for kx, raw in hellos:                                            # j's own, captured at start
            self.put(kx, raw, counted=False)
            self.hello_replays += 1

    def close(self):
        self.q.put(("stop", None))
        self.worker.join(timeout=30)
        self.session.close()

    def wait_fleet(self, runner: subprocess.Popen):
        """Until every robot's token is seen (or the mission has ended without them)."""
        with self.cond:
            while not self.cond.wait_for(lambda: set(range(N)) <= self.tokens, 1.0):
                if runner.poll() is not None:
                    raise AssertionError(f"mission exited ({runner.returncode}) before its fleet was seen: "
                                         f"{runner.stderr.read().decode()[-2000:]}")
        if self.kill is not None:
            self.kill_pid = child_pid(runner.pid, self.kill)

    def expected(self, live: list[int], key: bytes | None) -> Counter:
        """What the live robots must have counted, by reason, for everything we injected."""
        want: Counter = Counter()
        for kx, raw, exempt in self.injected:
            got = decode(raw, mission=self.m, key_expr=kx, robots=N, bounds=PAPER_BOX, t_max=T_MAX, key=key)
            reason = got.reason if isinstance(got, Rejected) else "replayed"
            assert isinstance(got, Rejected) or exempt is not None, (kx, raw[:200])
            want[reason] += sum(1 for r in live if r != exempt)
        return want


def wait_listening(port: int, runner: subprocess.Popen, timeout: float = 60.0) -> None:
    """Until the mission runner accepts TCP connections on `port` (it opens its Zenoh session
    before it spawns anything). Without this, a session opened too early waits out Zenoh's
    connect back-off and may miss the start of the mission."""
    import socket
    import time

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if runner.poll() is not None:
            raise AssertionError(f"mission exited ({runner.returncode}) before listening")
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
            return
        except OSError:
            time.sleep(0.02)  # polling a port that is not open yet
    raise AssertionError(f"nothing listens on {port} after {timeout:.0f} s")


def run_with_rogue(out, name, *args, key=None, **rogue_kw):
    port = free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    proc = start(out, "--mission", name, "--listen", endpoint, *args)
    wait_listening(port, proc)  # so the rogue's session connects at once, before any robot starts
    rogue = Rogue(name, endpoint, key=key, **rogue_kw)
    try:
        rogue.wait_fleet(proc)
        summary, err = finish(proc, 0 if rogue.kill is None else 1)
    finally:
        if proc.poll() is None:
            proc.kill()
        rogue.close()
    assert not rogue.errors, rogue.errors
    if rogue.kill is not None:  # the killed robot is reported lost, whatever the rogue did with its token
        assert [(x["id"], x["reason"], x["detail"]) for x in summary["lost"]] == [(rogue.kill, "died",
                                                                                   "killed by SIGKILL")]
    return summary, err, rogue


# ---------------------------------------------------------------------------- the tests

def test_rogue_peer_without_key_changes_nothing_and_is_counted(tmp_path, solo):
    name = mission_name("rogue")
    s, err, rogue = run_with_rogue(tmp_path / "m", name, "--seed", str(SEED))
    assert science(s) == science(solo)
    assert s["comms"]["barrier_timeouts"] == 0
    assert rogue.epochs_done == {1, 2, 3}  # it injected at every surfacing but the final one
    want = rogue.expected(live_ids(s), None)
    assert dict(s["comms"]["rejected"]) == dict(want)
    # every rejection reason a message can earn without a key was exercised, and replays
    assert set(want) == {"replayed", "oversized", "not_json", "not_object", "bad_envelope", "unknown_type",
                         "bad_version", "wrong_mission", "unknown_sender", "key_mismatch", "bad_body", "non_finite",
                         "out_of_bounds", "bad_time"}
    assert f"rejected a report on hotspot/{name}/report/0: not_json" in err
    assert f"rejected a report on hotspot/{name}/report/1: bad_body" in err
    # each robot's own log holds every rejection, with its reason and the payload
    from logs.reader import read_messages

    logged = Counter(json.loads(m.data)["reason"] for m in read_messages(tmp_path / "m" / "robot-0.mcap",
                                                                          "/robot/0/event")
                     if json.loads(m.data)["kind"] == "reject")
    assert logged == rogue.expected([0], None)


def test_rogue_with_key_replays_and_forgeries_change_nothing(tmp_path, solo, key_file):
    """With a mission key: malformed messages, unsigned and wrongly signed forgeries and replays of
    captured real envelopes, all during the mission; same science as without the rogue or key."""
    key = read_key_file(str(key_file))
    name = mission_name("rogue-key-live")
    s, err, rogue = run_with_rogue(tmp_path / "m", name, "--seed", str(SEED), "--key-file", str(key_file),
                                   key=key)
    assert s["comms"]["barrier_timeouts"] == 0
    assert science(s) == science(solo)
    got = Counter(s["comms"]["rejected"])
    assert {"unsigned", "bad_signature", "replayed", "bad_envelope", "oversized", "not_json"} <= set(got)
    want = rogue.expected(live_ids(s), key)
    assert {k: v for k, v in got.items() if k != "replayed"} == {k: v for k, v in want.items() if k != "replayed"}
    assert got["replayed"] >= want["replayed"]
    assert f"rejected a report on hotspot/{name}/report/0: not_json" in err


@needs_proc
def test_rogue_with_key_replays_and_forgeries_and_a_forged_member(tmp_path, kill_solo, key_file):
    key = read_key_file(str(key_file))
    name = mission_name("rogue-key")
    s, err, rogue = run_with_rogue(tmp_path / "m", name, "--seed", str(SEED), "--key-file", str(key_file),
                                   key=key, kill=2, forge_token=True)
    assert rogue.killed and rogue.forged_token is not None  # '2' was back on the network before the end
    assert s["comms"]["barrier_timeouts"] == 0  # ... and nobody waited for it
    assert science(s) == science(kill_solo)
    assert live_ids(s) == [0, 1] and kill_solo["comms"]["barrier_timeouts"] == 0
    want = rogue.expected(live_ids(s), key)
    got = Counter(s["comms"]["rejected"])
    # replays of 2's start-up hellos: rejected, or (if a robot never heard that one) harmless
    assert want["replayed"] <= got["replayed"] <= want["replayed"] + 2 * rogue.hello_replays
    assert {k: v for k, v in got.items() if k != "replayed"} == {k: v for k, v in want.items() if k != "replayed"}
    assert {"unsigned", "bad_signature", "replayed", "bad_envelope", "oversized", "not_json"} <= set(got)
    assert f"rejected a report on hotspot/{name}/report/0: not_json" in err
    # the runner checks reports with the key too (robot 2 died: a forged report would count)
    assert f"rejected a report on hotspot/{name}/report/2: unsigned" in err
    assert not s["robots"][2]["alive"]


@needs_proc
def test_forged_member_token_without_key_makes_robots_wait(tmp_path):
    """The contrast: without a key, the same token is membership, and the survivors wait for it."""
    s, _, rogue = run_with_rogue(tmp_path / "m", mission_name("rogue-nokey"), "--seed", str(SEED),
                                 "--barrier-timeout", "1", malformed_batches=False, kill=2, forge_token=True)
    assert rogue.killed and rogue.forged_token is not None
    assert s["comms"]["barrier_timeouts"] >= 1


def test_membership_needs_a_signed_fresh_hello(key_file):
    """In one process: keyed links 0 and 1; a keyless session forges tokens and hellos."""
    key = read_key_file(str(key_file))
    m = mission_name("link")
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    hub = open_session([ep])
    sent_by_1: list[tuple[str, bytes]] = []

    def link(rid, k=key, sent=None):
        return MissionLink(m, rid, N, 0, PAPER_BOX, T_MAX, connect=[ep], key=k,
                           on_sent=None if sent is None else lambda kx, raw: sent.append((kx, raw)))

    def signed_hello(ctr):
        hk = keys.key(m, "hello", 1)
        return hk, encode("hello", {"robot": 1, "listen": []}, mission=m, sender=1, inc=0, ctr=ctr, t=0,
                          key=key, key_expr=hk)

    try:
        a = link(0)
        with a:
            forged = hub.liveliness().declare_token(keys.key(m, "alive", 2))
            assert a.wait_for(lambda: 2 in a._tokens, WAIT_S)
            assert 2 not in a.alive  # with a key, a token alone is not membership
            hk = keys.key(m, "hello", 2)
            h = _raw(_env("hello", {"robot": 2, "listen": []}, mission=m, sender=2, t=0))
            put_reliable(hub, hk, h)
            put_reliable(hub, hk, _sign(h, b"x" * 32, hk))
            assert a.wait_for(lambda: a.rejected["unsigned"] == 1 and a.rejected["bad_signature"] == 1, WAIT_S)
            assert 2 not in a.alive
            with link(1, sent=sent_by_1) as b:
                assert a.wait_for(lambda: 1 in a.alive, WAIT_S) and b.wait_for(lambda: 0 in b.alive, WAIT_S)
                b.publish("data", data_body(1, samples=[]), 5)
                assert a.wait_for(lambda: len(a.inbox) == 1, WAIT_S)
            assert a.wait_for(lambda: 1 not in a.alive, WAIT_S)  # its token went: not a member
            # a forged token for 1 plus replays of 1's real hellos do not bring it back ...
            token_1 = hub.liveliness().declare_token(keys.key(m, "alive", 1))
            assert a.wait_for(lambda: 1 in a._tokens, WAIT_S)
            hellos = [(kx, raw) for kx, raw in sent_by_1 if "/hello/" in kx]
            assert hellos
            for kx, raw in hellos:
                put_reliable(hub, kx, raw)
            assert a.wait_for(lambda: a.rejected["replayed"] == len(hellos), WAIT_S)
            assert 1 not in a.alive
            # ... nor does a genuine hello a robot never heard (ctr 0: older than 1's departure)
            n = a.messages_received
            put_reliable(hub, *signed_hello(0))
            assert a.wait_for(lambda: a.messages_received == n + 1, WAIT_S)
            assert a.rejected["replayed"] == len(hellos) and 1 not in a.alive
            # a fresh signed hello (a real peer coming back) does
            put_reliable(hub, *signed_hello(10**6))
            assert a.wait_for(lambda: 1 in a.alive, WAIT_S)
            forged.undeclare()
            token_1.undeclare()
            assert a.wait_for(lambda: not a.alive, WAIT_S)
        # without a key, a token is membership (the behaviour before mission keys)
        with link(0, None) as c:
            t2 = hub.liveliness().declare_token(keys.key(m, "alive", 2))
            assert c.wait_for(lambda: 2 in c.alive, WAIT_S)
            t2.undeclare()
            assert c.wait_for(lambda: 2 not in c.alive, WAIT_S)
    finally:
        hub.close()


def test_two_missions_on_one_network_never_mix(tmp_path, solo):
    seed_b = SEED + 1
    ref_b = run(tmp_path / "solo-b", "--seed", str(seed_b))
    ma, mb = mission_name("iso-a"), mission_name("iso-b")
    ea, eb = f"tcp/127.0.0.1:{free_tcp_port()}", f"tcp/127.0.0.1:{free_tcp_port()}"
    zb = tmp_path / "zenoh-b.json5"
    zb.write_text(json.dumps({"mode": "peer", "scouting": {"multicast": {"enabled": False}},
                              "connect": {"endpoints": [ea]}}))
    out_a, out_b = tmp_path / "a", tmp_path / "b"
    # Robot 2 of each mission is started here, once both fleets share the network, so that the
    # two missions run their whole course at the same time.
    pa = start(out_a, "--seed", str(SEED), "--mission", ma, "--listen", ea, "--external", "2")
    pb = start(out_b, "--seed", str(seed_b), "--mission", mb, "--listen", eb, "--external", "2",
               "--zenoh-config", str(zb))
    seen: set[tuple[str, int]] = set()
    cond = threading.Condition()

    def on_token(s):
        p = keys.parse_key(str(s.key_expr))
        if p and p[2] is not None:
            with cond:
                seen.add((p[0], p[2]))
                cond.notify_all()

    extra = []
    probe = open_session([DEFAULT_LISTEN], [ea])  # connected to A's endpoint only
    try:
        sub = probe.liveliness().declare_subscriber("hotspot/*/alive/*", on_token, history=True)
        with cond:
            assert cond.wait_for(lambda: {(ma, 0), (ma, 1), (mb, 0), (mb, 1)} <= seen, WAIT_S), seen
        for m, ep, out, z in ((ma, ea, out_a, None), (mb, eb, out_b, zb)):
            cmd = hotspot_cmd("robot", "--id", "2", "--mission", m, "--connect", ep, "--config",
                              str(out / "config.json"), "--out", str(out))
            extra.append(subprocess.Popen(cmd + (["--zenoh-config", str(z)] if z else []),
                                          stdout=subprocess.DEVNULL, stderr=subprocess.PIPE))
        sa, _ = finish(pa)
        sb, _ = finish(pb)
        sub.undeclare()
    finally:
        for p in [pa, pb, *extra]:
            if p.poll() is None:
                p.kill()
        probe.close()
    for p in extra:
        assert p.wait(timeout=60) == 0, p.stderr.read().decode()[-2000:]
    assert science(sa) == science(solo)
    assert science(sb) == science(ref_b)
    assert science(sa) != science(sb)
    for s in (sa, sb):
        assert s["comms"]["rejected"] == {} and s["comms"]["barrier_timeouts"] == 0


# ---------------------------------------------------------------------------- TLS

def make_certs(d) -> dict[str, str]:
    """A private CA and one certificate for 127.0.0.1/localhost signed by it (tools/certs.py)."""
    pki = make_pki(d, {"node": []})
    return {"ca": pki["ca"], "key": pki["hosts"]["node"]["key"], "cert": pki["hosts"]["node"]["cert"]}


def tls_config(d, certs, password="s3cret") -> str:
    """The shared zenoh config of docs/security.md: TLS only, mutual, with user/password."""
    return _tls_config(d / f"zenoh-tls-{password}.json5", certs["ca"], certs["cert"], certs["key"],
                       usrpwd=("fleet", password), users=write_users(d))


@pytest.fixture(scope="module")
def tls(tmp_path_factory):
    d = tmp_path_factory.mktemp("tls")
    return d, make_certs(d)


def test_mission_over_tls_with_user_password(tmp_path, tls, solo, key_file):
    """A full mission over TLS (mutual), user/password and a mission key: the same science.

    It used to fail in about 1 run of 4 (two robots never meshed): with usrpwd, two peers dialling
    each other at once had both links closed as INVALID. comms/session.py now makes only the peer
    with the greater Zenoh id dial (docs/security.md, "Why a TLS mesh used to fail");
    tools/tls_loop.py runs this mission 20 times in a row."""
    d, certs = tls
    cfg = tls_config(d, certs)
    endpoint = f"tls/127.0.0.1:{free_tcp_port()}"
    s = run(tmp_path / "m", "--seed", str(SEED), "--zenoh-config", cfg, "--listen", endpoint,
            "--key-file", str(key_file))
    assert science(s) == science(solo)
    assert s["comms"]["rejected"] == {} and s["comms"]["barrier_timeouts"] == 0
    assert s["comms"]["recorder"]["recorded"] > 0  # the recorder joined over TLS too


def test_tls_listener_refuses_plain_tcp_and_wrong_password(tls):
    d, certs = tls
    good, bad = tls_config(d, certs), tls_config(d, certs, password="guess")
    port = free_tcp_port()
    hub = open_session([f"tls/127.0.0.1:{port}"], None, good)

    def try_open(cfg_file, endpoint, **over):
        c = make_config(None, [endpoint], cfg_file)
        c.insert_json5("connect/timeout_ms", "1500")
        c.insert_json5("connect/exit_on_failure", "true")
        for k, v in over.items():
            c.insert_json5(k.replace("__", "/"), json.dumps(v))
        try:
            zenoh.open(c).close()
            return True
        except Exception:
            return False

    try:
        assert try_open(good, f"tls/127.0.0.1:{port}")
        assert not try_open(bad, f"tls/127.0.0.1:{port}")
        assert not try_open(None, f"tcp/127.0.0.1:{port}")
    finally:
        hub.close()


def test_a_peer_without_a_certificate_of_the_mission_ca_cannot_join(tmp_path, tls, solo):
    """Mutual TLS: a mission that demands client certificates signed by its CA. Two rogues try to
    join for the whole mission, publishing junk on robot 0's data key and listening to everything:
    one presents a certificate of another CA (it trusts the mission's CA, so only the mission's
    check of *its* certificate stops it), the other presents none. Neither gets a link, nothing
    they send arrives (no rejections anywhere), they hear nothing, and the mission ends exactly as
    without them. A control peer holding the mission's certificate, started the same way, does
    hear the mission: what keeps the rogues out is their certificates."""
    d, certs = tls
    mission_cfg = _tls_config(tmp_path / "mtls.json5", certs["ca"], certs["cert"], certs["key"], mtls=True)
    foreign = make_pki(tmp_path / "rogue-ca", {"rogue": []}, ca_name="not the mission CA")["hosts"]["rogue"]
    rogue_cfg = _tls_config(tmp_path / "rogue.json5", certs["ca"], foreign["cert"], foreign["key"], mtls=True)
    nocert_cfg = _tls_config(tmp_path / "nocert.json5", certs["ca"], None, None, mode="client", mtls=False)
    name, port = mission_name("mtls"), free_tcp_port()
    endpoint = f"tls/127.0.0.1:{port}"
    proc = subprocess.Popen(hotspot_cmd("run", *FLEET, "--seed", str(SEED), "--mission", name, "--zenoh-config",
                                        mission_cfg, "--listen", endpoint, "--out", str(tmp_path / "m"), "--json"),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL,
                            start_new_session=True)  # its recorder and robots die with it if the test fails
    heard = {"rogue": 0, "friend": 0}
    friend_heard = threading.Event()
    stop = threading.Event()

    def counter(who):
        def on(sample):
            if sample.payload.to_bytes() == b"not json":
                return  # the rogue's own junk, delivered to its own subscriber locally
            heard[who] += 1
            if who == "friend":
                friend_heard.set()
        return on

    rogue = open_session(None, [endpoint], rogue_cfg)  # a peer: it keeps dialling in the background
    friend = open_session(None, [endpoint], mission_cfg)
    try:
        subs = [rogue.declare_subscriber(keys.mission_wildcard(name), counter("rogue")),
                friend.declare_subscriber(keys.mission_wildcard(name), counter("friend"))]
        rogue_token = rogue.liveliness().declare_token(keys.key(name, "alive", 1))

        def attack():
            while not stop.wait(0.1):  # a steady stream of junk for as long as the mission runs
                put_reliable(rogue, keys.key(name, "data", 0), b"not json")
        t = threading.Thread(target=attack, daemon=True)
        t.start()
        assert friend_heard.wait(WAIT_S), "the control peer with the mission's certificate heard nothing"
        # the mission is live: a client with no certificate makes its one connection attempt
        with pytest.raises(zenoh.ZError, match="Unable to connect"):
            zenoh.open(make_config(None, [endpoint], nocert_cfg)).close()
        s, _ = finish(proc)
        stop.set()
        t.join(10)
        assert rogue.info.peers_zid() == [] and rogue.info.routers_zid() == []
        rogue_token.undeclare()
        for sub in subs:
            sub.undeclare()
    finally:
        stop.set()
        rogue.close()
        friend.close()
        try:
            os.killpg(proc.pid, signal.SIGKILL)  # a no-op after a clean finish: the group is gone
        except ProcessLookupError:
            pass
        proc.wait()
    assert heard["rogue"] == 0 and heard["friend"] > 0
    assert science(s) == science(solo)
    assert s["comms"]["rejected"] == {} and s["comms"]["barrier_timeouts"] == 0


def test_the_dial_rule_is_laid_on_every_config_unless_the_file_sets_one(tmp_path):
    get = lambda c: json.loads(c.get_json("scouting/gossip/autoconnect_strategy"))  # noqa: E731
    rule = {"peer": {"to_router": "always", "to_peer": "greater-zid"}}
    assert get(make_config(None, None, None)) == rule
    f = tmp_path / "z.json5"
    f.write_text(json.dumps({"mode": "peer"}))
    assert get(make_config(None, None, str(f))) == rule
    own = {"peer": {"to_router": "always", "to_peer": "always"}}
    f.write_text(json.dumps({"mode": "peer", "scouting": {"gossip": {"autoconnect_strategy": own}}}))
    assert get(make_config(None, None, str(f))) == own


RX_THREADS = """
import os, time
from agents.system.environment import size_zenoh_runtime
from comms.session import open_session, free_tcp_port
size_zenoh_runtime(12)
p = free_tcp_port()
a = open_session([f"tcp/127.0.0.1:{p}"])
b = open_session(None, [f"tcp/127.0.0.1:{p}"])
deadline = time.monotonic() + 30
while True:  # Zenoh's RX runtime starts with the first transport; its threads come up one by one
    names = [open(f"/proc/self/task/{t}/comm").read().strip() for t in os.listdir("/proc/self/task")]
    rx = [n for n in names if n.startswith("rx-")]
    if len(rx) >= 12 or time.monotonic() > deadline:
        break
    time.sleep(0.05)
print(len(rx))
a.close(); b.close()
"""


def test_zenohs_rx_runtime_gets_a_worker_per_peer_unless_the_user_sized_it(monkeypatch):
    """A dead peer's lingering TCP close holds one RX worker for 10 s (comms/session.py): every
    process asks for one per possible peer, at least RX_WORKERS_MIN, and leaves a user's own
    ZENOH_RUNTIME alone; ours, inherited by a child process, is replaced by the child's own
    (agents/system/environment.py)."""
    from agents.system import environment as session

    monkeypatch.delenv("ZENOH_RUNTIME", raising=False)
    monkeypatch.delenv("HOTSPOT_ZENOH_RUNTIME", raising=False)
    monkeypatch.setattr(session, "_rx_workers", 0)
    session.size_zenoh_runtime(None)
    assert os.environ["ZENOH_RUNTIME"] == f"(rx: (worker_threads: {session.RX_WORKERS_MIN}))"
    session.size_zenoh_runtime(33)
    session.size_zenoh_runtime(5)  # never shrinks: Zenoh reads it once, at its first transport
    assert os.environ["ZENOH_RUNTIME"] == "(rx: (worker_threads: 33))"
    monkeypatch.setattr(session, "_rx_workers", 0)  # a child process that inherited ours
    session.size_zenoh_runtime(10)
    assert os.environ["ZENOH_RUNTIME"] == "(rx: (worker_threads: 10))"
    monkeypatch.setenv("ZENOH_RUNTIME", "(rx: (worker_threads: 3))")  # the user's own
    session.size_zenoh_runtime(40)
    assert os.environ["ZENOH_RUNTIME"] == "(rx: (worker_threads: 3))"
    # Zenoh honours it: a process whose first session says 12 peers runs 12 RX workers
    env = {k: v for k, v in os.environ.items() if k not in ("ZENOH_RUNTIME", "HOTSPOT_ZENOH_RUNTIME")}
    env["PYTHONPATH"] = str(Path(__file__).resolve().parents[1])
    p = subprocess.run([sys.executable, "-c", RX_THREADS], capture_output=True, text=True, timeout=60, env=env)
    assert p.returncode == 0, p.stderr[-2000:]
    assert int(p.stdout) >= 12


# ---------------------------------------------------------------------------- files and flags

@pytest.mark.parametrize("mode,content,words", [
    (0o644, "9f" * 32, "group/others"),  # a well-formed key: only the mode is wrong
    (0o604, "9f" * 32, "group/others"),
    (0o600, "abcdef", "at least 16"),
    (None, "", "cannot read key file"),
])
def test_bad_key_files_exit_2_with_one_line(tmp_path, mode, content, words):
    k = tmp_path / "mission.key"
    if mode is not None:
        k.write_text(content)
        k.chmod(mode)
    for cmd in (hotspot_cmd("run", *FLEET, "--key-file", str(k), "--out", str(tmp_path / "o")),
                hotspot_cmd("robot", "--id", "0", "--mission", "m", "--config", str(_config(tmp_path)),
                            "--key-file", str(k), "--out", str(tmp_path / "o"))):
        p = subprocess.run(cmd, capture_output=True, timeout=120)
        err = p.stderr.decode().strip()
        assert p.returncode == 2, err
        assert len(err.splitlines()) == 1 and words in err and "Traceback" not in err


def _config(tmp_path):
    p = tmp_path / "config.json"
    p.write_text(MissionConfig(robots=N, budget=BUDGET, mission="m").validated().to_json())
    return p


def test_bad_zenoh_config_exits_2_with_one_line(tmp_path):
    bad = tmp_path / "z.json5"
    bad.write_text('{mode: "peer", listen: {endpoint: ["tcp/127.0.0.1:0"]}}')
    p = subprocess.run(hotspot_cmd("run", *FLEET, "--zenoh-config", str(bad), "--out", str(tmp_path / "o")),
                       capture_output=True, timeout=120)
    err = p.stderr.decode().strip().splitlines()
    assert p.returncode == 2 and err and "cannot load Zenoh config" in err[-1]
    assert not any("Traceback" in line for line in err)


def test_a_listener_on_every_interface_is_given_to_zenoh_as_this_hosts_addresses(tmp_path):
    """tcp/0.0.0.0 (or tls) becomes one listener per address of the host's interfaces that are up,
    loopback last (comms/session.py concrete_listen: Zenoh would advertise only the interfaces
    that had carrier when the process's first session opened); anything else is kept."""
    from comms.session import concrete_listen, host_ipv4_addresses

    addrs = host_ipv4_addresses()
    assert addrs and addrs[-1].startswith("127.") and all(a.count(".") == 3 for a in addrs)
    assert concrete_listen(["tcp/0.0.0.0:0", "tls/0.0.0.0:7447#iface=eth0", "tcp/127.0.0.1:0", "tcp/[::]:0"],
                           ["10.77.0.2", "127.0.0.1"]) == [
        "tcp/10.77.0.2:0", "tcp/127.0.0.1:0", "tls/10.77.0.2:7447#iface=eth0", "tls/127.0.0.1:7447#iface=eth0",
        "tcp/[::]:0"]
    assert concrete_listen(["tcp/0.0.0.0:0"], []) == ["tcp/0.0.0.0:0"]  # no address known: as given
    get = lambda c, k: json.loads(c.get_json(k))  # noqa: E731
    f = tmp_path / "z.json5"
    f.write_text(json.dumps({"mode": "peer", "listen": {"endpoints": ["tcp/0.0.0.0:0"]}}))
    want = [f"tcp/{a}:0" for a in addrs]
    assert get(make_config([DEFAULT_LISTEN], None, str(f)), "listen/endpoints") == want  # the file's
    assert get(make_config(["tcp/0.0.0.0:0"], None, None), "listen/endpoints") == want  # an explicit one
    s = open_session(["tcp/0.0.0.0:0"], None, None)  # Zenoh binds every one of them
    s.close()


def test_endpoints_lay_on_top_of_a_config_file(tmp_path):
    f = tmp_path / "z.json5"
    f.write_text(json.dumps({"mode": "peer", "listen": {"endpoints": ["tls/127.0.0.1:0"]},
                             "connect": {"endpoints": ["tcp/127.0.0.1:1"]}}))
    get = lambda c, k: json.loads(c.get_json(k))  # noqa: E731
    robot = make_config([DEFAULT_LISTEN], ["tcp/127.0.0.1:2"], str(f))
    assert get(robot, "listen/endpoints") == ["tls/127.0.0.1:0"]  # the loopback default yields
    assert get(robot, "connect/endpoints") == ["tcp/127.0.0.1:1", "tcp/127.0.0.1:2"]  # added
    runner = make_config(["tls/127.0.0.1:7447"], None, str(f))
    assert get(runner, "listen/endpoints") == ["tls/127.0.0.1:7447"]  # explicit: replaces
    f.write_text(json.dumps({"mode": "peer"}))
    assert get(make_config([DEFAULT_LISTEN], None, str(f)), "listen/endpoints") == [DEFAULT_LISTEN]
    assert get(make_config(None, None, None), "listen/endpoints") == [DEFAULT_LISTEN]
