"""The one start-up of every long-running process: ``run_service``.

The map service, the coordinator, the planner agent, both vehicle agents and the autopilot
emulator start the same way, written once here:

- flags: :func:`add_service_arguments` adds ``--log-level`` (validated, case-insensitive: a typo
  exits 2 with the list) and, for a bus client, the shared bus flags (``--connect``, ``--mode``,
  ``--zenoh-config``, ``--fleet``, ...);
- logging: configured first, the one layout of every process
  (:func:`fleet.contract.errors.configure_logging`);
- signals: SIGINT and SIGTERM set :attr:`Service.stop` (a sync service) or the event an async
  service runs under (:meth:`Service.run_async`);
- errors: a :class:`~fleet.contract.errors.FleetError` (and a bad key name) raised while
  starting or serving is one line on stderr, ``prog: message``, and its exit code; the bus not
  opening is :class:`BusUnreachable` (exit 3); never a traceback for bad input;
- the ready line: one JSON line ``{"event": "ready", ...}`` on stdout (:meth:`Service.ready`),
  printed by the service once it serves.

The service's own ``serve(svc)`` checks its flags first (raise
:class:`~fleet.contract.errors.UsageError`), then opens the bus (:meth:`Service.open_bus`),
so bad input is reported before the bus is tried and nothing was sent.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
from collections.abc import Awaitable, Callable
from contextlib import ExitStack
from typing import TYPE_CHECKING, Any

import zenoh

from fleet.contract.bus import (
    BusError,
    BusSettings,
    add_bus_arguments,
    open_session,
    settings_from_args,
    stop_on_signals,
)
from fleet.contract.errors import (
    LOG_LEVELS,
    ExitCode,
    FleetError,
    UsageError,
    add_log_level_argument,
    configure_logging,
)
from fleet.contract.keys import KeyNameError

if TYPE_CHECKING:  # imported by run_async: the sync services (the per-UAV agents) never load it
    import asyncio


class BusUnreachable(FleetError):
    """The bus session could not be opened (no router answered, a bad Zenoh config)."""

    exit_code = ExitCode.UNREACHABLE


def add_service_arguments(parser: argparse.ArgumentParser, log_level: str = "WARNING", *,
                          bus: bool = True) -> None:
    """``--log-level`` (default ``log_level``) and, for a bus client, the bus flags."""
    add_log_level_argument(parser, log_level)
    if bus:
        add_bus_arguments(parser)


class Service:
    """What a service's ``serve`` gets from :func:`run_service`."""

    def __init__(self, prog: str, args: argparse.Namespace) -> None:
        self.prog = prog
        self.args = args
        #: Set by SIGINT or SIGTERM.
        self.stop = stop_on_signals()
        self._settings: BusSettings | None = None
        self._session: zenoh.Session | None = None
        self._closing = ExitStack()

    @property
    def settings(self) -> BusSettings:
        """The bus settings of the flags (a bad ``--fleet`` name: exit 2)."""
        if self._settings is None:
            self._settings = settings_from_args(self.args)
        return self._settings

    @property
    def fleet(self) -> str:
        return self.settings.fleet

    def open_bus(self) -> zenoh.Session:
        """The session (closed by :func:`run_service` when ``serve`` returns)."""
        if self._session is None:
            try:
                session = open_session(self.settings)
            except BusError as error:
                raise BusUnreachable(str(error)) from error
            self._session = self._closing.enter_context(session)
        return self._session

    def ready(self, **fields: Any) -> None:
        """The ready line on stdout: ``{"event": "ready", **fields}``."""
        print(json.dumps({"event": "ready", **fields}), flush=True)

    def run_async(self, main: Callable[[asyncio.Event], Awaitable[int | None]]) -> int | None:
        """Run an asyncio service to its end: ``main(stop)`` with ``stop`` set by SIGINT or
        SIGTERM (already set if one came while starting)."""
        import asyncio

        async def run() -> int | None:
            stop = asyncio.Event()
            if self.stop.is_set():
                stop.set()
            loop = asyncio.get_running_loop()
            for sig in (signal.SIGINT, signal.SIGTERM):
                loop.add_signal_handler(sig, stop.set)
            return await main(stop)

        return asyncio.run(run())

    def close(self) -> None:
        self._closing.close()
        self._session = None


def run_service(prog: str, args: argparse.Namespace,
                serve: Callable[[Service], int | None]) -> int:
    """Start a service and run ``serve`` to its end; the process's exit code (``serve``
    returning None: 0)."""
    level = str(getattr(args, "log_level", "")).upper()
    if level not in LOG_LEVELS:  # a parser built without add_service_arguments
        print(f"{prog}: --log-level {level!r}: expected one of {', '.join(LOG_LEVELS)}",
              file=sys.stderr)
        return ExitCode.USAGE
    configure_logging(level)
    svc = Service(prog, args)
    try:
        code = serve(svc)
    except KeyNameError as error:
        return _report(prog, UsageError(str(error)))
    except FleetError as error:
        return _report(prog, error)
    finally:
        svc.close()
    return ExitCode.OK if code is None else int(code)


def _report(prog: str, error: FleetError) -> int:
    print(f"{prog}: {error}", file=sys.stderr)
    return int(error.exit_code)
