"""``fleet coordinator``: run the coordinator (shares a fleet mission's targets among UAVs)."""

from __future__ import annotations

import argparse
import sqlite3
import sys
from pathlib import Path

from fleet.cli.service import Service, add_service_arguments, run_service
from fleet.contract.errors import UsageError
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
    add_service_arguments(parser, "INFO")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    return run_service("fleet coordinator", args, serve)


def serve(svc: Service) -> None:
    args = svc.args
    if not (args.solve_time_s > 0 and args.lost_after_s >= 0
            and args.unreachable_max_s >= 0):
        raise UsageError("--solve-time-s must be > 0, --lost-after-s >= 0, "
                         "--unreachable-max-s >= 0")
    fleet = svc.fleet
    limits = SearchLimits(time_limit_s=args.solve_time_s, metaheuristic=(
        "guided_local_search" if args.search == "gls" else "greedy_descent"))
    try:
        store = None if args.state_db is None else CoordinatorStore(args.state_db, fleet)
    except (OSError, sqlite3.Error, CoordinatorStoreError) as error:
        raise UsageError(f"--state-db {args.state_db}: {error}") from None
    try:
        CoordinatorNode(svc.open_bus(), fleet, limits=limits,
                        lost_after_s=args.lost_after_s,
                        unreachable_max_s=args.unreachable_max_s, store=store
                        ).serve(svc.stop, lambda: svc.ready(fleet=fleet))
    finally:
        if store is not None:
            store.close()


if __name__ == "__main__":
    from fleet.operator.commands.command import run_single

    sys.exit(run_single(register))
