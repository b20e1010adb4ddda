"""logs/: McapLog writing, tolerant reading, recover/merge, info, and independent readers."""

from __future__ import annotations

import base64
import json
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from logs import schemas
from logs.info import format_info, info
from logs.reader import RecordingError, open_recording, read_messages
from logs.salvage import copy_into, merge, recover
from logs.writer import McapLog

ROOT = Path(__file__).resolve().parents[1]
CHECKER = ROOT / "tools" / "mcap-check"


def _step(t: int) -> dict:
    return {"t": t, "epoch": t // 5, "pos": [-150.0 + 0.1 * t, 10.0 + 0.2 * t], "heading": 0.1 * t,
            "measurement": 0.01 * t, "true_value": 0.011 * t, "action": t % 5,
            "planner": {"iterations": 50, "best": [t, t + 1]},
            "hyper": {"signal_std": 0.251, "lengthscales": [5.04, 5.04], "noise_std": 0.05},
            "x_hat": [-135.6, 29.0]}


def _sample(rid: int, seq: int, t: int) -> dict:
    return {"origin": rid, "seq": seq, "t": t, "lon": -150.0 + t, "lat": 10.0 + t,
            "value": 0.5 + seq, "true_value": 0.4 + seq}


def _envelope(sender: int, ctr: int, t: int) -> bytes:
    # a wire envelope with deliberately non-canonical spacing: it must be recorded byte for byte
    return (f'{{"type": "data","v":1,"mission":"m-1","sender":{sender},"inc":0,'
            f'"ctr":{ctr},"t":{t},"body":{{"samples":[]}}}}').encode()


def _write_mission(path, steps=30, compression=None) -> list[tuple[str, int, bytes]]:
    """A small robot log; returns what was written as (topic, log_time, bytes) in order."""
    written = []
    with McapLog(path, compression=compression) as log:
        log.metadata("mission", {"name": "m-1", "seed": 7})
        log.write("/mission/config", {"robots": 2, "seed": 7, "mission": "m-1"}, 1_000)
        written.append(("/mission/config", 1_000, None))
        for t in range(1, steps + 1):
            now = 1_000 + 1_000_000 * t
            for topic, obj in [("/robot/0/step", _step(t)), ("/robot/0/sample", _sample(0, t - 1, t)),
                               ("/robot/0/tx/data", _envelope(0, t, t))]:
                log.write(topic, obj, now)
                written.append((topic, now, obj if isinstance(obj, bytes) else None))
            log.flush()
    return written


def _messages(path):
    return [(m.topic, m.log_time_ns, m.data) for m in read_messages(path)]


# ----------------------------------------------------------------------------- writing and reading
def test_roundtrip_with_mcap_reader_and_ours(tmp_path):
    p = tmp_path / "a.mcap"
    written = _write_mission(p)
    with open(p, "rb") as f:
        theirs = [(c.topic, m.log_time, m.data, s.name) for s, c, m in
                  make_reader(f, validate_crcs=True).iter_messages(log_time_order=True)]
    ours = list(read_messages(p))
    assert [(m.topic, m.log_time_ns, m.data, m.schema_name) for m in ours] == theirs
    assert [(t, lt) for t, lt, _ in written] == [(m.topic, m.log_time_ns) for m in ours]
    for (topic, _, raw), m in zip(written, ours):
        if raw is not None:
            assert m.data == raw  # the exact bytes, not a re-encoding
        else:
            assert b" " not in m.data and isinstance(json.loads(m.data), dict)  # compact JSON
    rec = open_recording(p)
    assert rec.report.complete and rec.report.error is None and rec.report.lost_bytes == 0
    assert rec.report.messages == len(written)
    assert rec.channels["/robot/0/step"] == ("hotspot.Step", 30)
    assert rec.channels["/robot/0/tx/data"] == (schemas.ENVELOPE_NAME, 30)
    assert rec.metadata == {"mission": {"name": "m-1", "seed": "7"}}
    assert (rec.start_ns, rec.end_ns) == (written[0][1], written[-1][1])
    assert [m.topic for m in rec.messages(["/robot/0/sample"])] == ["/robot/0/sample"] * 30


