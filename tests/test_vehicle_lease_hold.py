"""The shared vehicle agent's lost-link hold stops ON its route, as the sim node does: when the
map lease runs out it stops at the driver's braking distance along the route
(``fleet.vehicle.rules.lease_stop_m`` / ``stop_on_route``), never where it is (that left the
checked route near a corner: an autopilot brakes along its heading, past the corner, and flies
back). In process: ``KinematicDriver`` braking at 2 m/s² (36 m at 12 m/s), a real router and
map service, no planner (the test publishes the path). The lease is made stale by giving the
agent a lease that has heard nothing, and fresh again by applying the map revision it has.

Checked exactly on the agent's track log: every stretch of it lies on the route (shapely,
within ``TOL_M``: a MAVLink mission item's coordinates are whole 1e-7 degrees, so a waypoint
the vehicle turns at is up to ~8 mm from the route's vertex; the old rule overshot by metres).
Corner: the lease runs out less than a braking distance before a corner (a mission cut past
it); the valid twin, straight: far from the corner (a reposition on the leg).
"""

from __future__ import annotations

from pathlib import Path

import pytest
import zenoh
from shapely.geometry import LineString, Point

from fleet.contract import messages as wire
from fleet.contract.lease import MapLease
from fleet.vehicle.rules import lease_stop_m, stop_on_route
from sim_agents.vehicle.driver import KinematicDriver
from sim_agents.vehicle.kinematics import Limits
from tests.conftest import FRAME, MapServiceRunner, Router, wait_until
from tests.fleet_fixtures import UavBus, local, mission, read_track, uav_bus_fixture
from tests.test_mavsdk_plan import path_through
from tests.test_vehicle_driver import UAV, InProcessAgent
from tests.test_vehicle_separation import publish

STOPS = [(0.0, 0.0), (150.0, 0.0), (150.0, 80.0)]  # start, T1 (a corner), final
ROUTE = LineString(STOPS)
TOL_M = 0.01  # MAVLink's 1e-7 degree rounding of a mission item (<= 0.5e-7 deg per axis)

uav_bus = uav_bus_fixture(UAV)


def test_the_stop_point_is_on_the_route_past_its_corners() -> None:
    """Pure: the point along position -> ahead, the vertices before it; a duplicate of the
    position is a vertex passed at once; past the end, the last vertex."""
    assert lease_stop_m(12.0, 2.0) == 36.0 and lease_stop_m(12.0, 2.0, 0.5) == 42.0
    on_leg = stop_on_route((100.0, 0.0), [(150.0, 0.0), (150.0, 80.0)], 36.0)
    assert on_leg.xy == (136.0, 0.0) and on_leg.vertices_before == 0
    corner = stop_on_route((130.0, 0.0), [(150.0, 0.0), (150.0, 80.0)], 36.0)
    assert corner.xy == (150.0, 16.0) and corner.vertices_before == 1
    dup = stop_on_route((150.0, 0.0), [(150.0, 0.0), (150.0, 80.0)], 10.0)
    assert dup.xy == (150.0, 10.0) and dup.vertices_before == 1
    end = stop_on_route((150.0, 70.0), [(150.0, 80.0)], 36.0)
    assert end.xy == (150.0, 80.0) and end.vertices_before == 0
    assert stop_on_route((1.0, 2.0), [], 5.0).xy == (1.0, 2.0)


@pytest.mark.parametrize(("where", "by"), [((120.0, 132.0), "mission"),
                                           ((30.0, 60.0), "reposition")],
                         ids=["corner", "straight"])
def test_a_stale_lease_stops_the_vehicle_on_its_route(
        session: zenoh.Session, uav_bus: UavBus, map_service: MapServiceRunner,
        router: Router, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        where: tuple[float, float], by: str) -> None:
    driver = KinematicDriver(FRAME.to_wgs84(*STOPS[0]), limits=Limits(max_accel_m_s2=2.0))
    agent = InProcessAgent(router, uav_bus.fleet, driver, monkeypatch, tmp_path / "track.jsonl")
    try:
        agent.wait("connected", 10)
        uav_bus.send_mission(mission(uav_bus.fleet, UAV, STOPS, hover_s=0.0))
        path = path_through(STOPS, {1: wire.Task(type="pass")}).model_copy(update={
            "fleet": uav_bus.fleet, "uav_id": UAV, "mission_id": "m1", "altitude_m": 10.0})
        publish(session, uav_bus.fleet, path)
        agent.wait("started", 40)
        lo, hi = where
        wait_until(lambda: lo <= driver.xy[0] <= hi and driver.speed_m_s > 11.0, 40,
                   f"flying at cruise between x = {lo} and {hi}")
        agent.call(lambda: setattr(agent.node, "lease", MapLease()))  # heard nothing: stale
        hold = agent.wait("hold", 10)
        assert hold["by"] == by
        at = Point(local(hold["at"]))
        assert ROUTE.distance(at) < TOL_M  # on the route ...
        if by == "mission":
            assert at.y > 0.0  # ... past the corner
        wait_until(lambda: driver.speed_m_s == 0.0 and driver.mode == "HOLD", 30, "stopped")
        assert Point(driver.xy).distance(at) < TOL_M
        node = agent.node
        agent.call(lambda: node.lease.applied(node._map_revision))  # renewed by a heartbeat
        wait_until(lambda: any(e["fresh"] for e in agent.of("lease")), 20, "lease fresh")
        agent.wait("complete", 60)
    finally:
        agent.stop()
    points = [(float(p["xy"][0]), float(p["xy"][1]))  # type: ignore[index]
              for p in read_track(tmp_path / "track.jsonl")]
    assert len(points) > 10
    flown = LineString(points)
    assert ROUTE.buffer(TOL_M).covers(flown), \
        f"left the route by {flown.hausdorff_distance(ROUTE):.3f} m"
