"""The receiver-side fault model: seeded decisions per directed link and surfacing.

A message still crosses Zenoh; the receiver's :class:`FaultModel` decides from
``(seed, src, dst, epoch[, positions])`` whether the exchange of that surfacing on link
``src -> dst`` is delivered, dropped, late by ``k`` surfacings, cut by a partition, a blackout or
the radio range. Decisions are pure: no clocks, no call-order dependence, so the sender and the
receiver (or a replay) computing the same link agree, and injected faults never make anyone wait.

Randomness: every draw is ``u = BLAKE2b-64(salt, seed, a, b, c) / 2**64``, uniform on [0, 1), with
a salt per purpose, so draws for different faults are independent and each decision is a pure
function of its arguments. Burst loss is the Gilbert-Elliott channel (Gilbert 1960, Elliott 1963):
a two-state Markov chain per directed link over successive surfacings, good -> bad with ``p_gb``,
bad -> good with ``p_bg``, and loss probability ``loss_good`` / ``loss_bad`` in each state; its
state at epoch 0 is drawn from the stationary law ``P(bad) = p_gb / (p_gb + p_bg)`` and its state
at epoch ``e`` is found by replaying the chain from 0 (cached), so it too depends only on
``(seed, link, e)``.

Precedence of outcomes at one decision: fault-free final surfacing, blackout (either end),
partition, range, dropout, burst loss, delay, delivery. Crash, restart and stall are only parsed
and validated here; the robot nodes and their drivers enforce them (a stall: the robot begins
its surfacing after its peers' round deadline, on the logical clock in memory and by pausing
past the barrier timeout over Zenoh). ``docs/faults.md`` has the file format.
"""

from __future__ import annotations

import hashlib
import math
import tomllib
from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping

from field.errors import InputError
from field.validation import PROBABILITY, Interval, Options

OUTCOMES = ("deliver", "drop", "late", "partition", "blackout", "range")


class FaultConfigError(InputError):
    """A bad fault configuration value; the message is one line naming the key."""


# --------------------------------------------------------------------------- configuration

@dataclass(frozen=True)
class Burst:
    """Gilbert-Elliott parameters, shared by every directed link (each link has its own chain)."""
    p_gb: float
    p_bg: float
    loss_good: float = 0.0
    loss_bad: float = 1.0


@dataclass(frozen=True)
class Partition:
    """During surfacings ``epochs[0]..epochs[1]`` (inclusive) robots in different groups cannot
    hear each other; a robot named in no group hears nobody."""
    groups: tuple[tuple[int, ...], ...]
    epochs: tuple[int, int]


@dataclass(frozen=True)
class Delay:
    """With probability ``p`` a link's exchange arrives ``k`` surfacings late."""
    k: int
    p: float = 1.0


#: named link budgets in wire bytes per directed link and surfacing (docs/faults.md gives the sources)
#: - iridium-sbd: one Short Burst Data exchange: a robot-to-robot message goes up as a mobile-originated
#:   message (at most 340 bytes) and down as a mobile-terminated one (at most 270 bytes), so 270 bytes
#:   pass end to end (Iridium SBD service: MO 340 bytes, MT 270 bytes for the 9602/9603 transceivers);
#: - radio: a line-of-sight telemetry radio (SiK firmware, default air rate 64 kbit/s) for about two
#:   seconds of a surfacing per link: 16,384 bytes
PRESETS = {"iridium-sbd": 270, "radio": 16384}


@dataclass(frozen=True)
class Bandwidth:
    """A byte budget per directed link and surfacing: the wire bytes of every data, ack and repair
    message on link i -> j at one surfacing, counted by the receiver j (``None``: unlimited).
    ``links`` overrides per link; ``preset`` names where ``bytes`` came from; ``after`` keeps the
    budget after the mission: at the final surfacing and the reconciliation after it (unbudgeted
    by default: the robots are recovered, comms/protocol.py)."""
    bytes: int | None = None
    links: Mapping[tuple[int, int], int] = field(default_factory=dict)
    preset: str | None = None
    after: bool = False

    def budget(self, src: int, dst: int) -> int | None:
        return self.links.get((src, dst), self.bytes)
