"""The comms room's errors, by who must act (docs/errors.md has the whole table).

- `CommsInputError` and its subclasses: input the user must fix (a key file, a mission name,
  an endpoint, a Zenoh configuration Zenoh refuses): the CLI prints the one-line message and
  exits 2.
- `MissionUnreachable`: nothing answered where the user pointed us (a configuration query that
  timed out, usually a mistyped `--connect` or a mission that is not running): one line, exit 1.
"""

from __future__ import annotations

from field.errors import EnvironmentFailure, InputError


class CommsInputError(InputError):
    """Bad input for the comms layer; the message is one line that says what to fix."""


class KeyFileError(CommsInputError):
    """A mission key file that is missing, exposed, unreadable or too short."""


class ZenohConfigError(CommsInputError):
    """An endpoint or Zenoh configuration file that Zenoh refuses, or a session it cannot open with it."""


class MissionUnreachable(EnvironmentFailure):
    """No mission answered on the endpoints given (exit 1, one line naming them)."""
