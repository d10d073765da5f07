"""fleet zones add|replace|remove|list|import|export|watch|status, against a running map service;
fleet zones history --db FILE: who changed what, from the map service's journal.

On a secured bus (``--zenoh-config`` with an operator credential) edits go on the operator's
own edit key, so the map service records the authenticated operator with each edit.

Exit codes: 0 done, 1 the service rejected the edit (nothing changed), 2 bad usage or bad
input file, 3 no router or no map service answered (for an edit: it may or may not have
been applied; the message says how to find out: ``fleet zones status`` / ``list``, or the
same command again with the ``--request-id`` it names, applied at most once). --json prints
the service's reply message (one JSON document; watch prints one JSON line per change).
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from fleet.cli.argtypes import non_negative, positive
from fleet.cli.main import EXIT_FAILED, EXIT_OK, EXIT_UNREACHABLE_SERVICE, EXIT_USAGE, help_text
from fleet.contract import errors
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
    ZoneInfo,
)
from fleet.contract.zone_formats import ZoneFormatError
from fleet.contract.zone_formats_gcs import FORMATS, read_zone_bytes
from fleet.operator.commands import zones_output as out
from fleet.operator.formats.export_files import write_zones_file
from fleet.security.identity import operator_name
from fleet.services.map_client import (
    DEFAULT_AUDIT_PERIOD_S,
    MapClient,
    MapServiceUnreachable,
    MapState,
    MapSubscriber,
)

Action = Callable[[argparse.Namespace, MapClient], int]


class UsageError(errors.UsageError):
    """Bad flags or a bad input file: exit code 2."""


def _add_zone_flags(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--id", dest="zone_id", help="zone id (letters, digits, _ . : -)")
    parser.add_argument("--name", default="", help="a human-readable name (default: the id)")
    parser.add_argument("--restriction", choices=[r.value for r in Restriction],
                        default=Restriction.PROHIBITED.value,
                        help="what the zone restricts (default prohibited)")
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
    parser.add_argument("--unit", choices=[u.value for u in AltitudeUnit], default="m",
                        help="unit of floor and ceiling (default m)")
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
            return Zone.model_validate_json(args.zone_json.read_text(encoding="utf-8"))
        except OSError as error:
            raise UsageError(f"--zone-json {args.zone_json}: {error.strerror or error}") from None
        except UnicodeDecodeError:
            raise UsageError(f"--zone-json {args.zone_json}: not a text file (expected a Zone "
                             "as UTF-8 JSON)") from None
        except ValidationError as error:
            raise UsageError(f"--zone-json {args.zone_json}: "
                             f"{out.validation_summary(error)}") from None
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


class NoAnswer(errors.NoAnswerError):
    """An edit got no answer: it may or may not have been applied."""


def _edit(args: argparse.Namespace, client: MapClient, ops: list[EditOp]) -> int:
    request_id = args.request_id or uuid.uuid4().hex
    try:
        reply = client.edit(ops, request_id=request_id)
    except MapServiceUnreachable as error:
        raise NoAnswer(
            f"{error}. The edit (request id {request_id}) may or may not have been applied: "
            f"check with `fleet zones status` / `fleet zones list`, or send the same command "
            f"again with `--request-id {request_id}` (the service applies one request id at "
            "most once and answers a retry with its original reply)") from None
    out.print_reply(reply, args.json)
    return EXIT_OK if reply.accepted else EXIT_FAILED


def _cli_source(client: MapClient) -> str:
    return f"fleet zones (operator {client.operator})" if client.operator else "fleet zones"


def cmd_add(args: argparse.Namespace, client: MapClient) -> int:
    zone = with_source(zone_from_flags(args), _cli_source(client))
    return _edit(args, client, [AddOp(zone=zone)])


def cmd_replace(args: argparse.Namespace, client: MapClient) -> int:
    zone = with_source(zone_from_flags(args), _cli_source(client))
    return _edit(args, client, [ReplaceOp(zone=zone)])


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


def with_source(zone: Zone, source: str) -> Zone:
    """The zone with where it came from in its ``info`` (shown by ``zones list``)."""
    info = zone.info or ZoneInfo()
    return zone.model_copy(update={"info": info.model_copy(update={"source": source[:256]})})


def cmd_import(args: argparse.Namespace, client: MapClient) -> int:
    try:
        path = Path(args.file)
        result = read_zone_bytes(path.read_bytes(), args.format, path.name)
    except (OSError, ZoneFormatError) as error:
        raise UsageError(f"{args.file}: {error}") from None
    for warning in result.warnings:
        print(f"warning: {warning}", file=sys.stderr)
    if not result.zones:
        raise UsageError(f"{args.file}: no zones in the file")
    if len(result.zones) > MAX_OPS_PER_REQUEST:
        raise UsageError(f"{args.file}: {len(result.zones)} zones, more than the "
                         f"{MAX_OPS_PER_REQUEST} one atomic import may carry")
    existing = {z.id for z in client.snapshot().zones} if args.replace_existing else set()
    zones = [with_source(zone, f"file {path.name} ({result.format})") for zone in result.zones]
    ops: list[EditOp] = [
        ReplaceOp(zone=zone) if zone.id in existing else AddOp(zone=zone) for zone in zones
    ]
    if args.dry_run:
        print(json.dumps({"format": result.format, "zones": len(ops)}))
        return EXIT_OK
    return _edit(args, client, ops)


def cmd_export(args: argparse.Namespace, client: MapClient) -> int:
    snapshot = client.snapshot()
    try:
        write_zones_file(Path(args.file), snapshot.zones, f"{client.fleet} zones")
    except ValueError as error:
        raise UsageError(str(error)) from None
    except OSError as error:
        print(f"fleet zones: cannot write {args.file}: {error.strerror or error}",
              file=sys.stderr)
        return EXIT_FAILED
    print(f"wrote {len(snapshot.zones)} zones (revision {snapshot.revision}) to {args.file}")
    return EXIT_OK


def cmd_watch(args: argparse.Namespace, client: MapClient) -> int:
    client.status()  # no map service for this fleet: exit 3 now, like ``list``
    seen = {"changes": 0}
    last: list[MapState] = []

    def on_update(state: MapState, change: MapChange | None) -> None:
        out.print_update(state, change, args.json, last[0] if last else None)
        last[:] = [state]
        if change is not None:
            seen["changes"] += 1

    # Ctrl-C or SIGTERM ends the watch between two waits: a KeyboardInterrupt raised anywhere
    # (inside the subscriber's audit query, or while the session closes) once left the
    # process hanging under load.
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set())
                for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        with MapSubscriber(client.session, client.fleet, on_update=on_update,
                           audit_period_s=args.audit_s) as subscriber:
            deadline = (time.monotonic() + args.duration_s) if args.duration_s else None
            while not stop.is_set() and (args.max_changes is None
                                         or seen["changes"] < args.max_changes):
                if deadline is not None and time.monotonic() >= deadline:
                    break
                subscriber.wait_for_revision(1 << 62, 0.2)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return EXIT_OK


def _run(action: Action) -> Callable[[argparse.Namespace], int]:
    def run(args: argparse.Namespace) -> int:
        try:
            settings = settings_from_args(args)
            operator = operator_name(settings.config_path)
            with open_session(settings) as session:
                client = MapClient(session, settings.fleet, args.timeout_s, args.retry_s,
                                   operator=operator)
                return action(args, client)
        except (errors.UsageError, KeyNameError) as error:
            print(f"fleet zones: {error}", file=sys.stderr)
            return EXIT_USAGE
        except (BusError, errors.NoAnswerError) as error:
            print(f"fleet zones: {error}", file=sys.stderr)
            return EXIT_UNREACHABLE_SERVICE
        except KeyboardInterrupt:
            return EXIT_OK

    return run


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    zones = subparsers.add_parser(
        "zones", help="edit, list, import and watch the fleet's no-fly zones",
        description=help_text(__doc__), formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    actions = zones.add_subparsers(dest="zones_command", metavar="ACTION")

    def action(name: str, func: Action, help_text: str) -> argparse.ArgumentParser:
        parser = actions.add_parser(name, help=help_text, description=help_text)
        parser.add_argument("--json", action="store_true", help="print JSON for scripts")
        parser.add_argument("--timeout-s", type=positive, default=5.0, metavar="S",
                            help="seconds to wait for the map service (default 5)")
        parser.add_argument("--retry-s", type=non_negative, default=0.0, metavar="S",
                            help="keep retrying an unanswered edit this long (same request "
                            "id: applied at most once; default 0)")
        add_bus_arguments(parser)
        parser.set_defaults(func=_run(func))
        return parser

    add = action("add", cmd_add, "add a zone (its id must be new)")
    replace = action("replace", cmd_replace, "replace an existing zone by id")
    _add_zone_flags(add)
    _add_zone_flags(replace)
    remove = action("remove", cmd_remove, "remove zones by id (atomically)")
    remove.add_argument("zone_ids", nargs="+", metavar="ID", help="the ids to remove")
    listing = action("list", cmd_list, "list the current zones and the map revision")
    listing.add_argument("--active", action="store_true", help="only zones active now")
    action("status", cmd_status, "the map service's health: revision, zone count, uptime")
    imp = action("import", cmd_import, "import a zone file (GeoJSON, ED-269, QGC .plan "
                 "geofences, KML/KMZ) as one atomic batch")
    imp.add_argument("file", metavar="FILE", help="the zone file")
    imp.add_argument("--format", choices=FORMATS, default="auto",
                     help="file format (default: from the name and content)")
    exp = action("export", cmd_export, "write the current zones to a file, by extension: "
                 ".kml/.kmz (Google Earth), .ed269.json (ED-269), .geojson/.json (GeoJSON)")
    exp.add_argument("file", metavar="FILE", help="the file to write (format by extension)")
    imp.add_argument("--replace-existing", action="store_true",
                     help="replace zones whose id exists instead of rejecting the import")
    imp.add_argument("--dry-run", action="store_true", help="parse and count, send nothing")
    for edit_parser in (add, replace, remove, imp):
        edit_parser.add_argument(
            "--request-id", default=None, type=_request_id, metavar="ID",
            help="the edit's request id (default: a random one). Sending the same command "
            "again with the same id is safe: it is applied at most once")
    watch = action("watch", cmd_watch, "print zone changes as they arrive, with revisions")
    watch.add_argument("--max-changes", type=int, default=None, metavar="N",
                       help="exit after this many changes (default: never)")
    watch.add_argument("--duration-s", type=positive, default=None, metavar="S",
                       help="exit after this many seconds (default: never)")
    watch.add_argument("--audit-s", type=positive, default=DEFAULT_AUDIT_PERIOD_S, metavar="S",
                       help="when no change arrives for this long, check the service's "
                       f"revision (catches a lost last change; default {DEFAULT_AUDIT_PERIOD_S:g})")
    history = actions.add_parser("history", help="the journal: every revision, its cause, "
                                 "its operator and what it changed (reads the database)")
    history.add_argument("--db", type=Path, required=True, help="the map service's database")
    history.add_argument("--fleet", default=None, help="the fleet the database belongs to "
                         "(default: whichever it holds)")
    history.add_argument("--json", action="store_true", help="one JSON line per revision")
    history.set_defaults(func=cmd_history)
    zones.set_defaults(func=lambda _args: _usage(zones))


def cmd_history(args: argparse.Namespace) -> int:
    from fleet.operator.commands.zones_history import print_history

    return print_history(args.db, args.fleet, args.json)


def _request_id(text: str) -> str:
    if not 1 <= len(text) <= 128:
        raise argparse.ArgumentTypeError("a request id is 1 to 128 characters")
    return text


def _usage(parser: argparse.ArgumentParser) -> int:
    parser.print_help()
    return EXIT_USAGE


if __name__ == "__main__":
    from fleet.operator.commands.command import run_single

    sys.exit(run_single(register))
