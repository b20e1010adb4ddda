"""The project's error base and its exit codes (one table), and the one error type of field/.

Every room's error types derive from :class:`HotspotError`, which carries the exit code the CLI
returns for it; the CLI catches the base and maps nothing by name. The base lives here because
field/ is the bottom room: every other room may import it (docs/DESIGN.md), and it imports none.
docs/errors.md is checked against :data:`EXIT_CODES` and the types by tests/test_errors.py.

- :class:`InputError` (exit 2): input the user must fix; the message is one line saying what.
  Also a ValueError, so code that treats ValueError as bad input needs nothing special.
- :class:`EnvironmentFailure` (exit 1, one plain line): not the input's fault and not a bug of
  ours (a mission that does not answer, a fleet that never completes).
- anything else that escapes a command: exit 1, "internal error: <Type>: ..." (a bug, or the
  machine).
"""
from __future__ import annotations

#: every exit code of a `hotspot` command: name -> (code, when); docs/errors.md's first table
EXIT_CODES: dict[str, tuple[int, str]] = {
    "ok": (0, "the command did what it was asked (hotspot run: the mission ran as configured)"),
    "failure": (1, "an internal or environment failure; hotspot run: a mission that lost what it did not plan to"),
    "bad_input": (2, "bad input: a flag, a configuration, a data file, a key file, an endpoint, a recording, "
                     "an --out"),
    "sigint": (130, "interrupted by SIGINT (hotspot run: stopped in order)"),
    "sigterm": (143, "hotspot run stopped by SIGTERM (in order)"),
}


def exit_code(name: str) -> int:
    return EXIT_CODES[name][0]


class HotspotError(Exception):
    """The base of every error the project raises on purpose; `exit_code` is the CLI's."""

    exit_code: int = exit_code("failure")


class InputError(HotspotError, ValueError):
    """Input the user must fix (exit 2); the message is one line that says what and where."""

    exit_code = exit_code("bad_input")


class EnvironmentFailure(HotspotError, RuntimeError):
    """Not the input's fault, not a bug: something outside did not answer or come up (exit 1, one
    plain line, never "internal error")."""

    exit_code = exit_code("failure")


class FieldSpecError(InputError):
    """A field spec or field file that cannot be used; the message is one line."""
