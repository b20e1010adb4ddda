"""The recordings' format. The posterior grids are protobuf foxglove.Grid with values rounded to
16 mantissa bits (logs/grid_pb.py): the SDK's bytes decode back to the JSON form exactly, the
rounding error is within its bound, and a real mission's compressed files are at least 2x smaller
than its uncompressed ones with JSON grids, every grid readable, every file passing the
independent readers. Log times are mission time, publish times the wall clock."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from logs import grid_pb, schemas
from logs.reader import open_recording
from logs.writer import encode_json

ROOT = Path(__file__).resolve().parents[1]
CHECKER = ROOT / "tools" / "mcap-check"


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_the_sdks_protobuf_grid_decodes_to_the_json_form_exactly(dtype):
    rng = np.random.default_rng(1)
    lon, lat = np.linspace(-155, -130, 9), np.linspace(9, 35, 6)
    g = schemas.grid(lon, lat, rng.normal(size=(6, 9)), 1_766_000_000_123_456_789, name="std", dtype=dtype)
    assert grid_pb.decode(grid_pb.encode(g)) == g
    assert grid_pb.load("foxglove.Grid", grid_pb.encode(g)) == g
    assert grid_pb.load("foxglove.Grid", json.dumps(g).encode()) == g  # files written as JSON still read


def test_bytes_that_are_not_a_grid_are_refused():
    good = grid_pb.encode(schemas.grid([0, 1], [0, 1], np.zeros((2, 2)), 5))
    for bad in (good[:-3], b"\x0a\xff\xff\xff\xff\xff\xff\xff\xff\xff\xff", b"\x7f", b"\x08\x01"):
        with pytest.raises(ValueError):
            grid_pb.decode(bad)
        assert grid_pb.load("foxglove.Grid", bad) is None
    assert grid_pb.load("hotspot.Step", good) is None


def test_rounding_keeps_16_mantissa_bits_to_nearest():
    rng = np.random.default_rng(2)
    v = (rng.normal(size=20000) * 10.0 ** rng.integers(-30, 30, 20000)).astype(np.float32)
    r = grid_pb.round_mantissa(v)
    rel = np.abs(r.astype(np.float64) - v) / np.abs(v.astype(np.float64))
    assert rel.max() <= 2.0 ** -17 and rel.max() > 2.0 ** -18  # the bound, reached
    assert not np.any(r.view(np.uint32) & np.uint32((1 << 7) - 1))  # the low 7 bits are zero
    assert np.array_equal(grid_pb.round_mantissa(r), r)  # idempotent
    assert np.array_equal(grid_pb.round_mantissa(v, 23), v)
    special = np.array([np.nan, np.inf, -np.inf, 0.0, -0.0], np.float32)
    assert np.array_equal(grid_pb.round_mantissa(special), special, equal_nan=True)


def _mission(out: Path, compression: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "agents.cli", "run", "--in-process", "--robots", "2", "--budget", "20",
           "--epoch-steps", "5", "--iterations", "10", "--seed", "3", "--compression", compression,
           "--json", "--out", str(out)]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def missions(tmp_path_factory):
    base = tmp_path_factory.mktemp("grids")
    runs = {c: _mission(base / c, c) for c in ("none", "zstd")}
    for c, p in runs.items():
        assert p.returncode == 0, (c, p.stderr[-2000:])
    return base


def test_a_compressed_mission_is_at_least_2x_smaller_and_its_grids_read_back(missions):
    size = {c: sum(f.stat().st_size for f in (missions / c).glob("*.mcap")) for c in ("none", "zstd")}
    # the uncompressed files as they were with the grids in JSON (base64): the same records, each
    # grid's payload its JSON form (which the protobuf bytes decode to, exactly)
    json_grids = size["none"] + sum(len(encode_json(grid_pb.decode(m.data))) - len(m.data)
                                    for f in (missions / "none").glob("robot-*.mcap")
                                    for m in open_recording(f).messages() if m.schema_name == "foxglove.Grid")
    assert json_grids >= 2 * size["zstd"] and size["none"] > size["zstd"], (json_grids, size)
    rec = open_recording(missions / "zstd" / "robot-1.mcap")
    assert rec.report.complete
    grids = [m for m in rec.messages(["/robot/1/mean", "/robot/1/std"])]
    assert len(grids) == 2 * 5  # t = 0, 5, 10, 15, 20
    for m in grids:
        g = grid_pb.decode(m.data)
        v = np.frombuffer(__import__("base64").b64decode(g["data"]), "<f4")
        assert g["column_count"] == 130 and v.size == 130 * 130 and np.all(np.isfinite(v))
        assert np.array_equal(grid_pb.round_mantissa(v), v)
    with open(missions / "zstd" / "robot-1.mcap", "rb") as f:
        from mcap.reader import make_reader

        summary = make_reader(f).get_summary()
    by_topic = {ch.topic: (ch.message_encoding, summary.schemas[ch.schema_id]) for ch in summary.channels.values()}
    enc, schema = by_topic["/robot/1/mean"]
    assert enc == "protobuf" and schema.name == "foxglove.Grid" and schema.encoding == "protobuf"
    assert schema.data == grid_pb.schema_data()
    # the compressed and the uncompressed mission recorded the same grids, byte for byte
    plain = [m.data for m in open_recording(missions / "none" / "robot-1.mcap").messages("/robot/1/std")]
    assert [grid_pb.decode(d)["data"] for d in plain] == [grid_pb.decode(m.data)["data"] for m in grids
                                                          if m.topic == "/robot/1/std"]


def test_the_missions_files_pass_the_independent_readers(missions):
    files = sorted((missions / "zstd").glob("*.mcap"))
    node = shutil.which("node")
    if node is not None and (CHECKER / "node_modules" / "@mcap" / "core").is_dir():
        run = subprocess.run([node, str(CHECKER / "check.mjs"), *map(str, files)], capture_output=True, text=True,
                             timeout=120)
        assert run.returncode == 0, run.stdout + run.stderr
    doctor = shutil.which("pymcap-cli") or str(Path(sys.executable).with_name("pymcap-cli"))
    if os.path.exists(doctor):
        for f in files:
            run = subprocess.run([doctor, "doctor", str(f)], capture_output=True, text=True, timeout=120)
            assert run.returncode == 0, run.stdout[-2000:]


def test_log_times_are_mission_time_and_publish_times_the_wall_clock(missions):
    import time

    from mcap.reader import make_reader

    started = time.time_ns() - 3600 * 10**9
    for name in ("robot-0.mcap", "mission.mcap"):
        with open(missions / "zstd" / name, "rb") as f:
            reader = make_reader(f)
            stats = reader.get_summary().statistics
            assert stats.message_start_time == 0 and stats.message_end_time == 20 * 10**9, name  # budget 20
            for schema, channel, m in reader.iter_messages(log_time_order=False):
                assert m.publish_time > started, (name, channel.topic)
                if channel.topic in ("/robot/0/step", "/robot/0/sample", "/robot/0/surface"):
                    assert m.log_time == json.loads(m.data)["t"] * 10**9
    # replay still orders by mission time and reports what the run reported
    from agents.results.export import posterior_arrays
    from logs.mission_record import load_mission

    assert list(posterior_arrays(load_mission(missions / "zstd"))["time"]) == [0, 5, 10, 15, 20]


def test_merge_orders_one_steps_records_across_files_by_publish_time(tmp_path):
    from logs.salvage import merge
    from logs.writer import McapLog

    # two writers at mission time 5 s, their writes interleaved on the wall clock
    for name, walls in (("a.mcap", (100, 300)), ("b.mcap", (200, 400))):
        with McapLog(tmp_path / name) as log:
            for w in walls:
                log.write("/robot/0/step" if name == "a.mcap" else "/robot/1/step", {"t": 5, "w": w}, 5 * 10**9, w)
    merge([tmp_path / "a.mcap", tmp_path / "b.mcap"], tmp_path / "all.mcap")
    got = [json.loads(m.data)["w"] for m in open_recording(tmp_path / "all.mcap").messages()]
    assert got == [100, 200, 300, 400]
    from logs.timeline import raw_timeline

    assert [it.wall_ns for it in raw_timeline([tmp_path / "a.mcap", tmp_path / "b.mcap"])] == [100, 200, 300, 400]
