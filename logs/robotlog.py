"""A robot's own MCAP log, `robot-<id>.mcap`: what it did, sent, received and decided.

Channels (schemas in logs/schemas.py):
  /mission/config, /mission/field     what replay needs to stand alone (written once at start)
  /robot/<id>/step                    state after every step (position, measurement, truth, planner, x_hat)
  /robot/<id>/sample                  each own sample with its true value
  /robot/<id>/location                the same position (and heading) as foxglove.LocationFix
  /robot/<id>/scene                   foxglove.SceneUpdate at every surfacing: the robot's arrow, label and
                                      whole path (the live view and replay also draw it every step)
  /robot/<id>/surface                 every surfacing: generators, own centroid, positions known, GP summary
  /robot/<id>/mean, /robot/<id>/std   posterior mean and standard deviation at every surfacing (foxglove.Grid,
                                      protobuf, float32 rounded to 16 mantissa bits: logs/grid_pb.py)
  /robot/<id>/log                     every event as a foxglove.Log line (level WARNING for faults)
  /robot/<id>/tx/<kind>, rx/<kind>    the exact envelope bytes sent and received
  /robot/<id>/event                   every fault-layer decision, rejection, timeout, crash
  /robot/<id>/final                   the final report
log_time is the mission time of the record (step t is t seconds: a file opened in Foxglove plays
on the mission's timeline), publish_time the wall clock when it was written (the order of one
step's records across files); every record also carries mission time `t`; the Foxglove views
(location, scene, mean, std, log) are built by logs/view.py, the live view's own builders,
stamped with the log time of the record they show. Metadata records (versions,
process, mission, field: logs/provenance.py) open the file.
The log is flushed after every step (`flush`), so a SIGKILL loses nothing the robot measured.
"""

from __future__ import annotations

import base64
import json
import threading
import time

import numpy as np

from logs import grid_pb, provenance, schemas, view
from logs.writer import McapLog, encode_json


def now_ns() -> int:
    return time.time_ns()


class MemorySink:
    """A robot log kept in memory (in-process experiments, property tests): the records of the
    topics a restart and the mission summary read back (`topics`, exact names), as (topic, obj)."""

    def __init__(self, topics):
        self.topics = frozenset(topics)
        self.records: list[tuple[str, object]] = []
        self.closed = False

    def wants(self, topic: str) -> bool:
        return topic in self.topics

    def write(self, topic: str, obj, log_time_ns: int, publish_time_ns: int | None = None) -> None:
        if topic in self.topics:
            self.records.append((topic, obj))

    def write_protobuf(self, topic: str, schema_name: str, schema_data: bytes, data: bytes, log_time_ns: int,
                       publish_time_ns: int | None = None) -> None:
        if topic in self.topics:
            self.records.append((topic, grid_pb.load(schema_name, data)))

    def metadata(self, name: str, data: dict) -> None:
        pass  # provenance is for files

    def attachment(self, *args, **kw) -> None:
        pass

    def flush(self) -> None:
        pass

    def close(self) -> None:
        self.closed = True


