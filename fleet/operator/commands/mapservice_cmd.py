"""``fleet map-service``: run the map service (the sole owner of a fleet's zone set)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from fleet.cli.argtypes import lon_lat, positive
from fleet.cli.service import Service, add_service_arguments, run_service
from fleet.contract.errors import UsageError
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
    add_service_arguments(parser, "WARNING")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    return run_service("fleet map-service", args, serve)


def serve(svc: Service) -> None:
    args = svc.args
    try:
        config = MapServiceConfig(
            fleet=svc.fleet,
            area=OperatingArea(origin=args.origin, radius_m=args.area_radius_m),
            db_path=args.db, max_request_bytes=args.max_request_bytes,
            cache_max_samples=args.cache_max_samples,
            map_lease_s=args.map_lease_s, lease_heartbeat_s=args.heartbeat_s,
        )
        service = MapService(config)
    except (KeyNameError, StoreError, ValueError, OSError) as error:
        raise UsageError(str(error)) from None
    service.serve(svc.open_bus(), svc.stop, lambda: svc.ready(
        fleet=config.fleet, revision=service.revision, db=str(config.db_path)))


if __name__ == "__main__":
    from fleet.operator.commands.command import run_single

    sys.exit(run_single(register))
