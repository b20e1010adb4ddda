"""`hotspot`: the command line. Parses, validates, dispatches; the work lives in other modules.

One module per verb (run, robot, router, record, replay, experiment, field, export, layout), each
with `add_parser(sub, command)` and `main(args)`, as ros2bag's verbs are. argparse lives in this
package only: each verb turns its flags into typed options once (agents/plan/options.py; plain
keyword arguments for the verbs of comms/ and logs/), so no module below the CLI reads an argparse
namespace.

Exit codes (BRIEF contract, docs/errors.md; the table is field/errors.py `EXIT_CODES`): every
error the project raises on purpose is a `HotspotError` carrying its exit code (2 for bad input,
`InputError`, with one line on stderr and no traceback; 1 for an environment failure, one plain
line); anything else is 1, also one line naming what failed (`--debug` shows the traceback).
"""

from __future__ import annotations

import argparse
import os
import sys

from agents.system.environment import from_environment

from_environment()  # first, before numpy loads: one BLAS thread, inherited by every child process

from agents.cli import experiment, export, field, layout, record, replay, robot, router, run  # noqa: E402
from agents.cli.args import Parser, track_given  # noqa: E402
from field.errors import HotspotError, InputError, exit_code  # noqa: E402

#: the verbs, in the order `hotspot --help` lists them
VERBS = {"run": run, "robot": robot, "router": router, "record": record, "replay": replay,
         "experiment": experiment, "field": field, "export": export, "layout": layout}


def build_parser() -> argparse.ArgumentParser:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                        help="show the traceback of an error (not recorded anywhere)")
    p = Parser(prog="hotspot", description="Find the hotspot of a field with a fleet of robots over Zenoh.",
               parents=[common])
    from agents import __version__

    p.add_argument("--version", action="version", version=f"hotspot-swarm {__version__}",
                   help="print the version and exit")
    sub = p.add_subparsers(dest="cmd", required=True, parser_class=Parser)

    def command(group, name, **kw):  # every (sub)command takes --debug too
        return group.add_parser(name, parents=[common], **kw)

    for verb in VERBS.values():
        verb.add_parser(sub, command)
    track_given(p)
    return p


def _one_line(e: BaseException) -> str:
    return " ".join(str(e).split()) or type(e).__name__


def main(argv=None) -> int:
    """The `hotspot` command. Called with argv None (the console script, `python -m`) for a
    robot, a recorder or a mission runner, the process ends here with os._exit (`_exit_now`)."""
    code = _main(argv)
    if argv is None and len(sys.argv) > 1 and sys.argv[1] in FAST_EXIT:
        _exit_now(int(code or 0))
    return code


def _main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if args.cmd in ("robot", "record"):  # named at once, before the heavy imports (ps, top, pgrep)
        from comms.lifeline import set_process_name

        set_process_name(f"hotspot-robot{args.id}" if args.cmd == "robot" else "hotspot-record")
    debug = getattr(args, "debug", False)
    try:
        check_outputs(args)
        return VERBS[args.cmd].main(args) or 0
    except HotspotError as e:  # every room's errors: bad input (exit 2) or a known environment failure
        if debug:
            raise
        sys.stderr.write(f"hotspot: {'error: ' if isinstance(e, InputError) else ''}{_one_line(e)}\n")
        return e.exit_code
    except KeyboardInterrupt:
        sys.stderr.write("hotspot: interrupted\n")
        return exit_code("sigint")
    except Exception as e:  # not the user's input: still one line naming what failed, exit 1
        if debug:
            raise
        sys.stderr.write(f"hotspot: internal error: {type(e).__name__}: {_one_line(e)} (--debug for the traceback)\n")
        return exit_code("failure")


def check_outputs(a) -> None:
    """Every --out is checked before any work (agents/mission/outdir.py): a file where a
    directory is wanted, a directory where a file is, a missing or unwritable parent: exit 2.
    Each verb's `OUT` says what its --out names."""
    out = getattr(a, "out", None)
    kind = VERBS[a.cmd].OUT
    if isinstance(kind, dict):
        kind = kind.get(a.replay_cmd)
    if out is None or kind is None:
        return
    from agents.mission.outdir import OutputError, check_out_file

    if kind == "file":
        check_out_file(out)
        return
    from pathlib import Path

    p = Path(out)
    if p.exists() and not p.is_dir():
        raise OutputError(f"--out {p}: exists and is not a directory")
    parent = next((q for q in p.absolute().parents if q.exists()), None)
    if parent is not None and not parent.is_dir():
        raise OutputError(f"--out {p}: {parent} is not a directory")


#: commands whose process ends with os._exit once main() has done its work (see _exit_now); the
#: runner starts its children through the `hotspot` console script, which calls main() with no argv
FAST_EXIT = ("robot", "record", "run")


def _exit_now(code: int) -> None:
    """End a robot, recorder or runner process without the interpreter's teardown: by the time
    main() returns, every file is closed and every Zenoh session closed, and what remains is
    finalising modules, which with numba loaded costs about 0.5 s of CPU per process (measured:
    docs/notes/fleet-speed-and-scale.md), paid by every robot of a fleet at once, on the fleet's
    critical path (the runner reaps the robots before it writes the summary)."""
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a pipe whose reader has gone
            pass
    os._exit(code)


if __name__ == "__main__":
    sys.exit(main())
