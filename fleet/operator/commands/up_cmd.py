"""``fleet up``: launch a whole fleet locally and watch it fly.

::

    fleet up [--scenario FILE|NAME] [--uavs N] [--time-scale K] [--run-dir DIR]
             [--listen ENDPOINT] [--timeout-s S] [--json] [--plot FIG.png]
             [--vehicle sim|mavsdk] [--no-coordinator] [--no-restart NAME ...]
             [--no-console] [--console-port P] [--console-tiles URL]

Starts an embedded Zenoh router listening on ``--listen`` (default ``$FLEET_LISTEN``, else
``tcp/127.0.0.1:7447``, the Zenoh default, so that ``fleet zones``, ``fleet status`` and
``fleet mission`` in any other terminal find it with no flag; it also writes
``RUN_DIR/endpoint`` and ``RUN_DIR/fleet``), the
map service, the coordinator, and for every UAV a planner agent and a simulated vehicle, **each
its own process**; submits the scenario's targets to the coordinator, which shares them among
the UAVs and re-shares them if a UAV is lost (``--no-coordinator``: the simple split of
``fleet_scenario`` instead), plays the scenario's timed zone events, restarts any process that
crashes (except those named by ``--no-restart``: a lost UAV), shows a live table, writes logs
per process into the run directory, and stops everything at the end or on SIGINT (Ctrl-C),
SIGTERM or SIGHUP (a lost terminal): SIGTERM, then SIGKILL, by PID; children also die with the
launcher if it is killed. The summary (missions completed, targets visited per id, repairs and
their latency, every zone that applied and who made it, zone incursions found by an independent
check against the map service's journal) is printed, or with ``--json`` printed as JSON, and
written to ``RUN_DIR/summary.json`` — also when the run was stopped by a signal.
It also starts the operator console (``fleet console``) and prints its URL on stderr
(``--no-console`` to skip).

Exit codes: 0 every mission completed with no incursion; 1 otherwise (incomplete, incursion,
stopped early); 2 bad usage or a bad scenario; 3 the endpoint to listen on is taken.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.live import Live
from rich.table import Table

from fleet.cli.main import (
    EXIT_FAILED,
    EXIT_OK,
    EXIT_UNREACHABLE_SERVICE,
    EXIT_USAGE,
    help_text,
)
from fleet.console.launch import add_console_arguments, with_console
from fleet.contract.endpoint import DEFAULT_ENDPOINT, DEFAULT_FLEET_NAME, ENV_FLEET, ENV_LISTEN
from fleet.contract.errors import JsonFormatter as _JsonFormatter  # noqa: F401 (tests use them)
from fleet.contract.errors import UtcFormatter as _UtcFormatter  # noqa: F401
from fleet.contract.errors import configure_logging
from fleet.operator.launch.launcher import AGENT_NICE, EndpointInUse, FleetRun, listen_address
from fleet.operator.scenarios.fleet_scenario import FleetScenario, resolve_fleet_scenario
from fleet.operator.scenarios.scenario import ScenarioError

DEFAULT_FLEET_SCENARIO = "city"
#: The signals that stop a run cleanly (summary and figure written, every child stopped).
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


def add_fleet_arguments(parser: argparse.ArgumentParser, *, default_scale: float,
                        default_listen: str | None = DEFAULT_ENDPOINT) -> None:
    listen_default = default_listen or "a free loopback port"
    default_listen = os.environ.get(ENV_LISTEN) or default_listen
    parser.add_argument("--scenario", default=DEFAULT_FLEET_SCENARIO,
                        help="fleet scenario file, or a bundled name (default: city)")
    parser.add_argument("--uavs", type=int, default=None, metavar="N",
                        help="number of UAVs (default: the scenario's)")
    parser.add_argument("--time-scale", type=float, default=default_scale, metavar="K",
                        help=f"simulated seconds per wall second (default {default_scale:g})")
    parser.add_argument("--run-dir", type=Path, default=Path("out/run"), metavar="DIR",
                        help="logs, journals and the summary go here (default out/run)")
    parser.add_argument("--listen", default=default_listen, metavar="ENDPOINT",
                        help=f"where the fleet's router listens (default ${ENV_LISTEN}, else "
                        f"{listen_default}); clients find it there or through RUN_DIR/endpoint")
    parser.add_argument("--timeout-s", type=float, default=600.0, metavar="S",
                        help="stop after this many wall seconds (default 600)")
    parser.add_argument("--fleet", default=None, metavar="NAME",
                        help=f"fleet name on the bus (default ${ENV_FLEET}, else "
                        f"{DEFAULT_FLEET_NAME})")
    parser.add_argument("--vehicle", choices=["sim", "mavsdk"], default="sim",
                        help="sim: simulated vehicles; mavsdk: one PX4 per UAV on UDP "
                        "14540 + i (see docs/px4.md); default sim")
    parser.add_argument("--agent-nice", type=int, default=AGENT_NICE, metavar="K",
                        help="run the planner and vehicle agents K steps nicer (os.nice) than "
                        "the router, map service and coordinator, so that on a saturated "
                        f"machine the services get the CPU first; 0..19 (default {AGENT_NICE})")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    parser.add_argument("--log-json", action="store_true",
                        help="the launcher's log lines on stderr as JSON objects")
    parser.add_argument("--plot", type=Path, default=None, metavar="FIG.png",
                        help="draw the flown tracks, zones and targets")
    parser.add_argument("--lonlat", action="store_true",
                        help="draw the --plot figure in lon/lat degrees (default: local metres)")
    parser.add_argument("--no-live", action="store_true",
                        help="no live table (progress lines every 2 s instead)")
    parser.add_argument("--no-coordinator", action="store_true",
                        help="no coordinator: the launcher splits the targets by the simple rule")
    parser.add_argument("--insecure", action="store_true",
                        help="plain TCP, no credentials, no ACL (the default is mutual TLS with "
                        "a throwaway CA in RUN_DIR/security and the fleet ACL: docs/security.md)")
    parser.add_argument("--no-deconfliction", action="store_true",
                        help="planners publish no intent and ignore the other UAVs (a baseline: "
                        "the report still measures the separation flown against the minima)")
    parser.add_argument("--no-restart", action="append", default=[], metavar="NAME",
                        help="do not restart this process when it dies, e.g. vehicle-uav2 "
                        "(a lost UAV; repeatable)")
    add_console_arguments(parser)  # --no-console, --console-port, --console-tiles


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparsers.add_parser(
        "up", help="launch a local fleet: router, map service, planners, vehicles",
        description=help_text(__doc__), formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_fleet_arguments(parser, default_scale=1.0)
    parser.set_defaults(func=cmd_up)


def live_table(run: FleetRun) -> Table:
    elapsed = time.monotonic() - run.t0 if run.t0 == run.t0 else 0.0
    table = Table(title=f"fleet {run.fleet} — {run.sc.name}, x{run.time_scale:g}, "
                  f"{elapsed * run.time_scale:6.1f} s simulated")
    for col in ("UAV", "state", "targets", "repairs", "paths (map rev)", "restarts"):
        table.add_column(col)
    for v in run.views.values():
        restarts = sum(c.restarts for name, c in run.sup.children.items()
                       if name.endswith(f"-{v.id}"))
        done = len(v.targets_done & set(v.assigned))
        table.add_row(v.id, "complete" if v.complete else v.state, f"{done}/{len(v.assigned)}",
                      str(v.repairs), f"{v.paths} (r{v.map_revision})" if v.paths else "-",
                      str(restarts))
    return table


def check_args(args: argparse.Namespace) -> tuple[int, FleetScenario | None]:
    """Refuse bad flags (exit 2) and a taken endpoint (exit 3) before anything starts."""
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
    if not 0 <= getattr(args, "agent_nice", 0) <= 19:
        print("error: --agent-nice must be 0..19", file=sys.stderr)
        return EXIT_USAGE, None
    try:
        if args.listen is not None:
            listen_address(args.listen)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USAGE, None
    except EndpointInUse as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_UNREACHABLE_SERVICE, None
    return EXIT_OK, scenario


def run_fleet(args: argparse.Namespace) -> tuple[int, dict[str, Any] | None]:
    code, scenario = check_args(args)
    if scenario is None:
        return code, None
    fleet = args.fleet or os.environ.get(ENV_FLEET) or DEFAULT_FLEET_NAME
    setup_logging(getattr(args, "log_json", False))
    run = FleetRun(scenario, args.run_dir, n_uavs=args.uavs, time_scale=args.time_scale,
                   fleet=fleet, vehicle=args.vehicle,
                   coordinator=not getattr(args, "no_coordinator", False),
                   no_restart=tuple(getattr(args, "no_restart", ())), listen=args.listen,
                   agent_nice=getattr(args, "agent_nice", AGENT_NICE),
                   secure=not getattr(args, "insecure", False),
                   planner_args=("--no-separation",) if getattr(args, "no_deconfliction", False)
                   else ())
    stop = threading.Event()
    install_stop_signals(stop, run)
    console = Console(stderr=True)
    live_on = not args.no_live and console.is_terminal
    try:
        if live_on:
            with Live(live_table(run), console=console, refresh_per_second=4) as live:
                summary = run.run(stop, args.timeout_s,
                                  with_console(args, lambda r: live.update(live_table(r))))
        else:
            summary = run.run(stop, args.timeout_s, with_console(args, _progress_lines(console)))
    except EndpointInUse as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_UNREACHABLE_SERVICE, None
    except KeyboardInterrupt:  # a second stop signal: no summary, but every process stopped
        print("SIGINT twice: stopped every process, no summary", file=sys.stderr)
        return EXIT_FAILED, None
    if run.stopped_by:
        print(f"{run.stopped_by}: stopped every process", file=sys.stderr)
    if args.plot is not None:
        from fleet.operator.figures.fleet_plot import plot_run

        plot_run(run, args.plot, lonlat=getattr(args, "lonlat", False))  # fleet demo: none
        summary["files"] = {"figure": str(args.plot)}
        (args.run_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return exit_code(summary, run.stopped_by), summary


def exit_code(summary: dict[str, Any], stopped_by: str) -> int:
    """0 only when every mission completed, no incursion and no loss of separation was found
    and no signal stopped the run; else 1. A loss of separation fails the run like a zone
    incursion (pads closer than the minimum are refused with the scenario, so only flown
    conflicts count)."""
    losses = summary.get("separation", {}).get("losses_of_separation", [])
    ok = (summary["missions_completed"] == summary["uavs"] and summary["incursions"] == 0
          and not losses and not stopped_by)
    return EXIT_OK if ok else EXIT_FAILED


def install_stop_signals(stop: threading.Event, run: FleetRun) -> None:
    """SIGINT, SIGTERM and SIGHUP all stop the run cleanly; a second Ctrl-C stops at once
    (repeated SIGTERM or SIGHUP, e.g. from a closing terminal, do not cut the summary short)."""

    def handler(signum: int, _frame: object) -> None:
        if stop.is_set():
            if signum == signal.SIGINT:
                raise KeyboardInterrupt
            return
        run.stopped_by = signal.Signals(signum).name
        stop.set()

    for sig in STOP_SIGNALS:
        signal.signal(sig, handler)


def setup_logging(as_json: bool = False) -> None:
    """The launcher's log lines: UTC ISO 8601 timestamps; ``as_json``: JSON lines (the setup
    every process shares, :func:`fleet.contract.errors.configure_logging`)."""
    configure_logging(logging.WARNING, as_json)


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
                          f"{sum(v.repairs for v in run.views.values())} repairs",
                          markup=False, highlight=False)

    return tick


def print_summary(summary: dict[str, Any], as_json: bool) -> None:
    if as_json:
        print(json.dumps(summary, indent=2))
        return
    lat = summary["repair_latency_ms"]
    print(f"{summary['scenario']}: {summary['missions_completed']}/{summary['uavs']} missions "
          f"completed, {summary['targets_visited']}/{summary['targets_assigned']} targets "
          f"visited in {summary['wall_s']} s (x{summary['time_scale']:g})")
    if lat["n"]:
        print(f"  repairs: {summary['repairs']}, edit -> repaired path latency p50 "
              f"{lat['p50']} ms, max {lat['max']} ms ({lat['n']} repairs measured)")
    else:
        print(f"  repairs: {summary['repairs']}, no edit -> repaired path latency measured")
    if summary["double_visits"]:
        print("  visited twice: " + ", ".join(f"{t} ({' and '.join(u)})" for t, u in
                                               summary["double_visits"].items()))
    zones = summary["zones"]
    operator = summary["operator_zones"]
    print(f"  zones: {len(zones)} applied ({len(summary['zone_events'])} scenario events"
          + (f", from operators: {', '.join(operator)}" if operator else "") + ")")
    print(f"  zone incursions: {summary['incursions']}, restarts: "
          f"{summary['restarts'] or 'none'}")
    sep = summary.get("separation")
    if sep:
        print("  " + separation_line(sep))
        if sep.get("conformance"):
            print("  " + conformance_line(sep["conformance"]))
    if summary["stopped_by"]:
        print(f"  stopped early by {summary['stopped_by']}")
    if summary["unreachable"]:
        print(f"  unreachable targets: {', '.join(summary['unreachable'])}")
    for name, path in summary.get("files", {}).items():
        print(f"  {name}: {path}")
    print(f"  logs and journals: {summary['run_dir']}")


def separation_line(sep: dict[str, Any]) -> str:
    """One line: conflicts found / resolved (how) / left, and the closest pair flown."""
    how = ", ".join(f"{n} by {m}" for m, n in sep["resolutions"].items()) or "none needed"
    flown = sep["min_separation_flown"]
    closest = min(flown.items(), key=lambda kv: kv[1]["distance_m"], default=None)
    near = (f"closest pair flown {closest[0]} at {closest[1]['distance_m']} m "
            f"(horizontal within {sep['minima']['vertical_m']:g} m: "
            f"{closest[1]['horizontal_m'] if closest[1]['horizontal_m'] is not None else '-'} m)"
            if closest else "no pair airborne together")
    return (f"separation: {sep['conflicts_found']} conflicts found, resolved: {how}; "
            f"unresolved: {len(sep['unresolved'])}; losses of separation: "
            f"{len(sep['losses_of_separation'])}; {near}")


def conformance_line(conf: dict[str, Any]) -> str:
    """One line: the worst deviation of a flown track from its last intent, per measure."""
    rows = {u: c for u, c in conf.items() if c}
    if not rows:
        return "intent conformance: no track flown under an intent"
    off = max(rows, key=lambda u: rows[u]["horizontal_m"])
    late = max(rows, key=lambda u: rows[u]["time_s"])
    at = max(rows, key=lambda u: rows[u]["at_time_m"])
    return (f"intent conformance (max over {len(rows)} UAVs): off the path "
            f"{rows[off]['horizontal_m']} m ({off}), off the schedule {rows[late]['time_s']} s "
            f"({late}), off the 4-D position {rows[at]['at_time_m']} m ({at})")


def cmd_up(args: argparse.Namespace) -> int:
    code, summary = run_fleet(args)
    if summary is not None:
        print_summary(summary, args.json)
    return code
