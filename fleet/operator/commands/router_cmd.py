"""``fleet router``: an embedded Zenoh router, so a fresh machine needs no other binary.

It is zenoh-python's session in ``router`` mode: it routes, answers nothing itself, and runs
until SIGINT/SIGTERM. ``zenohd`` with ``deploy/router.json5`` is the drop-in for production.
A secured router (mutual TLS, the fleet ACL) is a config written by ``fleet security init``
(``deploy/router-ground.json5``, ``deploy/router-uav.json5``; docs/security.md).
"""

from __future__ import annotations

import argparse
import json
import sys

from fleet.cli.service import BusUnreachable, Service, add_service_arguments, run_service
from fleet.contract.bus import BusError, BusSettings, open_session
from fleet.contract.errors import UsageError

DEFAULT_LISTEN = "tcp/127.0.0.1:7447"


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparsers.add_parser(
        "router",
        help="run an embedded Zenoh router (the hub every fleet process connects to)",
        description="Run a Zenoh router in this process until interrupted. Prints one JSON "
        "line {\"event\": \"ready\", ...} on stdout once listening.",
    )
    parser.add_argument(
        "--listen", action="append", default=[], metavar="ENDPOINT",
        help=f"endpoint to listen on (repeatable; default {DEFAULT_LISTEN} unless the config "
        "file sets one)",
    )
    parser.add_argument(
        "--connect", action="append", default=[], metavar="ENDPOINT",
        help="another router to mesh with (repeatable)",
    )
    parser.add_argument("--zenoh-config", default=None, metavar="FILE",
                        help="Zenoh JSON5 config, e.g. deploy/router.json5")
    parser.add_argument("--tx-threads", type=int, default=None, metavar="N",
                        help="threads of Zenoh's transmit runtime (default Zenoh's, 1); sets "
                        "ZENOH_RUNTIME='(tx: (worker_threads: N))' for this process, in place "
                        "of any ZENOH_RUNTIME it was given")
    add_service_arguments(parser, "WARNING", bus=False)  # its own bus flags: it is the bus
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    return run_service("fleet router", args, serve)


def runtime_setting(tx_threads: int) -> str:
    """The ``ZENOH_RUNTIME`` value (RON) that gives Zenoh's transmit runtime ``tx_threads``
    worker threads; Zenoh reads it once, when the process's first session starts."""
    if not 1 <= tx_threads <= 64:
        raise ValueError(f"--tx-threads {tx_threads}: expected 1..64")
    return f"(tx: (worker_threads: {tx_threads}))"


def serve(svc: Service) -> None:
    import os
    from pathlib import Path

    args = svc.args
    if args.tx_threads is not None:  # before the first session: Zenoh reads it only then
        try:
            os.environ["ZENOH_RUNTIME"] = runtime_setting(args.tx_threads)
        except ValueError as error:
            raise UsageError(str(error)) from None
    listen = tuple(args.listen) or (() if args.zenoh_config else (DEFAULT_LISTEN,))
    settings = BusSettings(
        mode="router", connect=tuple(args.connect), listen=listen,
        config_path=Path(args.zenoh_config) if args.zenoh_config else None,
    )
    try:
        session = open_session(settings)
    except BusError as error:
        raise BusUnreachable(str(error)) from error
    if not listen and settings.config_path is not None:  # report what the config listens on
        import zenoh

        endpoints = json.loads(zenoh.Config.from_file(str(settings.config_path))
                               .get_json("listen/endpoints"))
        listen = tuple(endpoints) if isinstance(endpoints, list) else ()
    with session:
        svc.ready(zid=str(session.zid()), listen=list(listen))
        while not svc.stop.wait(0.5):
            pass


if __name__ == "__main__":
    from fleet.operator.commands.command import run_single

    sys.exit(run_single(register))
