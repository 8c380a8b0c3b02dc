"""The one base class of errors a user can meet and fix: bad input, missing files, refused runs.

The command line prints such an error's message and exits with its ``exit_code``;
anything else is a bug and keeps its traceback. Each subclass also derives from the
built-in exception it refines (``ValueError``, ``FileNotFoundError``, ...), so library
callers can keep catching those.
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable


class UserError(Exception):
    """Something the user gave or did is wrong; the message says what and what to do."""

    exit_code = 2
    """Exit code of the command line for this error."""


class InvalidArgument(UserError, ValueError):
    """An argument or option has a value that cannot be used."""


class RunError(UserError, RuntimeError):
    """An evaluation run cannot start or had to stop; the message says what to do."""


class MissingExtra(UserError, ModuleNotFoundError):
    """An optional dependency is not installed; the message names the extra that brings it."""


class ClusterUnreachable(UserError, ConnectionError):
    """A Ray cluster that was asked for cannot be reached or started."""


class RunInterrupted(RunError):
    """The user interrupted the run (Ctrl-C); finished episodes are kept for ``--resume``."""

    exit_code = 130


def did_you_mean(name: object, choices: Iterable[str], n: int = 1) -> str:
    """`` Did you mean 'x'?`` naming the choices closest to ``name`` (up to ``n``), or '' when none is close."""
    close = difflib.get_close_matches(str(name), list(choices), n=n)
    return f" Did you mean {', '.join(repr(c) for c in close)}?" if close else ""