class RobotLog:
    """`path`: the MCAP file to write; or `sink`: a MemorySink (then `path` is unused)."""

    def __init__(self, path, rid: int, cfg, field, true_hyper, durable: str = "flush", sink=None):
        self.rid = rid
        self.t = 0
        self.lock = threading.Lock()  # rx callbacks arrive on Zenoh's thread
        self.log = sink if sink is not None else McapLog(path, durable=durable,
                                                         compression=getattr(cfg, "compression", "zstd"))
        self._wants = getattr(self.log, "wants", lambda topic: True)
        self.grid = field.grid(cfg.grid_n)
        self._grid_schema = grid_pb.schema_data()
        self.path: list[tuple[float, float]] = []
        self.heading = 0.0
        cfg_dict = cfg.to_dict()  # the JSON-shaped configuration (agents/plan/config.py)
        provenance.write(self.log, "robot", cfg_dict, field, robot=rid)
        ts, wall = self._stamp()
        self.log.write("/mission/config", cfg_dict, ts, wall)
        if self._wants("/mission/field"):
            rec = field_bytes(field, cfg.grid_n, true_hyper) if isinstance(self.log, McapLog) else \
                field_record(field, cfg.grid_n, true_hyper)
            self.log.write("/mission/field", rec, ts, wall)
        self.log.flush()
        self.p = f"/robot/{rid}"

    def _stamp(self, t=None) -> tuple[int, int]:
        """(log time, publish time) of a record written now: the mission time in ns (step t is t
        seconds, so a file opened in Foxglove plays on the mission's timeline) and the wall clock
        (which orders one step's records across files: logs/timeline.py, logs/salvage.py merge)."""
        return int(self.t if t is None else t) * 10**9, now_ns()

    def _w(self, topic, obj) -> None:
        with self.lock:
            if not self.log.closed:
                self.log.write(topic, obj, *self._stamp())

    # ------------------------------------------------------------------ per step
    def step(self, rec: dict, true_value: float, robot) -> None:
        self.t = rec["t"]
        ts, wall = self._stamp()
        with self.lock:
            self.log.write(f"{self.p}/step", dict(rec, true_value=true_value), ts, wall)
            self.log.write(f"{self.p}/sample", {"origin": self.rid, "seq": rec["seq"], "t": rec["t"],
                                                "lon": rec["pos"][0], "lat": rec["pos"][1],
                                                "value": rec["measurement"], "true_value": true_value}, ts, wall)
            lon, lat = rec["pos"][0], rec["pos"][1]
            self.path.append((float(lon), float(lat)))
            self.heading = float(rec["heading"])
            if self._wants(f"{self.p}/location"):
                self.log.write(f"{self.p}/location", view.location(lon, lat, rec["heading"], ts, f"robot{self.rid}"),
                               ts, wall)

    def surface(self, robot, info: dict) -> None:
        gens = robot.generators
        owner = None
        centroid = None
        if gens is not None:
            owner = sorted(robot.known_positions).index(robot.rid)
            centroid = [float(v) for v in gens[owner]]
        rec = {"epoch": info["epoch"], "t": info["t"], "generators": [] if gens is None else gens.tolist(),
               "owner": owner, "centroid": centroid,
               "positions": {str(k): [float(v[0]), float(v[1])] for k, v in robot.known_positions.items()},
               # per origin the highest contiguous seq held after this surfacing: the fleet's
               # combined GP as this robot holds it (agents/results/outcome.py held_times)
               "have": {str(k): int(v) for k, v in sorted(robot.have.items())},
               **({"above": info["above"]} if info.get("above") else {}),
               "gp": {"n": int(robot.gp.n), "mean_max": float(np.max(robot.gp.mean)),
                      "std_mean": float(np.mean(robot.gp.std))},
               "exchange": {k: v for k, v in info.items() if k not in ("epoch", "t", "above")}}
        ts, wall = self._stamp(info["t"])
        H, W = self.grid.shape
        with self.lock:
            self.log.write(f"{self.p}/surface", rec, ts, wall)
            if self._wants(f"{self.p}/mean"):
                for name, values in (("mean", robot.gp.mean), ("std", robot.gp.std)):
                    g = schemas.grid(self.grid.lon, self.grid.lat,
                                     grid_pb.round_mantissa(values.reshape(H, W)), ts, name=name)
                    self.log.write_protobuf(f"{self.p}/{name}", grid_pb.SCHEMA_NAME, self._grid_schema,
                                            grid_pb.encode(g), ts, wall)
                if len(self.path) >= 2:  # the robot and its whole path (a per-step scene costs ~240 us)
                    x, y = self.path[-1]
                    sc = view.path_scene(self.rid, self.path, ts)
                    sc["entities"] += view.robot_scene(self.rid, x, y, self.heading, [], ts)["entities"]
                    self.log.write(f"{self.p}/scene", sc, ts, wall)
            self.log.flush()

    # ------------------------------------------------------------------ comms
    def tx(self, key_expr: str, raw: bytes) -> None:
        self._w(f"{self.p}/tx/{key_expr.split('/')[2]}", raw)

    def rx(self, key_expr: str, raw: bytes, env) -> None:
        self._w(f"{self.p}/rx/{env.type}", raw)

    def rejected(self, key_expr: str, raw: bytes, rej) -> None:
        self._w(f"{self.p}/event", {"t": self.t, "kind": "reject", "reason": rej.reason, "key": key_expr,
                                    "detail": {"detail": rej.detail[:500]},
                                    "payload_b64": base64.b64encode(raw[:4096]).decode()})
        self._w(f"{self.p}/log", view.log_msg(view.event_text(self.rid, self.t, "reject", None,
                                                              {"reason": f"{rej.reason} on {key_expr[:120]}"}),
                                              self._stamp()[0], "WARNING", f"robot{self.rid}"))

    def event(self, kind: str, link=None, epoch=None, detail=None) -> None:
        rec = {"t": self.t, "kind": kind, "epoch": epoch, "detail": detail or {}}
        if link is not None:
            rec["peer"] = int(link[0])
            rec["detail"] = dict(rec["detail"], link=list(link))
        for k in ("count", "reason"):
            if k in rec["detail"]:
                rec[k] = rec["detail"][k]
        ts, wall = self._stamp()
        with self.lock:
            if not self.log.closed:
                self.log.write(f"{self.p}/event", rec, ts, wall)
                if self._wants(f"{self.p}/log"):
                    self.log.write(f"{self.p}/log", view.log_msg(view.event_text(self.rid, self.t, kind, rec.get("peer"),
                                                                                 rec["detail"]),
                                                                 ts, view.level_of(kind), f"robot{self.rid}"), ts, wall)

    def final(self, body: dict) -> None:
        self._w(f"{self.p}/final", {"id": self.rid, "t": body["final_t"], "hotspot": body["hotspot"],
                                    "alive": True, "samples_taken": body["samples_taken"],
                                    "dataset_size": body["dataset_size"],
                                    "dataset_digest": body["dataset_digest"], "samples": body["samples"],
                                    "hyper": body["hyper"]})

    def flush(self) -> None:
        with self.lock:
            if not self.log.closed:
                self.log.flush()

    def close(self) -> None:
        with self.lock:
            self.log.close()

    def abandon(self) -> None:
        """Leave the log as a SIGKILL would (an in-process crash): flushed, never finished."""
        with self.lock:
            getattr(self.log, "abandon", self.log.close)()


