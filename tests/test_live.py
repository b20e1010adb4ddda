"""Watching missions in Foxglove: the live server, replay with playback control, and
recordings that carry their provenance, all checked with real components.

* a real 3-robot mission (robot processes over Zenoh, with dropout so faults happen) is run once;
  its files are validated against the official JSON schemas of the npm package @foxglove/schemas
  (every foxglove.* channel, SceneUpdate and Log included), read back for metadata and the
  field's source attachment, and served by `hotspot replay play --foxglove` to a Node client
  (@foxglove/ws-protocol) that subscribes to every channel, decodes every message and drives
  play, pause and seek with the SDK's playback-control messages;
* the live server (`LiveView`) is fed by a real in-process mission whose telemetry crosses real
  Zenoh sessions (`VizPublisher` -> `VizSubscriber`), with the same Node client connected;
* bad input (endpoint, port in use, bad regex) gives one line and exit 2; the recorder's filters
  really filter; the committed layout is what its generator writes; the mission PNG is drawn.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from conftest import hotspot_cmd

ROOT = Path(__file__).resolve().parents[1]
TOOLS = ROOT / "tools" / "mcap-check"
CLIENT = TOOLS / "ws-client.mjs"
NODE = shutil.which("node")
needs_node = pytest.mark.skipif(NODE is None or not (TOOLS / "node_modules" / "@foxglove" / "ws-protocol").exists(),
                                reason="node and `npm ci --prefix tools/mcap-check` are needed")


def _client(url: str, *extra: str, timeout: float = 40.0) -> subprocess.Popen:
    return subprocess.Popen([NODE, str(CLIENT), url, "--timeout", str(timeout), *extra], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=TOOLS)


def _result(p: subprocess.Popen, timeout: float = 60.0) -> dict:
    out, err = p.communicate(timeout=timeout)
    assert out.strip(), f"client printed nothing (exit {p.returncode}): {err[-2000:]}"
    return json.loads(out.strip().splitlines()[-1])


# ----------------------------------------------------------------------------- a real mission
@pytest.fixture(scope="module")
def mission(tmp_path_factory):
    out = tmp_path_factory.mktemp("live-mission")
    p = subprocess.run(hotspot_cmd("run", "--robots", "3", "--budget", "20", "--epoch-steps", "5", "--dropout", "0.4",
                                   "--seed", "3", "--out", str(out), "--json"), capture_output=True, text=True,
                       timeout=300, cwd=ROOT)
    assert p.returncode == 0, p.stderr[-3000:]
    return json.loads(p.stdout), out


@pytest.fixture(scope="module")
def official_schemas():
    """The JSON schemas of @foxglove/schemas, as the npm package ships them."""
    if NODE is None or not (TOOLS / "node_modules" / "@foxglove" / "schemas").exists():
        pytest.skip("node and `npm ci --prefix tools/mcap-check` are needed")
    p = subprocess.run([NODE, "-e", 'process.stdout.write(JSON.stringify(require("@foxglove/schemas/jsonschema")))'],
                       capture_output=True, text=True, cwd=TOOLS, timeout=60)
    assert p.returncode == 0, p.stderr
    import jsonschema

    schemas = {s["title"]: s for s in json.loads(p.stdout).values() if isinstance(s, dict) and "title" in s}
    for s in schemas.values():  # the official files must themselves be valid schemas
        jsonschema.validators.validator_for(s).check_schema(s)
    return {name: jsonschema.validators.validator_for(s)(s) for name, s in schemas.items()}


def test_recorded_foxglove_channels_validate_against_official_schemas(mission, official_schemas):
    from logs import grid_pb
    from logs.reader import open_recording

    _, out = mission
    files = sorted(out.glob("*.mcap"))
    checked: dict[str, int] = {}
    for f in files:
        rec = open_recording(f)
        assert rec.report.complete, (f, rec.report)
        for m in rec.messages():
            if not m.schema_name.startswith("foxglove."):
                continue
            # the posterior grids are protobuf (logs/grid_pb.py): their JSON form is validated
            official_schemas[m.schema_name].validate(grid_pb.load(m.schema_name, m.data))
            checked[m.schema_name] = checked.get(m.schema_name, 0) + 1
    assert set(checked) == {"foxglove.LocationFix", "foxglove.Grid", "foxglove.SceneUpdate", "foxglove.Log"}, checked
    # 3 robots x 20 steps of locations; a SceneUpdate per robot per surfacing (t = 5, 10, 15, 20)
    assert checked["foxglove.LocationFix"] == 60 and checked["foxglove.SceneUpdate"] == 12


def test_view_messages_validate_against_official_schemas(mission, official_schemas):
    """What the live server and replay serve, in its JSON form, is valid Foxglove too."""
    from logs.timeline import mission_timeline
    from logs.view import as_json

    _, out = mission
    items, info = mission_timeline([out])
    assert info is not None
    seen = set()
    for it in items:
        if it.view and it.schema_name.startswith("foxglove."):
            official_schemas[it.schema_name].validate(as_json(it.data))
            seen.add(it.topic)
    assert {"/mission/scene", "/mission/truth", "/mission/log", "/fleet/posterior", "/fleet/cells",
            "/fleet/comms", "/robot/0/scene", "/robot/0/location", "/robot/0/log"} <= seen


def test_metadata_and_field_attachment(mission):
    from logs.info import format_info, info

    s, out = mission
    for f in sorted(out.glob("robot-*.mcap")) + [out / "mission.mcap"]:
        d = info(f)
        meta = d["metadata"]
        assert {"hotspot.versions", "hotspot.process", "hotspot.numerics", "hotspot.mission",
                "hotspot.field"} <= set(meta), (f, meta)
        assert meta["hotspot.versions"]["eclipse-zenoh"] not in ("", "not installed")
        assert meta["hotspot.mission"]["mission"] == s["mission"]
        assert json.loads(meta["hotspot.mission"]["config"])["robots"] == 3
        assert meta["hotspot.field"]["spec"] == "synthetic" and len(meta["hotspot.field"]["digest"]) == 16
        assert meta["hotspot.process"]["pid"].isdigit()
        # which BLAS library and kernel made the recording's numbers (bit-identical only on the same)
        blas = json.loads(meta["hotspot.numerics"]["blas"])
        assert blas and all(b.get("architecture") and b.get("version") for b in blas), blas
        assert meta["hotspot.numerics"]["machine"] and "baseline" in json.loads(meta["hotspot.numerics"]["numpy_simd"])
    d = info(out / "mission.mcap")
    assert d["metadata"]["hotspot.recording"]["filtered"] == "false"
    assert d["metadata"]["hotspot.process"]["role"] == "recorder"
    assert [(a["name"], a["size"]) for a in d["attachments"]] == [("field-source/spec.txt", len("synthetic\n"))]
    text = format_info(d)
    assert "hotspot.recording" in text and "field-source/spec.txt" in text
    p = subprocess.run(hotspot_cmd("replay", "info", str(out / "mission.mcap"), "--json"), capture_output=True,
                       text=True, timeout=60, cwd=ROOT)
    assert p.returncode == 0 and json.loads(p.stdout)["attachments"][0]["media_type"] == "text/plain"


def test_attachment_of_a_data_file_survives_merge(tmp_path):
    from logs import provenance
    from logs.reader import open_recording
    from logs.salvage import merge
    from logs.writer import McapLog

    npz = tmp_path / "f.npz"
    np.savez(npz, lon=np.linspace(0, 1, 3), lat=np.linspace(0, 1, 2), values=np.zeros((2, 3)))
    with McapLog(tmp_path / "a.mcap") as log:
        provenance.write(log, "recorder", {"mission": "m", "robots": 1, "seed": 0, "field": f"grid:{npz}"})
        provenance.attach_field(log, f"grid:{npz}")
    merge([tmp_path / "a.mcap"], tmp_path / "b.mcap")
    for f in ("a.mcap", "b.mcap"):
        rec = open_recording(tmp_path / f)
        assert [(a.name, a.size) for a in rec.attachments] == [("field-source/f.npz", npz.stat().st_size)]
        assert rec.metadata["hotspot.field"]["source"] == str(npz)


# ----------------------------------------------------------------------------- replay --foxglove
@needs_node
def test_replay_play_foxglove_serves_every_channel_once_with_seek(mission):
    s, out = mission
    srv = subprocess.Popen(hotspot_cmd("replay", "play", str(out), "--foxglove", "127.0.0.1:0"),
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        line = srv.stderr.readline()  # "replay: serving N messages ... at ws://HOST:PORT ..."
        assert "ws://" in line, line + srv.stderr.read()
        url = line.split(" at ", 1)[1].split()[0]
        r = _result(_client(url, "--playback", "--seek-fraction", "0.5"))
    finally:
        srv.terminate()
        srv.communicate(timeout=30)
    assert srv.returncode == 0
    assert r["ok"], r["errors"]
    assert r["subprotocol"] == "foxglove.sdk.v1"
    assert set(r["server"]["capabilities"]) >= {"playbackControl", "time"}
    assert r["server"]["dataEndTime"]["sec"] == 20
    ch = r["channels"]
    assert all(c["count"] >= 1 for c in ch.values())
    # the live view's channels, rebuilt from the records, in the SDK's protobuf types
    assert ch["/fleet/posterior"]["encoding"] == "protobuf" and ch["/fleet/posterior"]["schema"] == "foxglove.Grid"
    assert ch["/robot/2/scene"]["schema"] == "foxglove.SceneUpdate"
    # the recorded posterior grids, served as recorded: protobuf with the schema from the file
    assert ch["/robot/1/std"]["encoding"] == "protobuf" and ch["/robot/1/std"]["schema"] == "foxglove.Grid"
    # every envelope once, on its wire key: no /robot/<id>/tx or rx copies
    assert not [t for t in ch if "/tx/" in t or "/rx/" in t]
    m = s["mission"]
    data_keys = [t for t in ch if t.startswith(f"hotspot/{m}/data/")]
    assert sorted(data_keys) == [f"hotspot/{m}/data/{i}" for i in range(3)]
    # played once up to the end (before the seek): each robot published 4 data envelopes
    pb = r["playback"]
    assert pb["seek"]["did_seek"] and pb["seek"]["current_time"] == pb["seek_time"] == str(10 * 10**9)
    assert int(pb["after_seek_min_ns"]) >= 10 * 10**9


def test_timeline_dedup_counts(mission):
    """Each data envelope is in 3 robot logs (tx + 2 rx) and the recorder's file: served once."""
    from logs.reader import open_recording
    from logs.timeline import raw_timeline

    s, out = mission
    raw = raw_timeline([out])
    m = s["mission"]
    sent = sum(len([1 for _ in open_recording(out / f"robot-{i}.mcap").messages(f"/robot/{i}/tx/data")])
               for i in range(3))
    assert sum(it.topic.startswith(f"hotspot/{m}/data/") for it in raw) == sent == 3 * 4
    assert sum(it.topic == "/mission/config" for it in raw) == 1
    assert not [it for it in raw if it.topic.startswith("/robot/") and it.topic.split("/")[3] in ("tx", "rx")]


