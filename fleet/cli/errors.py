"""One exit-code enum and one error base for every entry point (``fleet ...`` and the agents'
``python -m ...``).

An entry point turns a :class:`FleetError` into one line on stderr (``prog: message``) and
its :attr:`~FleetError.exit_code`; it never shows a traceback for bad input. ``--log-level``
takes one of :data:`LOG_LEVELS` (argparse ``choices``, so a typo exits 2 with the list).
"""

from __future__ import annotations

import argparse
import logging
from enum import IntEnum


class ExitCode(IntEnum):
    OK = 0  # done (a target unreachable is an outcome, not a failure)
    FAILED = 1  # the work failed or was refused (e.g. an edit rejected: nothing changed)
    USAGE = 2  # bad flags or a bad input file
    UNREACHABLE = 3  # the bus, or the service asked, did not answer
    LINK_UNAVAILABLE = 4  # a MAVLink connection could not be opened (the emulated autopilot)
    NO_AUTOPILOT = 5  # no autopilot answered in time, or its connection could not be opened
    CRASH_INJECTED = 70  # a fault injection asked the process to crash (tests)


class FleetError(Exception):
    """Base of every error an entry point reports as one line and an exit code."""

    exit_code: ExitCode = ExitCode.FAILED


class UsageError(FleetError, ValueError):
    """Bad flags or a bad input file (nothing was sent)."""

    exit_code = ExitCode.USAGE


class NoAnswerError(FleetError):
    """Nobody answered in time (the outcome of a request may be unknown)."""

    exit_code = ExitCode.UNREACHABLE


LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL")


def _log_level(text: str) -> str:
    return text.upper()


def add_log_level_argument(parser: argparse.ArgumentParser, default: str = "WARNING") -> None:
    """``--log-level``, validated (case-insensitive) like every other flag."""
    parser.add_argument("--log-level", type=_log_level, choices=LOG_LEVELS, default=default,
                        help=f"log verbosity on stderr (default {default})")


def configure_logging(level: str) -> None:
    logging.basicConfig(level=level, format="%(asctime)s %(name)s %(levelname)s %(message)s")
