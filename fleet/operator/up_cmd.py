"""``fleet up``: launch a whole fleet locally and watch it fly.

::

    fleet up [--scenario FILE|NAME] [--uavs N] [--time-scale K] [--run-dir DIR]
             [--timeout-s S] [--json] [--plot FIG.png] [--vehicle sim|mavsdk]
             [--no-coordinator] [--no-restart NAME ...]

Starts an embedded Zenoh router on a free loopback port, the map service, the coordinator, and
for every UAV a planner agent and a simulated vehicle, **each its own process**; submits the
scenario's targets to the coordinator, which shares them among the UAVs and re-shares them
if a UAV is lost (``--no-coordinator``: the simple split of ``fleet_scenario`` instead),
plays the scenario's timed zone events, restarts any process that crashes (except those named
by ``--no-restart``: a lost UAV), shows a live table (state, targets done, repairs per UAV),
writes logs per process into the run directory, and stops everything cleanly at the end or on
Ctrl-C (SIGTERM, then SIGKILL, by PID: no orphans). The summary (missions completed, targets
visited, repairs and their latency, zone incursions found by an independent check) is printed,
or with ``--json`` printed as JSON; it is also written to ``RUN_DIR/summary.json``.

Exit codes: 0 every mission completed with no incursion; 1 otherwise (incomplete, incursion);
2 bad usage or a bad scenario.
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.live import Live
from rich.table import Table

from fleet.cli.main import EXIT_FAILED, EXIT_OK, EXIT_USAGE
from fleet.operator.fleet_run import FleetRun
from fleet.operator.fleet_scenario import resolve_fleet_scenario
from fleet.operator.scenario import ScenarioError

DEFAULT_FLEET_SCENARIO = "city"


def add_fleet_arguments(parser: argparse.ArgumentParser, *, default_scale: float) -> None:
    parser.add_argument("--scenario", default=DEFAULT_FLEET_SCENARIO,
                        help="fleet scenario file, or a bundled name (default: city)")
    parser.add_argument("--uavs", type=int, default=None, metavar="N",
                        help="number of UAVs (default: the scenario's)")
    parser.add_argument("--time-scale", type=float, default=default_scale, metavar="K",
                        help=f"simulated seconds per wall second (default {default_scale:g})")
    parser.add_argument("--run-dir", type=Path, default=Path("out/run"),
                        help="logs, journals and the summary go here (default out/run)")
    parser.add_argument("--timeout-s", type=float, default=600.0,
                        help="stop after this many wall seconds (default 600)")
    parser.add_argument("--fleet", default="demo", help="fleet name on the bus (default demo)")
    parser.add_argument("--vehicle", choices=["sim", "mavsdk"], default="sim")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    parser.add_argument("--plot", type=Path, default=None, metavar="FIG.png",
                        help="draw the flown tracks, zones and targets")
    parser.add_argument("--no-live", action="store_true", help="no live table")
    parser.add_argument("--no-coordinator", action="store_true",
                        help="no coordinator: the launcher splits the targets by the simple rule")
    parser.add_argument("--insecure", action="store_true",
                        help="plain TCP, no credentials, no ACL (the default is mutual TLS with "
                        "a throwaway CA in RUN_DIR/security and the fleet ACL: docs/security.md)")
    parser.add_argument("--no-restart", action="append", default=[], metavar="NAME",
                        help="do not restart this process when it dies, e.g. vehicle-uav2 "
                        "(a lost UAV; repeatable)")


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparsers.add_parser(
        "up", help="launch a local fleet: router, map service, planners, vehicles",
        description=__doc__.split("::")[0].strip(),
    )
    add_fleet_arguments(parser, default_scale=1.0)
    parser.set_defaults(func=cmd_up)


def live_table(run: FleetRun) -> Table:
    elapsed = time.monotonic() - run.t0 if run.t0 == run.t0 else 0.0
    table = Table(title=f"fleet {run.fleet} — {run.sc.name}, x{run.time_scale:g}, "
                  f"{elapsed * run.time_scale:6.1f} s simulated")
    for col in ("UAV", "state", "targets", "repairs", "path rev", "restarts"):
        table.add_column(col)
    for v in run.views.values():
        restarts = sum(c.restarts for name, c in run.sup.children.items()
                       if name.endswith(f"-{v.id}"))
        done = len(v.targets_done & set(v.assigned))
        table.add_row(v.id, "complete" if v.complete else v.state, f"{done}/{len(v.assigned)}",
                      str(v.repairs), str(v.path_revision % 100000), str(restarts))
    return table


def run_fleet(args: argparse.Namespace) -> tuple[int, dict[str, Any] | None]:
    try:
        scenario = resolve_fleet_scenario(args.scenario)
    except ScenarioError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USAGE, None
    if args.uavs is not None and args.uavs < 1:
        print("error: --uavs must be >= 1", file=sys.stderr)
        return EXIT_USAGE, None
    if not args.time_scale > 0:
        print("error: --time-scale must be > 0", file=sys.stderr)
        return EXIT_USAGE, None
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr)
    run = FleetRun(scenario, args.run_dir, n_uavs=args.uavs, time_scale=args.time_scale,
                   fleet=args.fleet, vehicle=args.vehicle,
                   coordinator=not getattr(args, "no_coordinator", False),
                   no_restart=tuple(getattr(args, "no_restart", ())),
                   secure=not getattr(args, "insecure", False))
    stop = threading.Event()

    def terminate(_signum: int, _frame: object) -> None:
        raise KeyboardInterrupt  # SIGTERM: the same clean stop as Ctrl-C

    signal.signal(signal.SIGTERM, terminate)
    console = Console(stderr=True)
    live_on = not args.no_live and console.is_terminal
    try:
        if live_on:
            with Live(live_table(run), console=console, refresh_per_second=4) as live:
                summary = run.run(stop, args.timeout_s, lambda r: live.update(live_table(r)))
        else:
            summary = run.run(stop, args.timeout_s, _progress_lines(console))
    except KeyboardInterrupt:
        stop.set()
        print("interrupted: stopped every process", file=sys.stderr)
        return EXIT_FAILED, None
    if args.plot is not None:
        from fleet.operator.fleet_plot import plot_run

        plot_run(run, args.plot)
        summary["files"] = {"figure": str(args.plot)}
    ok = summary["missions_completed"] == summary["uavs"] and summary["incursions"] == 0
    return (EXIT_OK if ok else EXIT_FAILED), summary


def _progress_lines(console: Console) -> Any:
    last = [0.0]

    def tick(run: FleetRun) -> None:
        now = time.monotonic()
        if now - last[0] >= 2.0:
            last[0] = now
            done = sum(len(v.targets_done & set(v.assigned)) for v in run.views.values())
            total = sum(len(v.assigned) for v in run.views.values())
            complete = sum(v.complete for v in run.views.values())
            console.print(f"[fleet] {complete}/{len(run.views)} missions complete, "
                          f"{done}/{total} targets, "
                          f"{sum(v.repairs for v in run.views.values())} repairs")

    return tick


def print_summary(summary: dict[str, Any], as_json: bool) -> None:
    if as_json:
        print(json.dumps(summary, indent=2))
        return
    lat = summary["repair_latency_ms"]
    print(f"{summary['scenario']}: {summary['missions_completed']}/{summary['uavs']} missions "
          f"completed, {summary['targets_visited']}/{summary['targets_assigned']} targets "
          f"visited in {summary['wall_s']} s (x{summary['time_scale']:g})")
    print(f"  repairs: {summary['repairs']}, edit -> repaired path latency p50 {lat['p50']} ms, "
          f"max {lat['max']} ms ({lat['n']} repairs measured)")
    print(f"  zone events: {len(summary['zone_events'])}, zone incursions: "
          f"{summary['incursions']}, restarts: {summary['restarts'] or 'none'}")
    if summary["unreachable"]:
        print(f"  unreachable targets: {', '.join(summary['unreachable'])}")
    for name, path in summary.get("files", {}).items():
        print(f"  {name}: {path}")
    print(f"  logs and journals: {summary['run_dir']}")


def cmd_up(args: argparse.Namespace) -> int:
    code, summary = run_fleet(args)
    if summary is not None:
        print_summary(summary, args.json)
    return code
