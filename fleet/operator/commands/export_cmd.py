"""``fleet export --uav U FILE``: a live UAV's current path, for ground-control tools.

::

    fleet export --uav uav1 uav1.plan        # QGroundControl plan (mission + geofences)
    fleet export --uav uav1 uav1.waypoints   # MAVLink WPL 110
    fleet export --uav uav1 uav1.kml         # Google Earth

Reads the UAV's latest path (the planner's cached samples on ``uav/<U>/path``: the highest
``path_revision`` heard within ``--settle-s`` of the first) and the map snapshot (the zones, as
exclusion fences; the operating area as the inclusion fence), then writes the file its
extension names (:mod:`fleet.operator.formats.export_files`).

Exit codes: 0 written, 1 the file could not be written, 2 bad usage, 3 no router, map service or
path for that UAV within ``--timeout-s``.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from pathlib import Path
from typing import Any

import zenoh.ext as ext
from pydantic import ValidationError

from fleet.cli.argtypes import non_negative, positive
from fleet.cli.main import EXIT_FAILED, EXIT_OK, EXIT_UNREACHABLE_SERVICE, EXIT_USAGE, help_text
from fleet.contract import keys
from fleet.contract import messages as wire
from fleet.contract.bus import BusError, add_bus_arguments, open_session, settings_from_args
from fleet.contract.mission_formats import from_path
from fleet.operator.formats.export_files import MISSION_EXTENSIONS, write_mission_file
from fleet.services.map_client import MapClient, MapServiceError, MapServiceUnreachable


def latest_path(session: Any, fleet: str, uav_id: str, timeout_s: float,
                settle_s: float) -> wire.Path | None:
    """The highest-revision path the UAV's planner still has cached (None on timeout)."""
    best: dict[str, wire.Path] = {}
    first = threading.Event()

    def on_sample(sample: Any) -> None:
        try:
            msg = wire.parse_message(sample.payload.to_bytes())
        except ValidationError:
            return
        if isinstance(msg, wire.Path) and msg.uav_id == uav_id:
            if "p" not in best or msg.path_revision > best["p"].path_revision:
                best["p"] = msg
            first.set()

    sub = ext.declare_advanced_subscriber(
        session, keys.uav(fleet, uav_id, "path"), on_sample,
        history=ext.HistoryConfig(detect_late_publishers=True, max_samples=1),
    )
    try:
        if not first.wait(timeout_s):
            return None
        time.sleep(settle_s)
        return best.get("p")
    finally:
        sub.undeclare()  # type: ignore[no-untyped-call]


def cmd_export(args: argparse.Namespace) -> int:
    target = Path(args.file)
    if target.suffix.lower() not in MISSION_EXTENSIONS:
        print(f"fleet export: {target}: unknown format (one of "
              f"{', '.join(MISSION_EXTENSIONS)})", file=sys.stderr)
        return EXIT_USAGE
    try:
        keys.check_chunk(args.uav)
        settings = settings_from_args(args)
        with open_session(settings) as session:
            client = MapClient(session, settings.fleet, args.timeout_s)
            status = client.status()
            snapshot = client.snapshot()
            path = latest_path(session, settings.fleet, args.uav, args.timeout_s, args.settle_s)
    except keys.KeyNameError as error:
        print(f"fleet export: {error}", file=sys.stderr)
        return EXIT_USAGE
    except (BusError, MapServiceUnreachable, MapServiceError) as error:
        print(f"fleet export: {error}", file=sys.stderr)
        return EXIT_UNREACHABLE_SERVICE
    if path is None:
        print(f"fleet export: no path from {args.uav!r} in fleet {settings.fleet!r} within "
              f"{args.timeout_s:g} s (is its planner running?)", file=sys.stderr)
        return EXIT_UNREACHABLE_SERVICE
    active = set(snapshot.active_zone_ids)
    zones = [z for z in snapshot.zones if z.id in active]
    mission = from_path(path, zones, hover_s=args.hover_s,
                        area=(status.area.origin, status.area.radius_m))
    try:
        write_mission_file(target, mission)
    except OSError as error:
        print(f"fleet export: cannot write {target}: {error.strerror or error}",
              file=sys.stderr)
        return EXIT_FAILED
    print(f"wrote {args.uav} path revision {path.path_revision} (map revision "
          f"{path.map_revision}, {len(mission.waypoints)} waypoints, {len(zones)} zones) "
          f"to {target}")
    return EXIT_OK


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "export", help="write a live UAV's current path as a QGC .plan, WPL or KML file",
        description=help_text(__doc__), formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--uav", required=True, help="the UAV id (e.g. uav1)")
    p.add_argument("file", metavar="FILE",
                   help="output file: .plan, .waypoints/.txt, .kml or .kmz")
    p.add_argument("--timeout-s", type=positive, default=5.0,
                   help="seconds to wait for the map service and the path (default 5)")
    p.add_argument("--settle-s", type=non_negative, default=0.3,
                   help="after the first path, listen this long for a newer one (default 0.3)")
    p.add_argument("--hover-s", type=non_negative, default=0.0,
                   help="hold time written at each target waypoint (default 0)")
    add_bus_arguments(p)
    p.set_defaults(func=cmd_export)


if __name__ == "__main__":
    from fleet.operator.commands.command import run_single

    sys.exit(run_single(register))