#: what a `[[supervision]]` entry makes happen (docs/faults.md): hang (no progress after step t,
#: process and liveliness up), kill (SIGKILL after step t, unplanned), freeze (SIGSTOP after step t:
#: its liveliness lapses while its process remains), interrupt (the mission is asked to stop, as by
#: SIGINT, once the fleet has reached t)
SUPERVISION_EVENTS = ("hang", "kill", "freeze", "interrupt")


@dataclass(frozen=True)
class SupervisionEvent:
    """One `[[supervision]]` entry: `event` (SUPERVISION_EVENTS) at mission time `t`, of `robot`
    (None for `interrupt`, which concerns the mission)."""
    event: str
    t: int
    robot: int | None = None


@dataclass(frozen=True)
class FaultConfig:
    """Every fault a mission injects. Build it with :func:`faults_from_dict`,
    :func:`load_faults_toml` or :func:`with_cli`, which validate; the default injects nothing."""
    dropout: float = 0.0
    dropout_links: Mapping[tuple[int, int], float] = field(default_factory=dict)
    burst: Burst | None = None
    blackout_p: Mapping[int, float] = field(default_factory=dict)
    blackout_at: Mapping[int, frozenset[int]] = field(default_factory=dict)
    partitions: tuple[Partition, ...] = ()
    delay: Delay | None = None
    delay_links: Mapping[tuple[int, int], Delay] = field(default_factory=dict)
    range: float | None = None
    crash: Mapping[int, int] = field(default_factory=dict)
    restart: Mapping[int, int] = field(default_factory=dict)
    stall: Mapping[int, frozenset[int]] = field(default_factory=dict)
    faulty_final: bool = False
    bandwidth: Bandwidth | None = None
    supervision: tuple[SupervisionEvent, ...] = ()

    def supervision_of(self, robot: int) -> SupervisionEvent | None:
        """The first supervision event of `robot` (hang, kill or freeze), or None."""
        own = [e for e in self.supervision if e.robot == robot]
        return min(own, key=lambda e: e.t) if own else None

    @property
    def interrupt_at(self) -> int | None:
        """The mission time of the first `interrupt` entry, or None."""
        ts = [e.t for e in self.supervision if e.event == "interrupt"]
        return min(ts) if ts else None

    @property
    def active(self) -> bool:
        """True if any link fault is configured (crash and restart do not count)."""
        return bool(self.dropout or any(self.dropout_links.values()) or self.burst
                    or any(self.blackout_p.values()) or any(self.blackout_at.values())
                    or self.partitions or self.delay or self.delay_links or self.range is not None
                    or self.bandwidth is not None)

    def to_dict(self) -> dict:
        """The TOML-shaped dict (what :func:`faults_from_dict` reads back; JSON-serialisable)."""
        d: dict[str, Any] = {"faulty_final": self.faulty_final}
        if self.dropout or self.dropout_links:
            d["dropout"] = {"p": self.dropout,
                            "links": {f"{i}->{j}": p for (i, j), p in sorted(self.dropout_links.items())}}
        if self.burst is not None:
            b = self.burst
            d["burst"] = {"p_gb": b.p_gb, "p_bg": b.p_bg, "loss_good": b.loss_good, "loss_bad": b.loss_bad}
        if self.blackout_p or self.blackout_at:
            bl: dict[str, Any] = {str(r): p for r, p in sorted(self.blackout_p.items())}
            bl.update({str(r): sorted(s) for r, s in sorted(self.blackout_at.items())})
            d["blackout"] = bl
        if self.partitions:
            d["partitions"] = [{"groups": [list(g) for g in p.groups], "epochs": list(p.epochs)}
                               for p in self.partitions]
        if self.delay is not None or self.delay_links:
            dl: dict[str, Any] = {}
            if self.delay is not None:
                dl.update(k=self.delay.k, p=self.delay.p)
            dl["links"] = {f"{i}->{j}": {"k": x.k, "p": x.p} for (i, j), x in sorted(self.delay_links.items())}
            d["delay"] = dl
        if self.range is not None:
            d["range"] = self.range
        if self.crash:
            d["crash"] = {str(r): t for r, t in sorted(self.crash.items())}
        if self.restart:
            d["restart"] = {str(r): t for r, t in sorted(self.restart.items())}
        if self.stall:
            d["stall"] = {str(r): sorted(e) for r, e in sorted(self.stall.items())}
        if self.bandwidth is not None:
            bw = self.bandwidth
            b: dict[str, Any] = {"after": bw.after}
            if bw.preset is not None:
                b["preset"] = bw.preset
            if bw.bytes is not None and (bw.preset is None or PRESETS[bw.preset] != bw.bytes):
                b["bytes"] = bw.bytes
            if bw.links:
                b["links"] = {f"{i}->{j}": v for (i, j), v in sorted(bw.links.items())}
            d["bandwidth"] = b
        if self.supervision:
            d["supervision"] = [{"event": e.event, "t": e.t, **({} if e.robot is None else {"robot": e.robot})}
                                for e in self.supervision]
        return d

    def check_robots(self, n_robots: int) -> None:
        """Raise FaultConfigError if any robot id named is outside ``0..n_robots-1``."""
        def bad(where: str, r: int):
            raise FaultConfigError(f"{where}: robot {r} is not in the mission (0..{n_robots - 1})")
        for (i, j) in self.dropout_links:
            for r in (i, j):
                if r >= n_robots:
                    bad(f"dropout.links.'{i}->{j}'", r)
        for (i, j) in self.delay_links:
            for r in (i, j):
                if r >= n_robots:
                    bad(f"delay.links.'{i}->{j}'", r)
        for (i, j) in (self.bandwidth.links if self.bandwidth is not None else {}):
            for r in (i, j):
                if r >= n_robots:
                    bad(f"bandwidth.links.'{i}->{j}'", r)
        for name, m in (("blackout", self.blackout_p), ("blackout", self.blackout_at),
                        ("crash", self.crash), ("restart", self.restart), ("stall", self.stall)):
            for r in m:
                if r >= n_robots:
                    bad(f"{name}.'{r}'", r)
        for k, e in enumerate(self.supervision):
            if e.robot is not None and e.robot >= n_robots:
                bad(f"supervision[{k}].robot", e.robot)
        for k, p in enumerate(self.partitions):
            for g in p.groups:
                for r in g:
                    if r >= n_robots:
                        bad(f"partitions[{k}].groups", r)


