"""Telemetry for the live view: robots publish it on Zenoh, the runner feeds it to `LiveView`.

Why Zenoh rather than tailing the robots' logs (docs/live.md has the whole argument): a robot
started on another machine (`hotspot robot --connect ...`) writes its log there, so only the
network reaches the viewer from every robot; and it keeps the view's data apart from the
robots' exchange. The rules that keep it harmless:

* key ``hotspot/<mission>/viz/<id>``: robots never subscribe to it (their subscribers are on
  ``data``, ``ack``, ``repair`` and ``hello``), so it cannot reach a robot's GP or barrier;
* published on the robot's own session with ``CongestionControl.DROP`` and best-effort
  reliability, through this module's own publisher, never through the mission link, so it is
  not counted in the mission's ``comms`` counters and a slow or absent viewer never blocks a
  robot (Zenoh drops instead; with no subscriber at all Zenoh sends nothing);
* bounded: a pose (~120 bytes) at most ``pose_hz`` times a second of wall time (default 10,
  ``hotspot run --live-rate``; 0: every step) and at every surfacing step, carrying the points
  of the steps it skipped (``trail``), so the view's path is complete with a fraction of the
  messages; a surfacing summary per surfacing, and one posterior
  (mean and std, float32, 2 x 4 x 130 x 130 = 135 kB) per surfacing from the lowest-id live
  robot only (each robot knows the live set from the liveliness tokens). The posterior is raw
  bytes (no base64) on its own key ``viz/<id>/posterior`` at priority DATA_LOW: Zenoh queues
  each priority apart (2 batches of 64 kB by default), so the big message never pushes the small
  ones out of the queue, and it may wait for room as fragmented messages do (Zenoh's 50 ms);
* the subscriber checks every payload (JSON object, known kind, robot id of the fleet, finite
  numbers, grid of the field's shape) and drops what fails; unsigned, so with a mission key a
  forger can fake what a viewer sees, never what a robot does.

Payload: one compact JSON object ``{"v": 1, "kind": K, "id": ROBOT, "t": T, ...}`` with kinds
``pose`` (lon, lat, heading; ``trail``: the [lon, lat] of the steps since the pose before,
oldest first, absent when empty), ``surface`` (epoch, generators, ids, links), ``event`` (event,
peer, detail), ``final`` (hotspot); ``posterior``: that JSON header (epoch, shape [H, W]) as the
Zenoh attachment, and the payload the little-endian float32 mean then std, row-major.

`DirectViz` is the same feed for ``--in-process`` missions (the robots run in the runner's own
process and feed its view directly); `NoViz` is no view at all.
"""

from __future__ import annotations

import json
import math
import queue
import threading
import time

import numpy as np
import zenoh

from comms import keys
from comms.keys import validate_mission_name
from logs.view import Throttle

ROOT = keys.ROOT  # the key space's one root (comms/keys.py)
VERSION = 1
KINDS = ("pose", "surface", "posterior", "event", "final")
#: the most trail points one pose may carry (a mission's steps between two sent poses)
MAX_TRAIL = 100_000


def viz_key(mission: str, rid: int, root: str = ROOT) -> str:
    """``<root>/<mission>/viz/<rid>``."""
    validate_mission_name(mission)
    if type(rid) is not int or rid < 0:
        raise ValueError(f"viz key needs a robot id >= 0, got {rid!r:.40}")
    return f"{root}/{mission}/viz/{rid}"


def viz_wildcard(mission: str, root: str = ROOT) -> str:
    validate_mission_name(mission)
    return f"{root}/{mission}/viz/**"


def _f32(a) -> bytes:
    return np.ascontiguousarray(np.asarray(a, dtype="<f4")).tobytes()


def _dumps(obj) -> bytes:
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()


def generators_of(robot) -> tuple[list | None, list[int]]:
    """(generators as lists, the robot ids they belong to) of a `agents.robot.Robot`."""
    gens = getattr(robot, "generators", None)
    ids = sorted(int(k) for k in robot.known_positions)
    return (None if gens is None else np.asarray(gens, float).tolist()), ids


