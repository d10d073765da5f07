"""``fleet up``'s console: ``fleet console`` as one more supervised child of the run.

The launcher's router endpoint is known only once the run has started, so the console is
started as soon as the map service answers (the run's first tick), on ``--console-port`` or a
port the console binds itself (port 0: no race with another process for a port picked here),
with a fresh token. The console prints its URL once its socket listens; the launcher copies that
line from the console's log to its own stderr (again after a restart, if the port changed), so
the URL printed always accepts connections — a URL printed before the console listened was
refused when opened at once (CI saw it). ``--console-tiles URL`` gives the console its tile
layer (``fleet console --tiles``; default: the offline map). ``--no-console`` skips it. If
the page's assets are not installed (no ``npm ci`` yet), the run goes on without a console and
says why.
"""

from __future__ import annotations

import argparse
import re
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

Tick = Callable[[Any], None]

URL_LINE = re.compile(r"^fleet console: (http://\S+)$", re.MULTILINE)


def add_console_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--no-console", action="store_true",
                        help="do not start the operator console (the browser page)")
    parser.add_argument("--console-port", type=int, default=0, metavar="PORT",
                        help="the console's port on 127.0.0.1 (default: a free one)")
    parser.add_argument("--console-tiles", default=None, metavar="URL",
                        help="tile URL template ({z}/{x}/{y}) for the console's map "
                             "(default: the offline map)")


class ConsoleUrl:
    """The newest URL the console printed in its log (``None`` until it listens)."""

    def __init__(self, log: Path) -> None:
        self.log = log
        self.printed: str | None = None

    def newest(self) -> str | None:
        try:
            text = self.log.read_text(errors="replace")
        except OSError:
            return None
        found = URL_LINE.findall(text)
        return found[-1] if found else None

    def announce(self) -> None:
        address = self.newest()
        if address is not None and address != self.printed:
            self.printed = address
            print(f"fleet console: {address}", file=sys.stderr, flush=True)


def with_console(args: argparse.Namespace, on_tick: Tick) -> Tick:
    """``on_tick``, which also starts the console (once) unless ``--no-console``, and prints
    its URL once it listens."""
    if getattr(args, "no_console", False):  # `fleet demo` has no such flag: console on
        return on_tick
    started = [False]
    watching: list[ConsoleUrl] = []

    def tick(run: Any) -> None:
        if not started[0] and run.endpoint:
            started[0] = True
            watch = start_console(run, getattr(args, "console_port", 0),
                                  getattr(args, "console_tiles", None))
            if watch is not None:
                watching.append(watch)
        for watch in watching:
            watch.announce()
        on_tick(run)

    return tick


def console_argv(bus_args: list[str], port: int, token: str,
                 tiles: str | None = None) -> list[str]:
    """``fleet console``'s arguments for the run's console."""
    return ["console", *bus_args, "--port", str(port), "--token", token,
            *(["--tiles", tiles] if tiles else [])]


def start_console(run: Any, port: int = 0, tiles: str | None = None) -> ConsoleUrl | None:
    """Start the console as the run's supervised child ``console``; a watcher of the URL it
    prints (None if the page's assets are missing). ``tiles``: its tile URL template."""
    from fleet.console.server import ConsoleSetupError, check_web_assets, new_token

    try:
        check_web_assets()
    except ConsoleSetupError as error:
        print(f"fleet console not started: {error}", file=sys.stderr, flush=True)
        return None
    log = run.sup.log_dir / "console.log"
    log.unlink(missing_ok=True)  # a run directory used before: not its old URL
    run.sup.start("console", run.sup.python_module(
        "fleet.cli.main", *console_argv(run.operator_bus_args(), port, new_token(),
                                        tiles)))
    return ConsoleUrl(log)
