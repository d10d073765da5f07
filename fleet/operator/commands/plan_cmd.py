"""``fleet plan`` and ``fleet replan``: plan a scenario file offline, write the plan as JSON.

::

    fleet plan SCENARIO --out PLAN.json [--ordering paper|best|fixed] [--plot FIG.png [--lonlat]]
               [--origin LON,LAT --export FILE.plan|.waypoints|.kml|.kmz ...]
    fleet replan SCENARIO --out PLAN.json [--ordering ...] [--plot FIG.png] [--export ...]

``SCENARIO`` is a scenario file (format: :mod:`fleet.operator.scenarios.scenario`) or the name of a
bundled scenario (``fig7a``, ``city``...) when no such file exists. ``--out -`` writes the plan
to stdout (the summary then goes to stderr). ``replan`` plans with ``zones``, then applies
``new_zones`` as one ``ZoneChange(added=...)`` and repairs the plan
(:func:`planner_core.repair`); the file holds the repaired plan and its ``repair`` report
(format: :mod:`fleet.operator.formats.plan_json`). ``--export`` also writes the plan for
ground-control tools (QGroundControl ``.plan``, MAVLink WPL ``.waypoints``, Google Earth
``.kml``/``.kmz``: :mod:`fleet.operator.formats.export_files`), placing the scenario's local
frame at ``--origin``.
``--lonlat`` draws the ``--plot`` figure in WGS84 degrees about ``--origin`` instead of local
metres.

Exit codes: 0 planned (unreachable targets are reported, not failures), 1 an output file could
not be written, 2 bad usage, bad scenario file or a problem the planner rejects (one line on
stderr: ``error: scenario.zones[2].rect: xmin must be < xmax``).
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fleet.cli.argtypes import lon_lat
from fleet.cli.main import EXIT_FAILED, EXIT_OK, EXIT_USAGE
from fleet.operator.formats.plan_json import dumps, plan_to_dict, write_plan
from fleet.operator.scenarios.scenario import Scenario, ScenarioError, resolve_scenario
from planner_core import Plan, PlannerError, PlanStatus, ZoneChange, plan, repair

ORDERING_CHOICES = ("paper", "best", "fixed")


@dataclass(frozen=True)
class Planned:
    """A first plan and, after a replan, the repaired one, with their wall times (ms)."""

    scenario: Scenario
    first: Plan
    plan_ms: float
    repaired: Plan | None = None
    repair_ms: float | None = None

    @property
    def final(self) -> Plan:
        return self.repaired if self.repaired is not None else self.first

    def to_dict(self) -> dict[str, Any]:
        return plan_to_dict(self.final, self.scenario, self.plan_ms, self.repair_ms)


def run_plan(scenario: Scenario, ordering: str | None = None) -> Planned:
    """Plan the scenario's first problem (``zones`` only); times plan() alone."""
    problem = scenario.problem(ordering)
    t0 = time.perf_counter()
    first = plan(problem)
    ms = (time.perf_counter() - t0) * 1000.0
    return Planned(scenario, first, ms)


def run_replan(scenario: Scenario, ordering: str | None = None) -> Planned:
    """Plan with ``zones``, then repair after ``new_zones`` appear; times repair() alone."""
    done = run_plan(scenario, ordering)
    change = ZoneChange(added=scenario.new_zones)
    t0 = time.perf_counter()
    fixed = repair(done.first, change)
    ms = (time.perf_counter() - t0) * 1000.0
    return Planned(scenario, done.first, done.plan_ms, fixed, ms)


def error(message: str) -> None:
    print(f"error: {message}", file=sys.stderr)


def summary_lines(done: Planned) -> list[str]:
    """A short human summary of a plan (and its repair)."""
    sc, p = done.scenario, done.first
    lines = [f"{sc.name}: plan {len(p.order)}/{len(sc.targets)} targets, {len(p.legs)} legs, "
             f"length {p.length:.1f} m ({p.status.value}) in {done.plan_ms:.1f} ms"]
    fixed = done.repaired
    if fixed is not None and fixed.report is not None:
        rep = fixed.report
        lines.append(f"{sc.name}: replan after {len(sc.new_zones)} new zones: "
                     f"{len(fixed.order)}/{len(sc.targets)} targets, {len(rep.kept)} legs kept, "
                     f"{len(rep.recomputed)} recomputed, length {fixed.length:.1f} m "
                     f"({fixed.status.value}) in {done.repair_ms or 0.0:.1f} ms")
    return lines


def warnings_for(done: Planned) -> list[str]:
    sc, p = done.scenario, done.final
    out = []
    if p.unreachable:
        out.append("unreachable targets: " + ", ".join(sc.target_label(i) for i in p.unreachable))
    if p.status is PlanStatus.FINAL_UNREACHABLE:
        out.append("the final point cannot be reached; the plan ends at the last target")
    if p.escape is not None:
        out.append("the start is inside a zone; the plan begins with the shortest way out")
    if done.repaired is not None and not sc.new_zones:
        out.append("the scenario has no new_zones; the repair keeps every leg")
    return out


