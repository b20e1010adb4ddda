"""docs/configuration.md is generated from the code and covers every key; configuration files
carry a format; bad input (a binary --config, a grid: file that is no npz, starts outside the
box) gets one line and exit 2 before any robot starts."""

import dataclasses
import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from agents.cli import reference as ref
from agents.plan.config import CONFIG_FORMAT, ConfigError, MissionConfig
from comms import faults
from conftest import hotspot_cmd

ROOT = Path(__file__).resolve().parents[1]


def test_docs_configuration_md_is_what_the_code_makes():
    assert (ROOT / "docs" / "configuration.md").read_text() == ref.markdown(), (
        "docs/configuration.md is stale: python -m agents.cli.reference > docs/configuration.md")


def test_every_configuration_and_faults_key_is_documented_and_accepted():
    assert set(ref.MISSION) == {f.name for f in dataclasses.fields(MissionConfig)}
    assert {row[0].split(".")[0].split("[")[0] for row in ref.FAULTS} == set(faults._TOP)
    for row in ref.FAULTS:
        fc = faults.faults_from_dict(ref.fault_example(row[0]))  # each documented key is read as written
        assert fc.to_dict() != faults.FaultConfig().to_dict(), row[0]


def test_config_files_carry_a_format_and_a_newer_one_is_refused_in_one_line():
    cfg = MissionConfig(robots=2, budget=20, mission="m-fmt").validated()
    text = cfg.to_file_json()
    assert json.loads(text)["format"] == CONFIG_FORMAT
    assert MissionConfig.from_json(text) == cfg == MissionConfig.from_json(cfg.to_json())  # without format too
    with pytest.raises(ConfigError, match=r"format 2 was written by a newer hotspot-swarm.*reads format 1") as e:
        MissionConfig.from_json(json.dumps(dict(json.loads(text), format=CONFIG_FORMAT + 1)))
    assert "\n" not in str(e.value)
    with pytest.raises(ConfigError, match=r"unknown configuration key\(s\): 'warp'.*read by that version"):
        MissionConfig.from_json(json.dumps(dict(json.loads(text), warp=9)))


def _one_line_exit_2(p):
    assert p.returncode == 2, p.stderr
    assert p.stderr.startswith("hotspot: error: ") and len(p.stderr.splitlines()) == 1, p.stderr
    return p.stderr


def test_a_binary_config_a_non_npz_grid_and_starts_outside_the_box_exit_2(tmp_path):
    png = tmp_path / "pic.png"
    png.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(range(256)))
    err = _one_line_exit_2(subprocess.run(hotspot_cmd("run", "--config", str(png)), capture_output=True, text=True))
    assert "not a UTF-8 text file" in err
    err = _one_line_exit_2(subprocess.run(hotspot_cmd("run", "--in-process", "--field", f"grid:{png}", "--budget", "5"),
                                          capture_output=True, text=True))
    assert "not a zip of .npy arrays" in err and "allow_pickle" not in err
    obj = tmp_path / "obj.npz"
    np.savez(obj, lon=np.arange(3.0), lat=np.arange(3.0), values=np.array([{"a": 1}] * 9, dtype=object))
    err = _one_line_exit_2(subprocess.run(hotspot_cmd("run", "--in-process", "--field", f"grid:{obj}", "--budget", "5"),
                                          capture_output=True, text=True))
    assert "object arrays" in err and "allow_pickle" not in err
    for extra in (["--in-process"], []):  # in process, and robot processes: refused before any robot starts
        out = tmp_path / f"out{len(extra)}"
        err = _one_line_exit_2(subprocess.run(hotspot_cmd("run", *extra, "--starts", "0,0;1,1", "--robots", "2",
                                                          "--budget", "10", "--out", str(out)),
                                              capture_output=True, text=True))
        assert "--starts: robot 0's start (0, 0) lies outside the field's box" in err
        assert not (out / "robot-0.mcap").exists() and not (out / "summary.json").exists()


def test_config_file_with_flag_overrides_the_flags_win_and_are_recorded(tmp_path):
    base = MissionConfig(robots=2, budget=20, epoch_steps=5, seed=3, mission="m-base",
                         faults={"crash": {"1": 12}}).validated()
    f = tmp_path / "config.json"
    f.write_text(base.to_file_json())
    out = tmp_path / "out"
    p = subprocess.run(hotspot_cmd("run", "--config", str(f), "--in-process", "--seed", "0", "--budget", "12",
                                   "--dropout", "0.2", "--mission", "m-over", "--out", str(out)),
                       capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    got = json.loads((out / "config.json").read_text())
    assert got["seed"] == 0 and got["budget"] == 12 and got["mission"] == "m-over"  # the flags given (a default too)
    assert got["robots"] == 2 and got["epoch_steps"] == 5  # the file's
    assert got["faults"]["crash"] == {"1": 12} and got["faults"]["dropout"]["p"] == 0.2  # the file's faults, and the flag's
    assert json.loads((out / "summary.json").read_text())["config"]["seed"] == 0
