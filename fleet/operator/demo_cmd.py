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
from fleet.operator.plan_cmd import Planned, error, run_replan, summary_lines
from fleet.operator.plan_json import plan_to_dict, write_plan
from fleet.operator.scenario import ScenarioError, load_bundled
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
    from fleet.operator.plot import plot_plan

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
        "demo", help="offline demo: plan and replan the bundled fig7a scenario",
        description="Plan the bundled Fig. 7a-like scenario, add its new zones, repair, and "
                    "write plan.json, replan.json and a figure to --out-dir.")
    p.add_argument("--out-dir", required=True, metavar="DIR", help="directory for the outputs")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--scenario", default=DEFAULT_SCENARIO, metavar="NAME",
                   help=f"bundled scenario to run (default: {DEFAULT_SCENARIO})")
    p.set_defaults(func=cmd_demo)