# ----------------------------------------------------------------------------- live
def _wait_until(cond, timeout: float) -> bool:
    """Poll an observable condition (a counter, a file's content) until it holds or time runs out."""
    import time

    deadline = time.monotonic() + timeout
    tick = threading.Event()
    while not cond():
        if time.monotonic() > deadline:
            return False
        tick.wait(0.05)
    return True


def _live_mission(tmp_path, *extra, robots=3, budget=15, epoch=5):
    """`hotspot run --live` with a Node client (@foxglove/ws-protocol) watching it: the mission
    waits for the client's subscriptions (--live-wait), so it sees the whole mission."""
    from comms.session import free_tcp_port

    port = free_tcp_port()
    # every robot hears nobody at the first surfacing: each robot's log channel has drop events
    faults = tmp_path / "faults.toml"
    faults.write_text("[[partitions]]\ngroups = [%s]\nepochs = [1, 1]\n" % ", ".join(f"[{r}]" for r in range(robots)))
    run = subprocess.Popen(hotspot_cmd("run", "--robots", str(robots), "--budget", str(budget), "--epoch-steps",
                                       str(epoch), "--seed", "2", "--faults", str(faults), "--live", f"127.0.0.1:{port}",
                                       "--live-wait", "60", *extra, "--out", str(tmp_path / "run"), "--json"),
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        # the runner prints its URL once it listens: read stderr up to that line
        for line in run.stderr:
            if "live: Foxglove WebSocket at" in line:
                break
        else:
            raise AssertionError("the runner never served the live view")
        # it leaves once every channel has delivered: the mission's result comes last
        client = _client(f"ws://127.0.0.1:{port}", timeout=120)
        out, err = run.communicate(timeout=300)
        assert run.returncode == 0, err[-3000:]
        return json.loads(out), _result(client)
    finally:
        if run.poll() is None:
            run.kill()
            run.communicate()


def _check_live(s, r, robots, budget, epoch, every_step=False):
    assert r["ok"], r["errors"]
    assert r["subprotocol"] == "foxglove.sdk.v1" and "time" in r["server"]["capabilities"]
    ch = r["channels"]
    assert len(ch) == 8 + 3 * robots
    assert all(c["count"] >= 1 for c in ch.values()), {t: c["count"] for t, c in ch.items() if not c["count"]}
    # one fleet posterior per surfacing (the lowest-id live robot's; the start's, t = 0, too); a
    # pose per step per robot with --live-rate 0, else at most --live-rate a second and every
    # surfacing's
    assert ch["/fleet/posterior"]["count"] == budget // epoch + 1
    if every_step:
        assert ch["/robot/1/location"]["count"] == budget
    else:
        assert budget // epoch <= ch["/robot/1/location"]["count"] <= budget
    assert ch["/fleet/posterior"]["data_bytes"] == 130 ** 2 * 2 * 4  # mean and std, float32
    assert ch["/robot/0/scene"]["schema"] == "foxglove.SceneUpdate" and ch["/robot/0/scene"]["encoding"] == "protobuf"
    assert ch["/mission/result"]["encoding"] == "json"
    # server time is mission time: the last step is t = budget seconds
    assert int(ch["/robot/0/location"]["last_ns"]) == budget * 10**9
    # the view's link counts are the mission's own
    assert s["comms"]["links"]["0->1"]["dropped"] == 1 and s["comms"]["barrier_timeouts"] == 0
    # the summary's account of the live view: what it sent the client, and its own CPU
    assert s["live"]["published"] >= sum(c["count"] for c in ch.values()) - 4  # the final state: 4 after it
    assert s["live"]["view_cpu_s"] > 0


@needs_node
def test_a_node_client_watches_hotspot_run_live(tmp_path):
    """Robots publish telemetry on Zenoh (logs/viz.py), the runner serves it; stdout stays one
    JSON document (--json)."""
    s, r = _live_mission(tmp_path)
    _check_live(s, r, 3, 15, 5)
    tel = s["live"]["telemetry"]  # every payload the robots sent passed the runner's checks
    assert tel["received"] == tel["accepted"] > 0 and tel["dropped"] == tel["overflow"] == 0
    assert tel["by_kind"]["pose"] >= 3 * (15 // 5) and tel["by_kind"]["posterior"] >= 15 // 5 + 1
    assert s["comms"]["messages_sent"] > 0  # and telemetry is not in the mission's comms: see below


@needs_node
def test_a_node_client_watches_an_in_process_mission_live(tmp_path):
    """--in-process --live: the robots feed the runner's view directly, same channels and rules."""
    s, r = _live_mission(tmp_path, "--in-process", "--live-rate", "0")
    _check_live(s, r, 3, 15, 5, every_step=True)


def test_telemetry_is_not_counted_in_the_missions_comms(tmp_path):
    """The same mission with and without a live view: the same science and the same counters."""
    a = subprocess.run(hotspot_cmd("run", "--robots", "2", "--budget", "10", "--epoch-steps", "5", "--seed", "4",
                                   "--mission", "m-viz", "--in-process", "--out", str(tmp_path / "a"), "--json"),
                       capture_output=True, text=True, timeout=120, cwd=ROOT)
    b = subprocess.run(hotspot_cmd("run", "--robots", "2", "--budget", "10", "--epoch-steps", "5", "--seed", "4",
                                   "--mission", "m-viz", "--in-process", "--live", "0", "--out", str(tmp_path / "b"),
                                   "--json"), capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert a.returncode == 0 and b.returncode == 0, (a.stderr[-2000:], b.stderr[-2000:])
    sa, sb = json.loads(a.stdout), json.loads(b.stdout)
    for s in (sa, sb):
        del s["comms"]["recorder"]["file"]
    assert sa["comms"] == sb["comms"] and sa["metrics"] == sb["metrics"]


def test_viz_publisher_never_blocks_on_a_stuck_viewer():
    """A viewer whose receive callback never returns cannot hold up a robot's telemetry puts
    (CongestionControl.DROP): 60 posteriors (8 MB) are all put while the callback is stuck."""
    from comms.session import free_tcp_port, open_session
    from logs.viz import VizPublisher

    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    release, entered = threading.Event(), threading.Event()

    def stuck(sample):
        entered.set()
        release.wait(60)
    grid = np.zeros(130 * 130)
    with open_session([ep]) as viewer, open_session(None, [ep]) as robot:
        sub = viewer.declare_subscriber("hotspot/stuck/viz/**", stuck)
        pub = VizPublisher(robot, "stuck", 0)
        seen = threading.Event()
        lst = pub.grid_pub.declare_matching_listener(lambda st: st.matching and seen.set())
        assert pub.grid_pub.matching_status.matching or seen.wait(20)
        done = threading.Event()

        def publish():
            for t in range(60):
                pub.posterior(t, t, grid, grid, (130, 130))
                if t == 0:  # the other 59 go out while the viewer is stuck in its callback
                    entered.wait(20)
            done.set()
        th = threading.Thread(target=publish, daemon=True)
        th.start()
        finished = done.wait(30)
        stuck_meanwhile = entered.is_set() and not release.is_set()
        release.set()
        th.join(30)
        lst.undeclare()
        pub.close()
        sub.undeclare()
    assert finished and stuck_meanwhile and pub.sent == 60 and pub.failures == 0


def test_view_rules_one_posterior_per_surfacing_lowest_id():
    from logs.timeline import CaptureSink
    from logs.view import FieldInfo, MissionView

    lon, lat = np.linspace(0, 10, 6), np.linspace(0, 5, 4)
    info = FieldInfo("f", {"lon_min": 0, "lon_max": 10, "lat_min": 0, "lat_max": 5}, lon, lat,
                     np.zeros((4, 6)), np.array([[5.0, 2.5]]))
    sink = CaptureSink()
    v = MissionView(sink, info)
    z = np.zeros((4, 6))
    assert v.posterior(2, 10, 1, z, z) and v.posterior(0, 10, 1, z, z)  # a lower id replaces
    assert not v.posterior(1, 10, 1, z, z)  # a higher id does not
    assert v.posterior(1, 20, 2, z, z) and not v.posterior(0, 10, 1, z, z)  # an older surfacing is dropped
    grids = [it for it in sink.items if it.topic == "/fleet/posterior"]
    assert len(grids) == 3 and grids[0].t_ns == 10 * 10**9
    g = grids[-1].data
    assert g["cell_stride"] == 8 and [f["name"] for f in g["fields"]] == ["mean", "std"] and len(g["data"]) == 4 * 6 * 8


def test_the_live_views_pose_rate_limit_keeps_surfacings_and_drops_nothing_from_paths():
    """--live-rate: a robot's per-step scene and location at most `pose_hz` per second of the
    view's clock, every surfacing's always; the path in the scenes still has every step."""
    from logs.timeline import CaptureSink
    from logs.view import FieldInfo, MissionView

    lon, lat = np.linspace(0, 10, 6), np.linspace(0, 5, 4)
    info = FieldInfo("f", {"lon_min": 0, "lon_max": 10, "lat_min": 0, "lat_max": 5}, lon, lat,
                     np.zeros((4, 6)), np.array([[5.0, 2.5]]))
    now = [0.0]
    sink = CaptureSink()
    v = MissionView(sink, info, pose_hz=10.0, keep_pose=lambda t: t % 5 == 0, clock=lambda: now[0])
    for t in range(1, 21):  # 20 steps 30 ms apart, 10 Hz: a pose 120 ms after the last one shown, and t = 5, 10, ...
        now[0] = 0.03 * t
        v.pose(0, t, 0.1 * t, 1.0, 0.0)
    shown = [it.t_ns // 10**9 for it in sink.items if it.topic == "/robot/0/location"]
    assert shown == [1, 5, 9, 10, 14, 15, 19, 20], shown
    scenes = [it.data for it in sink.items if it.topic == "/robot/0/scene"]
    assert len(scenes) == len(shown)
    # the scene at t = 9 carries the trail t = 1..9 (nothing since the last surfacing at 5 is lost)
    trail = [e for e in scenes[2]["entities"] if e.get("lines")][0]["lines"][0]["points"]
    assert len(trail) == 9
    every = CaptureSink()
    w = MissionView(every, info)
    for t in range(1, 21):
        w.pose(0, t, 0.1 * t, 1.0, 0.0)
    assert len([it for it in every.items if it.topic == "/robot/0/location"]) == 20


def test_a_robots_rate_limited_poses_carry_every_step_to_the_runners_view():
    """`hotspot robot --viz-rate`: the robot puts a pose at most `pose_hz` per second of its
    clock and at every surfacing step; the points it skipped ride on the next one, so the
    runner's view (real Zenoh sessions, the real subscriber) has the robot's whole path."""
    from comms.session import free_tcp_port, open_session
    from logs.timeline import CaptureSink
    from logs.view import FieldInfo, MissionView
    from logs.viz import VizPublisher, VizSubscriber

    lon, lat = np.linspace(0, 10, 6), np.linspace(0, 5, 4)
    info = FieldInfo("f", {"lon_min": 0, "lon_max": 10, "lat_min": 0, "lat_max": 5}, lon, lat,
                     np.zeros((4, 6)), np.array([[5.0, 2.5]]))
    last = threading.Event()

    class View(MissionView):
        def pose(self, rid, t, *a):
            super().pose(rid, t, *a)
            if t == 20:
                last.set()
    view = View(CaptureSink(), info)
    now = [0.0]
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    with open_session([ep]) as runner, open_session(None, [ep]) as robot:
        sub = VizSubscriber(runner, "rl", 1, view, (4, 6))
        pub = VizPublisher(robot, "rl", 0, pose_hz=10.0, clock=lambda: now[0])
        seen = threading.Event()
        lst = pub.pub.declare_matching_listener(lambda st: st.matching and seen.set())
        assert pub.pub.matching_status.matching or seen.wait(20)
        for t in range(1, 21):  # 30 ms apart at 10 Hz: t = 1, 5, 9, 13, 17 by the clock; 10, 20 surface
            now[0] = 0.03 * t
            pub.pose(t, 0.1 * t, 1.0, 0.0, keep=t % 10 == 0)
        assert last.wait(20)
        sub.close()
        lst.undeclare()
        pub.close()
    assert pub.kinds == {"pose": 7} and pub.skipped == 13 and pub.failures == 0
    assert sub.accepted == 7 and sub.dropped == 0
    assert view.paths[0] == [(0.1 * t, 1.0) for t in range(1, 21)]


def test_voronoi_polygons_tile_the_box():
    from agents.planning.partition import voronoi_labels
    from logs.cells import voronoi_polygons

    rng = np.random.default_rng(4)
    box = {"lon_min": -155.5, "lon_max": -129.5, "lat_min": 9.0, "lat_max": 35.0}
    gens = np.column_stack([rng.uniform(-155, -130, 6), rng.uniform(9.5, 34.5, 6)])
    polys = voronoi_polygons(gens, box)

    def area(p):
        x, y = np.array(p).T
        return 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))
    assert sum(area(p) for p in polys) == pytest.approx(26 * 26)
    pts = np.column_stack([rng.uniform(-155.5, -129.5, 400), rng.uniform(9, 35, 400)])
    lab = voronoi_labels(pts, gens)
    for k, p in enumerate(polys):  # every point labelled k lies inside polygon k (convex, ccw)
        q = np.array(p)
        e = np.roll(q, -1, axis=0) - q
        inside = np.all(e[:, 0] * (pts[:, None, 1] - q[:, 1]) - e[:, 1] * (pts[:, None, 0] - q[:, 0]) >= -1e-9, axis=1)
        assert np.all(inside[lab == k])


# ----------------------------------------------------------------------------- bad input
def test_port_in_use_and_bad_endpoints_exit_2(tmp_path, mission):
    from logs.live import LiveError, LiveView, parse_endpoint
    from logs.view import FieldInfo

    _, out = mission
    info = FieldInfo("f", {"lon_min": 0, "lon_max": 1, "lat_min": 0, "lat_max": 1}, np.linspace(0, 1, 2),
                     np.linspace(0, 1, 2), None, np.zeros((0, 2)))
    with LiveView("127.0.0.1", 0, info) as v:
        with pytest.raises(LiveError, match="in use"):
            LiveView("127.0.0.1", v.port, info)
        for ep in (f"127.0.0.1:{v.port}", "70000", "not:a:port"):
            p = subprocess.run(hotspot_cmd("replay", "play", str(out), "--foxglove", ep), capture_output=True,
                               text=True, timeout=60, cwd=ROOT)
            assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1, (ep, p.stderr)
    assert parse_endpoint("9000") == ("127.0.0.1", 9000) and parse_endpoint("[::1]:1") == ("::1", 1)


def test_record_filters_and_bad_regex(tmp_path):
    from comms import keys
    from comms.session import free_tcp_port, open_session
    from logs.info import info

    p = subprocess.run(hotspot_cmd("record", "--connect", "tcp/127.0.0.1:1", "--mission", "m", "--out",
                                   str(tmp_path / "x.mcap"), "--topics", "data/("), capture_output=True, text=True,
                       timeout=60, cwd=ROOT)
    assert p.returncode == 2 and "--topics: bad regular expression" in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1 and not (tmp_path / "x.mcap").exists()

    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    out = tmp_path / "f.mcap"
    with open_session([ep]) as s:
        ready = threading.Event()
        tok = s.liveliness().declare_subscriber(keys.key("m-f", "recorder/alive"), lambda _: ready.set(), history=True)
        rec = subprocess.Popen(hotspot_cmd("record", "--connect", ep, "--mission", "m-f", "--out", str(out),
                                           "--topics", "/(data|ack)/", "--exclude", "/ack/1$"),
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
        assert ready.wait(30), "the recorder never declared its token"
        for kind in ("data", "ack", "repair"):
            for rid in (0, 1):
                s.put(keys.key("m-f", kind, rid), b'{"x": 1}')
        s.put(keys.key("m-f", "data", 9), b'{"marker": 1}')  # the last put, and it passes the filters

        def marker_recorded():  # Zenoh keeps one session's puts in order: the marker comes last
            from logs.reader import RecordingError, open_recording
            try:
                return "hotspot/m-f/data/9" in open_recording(out).channels
            except RecordingError:
                return False
        assert _wait_until(marker_recorded, 30), "the recorder never wrote the marker"
        rec.send_signal(2)
        stdout, stderr = rec.communicate(timeout=60)
        tok.undeclare()
    assert rec.returncode == 0, stderr
    res = json.loads(stdout.strip().splitlines()[-1])
    d = info(out)
    assert sorted(t for t in d["channels"] if not t.startswith("/")) == [
        "hotspot/m-f/ack/0", "hotspot/m-f/data/0", "hotspot/m-f/data/1", "hotspot/m-f/data/9"]
    assert res["filtered_out"]["messages"] == 3
    assert d["metadata"]["hotspot.recording"]["filtered"] == "true"
    assert d["metadata"]["hotspot.recording"]["complete_mission"] == "false"


# ----------------------------------------------------------------------------- layout and PNG
def test_layout_file_is_generated_and_names_view_topics():
    p = subprocess.run([sys.executable, str(ROOT / "tools" / "foxglove" / "make_layout.py"), "--check"],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stdout + p.stderr
    text = (ROOT / "logs" / "data" / "hotspot-layout.json").read_text()
    for topic in ("/fleet/posterior", "/fleet/cells", "/robot/0/scene", "/fleet/links"):
        assert topic in text
    from logs import view

    for topic in ("/fleet/posterior", "/fleet/cells", "/fleet/links", "/mission/scene"):
        assert topic in view.__doc__


def test_plot_mission_draws_four_panels(tmp_path, mission):
    from agents.results.mission_plot import plot_mission
    from field.spec import load_field

    s, _ = mission
    f = load_field("synthetic")
    g = f.grid(130)
    png = plot_mission(tmp_path / "m.png", g.lon, g.lat, f.truth(130), f.truth(130) * 0.5, paths=s["paths"],
                       generators=[[-150, 20], [-135, 25], [-140, 12]], cell_ids=[0, 1, 2], hotspot=s["hotspot"],
                       true_hotspot=s["true_hotspot"], curves={k: s["curves"][k] for k in ("terminal_regret_pct",
                                                                                         "avg_cumulative_regret_pct")})
    import matplotlib.image as mpimg

    img = mpimg.imread(png)
    assert img.shape[:2] == (1100, 1400)  # four panels, two by two
    with pytest.raises(ValueError, match="mu must have"):
        plot_mission(tmp_path / "bad.png", g.lon, g.lat, f.truth(130), np.zeros(10))


def test_the_runners_mission_png_shows_the_final_posterior_cells_and_curves(tmp_path, mission, monkeypatch):
    """`hotspot run` writes mission.png with its four panels, and what its posterior panels draw is
    the fleet's final posterior (the mean's argmax is the reported hotspot) with the last cells."""
    import matplotlib.image as mpimg

    import agents.results.mission_plot as mp
    from agents.plan.config import MissionConfig
    from agents.mission.inprocess import InProcessFleet
    from field.spec import load_field

    s, out = mission
    img = mpimg.imread(out / "mission.png")
    assert img.shape[:2] == (1100, 1400)  # the runner's own picture: four panels, two by two

    cfg = MissionConfig(mission="m-png", robots=3, budget=10, epoch_steps=5, seed=1).validated()
    f = load_field(cfg.field)
    fleet = InProcessFleet(cfg, f)
    summary = fleet.run(curves=True)
    seen = {}
    monkeypatch.setattr(mp, "plot_mission", lambda path, lon, lat, truth, mu, **kw: seen.update(mu=mu, **kw) or path)
    mp.mission_png(tmp_path / "m.png", cfg, f, fleet.reports[0], summary)
    g = f.grid(cfg.grid_n)
    assert g.points[int(np.argmax(seen["mu"]))].tolist() == summary["hotspot"]
    assert seen["generators"] == fleet.reports[0]["cells"]["generators"] and seen["cell_ids"] == [0, 1, 2]
    assert set(seen["curves"]) == {"terminal_regret_pct", "avg_cumulative_regret_pct", "rmse_pct", "distance_pct"}
    assert seen["std"].shape == seen["mu"].shape and seen["detect_times"] == summary["detect_times"]
    assert len(seen["paths"]) == 3


def test_a_view_nobody_watches_builds_no_message():
    """Lazy view: with a sink that wants nothing, the view keeps its bookkeeping (paths, the
    one-posterior rule) but builds and publishes nothing; a sink without `wants` gets everything."""
    from logs.view import FieldInfo, MissionView

    class Sink:
        def __init__(self, want):
            self.want, self.got = want, []

        def wants(self, topic):
            return self.want

        def publish(self, topic, schema, msg, log_time_ns):
            self.got.append(topic)

        def time(self, t_ns):
            pass

    info = FieldInfo("f", {"lon_min": 0.0, "lon_max": 4.0, "lat_min": 0.0, "lat_max": 3.0}, np.arange(5.0),
                     np.arange(4.0), np.zeros((4, 5)), np.array([[1.0, 1.0], [3.0, 2.0]]))
    for want in (False, True):
        sink = Sink(want)
        v = MissionView(sink, info)
        v.start(0)
        v.pose(0, 1, 1.0, 1.0, 0.0)
        v.pose(0, 2, 2.0, 1.0, 0.0)
        v.surface(0, 2, 1, [[1.0, 1.0], [3.0, 2.0]], [0, 1], {"1->0": {"sent": 1, "delivered": 1}})
        assert v.posterior(0, 2, 1, np.zeros((4, 5)), np.ones((4, 5)))
        assert not v.posterior(1, 2, 1, np.zeros((4, 5)), np.ones((4, 5)))  # the rule holds either way
        v.final(2, [1.0, 1.0])
        assert v.paths[0] == [(1.0, 1.0), (2.0, 1.0)] and v.links["1->0"]["sent"] == 1
        if want:
            assert {"/mission/scene", "/mission/truth", "/mission/log", "/robot/0/scene", "/robot/0/location",
                    "/robot/0/log", "/fleet/cells", "/fleet/links", "/fleet/posterior",
                    "/mission/result"} <= set(sink.got)
        else:
            assert sink.got == []
