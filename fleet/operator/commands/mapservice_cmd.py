"""``fleet map-service``: run the map service (the sole owner of a fleet's zone set)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from fleet.cli.argtypes import lon_lat, positive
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
from fleet.contract.lease import DEFAULT_HEARTBEAT_S, DEFAULT_LEASE_S
from fleet.contract.messages import OperatingArea
from fleet.services.mapservice import MapService, MapServiceConfig
from fleet.services.zone_store import StoreError
from fleet.services.zone_validation import DEFAULT_MAX_REQUEST_BYTES


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparsers.add_parser(
        "map-service",
        help="run the map service: zone edits, snapshots, changes (durable in SQLite)",
        description="Serve a fleet's zone set: edits are validated, committed to the SQLite "
        "file, published with their revision. Prints one JSON line {\"event\": \"ready\"} "
        "on stdout once serving; stops on SIGINT/SIGTERM.",
    )
    parser.add_argument("--db", type=Path, required=True, help="SQLite file (created if new)")
    parser.add_argument("--origin", type=lon_lat, required=True, metavar="LON,LAT",
                        help="fleet origin: centre of the local frame and of the area")
    parser.add_argument("--area-radius-m", type=float, default=50_000.0,
                        help="operating area: zones must meet this disc (default 50000)")
    parser.add_argument("--max-request-bytes", type=int, default=DEFAULT_MAX_REQUEST_BYTES,
                        help=f"largest edit request accepted (default {DEFAULT_MAX_REQUEST_BYTES})")
    parser.add_argument("--cache-max-samples", type=int, default=1000,
                        help="changes kept for late or lossy subscribers (default 1000)")
    parser.add_argument("--map-lease-s", type=positive, default=DEFAULT_LEASE_S,
                        help="the fleet's map lease, announced in every heartbeat: a vehicle "
                        "that has not heard the latest map for this long holds "
                        f"(default {DEFAULT_LEASE_S:g}; see docs/links.md)")
    parser.add_argument("--heartbeat-s", type=positive, default=DEFAULT_HEARTBEAT_S,
                        help="map heartbeat period, at most a third of the lease "
                        f"(default {DEFAULT_HEARTBEAT_S:g})")
    add_log_level_argument(parser, "WARNING")
    add_bus_arguments(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    configure_logging(args.log_level)
    try:
        settings = settings_from_args(args)
        config = MapServiceConfig(
            fleet=settings.fleet,
            area=OperatingArea(origin=args.origin, radius_m=args.area_radius_m),
            db_path=args.db, max_request_bytes=args.max_request_bytes,
            cache_max_samples=args.cache_max_samples,
            map_lease_s=args.map_lease_s, lease_heartbeat_s=args.heartbeat_s,
        )
        service = MapService(config)
    except (KeyNameError, StoreError, ValueError, OSError) as error:
        print(f"fleet map-service: {error}", file=sys.stderr)
        return EXIT_USAGE
    stop = stop_on_signals()
    try:
        session = open_session(settings)
    except BusError as error:
        print(f"fleet map-service: {error}", file=sys.stderr)
        return EXIT_UNREACHABLE_SERVICE

    def ready() -> None:
        event = {"event": "ready", "fleet": config.fleet, "revision": service.revision,
                 "db": str(config.db_path)}
        print(json.dumps(event), flush=True)

    with session:
        service.serve(session, stop, ready)
    return EXIT_OK


if __name__ == "__main__":
    from fleet.operator.commands.command import run_single

    sys.exit(run_single(register))
