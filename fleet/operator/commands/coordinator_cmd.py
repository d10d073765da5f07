"""``fleet coordinator``: run the coordinator (shares a fleet mission's targets among UAVs)."""

from __future__ import annotations

import argparse
import json
import sqlite3
import sys
from pathlib import Path

from fleet.cli.errors import add_log_level_argument, configure_logging
from fleet.cli.main import EXIT_OK, EXIT_UNREACHABLE_SERVICE, EXIT_USAGE
from fleet.contract.bus import (
    BusError,
    add_bus_arguments,
    open_session,
    settings_from_args,
    stop_on_signals,
)
from fleet.contract.keys import KeyNameError
from fleet.services.allocation import SearchLimits
from fleet.services.coordinator import DEFAULT_LOST_AFTER_S, DEFAULT_UNREACHABLE_MAX_S
from fleet.services.coordinator_node import CoordinatorNode
from fleet.services.coordinator_store import CoordinatorStore, CoordinatorStoreError


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparsers.add_parser(
        "coordinator",
        help="run the coordinator: share targets among UAVs, re-share when one is lost",
        description="Allocate a fleet mission's targets to the UAVs (obstacle-aware costs, "
        "OR-Tools routing, ranges respected), send each planner agent its mission, and "
        "re-share the unvisited targets when a vehicle is lost, a target is unreachable "
        "for its UAV or new targets arrive. Submit missions with `fleet mission submit`. "
        "Prints one JSON line {\"event\": \"ready\"} on stdout once serving.",
    )
    parser.add_argument("--solve-time-s", type=float, default=1.0,
                        help="solver time limit per (re)allocation (default 1)")
    parser.add_argument("--search", choices=["gls", "greedy"], default="gls",
                        help="guided local search until the time limit (default), or greedy "
                        "descent (stops at a local optimum: fast and deterministic)")
    parser.add_argument("--lost-after-s", type=float, default=DEFAULT_LOST_AFTER_S,
                        help="a vehicle whose liveliness is gone this long is lost and its "
                        f"targets re-shared (default {DEFAULT_LOST_AFTER_S:g})")
    parser.add_argument("--unreachable-max-s", type=float, default=DEFAULT_UNREACHABLE_MAX_S,
                        help="a UAV that was flying when it fell silent with its planner is "
                        "unreachable, not lost, until its remaining endurance (or range) is "
                        "spent; this long when the mission gives neither "
                        f"(default {DEFAULT_UNREACHABLE_MAX_S:g}; docs/links.md)")
    parser.add_argument("--state-db", type=Path, default=None, metavar="PATH",
                        help="keep the coordinator's state (mission, allocation, visited "
                        "targets) in this SQLite file and resume from it on start, so a "
                        "restarted coordinator continues the same mission (default: memory "
                        "only)")
    add_log_level_argument(parser, "INFO")
    add_bus_arguments(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    configure_logging(args.log_level)
    if not (args.solve_time_s > 0 and args.lost_after_s >= 0
            and args.unreachable_max_s >= 0):
        print("fleet coordinator: --solve-time-s must be > 0, --lost-after-s >= 0, "
              "--unreachable-max-s >= 0",
              file=sys.stderr)
        return EXIT_USAGE
    try:
        settings = settings_from_args(args)
    except KeyNameError as error:
        print(f"fleet coordinator: {error}", file=sys.stderr)
        return EXIT_USAGE
    limits = SearchLimits(time_limit_s=args.solve_time_s, metaheuristic=(
        "guided_local_search" if args.search == "gls" else "greedy_descent"))
    try:
        store = None if args.state_db is None else CoordinatorStore(args.state_db,
                                                                      settings.fleet)
    except (OSError, sqlite3.Error, CoordinatorStoreError) as error:
        print(f"fleet coordinator: --state-db {args.state_db}: {error}", file=sys.stderr)
        return EXIT_USAGE
    stop = stop_on_signals()
    try:
        session = open_session(settings)
    except BusError as error:
        print(f"fleet coordinator: {error}", file=sys.stderr)
        return EXIT_UNREACHABLE_SERVICE

    def ready() -> None:
        print(json.dumps({"event": "ready", "fleet": settings.fleet}), flush=True)

    with session:
        CoordinatorNode(session, settings.fleet, limits=limits,
                        lost_after_s=args.lost_after_s,
                        unreachable_max_s=args.unreachable_max_s, store=store
                        ).serve(stop, ready)
    if store is not None:
        store.close()
    return EXIT_OK


if __name__ == "__main__":
    from fleet.operator.commands.command import run_single

    sys.exit(run_single(register))
