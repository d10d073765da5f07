"""The entry point of a vehicle agent process, written once for every driver
(``python -m sim_agents.vehicle``: the kinematic driver; ``python -m agents.mavsdk_vehicle``:
MAVSDK → PX4). ``fleet.cli.service.run_service`` does what every process does (log level, bus
flags, signals, exit codes, the ready line); this module adds what every *vehicle* does:

- :func:`add_vehicle_arguments`: the flags of every vehicle (``--uav``, ``--rate-hz``,
  ``--map-lease-s``, ``--track-file``), with one meaning;
- :func:`serve_agent`: check the UAV id, open the bus, build the agent with its driver on the
  asyncio loop, serve it until SIGINT/SIGTERM, the ready line with the fleet and the UAV.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from fleet.cli.argtypes import positive
from fleet.cli.service import Service
from fleet.contract.keys import check_chunk

if TYPE_CHECKING:
    import asyncio

    import zenoh

    from fleet.vehicle.agent import VehicleAgent

#: ``build(session, fleet, uav)``: the agent with its driver, made on the running loop
BuildAgent = Callable[["zenoh.Session", str, str], "VehicleAgent"]


def add_vehicle_arguments(p: argparse.ArgumentParser, *, rate_help: str,
                          track_help: str) -> None:
    """The flags every vehicle agent takes (``rate_help``, ``track_help``: what the rate and
    the track log are for this driver)."""
    p.add_argument("--uav", required=True, help="the UAV id (keys uav/<ID>/...)")
    p.add_argument("--rate-hz", type=positive, default=5.0, help=rate_help)
    p.add_argument("--map-lease-s", type=positive, default=None, metavar="S",
                   help="hold when the latest map has not been heard for S seconds (default: "
                   "the fleet's lease, announced by the map service; docs/links.md)")
    p.add_argument("--track-file", type=Path, default=None, metavar="PATH", help=track_help)


def serve_agent(svc: Service, build: BuildAgent, **ready: object) -> int | None:
    """Serve the agent ``build`` makes until the process is told to stop; its exit code.
    ``ready``: the fields of the ready line besides the fleet and the UAV."""
    fleet, uav = svc.fleet, svc.args.uav
    check_chunk(uav)  # bad input reported before the bus is tried
    session = svc.open_bus()

    async def run(stop: asyncio.Event) -> int:
        agent = build(session, fleet, uav)
        return await agent.serve(stop, lambda: svc.ready(fleet=fleet, uav=uav, **ready))

    return svc.run_async(run)
