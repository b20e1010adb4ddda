"""The command line as a manual promises it: a version, a help text on every flag, one error
prefix, `field show --json`, `layout`, and `replay play --rate` as a speed factor."""

import argparse
import json
import subprocess
from pathlib import Path

from agents import __version__
from agents.cli.main import build_parser, main
from conftest import hotspot_cmd

ROOT = Path(__file__).resolve().parents[1]


def _walk(parser, path=("hotspot",)):
    yield path, parser
    for act in parser._actions:
        if isinstance(act, argparse._SubParsersAction):
            for name, sub in act.choices.items():
                yield from _walk(sub, path + (name,))


def test_every_flag_of_every_subcommand_has_a_help_text():
    missing = []
    for path, parser in _walk(build_parser()):
        for act in parser._actions:
            if isinstance(act, (argparse._HelpAction, argparse._SubParsersAction)):
                continue
            if act.help is argparse.SUPPRESS:  # internal plumbing (the runner's pipe), not for users
                continue
            if not act.help:
                missing.append(f"{' '.join(path)} {'/'.join(act.option_strings) or act.dest}")
    assert not missing, f"flags without help: {missing}"


def test_version_and_one_error_prefix(capsys):
    p = subprocess.run(hotspot_cmd("--version"), capture_output=True, text=True)
    assert p.returncode == 0 and p.stdout.strip() == f"hotspot-swarm {__version__}"
    for argv in (["run", "--robots", "x"], ["replay", "play"], ["nosuch"], ["run", "--budget", "-5"]):
        assert main(argv) == 2 if argv[-1] == "-5" else _exits_2(argv)
        err = capsys.readouterr().err
        assert err.startswith("hotspot: error: ") and len(err.splitlines()) == 1, (argv, err)


def _exits_2(argv) -> bool:
    try:
        main(argv)
    except SystemExit as e:
        return e.code == 2
    return False


def test_field_show_json_and_the_layout_command(tmp_path, capsys):
    assert main(["field", "show", "synthetic", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["box"]["lon"] == [-155.5, -129.5] and abs(d["max"]["value"] - 1.0) < 1e-9 and len(d["hotspots"]) == 4
    out = tmp_path / "layout.json"
    assert main(["layout", "--out", str(out)]) == 0
    assert out.read_text() == (ROOT / "logs" / "data" / "hotspot-layout.json").read_text()
    json.loads(out.read_text())


def test_replay_rate_is_a_speed_factor_and_steps_per_second_its_other_name():
    p = build_parser()
    a = p.parse_args(["replay", "play", "x.mcap"])
    assert a.rate is None and a.steps_per_second is None  # the dispatcher makes it 1 step a second
    assert p.parse_args(["replay", "play", "x.mcap", "--rate", "2"]).rate == 2.0
    assert p.parse_args(["replay", "play", "x.mcap", "--steps-per-second", "10"]).steps_per_second == 10.0
    assert _exits_2(["replay", "play", "x.mcap", "--rate", "2", "--steps-per-second", "3"])
