"""fleet zones add|replace|remove|list|import|watch|status, against a running map service;
fleet zones history --db FILE: who changed what, from the map service's journal.

On a secured bus (``--zenoh-config`` with an operator credential) edits go on the operator's
own edit key, so the map service records the authenticated operator with each edit.

Exit codes: 0 done, 1 the service rejected the edit (nothing changed), 2 bad usage or bad
input file, 3 no router or no map service answered. --json prints the service's reply
message (one JSON document; watch prints one JSON line per change).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from fleet.cli.main import EXIT_FAILED, EXIT_OK, EXIT_UNREACHABLE_SERVICE, EXIT_USAGE
from fleet.contract.bus import BusError, add_bus_arguments, open_session, settings_from_args
from fleet.contract.keys import KeyNameError
from fleet.contract.messages import (
    MAX_OPS_PER_REQUEST,
    AddOp,
    AltitudeReference,
    AltitudeUnit,
    EditOp,
    MapChange,
    RemoveOp,
    ReplaceOp,
    Restriction,
    Zone,
)
from fleet.contract.zone_formats import ZoneFormatError, read_zone_file
from fleet.operator import zones_output as out
from fleet.security.identity import operator_name
from fleet.services.map_client import (
    MapClient,
    MapServiceError,
    MapServiceUnreachable,
    MapState,
    MapSubscriber,
)

Action = Callable[[argparse.Namespace, MapClient], int]


class UsageError(ValueError):
    """Bad flags or a bad input file: exit code 2."""


def _add_zone_flags(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--id", dest="zone_id", help="zone id (letters, digits, _ . : -)")
    parser.add_argument("--name", default="")
    parser.add_argument("--restriction", choices=[r.value for r in Restriction],
                        default=Restriction.PROHIBITED.value)
    shape = parser.add_mutually_exclusive_group()
    shape.add_argument("--circle", metavar="LON,LAT,RADIUS_M", help="a circle zone")
    shape.add_argument("--polygon", metavar="'LON,LAT LON,LAT ...'",
                       help="a polygon zone: its exterior ring (closed for you if needed)")
    shape.add_argument("--zone-json", type=Path, metavar="FILE",
                       help="a whole Zone as JSON (see docs/mapservice.md)")
    parser.add_argument("--lower", type=float, default=0.0, help="floor value (default 0)")
    parser.add_argument("--upper", type=float, default=10_000.0,
                        help="ceiling value (default 10000)")
    parser.add_argument("--reference", choices=[r.value for r in AltitudeReference],
                        default="AGL", help="altitude reference of floor and ceiling")
    parser.add_argument("--unit", choices=[u.value for u in AltitudeUnit], default="m")
    parser.add_argument("--start", help="validity start, ISO 8601 with a zone (e.g. ...Z)")
    parser.add_argument("--end", help="validity end, ISO 8601 with a zone")


def _floats(text: str, count: int, what: str) -> list[float]:
    try:
        values = [float(part) for part in text.split(",")]
    except ValueError:
        raise UsageError(f"{what} {text!r}: not numbers") from None
    if len(values) != count:
        raise UsageError(f"{what} {text!r}: expected {count} comma-separated numbers")
    return values


def zone_from_flags(args: argparse.Namespace) -> Zone:
    if args.zone_json is not None:
        try:
            return Zone.model_validate_json(args.zone_json.read_text())
        except (OSError, ValidationError) as error:
            raise UsageError(f"{args.zone_json}: {error}") from None
    if not args.zone_id:
        raise UsageError("--id is required (or give --zone-json)")
    geometry: dict[str, Any]
    if args.circle:
        lon, lat, radius_m = _floats(args.circle, 3, "--circle")
        geometry = {"type": "Circle", "center": [lon, lat], "radius_m": radius_m}
    elif args.polygon:
        ring = [_floats(pair, 2, "--polygon vertex") for pair in args.polygon.split()]
        if ring and ring[0] != ring[-1]:
            ring.append(ring[0])
        geometry = {"type": "Polygon", "coordinates": [ring]}
    else:
        raise UsageError("give a shape: --circle, --polygon or --zone-json")
    limit = {"reference": args.reference, "unit": args.unit}
    data: dict[str, Any] = {
        "id": args.zone_id, "name": args.name or args.zone_id,
        "restriction": args.restriction, "geometry": geometry,
        "lower": {"value": args.lower, **limit}, "upper": {"value": args.upper, **limit},
    }
    if args.start or args.end:
        data["validity"] = {"start": args.start, "end": args.end}
    try:
        return Zone.model_validate(data)
    except ValidationError as error:
        raise UsageError(out.validation_summary(error)) from None


def _edit(args: argparse.Namespace, client: MapClient, ops: list[EditOp]) -> int:
    reply = client.batch(ops)
    out.print_reply(reply, args.json)
    return EXIT_OK if reply.accepted else EXIT_FAILED


def cmd_add(args: argparse.Namespace, client: MapClient) -> int:
    return _edit(args, client, [AddOp(zone=zone_from_flags(args))])


def cmd_replace(args: argparse.Namespace, client: MapClient) -> int:
    return _edit(args, client, [ReplaceOp(zone=zone_from_flags(args))])


def cmd_remove(args: argparse.Namespace, client: MapClient) -> int:
    return _edit(args, client, [RemoveOp(zone_id=zone_id) for zone_id in args.zone_ids])


def cmd_list(args: argparse.Namespace, client: MapClient) -> int:
    snapshot = client.snapshot()
    if args.active:
        active = set(snapshot.active_zone_ids)
        snapshot = snapshot.model_copy(
            update={"zones": [z for z in snapshot.zones if z.id in active]}
        )
    out.print_snapshot(snapshot, args.json)
    return EXIT_OK


def cmd_status(args: argparse.Namespace, client: MapClient) -> int:
    out.print_status(client.status(), args.json)
    return EXIT_OK


def cmd_import(args: argparse.Namespace, client: MapClient) -> int:
    try:
        result = read_zone_file(Path(args.file).read_text(), args.format)
    except (OSError, UnicodeDecodeError, ZoneFormatError) as error:
        raise UsageError(f"{args.file}: {error}") from None
    for warning in result.warnings:
        print(f"warning: {warning}", file=sys.stderr)
    if not result.zones:
        raise UsageError(f"{args.file}: no zones in the file")
    if len(result.zones) > MAX_OPS_PER_REQUEST:
        raise UsageError(f"{args.file}: {len(result.zones)} zones, more than the "
                         f"{MAX_OPS_PER_REQUEST} one atomic import may carry")
    existing = {z.id for z in client.snapshot().zones} if args.replace_existing else set()
    ops: list[EditOp] = [
        ReplaceOp(zone=zone) if zone.id in existing else AddOp(zone=zone)
        for zone in result.zones
    ]
    if args.dry_run:
        print(json.dumps({"format": result.format, "zones": len(ops)}))
        return EXIT_OK
    return _edit(args, client, ops)


def cmd_watch(args: argparse.Namespace, client: MapClient) -> int:
    seen = {"changes": 0}

    def on_update(state: MapState, change: MapChange | None) -> None:
        out.print_update(state, change, args.json)
        if change is not None:
            seen["changes"] += 1

    with MapSubscriber(client.session, client.fleet, on_update=on_update) as subscriber:
        deadline = (time.monotonic() + args.timeout_s) if args.timeout_s else None
        while args.max_changes is None or seen["changes"] < args.max_changes:
            if deadline is not None and time.monotonic() >= deadline:
                break
            subscriber.wait_for_revision(1 << 62, 0.2)
    return EXIT_OK


def _run(action: Action) -> Callable[[argparse.Namespace], int]:
    def run(args: argparse.Namespace) -> int:
        try:
            settings = settings_from_args(args)
            operator = operator_name(settings.config_path)
            with open_session(settings) as session:
                client = MapClient(session, settings.fleet, args.timeout, args.retry_s,
                                   operator=operator)
                return action(args, client)
        except (UsageError, KeyNameError) as error:
            print(f"fleet zones: {error}", file=sys.stderr)
            return EXIT_USAGE
        except (BusError, MapServiceUnreachable, MapServiceError) as error:
            print(f"fleet zones: {error}", file=sys.stderr)
            return EXIT_UNREACHABLE_SERVICE
        except KeyboardInterrupt:
            return EXIT_OK

    return run


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    zones = subparsers.add_parser(
        "zones", help="edit, list, import and watch the fleet's no-fly zones",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    actions = zones.add_subparsers(dest="zones_command", metavar="ACTION")

    def action(name: str, func: Action, help_text: str) -> argparse.ArgumentParser:
        parser = actions.add_parser(name, help=help_text, description=help_text)
        parser.add_argument("--json", action="store_true", help="print JSON for scripts")
        parser.add_argument("--timeout", type=float, default=5.0,
                            help="seconds to wait for the map service (default 5)")
        parser.add_argument("--retry-s", type=float, default=0.0,
                            help="keep retrying an unanswered edit this long (same request "
                            "id: applied at most once; default 0)")
        add_bus_arguments(parser)
        parser.set_defaults(func=_run(func))
        return parser

    _add_zone_flags(action("add", cmd_add, "add a zone (its id must be new)"))
    _add_zone_flags(action("replace", cmd_replace, "replace an existing zone by id"))
    remove = action("remove", cmd_remove, "remove zones by id (atomically)")
    remove.add_argument("zone_ids", nargs="+", metavar="ID")
    listing = action("list", cmd_list, "list the current zones and the map revision")
    listing.add_argument("--active", action="store_true", help="only zones active now")
    action("status", cmd_status, "the map service's health: revision, zone count, uptime")
    imp = action("import", cmd_import, "import a GeoJSON FeatureCollection or ED-269 file "
                 "as one atomic batch")
    imp.add_argument("file", metavar="FILE")
    imp.add_argument("--format", choices=["auto", "geojson", "ed269"], default="auto")
    imp.add_argument("--replace-existing", action="store_true",
                     help="replace zones whose id exists instead of rejecting the import")
    imp.add_argument("--dry-run", action="store_true", help="parse and count, send nothing")
    watch = action("watch", cmd_watch, "print zone changes as they arrive, with revisions")
    watch.add_argument("--max-changes", type=int, default=None,
                       help="exit after this many changes")
    watch.add_argument("--timeout-s", type=float, default=None, help="exit after this long")
    history = actions.add_parser("history", help="the journal: every revision, its cause, "
                                 "its operator and what it changed (reads the database)")
    history.add_argument("--db", type=Path, required=True, help="the map service's database")
    history.add_argument("--fleet", default=None, help="the fleet the database belongs to "
                         "(default: whichever it holds)")
    history.add_argument("--json", action="store_true", help="one JSON line per revision")
    history.set_defaults(func=cmd_history)
    zones.set_defaults(func=lambda _args: _usage(zones))


def cmd_history(args: argparse.Namespace) -> int:
    from fleet.security.history import print_history

    return print_history(args.db, args.fleet, args.json)


def _usage(parser: argparse.ArgumentParser) -> int:
    parser.print_help()
    return EXIT_USAGE


if __name__ == "__main__":
    from fleet.operator.command import run_single

    sys.exit(run_single(register))
