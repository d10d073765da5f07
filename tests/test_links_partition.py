"""A UAV host cut off from the ground: real processes across network namespaces.

Ground (the test's side of the veth): a router, the map service, the operator's session (zone
edits, the mission). UAV host (its own namespace): a router meshed to the ground router over
the veth, the planner agent and the sim vehicle as its clients. The link is cut for 20 s while
zones are added on the vehicle's path: the vehicle must hold within lease + 1 s (its map lease
runs out), never enter a zone (the exact track log against the zones, shapely), and complete
its mission once the link heals, on a map that has every zone.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh
from shapely.geometry import LineString, Point

from fleet.contract.bus import BusSettings, open_session
from fleet.services.map_client import MapClient
from tests.conftest import (
    FRAME,
    MapServiceRunner,
    Processes,
    Router,
    square_zone,
    wait_until,
)
from tests.fleet_fixtures import (
    UavBus,
    local,
    mission,
    never_enters,
    read_track,
    wait_ready_line,
    zone_polygon,
)
from tests.links_fleet import UAV_ROUTER, ground_router, start_uav_router
from tests.netns import UavHost, netns_or_skip

UAV = "u1"
LEASE_S = 3.0
PARTITION_S = 20.0
SCALE = 2.0  # simulated seconds per wall second
SPEED_M_S = 15.0
MAX_ACCEL_M_S2 = 4.0  # the sim vehicle's default
STOPS = [(0.0, 0.0), (1500.0, 0.0), (1500.0, 100.0)]


@pytest.fixture
def uav_host(processes: Processes) -> Iterator[UavHost]:
    yield from netns_or_skip(processes, "p")


@pytest.fixture
def ground(uav_host: UavHost, processes: Processes, tmp_path: Path) -> tuple[Router, int]:
    return ground_router(uav_host, processes, tmp_path / "ground-router.log")


def _in_uav(uav_host: UavHost, module: str, *args: str) -> list[str]:
    return uav_host.argv([sys.executable, "-m", module, *args])


def test_partitioned_uav_holds_within_the_lease_never_enters_new_zones_and_completes(
        uav_host: UavHost, ground: tuple[Router, int], processes: Processes,
        tmp_path: Path) -> None:
    router, veth_port = ground
    fleet = "part"
    with open_session(BusSettings(mode="client", connect=(router.endpoint,),
                                  fleet=fleet)) as session:
        _run(session, uav_host, router, veth_port, fleet, processes, tmp_path)


def _run(session: zenoh.Session, uav_host: UavHost, router: Router, veth_port: int,
         fleet: str, processes: Processes, tmp_path: Path) -> None:
    client = MapClient(session, fleet, timeout_s=5.0)
    MapServiceRunner(router, fleet, tmp_path / "zones.db", processes, tmp_path).start(client)
    start_uav_router(uav_host, processes, veth_port, tmp_path / "uav-router.log")
    bus_flags = ["--connect", UAV_ROUTER, "--fleet", fleet]
    processes.start(_in_uav(uav_host, "agents.planner", "--uav", UAV, *bus_flags,
                            "--log-level", "INFO"), tmp_path / "planner.log")
    start = FRAME.to_wgs84(*STOPS[0])
    track_file = tmp_path / "track.jsonl"
    vehicle = processes.start(_in_uav(
        uav_host, "sim_agents.vehicle", "--uav", UAV, *bus_flags, "--log-level", "INFO",
        "--time-scale", str(SCALE), "--start", f"{start[0]},{start[1]}",
        "--track-file", str(track_file)), tmp_path / "vehicle.log")
    wait_ready_line(vehicle, 30)
    bus = UavBus(session, fleet, UAV)
    try:
        # the mission gets there and the vehicle flies, lease fresh (the valid twin)
        bus.send_mission(mission(fleet, UAV, STOPS, hover_s=1.0, speed_m_s=SPEED_M_S))

        wait_until(lambda: bus.en_route_past(150.0), 60, "the vehicle en route")
        flying = bus.last_telemetry()
        assert flying is not None and flying.map_lease == "fresh"
        uav_host.partition()
        cut_at = time.monotonic()
        here_x = local(flying.position)[0] + SPEED_M_S * SCALE * 0.5  # telemetry age margin
        # two zones ahead on its path, added while it cannot hear of them; without a hold it
        # would reach both well within the partition
        zones = [square_zone("cut-a", here_x + 300.0, 0.0, side_m=60.0),
                 square_zone("cut-b", here_x + 500.0, 0.0, side_m=60.0)]
        polys = [zone_polygon(z) for z in zones]
        reach_s = (here_x + 500.0 + 30.0 - here_x) / (SPEED_M_S * SCALE)
        assert reach_s < PARTITION_S
        straight = LineString(STOPS[:2])
        assert all(straight.intersects(p) for p in polys)  # they are on its path
        revisions = []
        for zone in zones:
            reply = client.add(zone)
            assert reply.accepted, reply
            revisions.append(reply.revision)
        time.sleep(max(0.0, cut_at + PARTITION_S - time.monotonic()))
        uav_host.heal()
        healed_at = time.monotonic()
        wait_until(lambda: bus.events("mission_complete"), 120, "mission_complete after heal")
        # the map converged: the vehicle flew a path planned on every zone
        lease_holds = [e for e in bus.events("holding") if "map lease" in e.detail]
        # at most one event for the hold (sent while cut off: it may be lost with the link)
        assert len(lease_holds) <= 1
        paths = [s.message for s in bus.snapshot("paths")]
        assert max(p.map_revision for p in paths) >= revisions[-1]  # type: ignore[attr-defined]
    finally:
        bus.close()
    track = read_track(track_file)
    xy = [tuple(p["xy"]) for p in track]
    # 0 incursions, exactly, over the whole flight
    for poly in polys:
        never_enters(xy, poly)  # type: ignore[arg-type]
    # it held during the partition, and had begun to by lease + 1 s: from then on it moved at
    # most its braking distance from full speed
    during = [p for p in track if cut_at <= float(p["t"]) <= healed_at]  # type: ignore[arg-type]
    assert any(p["state"] == "holding" for p in during), "no hold during the partition"
    held = [p for p in during if p["state"] == "holding"]
    hold_xy = Point(held[-1]["xy"])  # type: ignore[arg-type]
    by = cut_at + LEASE_S + 1.0
    at_by = min(during, key=lambda p: abs(float(p["t"]) - by))  # type: ignore[arg-type]
    braking_m = SPEED_M_S ** 2 / (2 * MAX_ACCEL_M_S2)
    moved = Point(at_by["xy"]).distance(hold_xy)  # type: ignore[arg-type]
    assert moved <= braking_m + 1e-6, f"{moved:.1f} m after lease + 1 s"
    # it stayed put until the link healed
    later = [Point(p["xy"]).distance(hold_xy) for p in held  # type: ignore[arg-type]
             if float(p["t"]) >= float(held[0]["t"])]  # type: ignore[arg-type]
    assert max(later) < 1e-6
    assert math.isfinite(hold_xy.x)