# ----------------------------------------------------------------------------- robot side
class VizPublisher:
    """A robot's telemetry publisher (robot side).
    ``VizPublisher(session, mission, rid, pose_hz=0, clock=time.monotonic)``.

    Every method takes plain values and returns at once; nothing here raises into the robot's
    step (a failed put is counted in ``failures``). Calls come from the robot's own thread.
    ``pose_hz`` > 0: a pose is put at most that often per second of ``clock`` time, and always
    when the caller says ``keep`` (a surfacing step; `logs.view.Throttle`); the points of the
    poses not put go with the next one (``trail``). ``skipped`` counts them.
    """

    def __init__(self, session, mission: str, rid: int, root: str = ROOT, pose_hz: float = 0.0, clock=None):
        self.rid = int(rid)
        self._pose_rate = Throttle(pose_hz, clock)
        self._trail: list[list[float]] = []  # [lon, lat] of the steps not yet put
        self.skipped = 0
        self.key = viz_key(mission, self.rid, root)
        self.pub = session.declare_publisher(self.key, congestion_control=zenoh.CongestionControl.DROP,
                                             reliability=zenoh.Reliability.BEST_EFFORT)
        self.grid_pub = session.declare_publisher(self.key + "/posterior",
                                                  congestion_control=zenoh.CongestionControl.DROP,
                                                  reliability=zenoh.Reliability.BEST_EFFORT,
                                                  priority=zenoh.Priority.DATA_LOW)
        self.sent = self.bytes = self.failures = 0
        self.kinds = {}

    def _put(self, kind: str, t: int, body: dict) -> None:
        try:
            raw = _dumps({"v": VERSION, "kind": kind, "id": self.rid, "t": int(t), **body})
            self.pub.put(raw)
        except Exception:  # telemetry never stops a robot
            self.failures += 1
            return
        self.sent += 1
        self.bytes += len(raw)
        self.kinds[kind] = self.kinds.get(kind, 0) + 1

    def pose(self, t: int, lon: float, lat: float, heading: float, keep: bool = False) -> None:
        """The robot's position and heading after step t (rate-limited, see the class)."""
        if not self._pose_rate.passes(keep=keep):
            self._trail.append([float(lon), float(lat)])
            self.skipped += 1
            return
        body = {"lon": float(lon), "lat": float(lat), "heading": float(heading)}
        if self._trail:
            body["trail"], self._trail = self._trail, []
        self._put("pose", t, body)

    def surface(self, t: int, epoch: int, robot, links: dict | None = None, live=None) -> None:
        """After a surfacing: cells and incoming link counts; the posterior too when this robot
        is the lowest id among itself and ``live`` (the peer ids it currently hears)."""
        gens, ids = generators_of(robot)
        self._put("surface", t, {"epoch": int(epoch), "generators": gens, "ids": ids, "links": links or {}})
        if live is None or self.rid <= min([int(j) for j in live] + [self.rid]):
            self.posterior(t, epoch, robot.gp.mean, robot.gp.std, robot.s.grid.shape)

    def posterior(self, t: int, epoch: int, mean, std, shape) -> None:
        """The posterior mean and std (H*W, row-major) on the grid of ``shape`` (H, W)."""
        try:
            head = _dumps({"v": VERSION, "kind": "posterior", "id": self.rid, "t": int(t), "epoch": int(epoch),
                           "shape": [int(shape[0]), int(shape[1])]})
            raw = _f32(mean) + _f32(std)
            self.grid_pub.put(raw, attachment=head)
        except Exception:  # telemetry never stops a robot
            self.failures += 1
            return
        self.sent += 1
        self.bytes += len(raw) + len(head)
        self.kinds["posterior"] = self.kinds.get("posterior", 0) + 1

    def event(self, t: int, kind: str, peer=None, detail=None) -> None:
        d = {k: v for k, v in (detail or {}).items() if isinstance(v, (int, float, str, bool)) and k != "payload_b64"}
        self._put("event", t, {"event": str(kind), "peer": None if peer is None else int(peer), "detail": d})

    def final(self, t: int, hotspot) -> None:
        self._put("final", t, {"hotspot": [float(hotspot[0]), float(hotspot[1])]})

    def close(self) -> None:
        for p in (self.pub, self.grid_pub):
            try:
                p.undeclare()
            except Exception:
                pass