def _err(where: str, msg: str):
    raise FaultConfigError(f"{where}: {msg}")


def _check(x: Any, where: str, c) -> Any:
    """`x` against the constraint `c` (field/validation.py), or FaultConfigError naming `where`."""
    if not c.holds(x):
        _err(where, f"must be {c.describe()}, got {x!r:.40}")
    return x


def _prob(x: Any, where: str) -> float:
    return float(_check(x, where, PROBABILITY))


def _nonneg_int(x: Any, where: str, lo: int = 0) -> int:
    return _check(x, where, Interval(int, lo))


def _table(x: Any, where: str, allowed: Iterable[str] | None = None) -> dict:
    if not isinstance(x, dict):
        _err(where, f"must be a table, got {type(x).__name__}")
    if allowed is not None:
        extra = sorted(set(x) - set(allowed))
        if extra:
            _err(f"{where}.{extra[0]}" if where else extra[0], f"unknown key (expected one of {sorted(allowed)})")
    return x


def _robot_key(k: Any, where: str) -> int:
    s = str(k)
    if not (s.isascii() and s.isdigit()) or (len(s) > 1 and s[0] == "0"):
        _err(f"{where}.'{s:.20}'", "key must be a robot id (a non-negative integer)")
    return int(s)


def _link_key(k: Any, where: str) -> tuple[int, int]:
    s = str(k)
    parts = s.split("->")
    if len(parts) != 2 or not all(p.strip().isascii() and p.strip().isdigit() for p in parts):
        _err(f"{where}.'{s:.20}'", "link key must look like 'i->j'")
    i, j = int(parts[0]), int(parts[1])
    if i == j:
        _err(f"{where}.'{s:.20}'", "a link needs two different robots")
    return i, j