def test_channels_cached_and_checked(tmp_path):
    with McapLog(tmp_path / "c.mcap") as log:
        a = log.channel("/robot/3/step")
        assert log.channel("/robot/3/step") == a
        assert log.channel("/robot/3/sample") != a
        with pytest.raises(ValueError, match="registered with schema"):
            log.channel("/robot/3/step", "other.Schema", {"type": "object"})
        with pytest.raises(ValueError, match="no schema for topic"):
            log.write("/not/a/topic", {}, 1)
        custom = log.channel("/custom", "my.Schema", {"type": "object"})
        log.write("/custom", {"x": np.float64(1.5), "v": np.arange(3), "bad": [float("nan"), np.inf]}, 5)
    with pytest.raises(ValueError, match="closed"):
        log.write("/custom", {}, 6)
    assert custom != a
    (m,) = read_messages(tmp_path / "c.mcap", "/custom")
    assert json.loads(m.data) == {"x": 1.5, "v": [0, 1, 2], "bad": [None, None]}
    assert m.schema_name == "my.Schema"


def test_schemas_validate_what_the_project_writes():
    jsonschema = pytest.importorskip("jsonschema")
    for schema in (schemas.STEP, schemas.SURFACE, schemas.SAMPLE, schemas.EVENT, schemas.MISSION_CONFIG,
                   schemas.MISSION_FIELD, schemas.MISSION_FINAL, schemas.ROBOT_FINAL, schemas.LOCATION_FIX,
                   schemas.GRID, schemas.LOG):
        jsonschema.Draft202012Validator.check_schema(schema)
    check = lambda topic, obj: jsonschema.validate(obj, schemas.for_topic(topic)[1])  # noqa: E731
    check("/robot/2/step", _step(3))
    check("/robot/2/sample", _sample(2, 0, 1))
    check("/robot/2/event", {"t": 4, "kind": "drop", "peer": 1, "reason": "dropout 0.3"})
    check("/robot/2/surface", {"epoch": 1, "t": 10, "generators": [[-150, 10], [-140, 20]], "owner": 1,
                               "centroid": [-141, 21], "positions": {"0": [-150, 10], "1": [-140, 20]},
                               "gp": {"n": 20, "mean_max": 0.8, "std_mean": 0.1}})
    lon, lat = np.linspace(-155.5, -129.5, 5), np.linspace(9, 35, 4)
    values = np.arange(20.0).reshape(4, 5)
    g = schemas.grid(lon, lat, values, 3_500_000_001)
    check("/robot/2/mean", g)
    check("/robot/2/location", schemas.location_fix(-140.0, 20.0, 7, "robot2"))
    check("/robot/2/log", schemas.log_line("surfaced", 9, level="WARNING"))
    with pytest.raises(jsonschema.ValidationError):
        check("/robot/2/sample", {**_sample(2, 0, 1), "seq": -1})
    assert g["timestamp"] == {"sec": 3, "nsec": 500_000_001}
    back = np.frombuffer(base64.b64decode(g["data"]), "<f4").reshape(4, 5)
    assert np.array_equal(back, values) and g["row_stride"] == 20 and g["column_count"] == 5
    exact = schemas.grid(lon, lat, values / 3, 0, dtype="float64")
    assert np.array_equal(np.frombuffer(base64.b64decode(exact["data"]), "<f8").reshape(4, 5), values / 3)
    assert g["pose"]["position"]["x"] == pytest.approx(lon[0] - (lon[1] - lon[0]) / 2)
    with pytest.raises(ValueError, match="shape"):
        schemas.grid(lon, lat, values.T, 0)
    assert schemas.for_topic("hotspot/m-1/data/2")[0] == schemas.ENVELOPE_NAME
    assert schemas.for_topic("replay/hotspot/m-1/event/-1")[0] == schemas.ENVELOPE_NAME
    assert schemas.for_topic("hotspot/m-1/rogue key.ü")[0] == schemas.ENVELOPE_NAME  # never refused
    assert schemas.for_topic("/robot/1/tx/data")[1] == schemas.ENVELOPE_SCHEMA


