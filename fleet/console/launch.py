"""``fleet up``'s console: ``fleet console`` as one more supervised child of the run.

The launcher's router endpoint is known only once the run has started, so the console is
started on the run's first tick (by then the router and the map service are up), on a free
loopback port (or ``--console-port``) with a fresh token; its URL is printed on stderr once the
console accepts connections (a URL printed before that was refused when opened at once: CI saw
it). ``--no-console`` skips it. If the page's assets are not installed (no ``npm ci`` yet), the run
goes on without a console and says why.
"""

from __future__ import annotations

import argparse
import socket
import sys
from collections.abc import Callable
from typing import Any

Tick = Callable[[Any], None]


def add_console_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--no-console", action="store_true",
                        help="do not start the operator console (the browser page)")
    parser.add_argument("--console-port", type=int, default=0, metavar="PORT",
                        help="the console's port on 127.0.0.1 (default: a free one)")


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
        return port


def with_console(args: argparse.Namespace, on_tick: Tick) -> Tick:
    """``on_tick``, which also starts the console (once) unless ``--no-console``."""
    if getattr(args, "no_console", False):  # `fleet demo` has no such flag: console on
        return on_tick
    started = [False]
    pending: list[str] = []

    def tick(run: Any) -> None:
        if not started[0] and run.endpoint:
            started[0] = True
            address = start_console(run, getattr(args, "console_port", 0))
            if address is not None:
                pending.append(address)
        if pending and accepts(pending[0]):
            print(f"fleet console: {pending.pop()}", file=sys.stderr, flush=True)
        on_tick(run)

    return tick


def accepts(address: str) -> bool:
    """Whether the console at ``address`` (``http://127.0.0.1:PORT/...``) accepts a connection."""
    port = int(address.split("://", 1)[1].split("/", 1)[0].rsplit(":", 1)[1])
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=0.05):
            return True
    except OSError:
        return False


def start_console(run: Any, port: int = 0) -> str | None:
    """Start the console as the run's supervised child ``console``; its URL (None if the
    page's assets are missing). The URL is printed by the tick once the console listens."""
    from fleet.console.server import ConsoleSetupError, check_web_assets, new_token, url

    try:
        check_web_assets()
    except ConsoleSetupError as error:
        print(f"fleet console not started: {error}", file=sys.stderr, flush=True)
        return None
    port = port or _free_port()
    token = new_token()
    run.sup.start("console", run.sup.python_module(
        "fleet.cli.main", "console", *run.operator_bus_args(),
        "--port", str(port), "--token", token))
    return url("127.0.0.1", port, token)
