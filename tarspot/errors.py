"""The user-facing error tree: every error a user can cause, each with its process exit code.

The CLI turns a :class:`TarspotError` into one line on stderr and ``exit_code``; anything else is
a bug (exit 1, traceback with ``-v``).
"""

from __future__ import annotations

EXIT_OK = 0
EXIT_INTERNAL = 1
EXIT_BAD_INPUT = 2
EXIT_DIVERGED = 3
EXIT_INTERRUPTED = 130


class TarspotError(Exception):
    """Base class of errors caused by input, options or environment (not by a bug)."""

    exit_code: int = EXIT_BAD_INPUT


class InputError(TarspotError):
    """A file or option is unusable: missing, unreadable, malformed, out of range."""


class FormatError(InputError):
    """A file's content is not a format tarspot can read (or is damaged beyond use)."""


class MissingDataError(InputError):
    """The input is readable but lacks a stream a step needs (e.g. no position in a log)."""


class NoOverlapError(InputError):
    """Video and log do not overlap in time."""


class SyncError(InputError):
    """A time-alignment method cannot produce an alignment from the data given."""


class OutputExistsError(TarspotError):
    """An output exists and ``--overwrite`` was not given."""


class DependencyError(TarspotError):
    """An optional dependency is needed for this command and is not installed."""


class DivergedError(TarspotError):
    """A simulated flight diverged; what was simulated has been written."""

    exit_code = EXIT_DIVERGED