# ----------------------------------------------------------------------------- crash safety
CHILD = r"""
import sys
from logs.writer import McapLog
log = McapLog(sys.argv[1])
for t in range(1, 1_000_000):
    now = 1_000_000 * t
    log.write("/robot/1/step", {"t": t, "pos": [-150.0, 10.0], "pad": "x" * (t % 700)}, now)
    log.write("/robot/1/sample", {"origin": 1, "seq": t - 1, "t": t, "lon": -150.0, "lat": 10.0,
                                  "value": t / 7, "true_value": t / 8}, now)
    log.write("/robot/1/tx/data", b'{"type":"data","sender":1,"t":%d}' % t, now)
    log.flush()
    print(t, flush=True)
"""


def test_sigkill_after_flush_loses_nothing(tmp_path):
    p = tmp_path / "robot-1.mcap"
    k = 60
    child = subprocess.Popen([sys.executable, "-c", CHILD, str(p)], stdout=subprocess.PIPE, cwd=ROOT)
    try:
        for line in child.stdout:
            if int(line) == k:
                break
        child.send_signal(signal.SIGKILL)  # the child is writing step k+1 or later by now
    finally:
        child.kill()
        child.wait()
        child.stdout.close()
    assert child.returncode == -signal.SIGKILL
    rec = open_recording(p)
    assert not rec.report.complete and rec.report.error
    samples = [json.loads(m.data) for m in rec.messages("/robot/1/sample")]
    steps = [json.loads(m.data)["t"] for m in rec.messages("/robot/1/step")]
    m = len(samples)
    assert m >= k
    assert [s["seq"] for s in samples] == list(range(m))
    assert [s["value"] for s in samples] == [(s + 1) / 7 for s in range(m)]
    assert steps == list(range(1, m + 1))  # a step's records are flushed together or not at all
    out = tmp_path / "recovered.mcap"
    report = recover(p, out)
    assert report == rec.report
    with open(out, "rb") as f:
        got = [(c.topic, mm.data) for _, c, mm in make_reader(f, validate_crcs=True).iter_messages()]
    assert got == [(x.topic, x.data) for x in rec.messages()]
    assert open_recording(out).report.complete


def test_restart_continues_a_killed_log(tmp_path):
    old = tmp_path / "old.mcap"
    _write_mission(old, steps=10)
    data = old.read_bytes()
    old.write_bytes(data[: len(data) - 150])  # killed: summary and footer missing, last chunk cut
    new = tmp_path / "new.mcap"
    with McapLog(new) as log:
        report = copy_into(log, old)
        log.write("/robot/0/event", {"t": 11, "kind": "restart", "reason": "test"}, 10**12)
    before = open_recording(old)
    after = open_recording(new)
    assert after.report.complete and not report.complete
    assert after.report.messages == before.report.messages + 1
    assert after.metadata == before.metadata
    assert [m.data for m in after.messages()][:-1] == [m.data for m in before.messages()]


def _cuts(size):
    return sorted(set(range(0, size, 41)) | set(range(max(0, size - 300), size + 1)) | set(range(12)))


def test_truncation_at_many_cut_points(tmp_path):
    src = tmp_path / "full.mcap"
    _write_mission(src, steps=12)
    data = src.read_bytes()
    full = _messages(src)
    cut_file = tmp_path / "cut.mcap"
    last = 0
    for cut in _cuts(len(data)):
        cut_file.write_bytes(data[:cut])
        if cut < 8:
            with pytest.raises(RecordingError):
                open_recording(cut_file)
            continue
        rec = open_recording(cut_file)
        got = _messages(cut_file)
        assert got == full[: len(got)], cut  # a prefix: nothing invented, nothing skipped
        assert len(got) >= last and rec.report.messages == len(got)
        assert rec.report.complete == (cut == len(data))
        assert rec.report.lost_bytes <= len(data) - 8
        last = len(got)
    assert last == len(full)