def _delay(x: Any, where: str, default_p: float = 1.0) -> Delay:
    if isinstance(x, dict):
        _table(x, where, ("k", "p"))
        if "k" not in x:
            _err(where, "needs k (surfacings late)")
        return Delay(_nonneg_int(x["k"], f"{where}.k", 1), _prob(x.get("p", default_p), f"{where}.p"))
    return Delay(_nonneg_int(x, where, 1), 1.0)


_TOP = ("dropout", "burst", "blackout", "partitions", "delay", "range", "crash", "restart", "stall", "faulty_final",
        "supervision", "bandwidth")


def _bandwidth(x: Any) -> Bandwidth:
    """``[bandwidth]``: ``bytes`` (>= 1), ``preset`` (a name of :data:`PRESETS`), ``links``
    {"i->j": bytes}, ``after`` (bool). ``bytes`` beside a preset overrides the preset's figure."""
    x = _table(x, "bandwidth", ("bytes", "preset", "links", "after"))
    preset = x.get("preset")
    if preset is not None:
        _check(preset, "bandwidth.preset", Options(tuple(sorted(PRESETS))))
    nbytes = PRESETS[preset] if preset is not None else None
    if "bytes" in x:
        nbytes = _nonneg_int(x["bytes"], "bandwidth.bytes", 1)
    links = {_link_key(k, "bandwidth.links"): _nonneg_int(v, f"bandwidth.links.'{k}'", 1)
             for k, v in _table(x.get("links", {}), "bandwidth.links").items()}
    after = x.get("after", False)
    if not isinstance(after, bool):
        _err("bandwidth.after", f"must be true or false, got {after!r:.40}")
    if nbytes is None and not links:
        _err("bandwidth", "needs bytes, a preset or links")
    return Bandwidth(nbytes, links, preset, after)


