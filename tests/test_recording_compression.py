"""Recordings are chunk-compressed (zstd by default, lz4, none), stay crash-safe (each flushed chunk
whole and CRC-checked), are re-chunked at a clean close, and every reader still reads them."""

import json
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from logs import schemas
from logs.reader import open_recording
from logs.salvage import recover
from logs.writer import McapLog

ROOT = Path(__file__).resolve().parents[1]
CHECKER = ROOT / "tools" / "mcap-check"


def _write(path, compression, steps=40, grids_every=10):
    rng = np.random.default_rng(0)
    lon, lat = np.linspace(0, 10, 60), np.linspace(0, 5, 50)
    mean = np.cumsum(rng.normal(size=(50, 60)), axis=1)  # smooth-ish, as a posterior
    with McapLog(path, compression=compression) as log:
        for t in range(1, steps + 1):
            log.write("/robot/0/step", {"t": t, "pos": [t * 0.1, 1.0], "heading": 0.5}, t)
            if t % grids_every == 0:
                log.write("/robot/0/mean", schemas.grid(lon, lat, mean + t, t), t)
            log.flush()
    return path


def _chunk_compressions(path):
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return {ci.compression for ci in make_reader(f).get_summary().chunk_indexes}


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_each_compression_reads_back_exactly_and_is_rechunked_at_close(tmp_path, compression):
    plain = _write(tmp_path / "plain.mcap", "none")
    f = _write(tmp_path / f"{compression}.mcap", compression)
    got = [(m.topic, m.data) for m in open_recording(f).messages()]
    assert got == [(m.topic, m.data) for m in open_recording(plain).messages()] and len(got) == 44
    assert not list(tmp_path.glob("*.rechunk"))
    if compression != "none":
        assert f.stat().st_size < plain.stat().st_size
        assert _chunk_compressions(f) == {compression}


def test_a_sigkilled_writer_leaves_every_flushed_compressed_chunk(tmp_path):
    f = tmp_path / "killed.mcap"
    code = (f"import sys, os, signal; sys.path.insert(0, {str(ROOT)!r})\n"
            "from logs.writer import McapLog\n"
            f"log = McapLog({str(f)!r})\n"
            "for t in range(1, 31):\n"
            "    log.write('/robot/0/step', {'t': t, 'pad': 'x' * 500}, t)\n"
            "    log.flush()\n"
            "os.kill(os.getpid(), signal.SIGKILL)\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True)
    assert p.returncode == -signal.SIGKILL
    rec = open_recording(f)
    assert not rec.report.complete and rec.report.messages == 30  # every flushed step
    out = recover(f, tmp_path / "recovered.mcap")
    assert out.messages == 30
    assert [json.loads(m.data)["t"] for m in open_recording(tmp_path / "recovered.mcap").messages()] == list(
        range(1, 31))


def test_compressed_files_pass_the_independent_readers(tmp_path):
    files = [_write(tmp_path / f"{c}.mcap", c) for c in ("zstd", "lz4")]
    node = shutil.which("node")
    if node is not None and (CHECKER / "node_modules" / "@mcap" / "core").is_dir():
        run = subprocess.run([node, str(CHECKER / "check.mjs"), *map(str, files)], capture_output=True, text=True,
                             timeout=120)
        assert run.returncode == 0, run.stdout + run.stderr
        assert all(json.loads(line)["ok"] and json.loads(line)["data_crc"] == "ok" for line in run.stdout.splitlines())
    doctor = shutil.which("pymcap-cli") or str(Path(sys.executable).with_name("pymcap-cli"))
    if os.path.exists(doctor):
        for f in files:
            run = subprocess.run([doctor, "doctor", str(f)], capture_output=True, text=True, timeout=120)
            assert run.returncode == 0 and "NO_COMPRESSION" not in run.stdout, run.stdout[-2000:]
