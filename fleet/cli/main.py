"""``fleet``: one command, many subcommands.

Each subcommand lives in its own module that exposes ``register(subparsers)``; the module adds
its parser and sets ``func`` (a callable taking the parsed namespace and returning an exit code).
Add a module name to ``SUBCOMMAND_MODULES`` to add a subcommand.

Exit codes: 0 success, 1 the work failed (e.g. a target unreachable is *not* a failure, a
rejected edit is), 2 bad usage or bad input file, 3 the bus or a service could not be reached.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_USAGE = 2
EXIT_UNREACHABLE_SERVICE = 3

SUBCOMMAND_MODULES: tuple[str, ...] = (
    "fleet.operator.plan_cmd",
    "fleet.operator.demo_cmd",
    "fleet.operator.up_cmd",
    "fleet.operator.router_cmd",
    "fleet.operator.mapservice_cmd",
    "fleet.operator.zones_cmd",
    "fleet.operator.coordinator_cmd",
    "fleet.operator.mission_cmd",
    "fleet.security.cli",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="fleet",
        description="Multi-UAV fleet planner: plan around no-fly zones, run the services, "
        "operate the fleet over Zenoh.",
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in SUBCOMMAND_MODULES:
        importlib.import_module(name).register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return EXIT_USAGE
    code: int = args.func(args)
    return code


if __name__ == "__main__":
    sys.exit(main())