@pytest.mark.parametrize("compression", [None, "zstd"])
def test_random_corruption_never_escapes_recording_error(tmp_path, compression):
    src = tmp_path / "full.mcap"
    _write_mission(src, steps=12, compression=compression)
    data = src.read_bytes()
    full = _messages(src)
    rng = np.random.default_rng(5)
    bad = tmp_path / "bad.mcap"
    outcomes = set()
    for trial in range(150):
        d = bytearray(data)
        for pos in rng.integers(0, len(d), size=rng.integers(1, 4)):
            d[pos] = (d[pos] + rng.integers(1, 256)) % 256  # a real change
        bad.write_bytes(bytes(d))
        try:
            rec = open_recording(bad)
            got = _messages(bad)
        except RecordingError as e:
            assert "\n" not in str(e)
            outcomes.add("error")
            continue
        assert got == full[: len(got)], trial
        if rec.report.complete:
            assert got == full
        outcomes.add("complete" if rec.report.complete else "partial")
    assert "partial" in outcomes


def test_not_mcap_files(tmp_path):
    cases = {"empty": b"", "text": b"hello world, this is not an mcap file\n", "short": b"\x89MC"}
    for name, content in cases.items():
        (tmp_path / name).write_bytes(content)
        with pytest.raises(RecordingError) as e:
            open_recording(tmp_path / name)
        assert "\n" not in str(e.value)
    for path in (tmp_path / "missing.mcap", tmp_path):
        with pytest.raises(RecordingError):
            info(path)
    assert issubclass(RecordingError, ValueError)


# ----------------------------------------------------------------------------- recover and merge
def test_recover_and_merge(tmp_path):
    a, b = tmp_path / "robot-0.mcap", tmp_path / "mission.mcap"
    _write_mission(a, steps=8)
    with McapLog(b) as log:
        log.metadata("mission", {"name": "m-1", "seed": 7})  # the same record as a's: kept once
        log.metadata("recorder", {"endpoint": "tcp/127.0.0.1:7447"})
        for t in range(1, 9):
            log.write("hotspot/m-1/data/0", _envelope(0, t, t), 1_000 + 1_000_000 * t + 1)
            log.write("/robot/0/sample", _sample(0, 100 + t, t), 1_000 + 1_000_000 * t - 1)
            log.flush()
    with pytest.raises(ValueError):
        recover(a, a)
    out = tmp_path / "merged.mcap"
    reports = merge([a, b], out)
    assert all(r.complete for r in reports)
    rec = open_recording(out)
    times = [m.log_time_ns for m in rec.messages()]
    assert times == sorted(times)
    assert rec.report.messages == open_recording(a).report.messages + open_recording(b).report.messages
    assert rec.channels["/robot/0/sample"] == ("hotspot.Sample", 16)  # one channel for both inputs
    assert set(rec.metadata) == {"mission", "recorder"}
    with open(out, "rb") as f:
        summary = make_reader(f).get_summary()
    assert len([c for c in summary.channels.values() if c.topic == "/robot/0/sample"]) == 1
    assert len(summary.metadata_indexes) == 2


