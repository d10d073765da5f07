"""Run one ``fleet`` subcommand on its own: ``python -m fleet.operator.commands.<name>_cmd ARGS``.

Same parser, same exit codes as ``fleet <name> ARGS``, without importing the other
subcommands (handy for services started by a launcher or a test).
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Sequence

from fleet.cli.main import EXIT_USAGE, run_func

Register = Callable[["argparse._SubParsersAction[argparse.ArgumentParser]"], None]


def run_single(register: Register, argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="fleet")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    register(subparsers)
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return EXIT_USAGE
    return run_func(parser.prog, args)
