"""One exit-code enum and one error base for every entry point (``fleet ...`` and the agents'
``python -m ...``).

An entry point turns a :class:`FleetError` into one line on stderr (``prog: message``) and
its :attr:`~FleetError.exit_code`; it never shows a traceback for bad input. ``--log-level``
takes one of :data:`LOG_LEVELS` (argparse ``choices``, so a typo exits 2 with the list).
Every process logs the same way (:func:`configure_logging`): one line per record on stderr,
``2026-12-17T20:40:12.250Z LEVEL logger: message`` (UTC, ISO 8601, milliseconds), or one JSON
object per line.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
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


LOG_FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"


class UtcFormatter(logging.Formatter):
    """Timestamps in UTC, ISO 8601 with milliseconds (``1970-01-01T00:00:00.250Z``), whatever
    the machine's time zone: the logs of every process and host line up."""

    def formatTime(self, record: logging.LogRecord, datefmt: str | None = None) -> str:
        stamp = time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(record.created))
        return f"{stamp}.{int(record.msecs):03d}Z"


class JsonFormatter(UtcFormatter):
    """One JSON object per line (time, level, logger, message)."""

    def format(self, record: logging.LogRecord) -> str:
        return json.dumps({"time": self.formatTime(record), "level": record.levelname,
                           "logger": record.name, "message": record.getMessage()})


def configure_logging(level: str | int, as_json: bool = False) -> None:
    """The one logging setup of every entry point (launcher, services, agents): records of
    ``level`` and above on stderr, UTC ISO 8601 stamped (:data:`LOG_FORMAT`), or JSON lines."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(JsonFormatter() if as_json else UtcFormatter(LOG_FORMAT))
    logging.basicConfig(level=level, handlers=[handler])