#: the last field record encoded, (field, grid_n, kernel, bytes): every robot of an in-process
#: fleet writes the same one, whose 16,900 truth values are most of a robot log's start-up
#: (docs/performance.md)
_FIELD_BYTES: list = [None, None, None, b""]


def field_bytes(field, grid_n: int, true_hyper) -> bytes:
    """``encode_json(field_record(...))``, the exact bytes McapLog.write makes of it, encoded once
    per field object, grid size and kernel."""
    hyper = json.dumps(true_hyper.to_dict(), sort_keys=True)
    f, n, h, _ = _FIELD_BYTES
    if f is not field or n != grid_n or h != hyper:
        _FIELD_BYTES[:] = [field, grid_n, hyper, encode_json(field_record(field, grid_n, true_hyper))]
    return _FIELD_BYTES[3]


def field_record(field, grid_n: int, true_hyper) -> dict:
    g = field.grid(grid_n)
    b = field.box
    return {"t": 0, "name": field.name,
            "box": {"lon_min": b.lon_min, "lon_max": b.lon_max, "lat_min": b.lat_min, "lat_max": b.lat_max},
            "lon": g.lon.tolist(), "lat": g.lat.tolist(), "truth": field.truth(grid_n).tolist(),
            "f_max": float(field.f_max), "f_min": float(field.f_min), "argmax": [float(v) for v in field.argmax],
            "hotspots": np.asarray(field.hotspots(4)).tolist(), "digest": field.digest(),
            "units": getattr(field, "units", None),
            "true_hyper": true_hyper.to_dict()}
