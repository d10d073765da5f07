"""``fleet console`` (the live fleet in the browser) and ``fleet replay RUN_DIR`` (a recorded run).

::

    fleet console [--host 127.0.0.1] [--port 8765] [--token T] [--operator NAME]
                  [--tiles URL] [bus flags: --connect, --fleet, ...]
    fleet replay RUN_DIR [--host 127.0.0.1] [--port 8765] [--token T] [--tiles URL]

Both serve one page and print its URL with a login token on their first stdout line
(``fleet console: http://127.0.0.1:8765/?token=...``). The map is offline by default: the
operating area and the zones on a plain background; ``--tiles`` adds a tile layer from the
operator's own tile server (``https://tiles.example/{z}/{x}/{y}.png``). ``--port 0`` picks a
free port. Edits made on the page carry ``console:<operator>:`` in their request id, which the
map service records in its journal. Exit codes: 0 stopped by Ctrl-C/SIGTERM, 2 bad usage or run
directory, 3 the bus could not be opened.
"""

from __future__ import annotations

import argparse
import asyncio
import getpass
import logging
import signal
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from fleet.cli.main import EXIT_OK, EXIT_UNREACHABLE_SERVICE, EXIT_USAGE
from fleet.contract import keys
from fleet.contract.bus import BusError, add_bus_arguments, open_session, settings_from_args
from fleet.security.identity import operator_name

# The web server (aiohttp) is imported only when a console runs: every `fleet` command builds
# this parser, and importing aiohttp took 0.5-1.9 s here (a loaded 2-core machine).
if TYPE_CHECKING:
    from fleet.console.server import Source

DEFAULT_PORT = 8765
DEFAULT_FLUSH_MS = 100.0


def _web_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--host", default="127.0.0.1",
                        help="address to bind (default 127.0.0.1: this machine only)")
    parser.add_argument("--port", type=int, default=DEFAULT_PORT,
                        help=f"TCP port (default {DEFAULT_PORT}; 0 picks a free one)")
    parser.add_argument("--token", default=None,
                        help="login token (default: a new random one, printed in the URL)")
    parser.add_argument("--tiles", default=None, metavar="URL",
                        help="optional tile URL template ({z}/{x}/{y}); default: offline map")
    parser.add_argument("--flush-ms", type=float, default=DEFAULT_FLUSH_MS,
                        help="how often batched updates are pushed to the page (default 100)")


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    doc = (__doc__ or "").split("::")[0].strip()
    console = subparsers.add_parser("console", help="the operator console in the browser",
                                    description=doc)
    _web_arguments(console)
    console.add_argument("--operator", default=None,
                         help="your name in the journal (default: the login name)")
    add_bus_arguments(console)
    console.set_defaults(func=cmd_console)
    replay = subparsers.add_parser("replay", help="a recorded run in the browser, with a "
                                   "time slider", description=doc)
    replay.add_argument("run_dir", type=Path, metavar="RUN_DIR",
                        help="a run directory written by `fleet up` (e.g. out/run)")
    _web_arguments(replay)
    replay.set_defaults(func=cmd_replay)


def _operator_name(given: str | None) -> str:
    name = given
    if name is None:
        try:
            name = getpass.getuser()
        except (KeyError, OSError):
            name = "operator"
    keys.check_chunk(name)
    return name


def _serve(source: Source, args: argparse.Namespace) -> int:
    from fleet.console.server import (
        ConsoleServer,
        ConsoleSetupError,
        bind_socket,
        check_web_assets,
        new_token,
        url,
    )

    try:
        check_web_assets()
        sock = bind_socket(args.host, args.port)
    except (ConsoleSetupError, OSError) as error:
        print(f"error: {error}", file=sys.stderr)
        return EXIT_USAGE
    token = args.token or new_token()
    port = sock.getsockname()[1]
    server = ConsoleServer(source, token, flush_s=max(args.flush_ms, 1.0) / 1e3)
    print(f"fleet console: {url(args.host, port, token)}", flush=True)

    async def main() -> None:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for signum in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(signum, stop.set)
        await server.serve(sock, stop)

    asyncio.run(main())
    return EXIT_OK


def cmd_console(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr)
    try:
        operator = _operator_name(args.operator)
        settings = settings_from_args(args)
    except keys.KeyNameError as error:
        print(f"error: {error}", file=sys.stderr)
        return EXIT_USAGE
    try:
        session = open_session(settings)
    except BusError as error:
        print(f"error: {error}", file=sys.stderr)
        return EXIT_UNREACHABLE_SERVICE
    from fleet.console.live import LiveFeed, LiveSource
    from fleet.console.state import ConsoleState

    with session:
        feed = LiveFeed(session, settings.fleet, ConsoleState(), operator,
                        credential_operator=operator_name(settings.config_path)).start()
        try:
            return _serve(LiveSource(feed, args.tiles), args)
        finally:
            feed.close()


def cmd_replay(args: argparse.Namespace) -> int:
    from fleet.console.replay import ReplaySource, RunDirError, load_run

    logging.basicConfig(level=logging.WARNING, stream=sys.stderr)
    try:
        recording = load_run(args.run_dir)
    except RunDirError as error:
        print(f"error: {error}", file=sys.stderr)
        return EXIT_USAGE
    return _serve(ReplaySource(recording, args.tiles), args)