def faults_from_dict(d: Mapping) -> FaultConfig:
    """Parse and validate the TOML-shaped dict (see ``docs/faults.md``); raise FaultConfigError."""
    _table(d, "", _TOP)
    kw: dict[str, Any] = {}
    if "dropout" in d:
        x = d["dropout"]
        if isinstance(x, dict):
            _table(x, "dropout", ("p", "links"))
            kw["dropout"] = _prob(x.get("p", 0.0), "dropout.p")
            links = _table(x.get("links", {}), "dropout.links")
            kw["dropout_links"] = {_link_key(k, "dropout.links"): _prob(v, f"dropout.links.'{k}'")
                                   for k, v in links.items()}
        else:
            kw["dropout"] = _prob(x, "dropout")
    if "burst" in d:
        x = _table(d["burst"], "burst", ("p_gb", "p_bg", "loss_good", "loss_bad"))
        for need in ("p_gb", "p_bg"):
            if need not in x:
                _err("burst", f"needs {need}")
        kw["burst"] = Burst(*(_prob(x.get(n, dflt), f"burst.{n}") for n, dflt in
                              (("p_gb", 0), ("p_bg", 0), ("loss_good", 0.0), ("loss_bad", 1.0))))
    if "blackout" in d:
        bp, ba = {}, {}
        for k, v in _table(d["blackout"], "blackout").items():
            r = _robot_key(k, "blackout")
            if isinstance(v, list):
                ba[r] = frozenset(_nonneg_int(e, f"blackout.'{k}'[{n}]") for n, e in enumerate(v))
            else:
                bp[r] = _prob(v, f"blackout.'{k}'")
        kw["blackout_p"], kw["blackout_at"] = bp, ba
    if "partitions" in d:
        ps = d["partitions"]
        if not isinstance(ps, list):
            _err("partitions", "must be an array of tables [[partitions]]")
        out = []
        for n, p in enumerate(ps):
            w = f"partitions[{n}]"
            _table(p, w, ("groups", "epochs"))
            if "groups" not in p or "epochs" not in p:
                _err(w, "needs groups and epochs")
            gs = p["groups"]
            if not isinstance(gs, list) or not gs or not all(isinstance(g, list) and g for g in gs):
                _err(f"{w}.groups", "must be a non-empty list of non-empty lists of robot ids")
            groups = tuple(tuple(_nonneg_int(r, f"{w}.groups") for r in g) for g in gs)
            flat = [r for g in groups for r in g]
            if len(flat) != len(set(flat)):
                _err(f"{w}.groups", "a robot is in more than one group")
            ep = p["epochs"]
            if not isinstance(ep, list) or len(ep) != 2:
                _err(f"{w}.epochs", f"must be [first, last] surfacing indices, got {ep!r:.40}")
            a, b = (_nonneg_int(e, f"{w}.epochs") for e in ep)
            if a > b:
                _err(f"{w}.epochs", f"first {a} is after last {b}")
            out.append(Partition(groups, (a, b)))
        kw["partitions"] = tuple(out)
    if "delay" in d:
        x = _table(d["delay"], "delay", ("k", "p", "links"))
        if "p" in x and "k" not in x:
            _err("delay", "p needs k (surfacings late)")
        if "k" in x:
            kw["delay"] = Delay(_nonneg_int(x["k"], "delay.k", 1), _prob(x.get("p", 1.0), "delay.p"))
        links = _table(x.get("links", {}), "delay.links")
        kw["delay_links"] = {_link_key(k, "delay.links"): _delay(v, f"delay.links.'{k}'")
                             for k, v in links.items()}
    if "range" in d:
        r = d["range"]
        if isinstance(r, bool) or not isinstance(r, (int, float)) or not math.isfinite(r) or r <= 0:
            _err("range", f"must be a positive distance, got {r!r:.40}")
        kw["range"] = float(r)
    for name in ("crash", "restart"):
        if name in d:
            kw[name] = {_robot_key(k, name): _nonneg_int(v, f"{name}.'{k}'", 1)
                        for k, v in _table(d[name], name).items()}
    if "stall" in d:
        st = {}
        for k, v in _table(d["stall"], "stall").items():
            r = _robot_key(k, "stall")
            if not isinstance(v, list) or not v:
                _err(f"stall.'{k}'", "must be a non-empty list of surfacing indices")
            st[r] = frozenset(_nonneg_int(e, f"stall.'{k}'[{n}]", 1) for n, e in enumerate(v))
        kw["stall"] = st
    if "supervision" in d:
        kw["supervision"] = _supervision(d["supervision"])
    crash, restart = kw.get("crash", {}), kw.get("restart", {})
    for k, e in enumerate(kw.get("supervision", ())):
        if e.robot is not None and e.robot in crash:
            _err(f"supervision[{k}].robot", f"robot {e.robot} already has a crash: give it one fate")
    for r, t2 in restart.items():
        if r not in crash:
            _err(f"restart.'{r}'", f"robot {r} has no crash to restart from")
        if t2 <= crash[r]:
            _err(f"restart.'{r}'", f"restart time {t2} must be after the crash time {crash[r]}")
    if "faulty_final" in d:
        if not isinstance(d["faulty_final"], bool):
            _err("faulty_final", f"must be true or false, got {d['faulty_final']!r:.40}")
        kw["faulty_final"] = d["faulty_final"]
    if "bandwidth" in d:
        kw["bandwidth"] = _bandwidth(d["bandwidth"])
    return FaultConfig(**kw)


def _supervision(es: Any) -> tuple[SupervisionEvent, ...]:
    if not isinstance(es, list):
        _err("supervision", "must be an array of tables [[supervision]]")
    out, robots = [], set()
    for n, e in enumerate(es):
        w = f"supervision[{n}]"
        _table(e, w, ("event", "robot", "t"))
        ev = _check(e.get("event"), f"{w}.event", Options(tuple(SUPERVISION_EVENTS)))
        if "t" not in e:
            _err(w, "needs t (the mission time)")
        # a robot's event at t = 0 happens before it joins its fleet; an interrupt needs a step
        t = _nonneg_int(e["t"], f"{w}.t", 1 if ev == "interrupt" else 0)
        if ev == "interrupt":
            if "robot" in e:
                _err(f"{w}.robot", "an interrupt stops the whole mission: no robot")
            out.append(SupervisionEvent(ev, t))
            continue
        if "robot" not in e:
            _err(w, f"a {ev} needs robot (its id)")
        r = _nonneg_int(e["robot"], f"{w}.robot")
        if r in robots:
            _err(f"{w}.robot", f"robot {r} has a supervision event already: give it one")
        robots.add(r)
        out.append(SupervisionEvent(ev, t, r))
    return tuple(out)


