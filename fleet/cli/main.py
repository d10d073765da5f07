"""``fleet``: one command, many subcommands.

Each subcommand lives in its own module that exposes ``register(subparsers)``; the module adds
its parser and sets ``func`` (a callable taking the parsed namespace and returning an exit code).
Add a module name to ``SUBCOMMAND_MODULES`` to add a subcommand.

Exit codes (:class:`fleet.contract.errors.ExitCode`): 0 success, 1 the work failed (e.g. a target
unreachable is *not* a failure, a rejected edit is), 2 bad usage or bad input file, 3 the bus or
a service could not be reached. A :class:`~fleet.contract.errors.FleetError` from a subcommand
becomes one line on stderr and its exit code.
"""

from __future__ import annotations

import argparse
import importlib
import re
import sys
from collections.abc import Sequence

from fleet.contract.errors import ExitCode, FleetError

EXIT_OK = ExitCode.OK
EXIT_FAILED = ExitCode.FAILED
EXIT_USAGE = ExitCode.USAGE
EXIT_UNREACHABLE_SERVICE = ExitCode.UNREACHABLE

SUBCOMMAND_MODULES: tuple[str, ...] = (
    "fleet.operator.commands.plan_cmd",
    "fleet.operator.commands.demo_cmd",
    "fleet.operator.commands.up_cmd",
    "fleet.operator.commands.router_cmd",
    "fleet.operator.commands.mapservice_cmd",
    "fleet.operator.commands.zones_cmd",
    "fleet.operator.commands.coordinator_cmd",
    "fleet.operator.commands.mission_cmd",
    "fleet.console.commands",  # `fleet console` and `fleet replay`
    "fleet.operator.commands.export_cmd",
    "fleet.operator.commands.schema_cmd",
    "fleet.operator.commands.status_cmd",
    "fleet.operator.commands.security_cmd",
)
DISTRIBUTION = "uav-fleet-planner"
#: The module of each subcommand (``SUBCOMMAND_MODULES`` registers these names and no others;
#: tests/test_cli.py checks it): ``fleet NAME ...`` imports only NAME's module, so a service
#: (``fleet router``, ``fleet map-service``, ``fleet coordinator``) does not pay every other
#: subcommand's imports (OR-Tools, matplotlib, the console) before it starts.
COMMAND_MODULES: dict[str, str] = {
    "plan": "fleet.operator.commands.plan_cmd",
    "replan": "fleet.operator.commands.plan_cmd",
    "demo": "fleet.operator.commands.demo_cmd",
    "up": "fleet.operator.commands.up_cmd",
    "router": "fleet.operator.commands.router_cmd",
    "map-service": "fleet.operator.commands.mapservice_cmd",
    "zones": "fleet.operator.commands.zones_cmd",
    "coordinator": "fleet.operator.commands.coordinator_cmd",
    "mission": "fleet.operator.commands.mission_cmd",
    "console": "fleet.console.commands",
    "replay": "fleet.console.commands",
    "export": "fleet.operator.commands.export_cmd",
    "schema": "fleet.operator.commands.schema_cmd",
    "status": "fleet.operator.commands.status_cmd",
    "security": "fleet.operator.commands.security_cmd",
}


_ROLE = re.compile(r":(?:func|mod|class|meth|attr|data|obj|exc):`(~?)([^`]+)`")


def help_text(doc: str | None) -> str:
    """A module docstring as plain ``--help`` text: no reST markup (``literals``, **bold**,
    :mod:`roles`, literal-block ``::`` markers); the layout (use it with
    ``argparse.RawDescriptionHelpFormatter``) is kept."""
    text = _ROLE.sub(lambda m: m[2].rsplit(".", 1)[-1] if m[1] else m[2], doc or "")
    text = text.replace("``", "").replace("**", "")
    text = re.sub(r"^[ \t]*::[ \t]*$", "", text, flags=re.MULTILINE)  # a lone "::" line
    text = re.sub(r"::$", ":", text, flags=re.MULTILINE)  # "a paragraph ending::"
    return re.sub(r"\n{3,}", "\n\n", text).strip()


def version() -> str:
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as dist_version

    try:
        return dist_version(DISTRIBUTION)
    except PackageNotFoundError:  # run from a source tree that is not installed
        return "unknown (not installed)"


def build_parser(modules: Sequence[str] = SUBCOMMAND_MODULES) -> argparse.ArgumentParser:
    """The ``fleet`` parser with the subcommands of ``modules`` (default: all of them)."""
    parser = argparse.ArgumentParser(
        prog="fleet",
        description="Multi-UAV fleet planner: plan around no-fly zones, run the services, "
        "operate the fleet over Zenoh.",
    )
    parser.add_argument("--version", action="version",
                        version=f"%(prog)s {version()} ({DISTRIBUTION})",
                        help="print the version and exit")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in modules:
        importlib.import_module(name).register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args_in = list(sys.argv[1:] if argv is None else argv)
    # ``fleet NAME ...``: only NAME's module (the same parser for NAME, the same errors);
    # anything else (``fleet``, ``fleet --help``, a typo) gets every subcommand
    module = COMMAND_MODULES.get(args_in[0]) if args_in else None
    parser = build_parser((module,) if module else SUBCOMMAND_MODULES)
    args = parser.parse_args(args_in)
    if not getattr(args, "func", None):
        parser.print_help()
        return EXIT_USAGE
    return run_func(parser.prog, args)


def run_func(prog: str, args: argparse.Namespace) -> int:
    """Run a parsed subcommand; a :class:`FleetError` is one line and its exit code."""
    try:
        code: int = args.func(args)
    except FleetError as error:
        print(f"{prog}: error: {error}", file=sys.stderr)
        return int(error.exit_code)
    return int(code)


if __name__ == "__main__":
    sys.exit(main())