def _execute(args: argparse.Namespace, replan: bool) -> int:
    bad = _check_export_args(args)
    if bad is not None:
        error(bad)
        return EXIT_USAGE
    try:
        scenario = resolve_scenario(args.scenario)
        done = run_replan(scenario, args.ordering) if replan else run_plan(scenario, args.ordering)
    except ScenarioError as exc:
        error(str(exc))
        return EXIT_USAGE
    except PlannerError as exc:
        error(f"planner: {exc}")
        return EXIT_USAGE
    to_stdout = args.out == "-"
    info = sys.stderr if to_stdout else sys.stdout
    obj = done.to_dict()
    try:
        if to_stdout:
            sys.stdout.write(dumps(obj))
        else:
            write_plan(args.out, obj)
    except OSError as exc:
        error(f"cannot write plan to {args.out!r}: {exc.strerror or exc}")
        return EXIT_FAILED
    code = _export(args, done)
    if code != EXIT_OK:
        return code
    if args.plot:
        from fleet.operator.figures.plot import (
            plot_plan,  # matplotlib only when a figure is asked for
        )

        try:
            plot_plan(args.plot, scenario, done.final,
                      original=done.first if done.repaired is not None else None,
                      lonlat=args.origin if args.lonlat else None)
        except OSError as exc:
            error(f"cannot write figure to {args.plot!r}: {exc.strerror or exc}")
            return EXIT_FAILED
    for w in warnings_for(done):
        print(f"warning: {w}", file=sys.stderr)
    for line in summary_lines(done):
        print(line, file=info)
    if not to_stdout:
        written = args.out + (f", {args.plot}" if args.plot else "")
        print(f"  wrote {written}", file=info)
    return EXIT_OK


def _export(args: argparse.Namespace, done: Planned) -> int:
    if not args.export:
        return EXIT_OK
    from fleet.operator.formats.export_files import plan_export, write_mission_file

    sc = done.scenario
    mission = plan_export(done.final, sc.name, args.origin, sc.altitude_m or 50.0,
                          target_ids=sc.target_ids)
    for target in args.export:
        try:
            write_mission_file(Path(target), mission)
        except ValueError as exc:
            error(str(exc))
            return EXIT_USAGE
        except OSError as exc:
            error(f"cannot write {target!r}: {exc.strerror or exc}")
            return EXIT_FAILED
    return EXIT_OK


def _check_export_args(args: argparse.Namespace) -> str | None:
    from fleet.operator.formats.export_files import MISSION_EXTENSIONS

    if args.lonlat and args.origin is None:
        return "--lonlat needs --origin LON,LAT (where the scenario's (0, 0) is)"
    if args.lonlat and not args.plot:
        return "--lonlat draws the --plot figure in degrees: give --plot FIG.png"
    if not args.export:
        return None
    if args.origin is None:
        return "--export needs --origin LON,LAT (where the scenario's (0, 0) is)"
    for target in args.export:
        if Path(target).suffix.lower() not in MISSION_EXTENSIONS:
            return (f"--export {target}: unknown format (one of "
                    f"{', '.join(MISSION_EXTENSIONS)})")
    return None


def cmd_plan(args: argparse.Namespace) -> int:
    return _execute(args, replan=False)


def cmd_replan(args: argparse.Namespace) -> int:
    return _execute(args, replan=True)


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", metavar="SCENARIO",
                   help="scenario JSON file, or a bundled scenario name (fig7a, city, ...)")
    p.add_argument("--out", required=True, metavar="PLAN.json",
                   help="where to write the plan JSON ('-': stdout)")
    p.add_argument("--ordering", choices=ORDERING_CHOICES, default=None,
                   help="target ordering (default: the scenario's, else best)")
    p.add_argument("--plot", metavar="FIG.png", default=None,
                   help="also draw the plan as a PNG figure")
    p.add_argument("--export", action="append", default=[], metavar="FILE",
                   help="also write the plan for ground-control tools, by extension: "
                   ".plan (QGroundControl), .waypoints (MAVLink WPL 110), .kml/.kmz "
                   "(Google Earth); repeatable; needs --origin")
    p.add_argument("--origin", type=lon_lat, default=None, metavar="LON,LAT",
                   help="WGS84 position of the scenario's local (0, 0), for --export and "
                   "--lonlat")
    p.add_argument("--lonlat", action="store_true",
                   help="draw the --plot figure in longitude/latitude degrees about --origin "
                   "(default: local metres)")


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "plan", help="plan a scenario file (targets around no-fly zones) to a plan JSON",
        description="Order the targets and route every leg exactly around the zones.")
    _common(p)
    p.set_defaults(func=cmd_plan)
    r = subparsers.add_parser(
        "replan", help="plan a scenario, add its new_zones, repair the plan",
        description="Plan with the scenario's zones, then add its new_zones and repair: keep "
                    "every still-clear leg, recompute the others.")
    _common(r)
    r.set_defaults(func=cmd_replan)