# ----------------------------------------------------------------------------- info
def test_info_counts_links(tmp_path):
    rng = np.random.default_rng(3)
    n, epochs = 3, 6
    expect = {f"{i}->{j}": dict.fromkeys(("sent", "delivered", "dropped", "late", "repaired"), 0)
              for i in range(n) for j in range(n) if i != j}
    p = tmp_path / "merged.mcap"
    now = 1_000
    with McapLog(p) as log:
        log.write("/mission/config", {"robots": n, "seed": 1}, now)
        for e in range(1, epochs + 1):
            for i in range(n):
                now += 1
                log.write(f"/robot/{i}/tx/data", _envelope(i, e, 10 * e), now)  # not what links count
                for j in range(n):
                    if j == i:
                        continue
                    link = expect[f"{i}->{j}"]
                    log.write(f"/robot/{j}/rx/data", _envelope(i, e, 10 * e), now)
                    link["sent"] += 1
                    fate = rng.choice(["deliver", "drop", "partition", "late"])
                    if fate == "deliver":
                        link["delivered"] += 1
                    else:
                        log.write(f"/robot/{j}/event", {"t": 10 * e, "kind": str(fate), "peer": i,
                                                        "detail": {"reason": "test"}}, now)
                        link["late" if fate == "late" else "dropped"] += 1
                    if rng.random() < 0.4:
                        k = int(rng.integers(1, 5))
                        ev = ({"t": 10 * e, "kind": "repair", "peer": i, "count": k} if rng.random() < 0.5 else
                              {"t": 10 * e, "kind": "repair", "detail": {"samples": k, "link": [i, j]}})
                        log.write(f"/robot/{j}/event", ev, now)
                        link["repaired"] += k
                log.write(f"/robot/{i}/event", {"t": 10 * e, "kind": "barrier_timeout", "peer": None}, now)
    d = info(p)
    assert d["links"] == expect
    assert d["robots"] == list(range(n))
    assert d["message_count"] == sum(c["count"] for c in d["channels"].values())
    assert d["channels"]["/robot/0/tx/data"] == {"count": epochs, "schema": schemas.ENVELOPE_NAME}
    assert d["complete"] and d["lost"] == {"bytes": 0, "error": None}
    assert d["duration_s"] == pytest.approx((now - 1_000) / 1e9)
    assert json.loads(json.dumps(d)) == d
    text = format_info(d)
    assert all(t in text for t in d["channels"]) and "1->2" in text

    # the recorder's file alone: sent from the key expressions, outcomes from event envelopes
    q = tmp_path / "mission.mcap"
    with McapLog(q) as log:
        log.write("/mission/config", {"robots": 3, "seed": 1}, 0)
        for t in range(1, 5):
            log.write("hotspot/m-1/data/1", _envelope(1, t, t), t)
        log.write("hotspot/m-1/event/2", json.dumps(
            {"type": "event", "sender": 2, "body": {"kind": "drop", "link": [1, 2], "epoch": 1}}).encode(), 9)
    d = info(q)
    assert d["robots"] == [1, 2] and d["foreign_ids"] == []
    assert d["links"]["1->0"] == {"sent": 4, "delivered": 4, "dropped": 0, "late": 0, "repaired": 0}
    assert d["links"]["1->2"] == {"sent": 4, "delivered": 3, "dropped": 1, "late": 0, "repaired": 0}

    # a rogue peer publishing under an id outside the configured fleet is not counted as a robot
    with McapLog(q) as log:
        log.write("/mission/config", {"robots": 3, "seed": 1}, 0)
        log.write("hotspot/m-1/data/1", _envelope(1, 1, 1), 1)
        log.write("hotspot/m-1/data/99", _envelope(99, 1, 1), 2)
        log.write("hotspot/m-1/event/99", json.dumps(
            {"type": "event", "sender": 99, "body": {"kind": "drop", "link": [99, 2], "epoch": 1}}).encode(), 3)
    d = info(q)
    assert d["robots"] == [1] and d["foreign_ids"] == [99]
    assert set(d["links"]) == {"1->0", "1->2"}
    assert "Not robots: 99" in format_info(d)


# ----------------------------------------------------------------------------- independent readers
def _files_for_checkers(tmp_path) -> dict[Path, int]:
    plain, packed, cut, rec = (tmp_path / n for n in ("plain.mcap", "zstd.mcap", "cut.mcap", "recovered.mcap"))
    _write_mission(plain, steps=10)
    _write_mission(packed, steps=10, compression="zstd")
    data = plain.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    recover(cut, rec)
    merged = tmp_path / "merged.mcap"
    merge([plain, rec], merged)
    return {f: open_recording(f).report.messages for f in (plain, packed, rec, merged)}


