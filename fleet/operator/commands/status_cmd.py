"""``fleet status``: the live fleet, from any terminal.

::

    fleet status [--json] [--timeout-s S] [--connect ENDPOINT] [--fleet NAME]

Asks the running fleet (found as every client finds it, see ``fleet.contract.endpoint``): the map
service (revision, zones), the coordinator (mission, allocation) and every UAV's planner agent
and vehicle (state, mission and its revision, path and the map revision it was made for,
targets done and left, repairs and the last one). Prints a table, or with ``--json`` one JSON
document: ``{"fleet", "endpoint", "map", "coordinator", "uavs": [...]}`` (``map`` or
``coordinator`` is null if it did not answer).

Exit codes: 0 the map service answered; 3 it did not (no fleet there, or another fleet name).
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

import zenoh
from pydantic import ValidationError

from fleet.cli.argtypes import positive
from fleet.cli.main import EXIT_OK, EXIT_UNREACHABLE_SERVICE, help_text
from fleet.contract import keys
from fleet.contract import messages as wire
from fleet.contract.bus import (
    BusError,
    add_bus_arguments,
    endpoints_of,
    open_session,
    settings_from_args,
)
from fleet.contract.keys import KeyNameError
from fleet.operator.commands.mission_cmd import CoordinatorUnreachable
from fleet.operator.commands.mission_cmd import status as coordinator_status
from fleet.services.map_client import MapClient, MapServiceError, MapServiceUnreachable


def _gather(session: zenoh.Session, fleet: str, topic: str, timeout_s: float,
            model: type[wire.WireModel]) -> dict[str, Any]:
    """Every UAV's answer on ``uav/*/<topic>``, by UAV id (malformed answers are skipped)."""
    out: dict[str, Any] = {}
    replies = session.get(keys.every_uav(fleet, topic), timeout=timeout_s,
                          target=zenoh.QueryTarget.ALL,  # every UAV, not the best match
                          consolidation=zenoh.ConsolidationMode.NONE)
    for reply in replies:
        if reply.ok is None:
            continue
        try:
            message = model.model_validate_json(reply.ok.payload.to_bytes())
        except ValidationError:
            continue
        out[str(getattr(message, "uav_id", ""))] = message
    return out


def _last_repair(planner: wire.PlannerStatus | None) -> dict[str, Any] | None:
    if planner is None or planner.last_repair is None:
        return None
    r = planner.last_repair
    return {"cause": r.cause, "recomputed": r.recomputed, "kept": len(r.kept),
            "compute_ms": round(r.compute_ms, 1)}


def _uav_row(uav_id: str, planner: wire.PlannerStatus | None,
             vehicle: wire.Telemetry | None, allocation: wire.UavAllocation | None
             ) -> dict[str, Any]:
    return {
        "uav": uav_id,
        "state": vehicle.state.value if vehicle else None,
        "allocation": allocation.state if allocation else None,
        "position": [round(c, 7) for c in vehicle.position] if vehicle else None,
        "planner": planner.state if planner else None,
        "mission": planner.mission_id if planner else (vehicle.mission_id if vehicle else None),
        "mission_revision": planner.mission_revision if planner else None,
        "path_revision": (planner.path_revision if planner else
                          vehicle.path_revision if vehicle else None),
        "path_map_revision": planner.path_map_revision if planner else None,
        "targets_done": sorted(planner.done_targets if planner else
                               vehicle.targets_done if vehicle else []),
        "targets_left": planner.targets_left if planner else None,
        "unreachable": planner.unreachable if planner else [],
        "repairs": planner.repairs if planner else None,
        "last_repair": _last_repair(planner),
        "waiting_for_separation": vehicle.waiting_for_separation if vehicle else False,
        "separation": _separation(planner),
    }


def _separation(planner: wire.PlannerStatus | None) -> dict[str, Any] | None:
    """The planner's deconfliction: paths that met a higher-priority intent, how resolved."""
    if planner is None:
        return None
    last = planner.last_resolution
    return {"conflicts_found": planner.conflicts_found,
            "resolved": dict(planner.conflicts_resolved),
            "unresolved": planner.conflicts_unresolved,
            "last": None if last is None else {
                "method": last.method, "against": last.against, "remaining": last.remaining,
                "delay_s": round(last.delay_s, 1), "extra_s": round(last.extra_s, 1),
                "compute_ms": round(last.compute_ms, 1)},
            "conformance": None if planner.conformance is None
            else planner.conformance.model_dump()}


def _separation_text(u: dict[str, Any]) -> str:
    sep = u.get("separation")
    wait = "waiting for separation; " if u.get("waiting_for_separation") else ""
    if not sep or not sep["conflicts_found"]:
        return wait + "no conflict"
    how = ", ".join(f"{n} {m}" for m, n in sorted(sep["resolved"].items()))
    last = sep["last"]
    tail = f"; last: {last['method']} vs {', '.join(last['against']) or '-'}" if last else ""
    return (f"{wait}{sep['conflicts_found']} conflicts ({how or 'none resolved'}"
            f"{', ' + str(sep['unresolved']) + ' unresolved' if sep['unresolved'] else ''})"
            f"{tail}")


