"""``python -m agents.mavsdk_vehicle --uav ID --connect udpin://127.0.0.1:14540 [--sysid N]``.

One agent per vehicle. Prints JSON lines on stdout (``{"event": "ready", ...}`` once it serves,
then ``connected``, ``upload``, ``started``, ``repair``, ``hold``, ``fence``, ...); stops on
SIGINT or SIGTERM. Exit codes (``fleet.contract.errors.ExitCode``): 0 stopped, 2 bad usage, 3 the
bus could not be opened, 5 no autopilot found in time (or its connection could not be opened).

``--connect`` takes both sides, told apart by their form: a MAVSDK connection URL
(``scheme://...``: ``udpin://``, ``udpout://``, ``tcpout://``, ``serial://``) is the autopilot
(exactly one; default ``udpin://0.0.0.0:14540``), a Zenoh endpoint (``tcp/host:port``) is the
bus, as for every other fleet command.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from fleet.cli.argtypes import positive, sysid
from fleet.cli.service import Service, add_service_arguments, run_service
from fleet.contract.errors import UsageError
from fleet.vehicle.entry import add_vehicle_arguments, serve_agent

DEFAULT_MAVLINK = "udpin://0.0.0.0:14540"


def _count(low: int, high: int):  # type: ignore[no-untyped-def]
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError as error:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from error
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"expected {low}..{high}, got {value}")
        return value
    return parse


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m agents.mavsdk_vehicle",
        description="Fly one UAV's planned paths on a PX4 autopilot through MAVSDK: missions, "
        "in-flight repair, hold before known zones, geofence as a second layer.",
    )
    add_vehicle_arguments(
        p, rate_help="telemetry rate on the bus (default 5)",
        track_help="append every position sample and mission item reached as JSON lines, "
        "local metres: the exact flown track, for tests and plots")
    p.add_argument("--sysid", type=sysid, default=None,
                   help="fly the autopilot with this MAVLink system id (several on one port)")
    p.add_argument("--autopilot-timeout-s", type=positive, default=30.0,
                   help="give up (exit 5) if no autopilot appears within this (default 30)")
    p.add_argument("--acceptance-m", type=positive, default=2.0,
                   help="waypoint acceptance radius (default 2)")
    p.add_argument("--no-geofence", action="store_true",
                   help="do not upload the active zones as a PX4 geofence")
    p.add_argument("--max-fence-items", type=_count(0, 64), default=64,
                   help="fence item budget (PX4: 64 in total)")
    p.add_argument("--max-mission-items", type=_count(1, 100_000), default=None,
                   help="waypoints per upload (default: all; an autopilot rejecting a long "
                   "mission also gets it in windows)")
    p.add_argument("--ground-amsl-m", type=float, default=0.0,
                   help="ground elevation for zones with AMSL limits (default 0)")
    add_service_arguments(p, "WARNING")
    for action in p._actions:
        if action.dest == "connect":
            action.help = ("a MAVSDK URL of the autopilot (scheme://..., e.g. "
                           "udpin://127.0.0.1:14540; PX4 SITL instance i: 14540+i) or a Zenoh "
                           "endpoint of the bus (tcp/host:port); repeatable")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    return run_service("agents.mavsdk_vehicle", build_parser().parse_args(argv), serve)


def serve(svc: Service) -> int | None:
    args = svc.args
    mavlink = [c for c in args.connect if "://" in c]
    args.connect = [c for c in args.connect if "://" not in c]
    if len(mavlink) > 1:
        raise UsageError("one autopilot per agent: got --connect " + ", ".join(mavlink))
    args.mavlink = mavlink[0] if mavlink else DEFAULT_MAVLINK
    from agents.mavsdk_vehicle.link import Link  # loads libmavsdk
    from fleet.vehicle.agent import Options, VehicleAgent

    options = Options(connect=args.mavlink, sysid=args.sysid, rate_hz=args.rate_hz,
                      autopilot_timeout_s=args.autopilot_timeout_s,
                      acceptance_m=args.acceptance_m, geofence=not args.no_geofence,
                      max_fence_items=args.max_fence_items,
                      max_mission_items=args.max_mission_items,
                      ground_amsl_m=args.ground_amsl_m, map_lease_s=args.map_lease_s,
                      track_file=args.track_file)
    return serve_agent(
        svc, lambda session, fleet, uav: VehicleAgent(session, fleet, uav, options,
                                                      Link(options.connect, options.sysid)),
        connect=args.mavlink, sysid=args.sysid)


if __name__ == "__main__":
    sys.exit(main())