def load_faults_toml(path) -> FaultConfig:
    """Read a faults file; every problem raises FaultConfigError with a one-line message."""
    try:
        with open(path, "rb") as f:
            d = tomllib.load(f)
    except OSError as e:
        raise FaultConfigError(f"{path}: cannot read faults file: {e.strerror or e}") from None
    except tomllib.TOMLDecodeError as e:
        raise FaultConfigError(f"{path}: invalid TOML: {' '.join(str(e).split())}") from None
    except UnicodeDecodeError:
        raise FaultConfigError(f"{path}: invalid TOML: not UTF-8") from None
    try:
        return faults_from_dict(d)
    except FaultConfigError as e:
        raise FaultConfigError(f"{path}: {e}") from None


def parse_id_at(s: str, flag: str) -> tuple[int, int]:
    """``"ID@T"`` -> ``(ID, T)`` with ``ID >= 0`` and ``T >= 1``; FaultConfigError naming ``flag``."""
    parts = str(s).split("@")
    if len(parts) != 2 or not all(p.isascii() and p.isdigit() for p in parts):
        raise FaultConfigError(f"{flag}: expected ID@T (e.g. 1@65), got {s!r:.40}")
    rid, t = int(parts[0]), int(parts[1])
    if t < 1:
        raise FaultConfigError(f"{flag}: mission time must be >= 1, got {t}")
    return rid, t


def with_cli(base: FaultConfig | None = None, *, dropout: float | None = None,
             range: float | None = None, crash: Iterable[str] = (), restart: Iterable[str] = (),
             faulty_final: bool | None = None) -> FaultConfig:
    """``base`` (e.g. from ``--faults FILE``) overridden by command-line values.

    ``dropout`` replaces the global dropout (per-link overrides stay), ``crash``/``restart`` are
    ``"ID@T"`` strings that add to or replace the file's entries for that id.
    """
    d = (base or FaultConfig()).to_dict()
    if dropout is not None:
        d.setdefault("dropout", {"p": 0.0, "links": {}})["p"] = _prob(dropout, "--dropout")
    if range is not None:
        if isinstance(range, bool) or not isinstance(range, (int, float)) or not math.isfinite(range) or range <= 0:
            raise FaultConfigError(f"--range: must be a positive distance, got {range!r:.40}")
        d["range"] = float(range)
    for flag, name, vals in (("--crash", "crash", crash), ("--restart", "restart", restart)):
        for s in vals:
            rid, t = parse_id_at(s, flag)
            d.setdefault(name, {})[str(rid)] = t
    if faulty_final is not None:
        d["faulty_final"] = bool(faulty_final)
    return faults_from_dict(d)


EXAMPLE_TOML = """\
# hotspot faults file (--faults FILE). Surfacing indices ("epochs"): the k-th surfacing is k (1, 2, ...).
dropout = 0.1                 # or a table: [dropout] p = 0.1, links = {"0->1" = 0.5}
faulty_final = false          # the final surfacing is fault-free unless true
range = 15.0                  # a link exists only between robots within this distance

[burst]                       # Gilbert-Elliott per directed link, over surfacings
p_gb = 0.1                    # good -> bad
p_bg = 0.4                    # bad -> good
loss_good = 0.0
loss_bad = 0.9

[blackout]                    # per robot: a probability per surfacing, or a schedule
"2" = 0.1
"3" = [4, 5]

[stall]                       # per robot: surfacings it reaches after the others' round deadline
"1" = [3]

[[partitions]]                # groups that cannot hear each other, epochs inclusive
groups = [[0, 1], [2, 3]]
epochs = [2, 6]

[delay]                       # arrives k surfacings late with probability p
k = 1
p = 0.2
links = { "0->2" = 2, "1->3" = { k = 1, p = 0.5 } }

[crash]                       # robot id = mission time of SIGKILL
"1" = 65

[restart]                     # robot id = mission time it comes back
"1" = 90

[bandwidth]                   # wire bytes per directed link and surfacing (data, ack and repair)
bytes = 340                   # or preset = "iridium-sbd" (270) / "radio" (16384)
links = { "0->1" = 1024 }     # per-link overrides
after = false                 # true: the final surfacing and the reconciliation are budgeted too
[[supervision]]               # what supervision sees (docs/faults.md): hang, kill, freeze, interrupt
event = "hang"                # robot 3 stops making progress after its step 40
robot = 3
t = 40
"""