def _conformance_text(u: dict[str, Any]) -> str:
    c = (u.get("separation") or {}).get("conformance")
    if not c:
        return "no track under its intent yet"
    return (f"intent r{c['path_revision']}: off the path {c['horizontal_m']:.1f} m, off the "
            f"schedule {c['time_s']:.1f} s, off the 4-D position {c['at_time_m']:.1f} m "
            f"(vertical {c['vertical_m']:.1f} m) over {c['flown_s']:.0f} s")


def fleet_status(session: zenoh.Session, fleet: str, timeout_s: float) -> dict[str, Any]:
    """The live fleet as one JSON-ready dict; raises MapServiceUnreachable without a map."""
    map_status = MapClient(session, fleet, timeout_s).status()
    try:
        coordinator: wire.CoordinatorStatus | None = coordinator_status(session, fleet,
                                                                        timeout_s)
    except (CoordinatorUnreachable, ValidationError, ValueError):
        coordinator = None
    planners = _gather(session, fleet, "planner_status", timeout_s, wire.PlannerStatus)
    vehicles = _gather(session, fleet, "vehicle_status", timeout_s, wire.Telemetry)
    allocations = {u.uav_id: u for u in coordinator.uavs} if coordinator else {}
    ids = sorted(set(planners) | set(vehicles) | set(allocations))
    return {
        "fleet": fleet,
        "map": {"revision": map_status.revision, "zones": map_status.zone_count,
                "active_zones": map_status.active_zone_count,
                "uptime_s": round(map_status.uptime_s, 1)},
        "coordinator": None if coordinator is None else {
            "mission": coordinator.mission_id, "revision": coordinator.revision,
            "targets_total": coordinator.targets_total,
            "targets_done": coordinator.targets_done,
            "unassigned": [t.id for t in coordinator.unassigned]},
        "uavs": [_uav_row(u, planners.get(u), vehicles.get(u), allocations.get(u))
                 for u in ids],
    }


def _repair_text(repair: dict[str, Any] | None) -> str:
    if repair is None:
        return "-"
    return f"{repair['cause']}: legs {repair['recomputed']} in {repair['compute_ms']} ms"


def print_status(status: dict[str, Any]) -> None:
    m, c = status["map"], status["coordinator"]
    print(f"fleet {status['fleet']} at {status['endpoint']}: map revision {m['revision']}, "
          f"{m['zones']} zones ({m['active_zones']} active)")
    if c is None:
        print("  coordinator: not answering")
    else:
        print(f"  coordinator: mission {c['mission']}, allocation {c['revision']}, "
              f"{c['targets_done']}/{c['targets_total']} targets done"
              + (f", unassigned {', '.join(c['unassigned'])}" if c["unassigned"] else ""))
    print(f"  {'UAV':<8} {'state':<10} {'mission':<18} {'rev':>4} {'path@map':>9} "
          f"{'done':>5} {'left':>5} {'repairs':>7}  last repair")
    for u in status["uavs"]:
        path_map = "-" if u["path_map_revision"] is None else f"r{u['path_map_revision']}"
        state = u["state"] or u["planner"] or "-"
        if u["allocation"] == "lost":
            state = "lost"
        print(f"  {u['uav']:<8} {state:<10} {u['mission'] or '-':<18} "
              f"{u['mission_revision'] if u['mission_revision'] is not None else '-':>4} "
              f"{path_map:>9} {len(u['targets_done']):>5} "
              f"{u['targets_left'] if u['targets_left'] is not None else '-':>5} "
              f"{u['repairs'] if u['repairs'] is not None else '-':>7}  "
              f"{_repair_text(u['last_repair'])}")
    if any(u.get("separation") for u in status["uavs"]):
        print("  separation (conflicts with higher-priority intents):")
        for u in status["uavs"]:
            print(f"  {u['uav']:<8} {_separation_text(u)}")
        print("  intent conformance (flown vs last intent):")
        for u in status["uavs"]:
            print(f"  {u['uav']:<8} {_conformance_text(u)}")
    if not status["uavs"]:
        print("  no UAV answered")


def cmd_status(args: argparse.Namespace) -> int:
    try:
        settings = settings_from_args(args)
        with open_session(settings) as session:
            status = fleet_status(session, settings.fleet, args.timeout_s)
    except KeyNameError as error:
        print(f"fleet status: {error}", file=sys.stderr)
        return 2
    except (BusError, MapServiceUnreachable, MapServiceError) as error:
        print(f"fleet status: {error}", file=sys.stderr)
        return EXIT_UNREACHABLE_SERVICE
    status = {"fleet": status["fleet"], "endpoint": ", ".join(endpoints_of(settings)),
              **{k: v for k, v in status.items() if k != "fleet"}}
    if args.json:
        print(json.dumps(status, indent=2))
    else:
        print_status(status)
    return EXIT_OK


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparsers.add_parser(
        "status", help="the live fleet: every UAV's state, mission, revision, last repair",
        description=help_text(__doc__),
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", action="store_true", help="print one JSON document")
    parser.add_argument("--timeout-s", type=positive, default=2.0, metavar="S",
                        help="seconds to wait for the answers (default 2)")
    add_bus_arguments(parser)
    parser.set_defaults(func=cmd_status)


if __name__ == "__main__":
    from fleet.operator.commands.command import run_single

    sys.exit(run_single(register))
