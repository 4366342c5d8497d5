"""Errors that the command line reports as one line with exit code 2.

Everything the user can get wrong (a missing file, a malformed spec, a value out of range) raises
:class:`AllfreqError` or a subclass. The CLI catches it, prints ``allfreq: error: <message>`` and exits
with code 2. Any other exception is a bug and keeps its traceback.
"""

from __future__ import annotations

__all__ = ["AllfreqError", "InputError", "SpecError", "FormatError"]


class AllfreqError(Exception):
    """Base class of user-facing errors (bad input, never a bug).

    ``exit_code`` is what the CLI returns, ``prefix`` what it prints before the message.
    """

    exit_code = 2
    prefix = "allfreq: error: "


class InputError(AllfreqError):
    """A file is missing, unreadable, truncated or holds invalid values."""


class SpecError(AllfreqError, ValueError):
    """A specification (BRDF dict, ``builtin:`` name, CLI value) is malformed or out of range."""


class FormatError(InputError):
    """A file has the wrong format or format version."""
