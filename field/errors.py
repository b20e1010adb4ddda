"""The one error type of field/: a field spec or field file that cannot be used.

It is a ValueError, so callers that treat ValueError as bad input (the CLI maps it to exit 2)
need nothing special; the message is always one line that names the spec or the file.
"""
from __future__ import annotations


class FieldSpecError(ValueError):
    """A field spec or field file that cannot be used; the message is one line."""