# ----------------------------------------------------------------------------- runner side
def _num(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _point(p) -> bool:
    return isinstance(p, list) and len(p) == 2 and all(_num(v) for v in p)


class VizSubscriber:
    """Feeds a `LiveView` from ``<root>/<mission>/viz/*`` (runner side).

    ``VizSubscriber(session, mission, n_robots, view, grid_shape)``. Zenoh's callback only queues
    the payload; a worker thread of ours checks it and feeds the view, so building and sending
    Foxglove messages never holds up Zenoh's receive thread (which would push back, through TCP,
    onto the robots' sessions, where DROP would then discard telemetry). The queue holds
    ``queue_size`` payloads; beyond that the newest is discarded and counted in ``overflow``.
    ``accepted`` / ``dropped`` (failed the checks) count handled payloads, ``cpu_s`` is the worker's
    CPU time (checks and the view's work: what a live mission costs the runner per message);
    ``close()`` undeclares and stops the worker after the queue is drained; ``stats()`` is the
    counts as a dict (the mission summary's ``live``). A robot's ``final`` message makes the view
    draw the reported hotspot only with ``final_from_robots=True`` (the runner usually calls
    ``view.final`` itself with the mission's own result).
    """

    def __init__(self, session, mission: str, n_robots: int, view, grid_shape, root: str = ROOT,
                 final_from_robots: bool = False, queue_size: int = 10_000):
        self.view, self.n = view, int(n_robots)
        self.shape = tuple(int(v) for v in grid_shape)
        self.final_from_robots = final_from_robots
        self.accepted = self.dropped = self.overflow = 0
        self.cpu_s = 0.0
        self.kinds = {}
        self.lock = threading.Lock()
        self.queue: queue.Queue = queue.Queue(maxsize=queue_size)
        self.worker = threading.Thread(target=self._work, name="viz-feed", daemon=True)
        self.worker.start()
        self.sub = session.declare_subscriber(viz_wildcard(mission, root), self._on_sample)

    def _on_sample(self, sample) -> None:
        try:
            att = sample.attachment
            self.queue.put_nowait((sample.payload.to_bytes(), None if att is None else att.to_bytes()))
        except queue.Full:
            with self.lock:
                self.overflow += 1

    def _work(self) -> None:
        while True:
            item = self.queue.get()
            if item is None:
                return
            c0 = time.thread_time()
            try:
                kind = self.handle(*item)
            except Exception:
                kind = None
            c1 = time.thread_time()
            with self.lock:
                self.cpu_s += c1 - c0
                if kind:
                    self.accepted += 1
                    self.kinds[kind] = self.kinds.get(kind, 0) + 1
                else:
                    self.dropped += 1

    def stats(self) -> dict:
        with self.lock:
            return {"received": self.accepted + self.dropped + self.overflow, "accepted": self.accepted,
                    "dropped": self.dropped, "overflow": self.overflow, "by_kind": dict(self.kinds),
                    "feed_cpu_s": round(self.cpu_s, 4)}

    @property
    def handled(self) -> int:
        """Payloads received so far: accepted, dropped or overflowed."""
        with self.lock:
            return self.accepted + self.dropped + self.overflow

    def handle(self, raw: bytes, attachment: bytes | None = None) -> str | None:
        """Check one payload (and, for a posterior, its attachment) and feed it to the view;
        returns its kind, or None (and nothing fed) if it is bad."""
        try:
            m = json.loads(raw if attachment is None else attachment)
        except (ValueError, UnicodeDecodeError):
            return None
        if not isinstance(m, dict) or m.get("v") != VERSION or m.get("kind") not in KINDS:
            return None
        rid, t = m.get("id"), m.get("t")
        if type(rid) is not int or not 0 <= rid < self.n or type(t) is not int or t < 0:
            return None
        kind = m["kind"]
        if (kind == "posterior") != (attachment is not None):
            return None
        ok = self._feed(kind, m, rid, t, raw)
        return kind if ok else None

    def _feed(self, kind: str, m: dict, rid: int, t: int, raw: bytes) -> bool:
        if kind == "pose":
            trail = m.get("trail", [])
            if not all(_num(m.get(k)) for k in ("lon", "lat", "heading")) or not (
                    isinstance(trail, list) and len(trail) <= MAX_TRAIL and all(_point(p) for p in trail)):
                return False
            self.view.pose(rid, t, m["lon"], m["lat"], m["heading"], trail)
        elif kind == "surface":
            gens, ids, links = m.get("generators"), m.get("ids"), m.get("links")
            if type(m.get("epoch")) is not int:
                return False
            if gens is not None and not (isinstance(gens, list) and all(_point(p) for p in gens)
                                         and isinstance(ids, list) and len(ids) == len(gens)
                                         and all(type(i) is int for i in ids)):
                return False
            if not isinstance(links, dict) or not all(
                    isinstance(v, dict) and all(type(c) is int for c in v.values()) for v in links.values()):
                return False
            self.view.surface(rid, t, m["epoch"], gens, ids, links)
        elif kind == "posterior":
            n = self.shape[0] * self.shape[1]
            if m.get("shape") != list(self.shape) or len(raw) != 2 * 4 * n or type(m.get("epoch")) is not int:
                return False
            a = np.frombuffer(raw, dtype="<f4")
            if not np.all(np.isfinite(a)):
                return False
            self.view.posterior(rid, t, m["epoch"], a[:n].reshape(self.shape), a[n:].reshape(self.shape))
        elif kind == "event":
            ev, peer, detail = m.get("event"), m.get("peer"), m.get("detail")
            if not isinstance(ev, str) or not (peer is None or type(peer) is int) or not isinstance(detail, dict):
                return False
            self.view.event(rid, t, ev, peer, detail)
            if ev == "crash":
                self.view.robot_lost(rid, t)
        elif kind == "final":
            if not _point(m.get("hotspot")):
                return False
            if self.final_from_robots:
                self.view.final(t, m["hotspot"])
        return True

    def close(self) -> None:
        try:
            self.sub.undeclare()
        except Exception:
            pass
        self.queue.put(None)  # after everything queued: the worker drains, then stops
        self.worker.join(timeout=30)


# ----------------------------------------------------------------------------- in-process
class DirectViz:
    """A robot's telemetry for an in-process mission: the `VizPublisher` interface, feeding the
    runner's `LiveView` directly (the robots run in the runner's own process), with the same
    rules: a pose per step (the view's own ``pose_hz`` limits what it shows), cells and incoming
    link counts per surfacing, and the posterior from the lowest-id live robot only."""

    def __init__(self, view, rid: int):
        self.view, self.rid = view, int(rid)

    def pose(self, t: int, lon: float, lat: float, heading: float, keep: bool = False) -> None:
        self.view.pose(self.rid, t, lon, lat, heading)  # the view's own rate limit applies

    def surface(self, t: int, epoch: int, robot, links: dict | None = None, live=None) -> None:
        gens, ids = generators_of(robot)
        self.view.surface(self.rid, t, epoch, gens, ids, links or {})
        if live is None or self.rid <= min([int(j) for j in live] + [self.rid]):
            shape = robot.s.grid.shape
            self.view.posterior(self.rid, t, epoch, np.asarray(robot.gp.mean, dtype="<f4").reshape(shape),
                                np.asarray(robot.gp.std, dtype="<f4").reshape(shape))

    def event(self, t: int, kind: str, peer=None, detail=None) -> None:
        d = {k: v for k, v in (detail or {}).items() if isinstance(v, (int, float, str, bool)) and k != "payload_b64"}
        self.view.event(self.rid, t, str(kind), None if peer is None else int(peer), d)
        if kind == "crash":
            self.view.robot_lost(self.rid, t)

    def final(self, t: int, hotspot) -> None:
        pass  # the runner draws the mission's own result

    def close(self) -> None:
        pass


class NoViz:
    """No live view: every telemetry call does nothing."""

    def pose(self, *a, **kw) -> None:
        pass

    surface = event = final = close = pose
