"""``fleet demo``: plan and replan the bundled Fig. 7a scenario, write the files, summarise.

::

    fleet demo --out-dir DIR [--json] [--scenario NAME]

Writes ``DIR/plan.json`` (the first plan), ``DIR/replan.json`` (the plan repaired after the
scenario's new zones appear) and ``DIR/<name>.png`` (the repaired plan over the original one),
then prints a short summary, or with ``--json`` the summary as one JSON object. Works from any
current directory (the scenario is package data). Until the live fleet exists this is the
offline demo behind ``make demo``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from fleet.cli.main import EXIT_FAILED, EXIT_OK, EXIT_USAGE
from fleet.operator.commands.plan_cmd import Planned, error, run_replan, summary_lines
from fleet.operator.formats.plan_json import plan_to_dict, write_plan
from fleet.operator.scenarios.scenario import ScenarioError, load_bundled
from planner_core import PlannerError

DEFAULT_SCENARIO = "fig7a"


def summary(done: Planned, files: dict[str, str]) -> dict[str, Any]:
    sc, first, fixed = done.scenario, done.first, done.final
    rep = fixed.report
    return {
        "scenario": sc.name,
        "targets": len(sc.targets),
        "zones": len(sc.zones),
        "new_zones": len(sc.new_zones),
        "plan": {"status": first.status.value, "order": list(first.order),
                 "legs": len(first.legs), "length": round(first.length, 3),
                 "unreachable": list(first.unreachable), "plan_ms": round(done.plan_ms, 3)},
        "replan": {"status": fixed.status.value, "order": list(fixed.order),
                   "legs": len(fixed.legs), "length": round(fixed.length, 3),
                   "unreachable": list(fixed.unreachable),
                   "kept": list(rep.kept) if rep else [],
                   "recomputed": list(rep.recomputed) if rep else [],
                   "repair_ms": round(done.repair_ms or 0.0, 3)},
        "files": files,
    }


def cmd_demo(args: argparse.Namespace) -> int:
    try:
        scenario = load_bundled(args.scenario)
        done = run_replan(scenario)
    except ScenarioError as exc:
        error(str(exc))
        return EXIT_USAGE
    except PlannerError as exc:
        error(f"planner: {exc}")
        return EXIT_USAGE
    out = Path(args.out_dir)
    files = {"plan": str(out / "plan.json"), "replan": str(out / "replan.json"),
             "figure": str(out / f"{scenario.name}.png")}
    from fleet.operator.figures.plot import plot_plan

    try:
        write_plan(files["plan"], plan_to_dict(done.first, scenario, done.plan_ms))
        write_plan(files["replan"], done.to_dict())
        plot_plan(files["figure"], scenario, done.final, original=done.first)
    except OSError as exc:
        error(f"cannot write to {str(out)!r}: {exc.strerror or exc}")
        return EXIT_FAILED
    if args.json:
        print(json.dumps(summary(done, files), indent=2))
        return EXIT_OK
    sc = scenario
    print(f"demo: scenario {sc.name} ({len(sc.targets)} targets, {len(sc.zones)} zones, "
          f"{len(sc.new_zones)} new zones)")
    for line in summary_lines(done):
        print(line)
    print(f"  wrote {files['plan']}, {files['replan']}, {files['figure']}")
    return EXIT_OK


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "demo", help="the live fleet demo (5 UAVs, zones change in flight); --offline: "
        "plan and replan one scenario",
        description="Live: launch 5 simulated UAVs over the bundled city scenario at time "
        "scale 10 (fleet up), add zones across their legs in flight and remove one, then "
        "print the summary (missions, targets, repairs and their latency, zone incursions) "
        "and draw the flown tracks. --offline: plan the bundled Fig. 7a-like scenario, add "
        "its new zones, repair, and write plan.json, replan.json and a figure.")
    p.add_argument("--out-dir", default="out/demo", metavar="DIR",
                   help="directory for the outputs (default out/demo)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--scenario", default=None, metavar="NAME",
                   help=f"bundled scenario (default: city live, {DEFAULT_SCENARIO} offline)")
    p.add_argument("--offline", action="store_true",
                   help="no fleet: plan and replan one scenario (the planner alone)")
    p.add_argument("--uavs", type=int, default=5, help="live: number of UAVs (default 5)")
    p.add_argument("--time-scale", type=float, default=10.0,
                   help="live: simulated seconds per wall second (default 10)")
    p.add_argument("--timeout-s", type=float, default=300.0, metavar="S",
                   help="live: stop after this many wall seconds (default 300)")
    p.add_argument("--listen", default=None, metavar="ENDPOINT",
                   help="live: where the demo's router listens (default: a free loopback "
                   "port, written to DIR/run/endpoint)")
    p.add_argument("--no-live", action="store_true", help="live: no live table")
    p.set_defaults(func=cmd_demo_any)


def cmd_demo_any(args: argparse.Namespace) -> int:
    if args.offline:
        args.scenario = args.scenario or DEFAULT_SCENARIO
        return cmd_demo(args)
    from fleet.operator.commands.up_cmd import print_summary, run_fleet

    out = Path(args.out_dir)
    args.scenario = args.scenario or "city"
    args.run_dir = out / "run"
    args.plot = out / "fleet.png"
    args.fleet = "demo"
    args.vehicle = "sim"
    code, summary = run_fleet(args)
    if summary is not None:
        print_summary(summary, args.json)
    return code