def to_toml(fc: FaultConfig) -> str:
    """The faults file of a configuration (`load_faults_toml` reads it back to an equal one)."""
    d = fc.to_dict()
    lines, tables = [], []

    def val(v) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (int, float)):
            return repr(v)
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
        if isinstance(v, list):
            return "[" + ", ".join(val(x) for x in v) + "]"
        if isinstance(v, dict):
            return "{ " + ", ".join(f'"{k}" = {val(x)}' for k, x in v.items()) + " }"
        raise TypeError(f"no TOML for {type(v).__name__}")

    for k, v in d.items():
        if k == "partitions":
            for p in v:
                tables.append(f"[[partitions]]\ngroups = {val(p['groups'])}\nepochs = {val(p['epochs'])}")
        elif k == "supervision":
            for e in v:
                tables.append("[[supervision]]\n" + "\n".join(f"{kk} = {val(x) if kk != 'event' else chr(34) + x + chr(34)}"
                                                               for kk, x in e.items()))
        elif isinstance(v, dict):
            body = "\n".join(f'"{kk}" = {val(x)}' if kk[0].isdigit() else f"{kk} = {val(x)}" for kk, x in v.items())
            tables.append(f"[{k}]\n{body}")
        else:
            lines.append(f"{k} = {val(v)}")
    return "\n".join(lines) + "\n\n" + "\n\n".join(tables) + "\n"




# --------------------------------------------------------------------------- decisions

@dataclass(frozen=True)
class Decision:
    """``outcome`` in :data:`OUTCOMES`; ``delay`` surfacings late (0 unless ``'late'``); ``reason`` for the event log."""
    outcome: str
    delay: int
    reason: str


_DELIVER = Decision("deliver", 0, "delivered")