def test_node_mcap_checker_accepts_our_files(tmp_path):
    node = shutil.which("node")
    if node is None:
        pytest.skip("node is not installed")
    if not (CHECKER / "node_modules" / "@mcap" / "core").is_dir():
        pytest.skip("tools/mcap-check/node_modules missing: run `npm ci` in tools/mcap-check")
    files = _files_for_checkers(tmp_path)
    run = subprocess.run([node, str(CHECKER / "check.mjs"), *map(str, files)], capture_output=True,
                         text=True, timeout=120)
    assert run.returncode == 0, run.stdout + run.stderr
    lines = [json.loads(line) for line in run.stdout.splitlines()]
    assert [(Path(d["file"]), d["ok"], d["messages"]) for d in lines] == [(f, True, n) for f, n in files.items()]
    assert all(d["data_crc"] == "ok" for d in lines)

    bad = tmp_path / "bad.mcap"
    d = bytearray(next(iter(files)).read_bytes())
    d[200] ^= 0xFF  # inside the first chunk's data
    bad.write_bytes(bytes(d))
    run = subprocess.run([node, str(CHECKER / "check.mjs"), str(bad)], capture_output=True, text=True, timeout=120)
    assert run.returncode == 1
    assert json.loads(run.stdout)["ok"] is False


def test_pymcap_cli_doctor_accepts_our_files(tmp_path):
    exe = shutil.which("pymcap-cli") or str(Path(sys.executable).with_name("pymcap-cli"))
    if not os.access(exe, os.X_OK):
        pytest.skip("pymcap-cli is not installed")
    files = _files_for_checkers(tmp_path)
    runs = {f: subprocess.Popen([exe, "doctor", str(f), "--format", "jsonl"], stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True) for f in files}
    for f, run in runs.items():
        out, err = run.communicate(timeout=120)
        found = [json.loads(line) for line in out.splitlines() if line.startswith("{")]
        errors = [x for x in found if x.get("severity") == "error"]
        assert run.returncode == 0 and not errors, (f, errors, err[-500:])
        (summary,) = [x for x in found if x.get("type") == "summary"]
        assert summary["messages"] == files[f] and summary["complete"] is True


def test_numerics_name_the_blas_kernel_and_the_overrides():
    """logs.provenance.numerics: which BLAS library and kernel, numpy SIMD levels and overriding
    environment variables made a recording's numbers; as a Metadata record, every value a string."""
    import os

    from logs import provenance

    n = provenance.numerics()
    assert n["blas"] and all(b.get("architecture") and b.get("version") for b in n["blas"]), n["blas"]
    # the test session sets OPENBLAS_NUM_THREADS (tests/conftest.py), so this is not empty
    assert n["env"] == {k: os.environ[k] for k in provenance.NUMERICS_ENV if k in os.environ} != {}
    assert "baseline" in n["numpy_simd"] and n["machine"]
    rec = provenance.numerics_record()
    assert set(rec) == set(n) and all(isinstance(v, str) for v in rec.values())
    assert json.loads(rec["blas"]) == n["blas"] and rec["machine"] == n["machine"]


def test_robot_logs_write_the_field_record_encoded_once(tmp_path):
    """Every robot log of a fleet carries the same /mission/field bytes, encoded once per field
    object, grid and kernel: exactly encode_json(field_record(...))."""
    from agents.gp.hyper import Hyper
    from agents.plan.config import MissionConfig
    from field.spec import load_field
    from logs import robotlog
    from logs.writer import encode_json

    cfg = MissionConfig(robots=2, budget=5, grid_n=40, mission="m-field").validated()
    h1, h2 = Hyper(0.25, (5.0, 5.0), 0.05), Hyper(0.3, (4.0, 5.0), 0.05)
    syn, gp0 = load_field("synthetic"), load_field("gp:0")
    cases = [(syn, h1), (syn, h1), (syn, h2), (gp0, h2)]
    for i, (fld, h) in enumerate(cases):
        log = robotlog.RobotLog(tmp_path / f"r{i}.mcap", i % 2, cfg, fld, h)
        log.close()
    got = []
    for i, (fld, h) in enumerate(cases):
        recs = [m for m in read_messages(tmp_path / f"r{i}.mcap") if m.topic == "/mission/field"]
        assert len(recs) == 1
        assert recs[0].data == encode_json(robotlog.field_record(fld, 40, h))
        got.append(recs[0].data)
    assert got[0] == got[1] and got[1] != got[2] and got[2] != got[3]