class FaultModel:
    """Seeded fault decisions for a mission of ``n_robots`` (see the module docstring)."""

    def __init__(self, config: FaultConfig, seed: int, n_robots: int):
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {seed!r:.40}")
        if isinstance(n_robots, bool) or not isinstance(n_robots, int) or n_robots < 1:
            raise ValueError(f"n_robots must be a positive integer, got {n_robots!r:.40}")
        try:  # re-validate, so a hand-built FaultConfig is held to the same rules as a file
            config = faults_from_dict(config.to_dict())
        except (TypeError, AttributeError) as e:
            raise FaultConfigError(f"malformed FaultConfig: {e}") from None
        config.check_robots(n_robots)
        self.config, self.seed, self.n = config, seed, n_robots
        self._seed_s = str(seed)
        self._ge: dict[tuple[int, int], list[bool]] = {}
        self._group = [[None] * n_robots for _ in config.partitions]
        for k, p in enumerate(config.partitions):
            for g, members in enumerate(p.groups):
                for r in members:
                    self._group[k][r] = g

    def _u(self, salt: str, a: int, b: int, c: int) -> float:
        h = hashlib.blake2b(f"{salt}|{self._seed_s}|{a}|{b}|{c}".encode(), digest_size=8,
                            person=b"hotspot-faults")
        return int.from_bytes(h.digest(), "little") / 18446744073709551616.0

    def blacked_out(self, robot: int, epoch: int) -> bool:
        """Whether ``robot`` misses surfacing ``epoch`` entirely (ignores the final-surfacing rule)."""
        c = self.config
        if epoch in c.blackout_at.get(robot, ()):
            return True
        p = c.blackout_p.get(robot, 0.0)
        return p > 0 and self._u("blackout", robot, 0, epoch) < p

    def ge_bad(self, src: int, dst: int, epoch: int) -> bool:
        """Gilbert-Elliott state of link ``src -> dst`` at ``epoch`` (True = bad); needs ``burst``."""
        b = self.config.burst
        if b is None:
            return False
        chain = self._ge.get((src, dst))
        if chain is None:
            tot = b.p_gb + b.p_bg
            pi_bad = b.p_gb / tot if tot > 0 else 0.0
            chain = self._ge[(src, dst)] = [self._u("ge", src, dst, 0) < pi_bad]
        while len(chain) <= epoch:
            e = len(chain)
            u = self._u("ge", src, dst, e)
            chain.append(u >= b.p_bg if chain[-1] else u < b.p_gb)
        return chain[epoch]

    def decide(self, src: int, dst: int, epoch: int, positions=None, final: bool = False) -> Decision:
        """What happens at surfacing ``epoch`` to the exchange on link ``src -> dst``.

        ``positions`` (float[n_robots, 2], the robots' positions at the surfacing) is needed
        only when a range is configured. Raises ValueError on ids, epochs or positions out of range.
        """
        n, c = self.n, self.config
        for name, r in (("src", src), ("dst", dst)):
            if isinstance(r, bool) or not isinstance(r, int) or not 0 <= r < n:
                raise ValueError(f"{name} must be a robot id in 0..{n - 1}, got {r!r:.40}")
        if src == dst:
            raise ValueError(f"a link needs two different robots, got {src}->{dst}")
        if isinstance(epoch, bool) or not isinstance(epoch, int) or epoch < 0:
            raise ValueError(f"epoch must be a non-negative integer, got {epoch!r:.40}")
        if final and not c.faulty_final:
            return Decision("deliver", 0, "final surfacing is fault-free")
        for r in (src, dst):
            if self.blacked_out(r, epoch):
                return Decision("blackout", 0, f"robot {r} blacked out at surfacing {epoch}")
        for k, p in enumerate(c.partitions):
            if p.epochs[0] <= epoch <= p.epochs[1]:
                gs, gd = self._group[k][src], self._group[k][dst]
                if gs is None or gs != gd:
                    return Decision("partition", 0, f"partition {k} (surfacings {p.epochs[0]}-{p.epochs[1]})")
        if c.range is not None:
            d = self._distance(src, dst, positions)
            if d > c.range:
                return Decision("range", 0, f"distance {d:.3g} > range {c.range:g}")
        p = c.dropout_links.get((src, dst), c.dropout)
        if p > 0 and self._u("drop", src, dst, epoch) < p:
            return Decision("drop", 0, f"dropout p={p:g}")
        if c.burst is not None:
            bad = self.ge_bad(src, dst, epoch)
            loss = c.burst.loss_bad if bad else c.burst.loss_good
            if loss > 0 and self._u("ge-loss", src, dst, epoch) < loss:
                return Decision("drop", 0, f"burst loss ({'bad' if bad else 'good'} state)")
        dl = c.delay_links.get((src, dst), c.delay)
        if dl is not None and dl.p > 0 and self._u("delay", src, dst, epoch) < dl.p:
            return Decision("late", dl.k, f"delayed {dl.k} surfacing{'s' if dl.k > 1 else ''}")
        return _DELIVER

    def budget(self, src: int, dst: int, after: bool = False) -> int | None:
        """Wire bytes link ``src -> dst`` carries at one surfacing (None: unlimited). After the
        mission (``after``: the final surfacing, once the budget of steps is spent, and the
        reconciliation that follows it) the robots are recovered: unbudgeted unless
        ``[bandwidth] after = true``, which keeps the budget there (the reconciliation gets one of
        its own)."""
        bw = self.config.bandwidth
        if bw is None or (after and not bw.after):
            return None
        return bw.budget(src, dst)

    def _distance(self, src: int, dst: int, positions) -> float:
        if positions is None:
            raise ValueError("a range fault needs the robots' positions at the surfacing")
        try:
            a, b = positions[src], positions[dst]
            d = math.hypot(float(a[0]) - float(b[0]), float(a[1]) - float(b[1]))
        except (TypeError, IndexError, ValueError) as e:
            raise ValueError(f"positions must be float[{self.n}, 2]: {e}") from None
        if not math.isfinite(d):
            raise ValueError(f"positions of robots {src} and {dst} are not finite")
        return d
