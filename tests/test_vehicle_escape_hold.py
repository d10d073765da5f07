"""A hold inside a zone while escaping it (issue 17, session 10): the vehicle stops on its
route ahead, never flies back into the zone.

At 50 UAVs (bench_fleet, Dec 2026) the exact incursion check found 9-11 entries per run, each
reported at a point ~1 mm inside a zone's edge: a UAV inside a new zone flew the planner's
escape (straight out to the zone's edge); a later map change (another UAV's zone) made its
path not valid for the map, and the hold rule (inside a zone with a path not valid: stop) held
it by a reposition *where it is* -- a position read before the step's awaits. Moving, it braked
past that point (in the escape's last metres: out of the zone, to the edge) and flew back to
it, into the zone (up to 7.3 m deep). The stop is now on the route ahead (braking after
``LEASE_REACTION_S``, as the lease hold), or the route's end if nearer: the escape's end.

In process: the one vehicle agent on the kinematic driver (braking at 1 m/s², so the escape's
braking phase is long), a real router and map service, no planner (the test publishes the
paths the planner would). Exact: the incursion check of the launcher on the agent's track log.
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path
from typing import Any

import pytest
import zenoh
from shapely.geometry import Point

from fleet.contract import messages as wire
from fleet.operator.launch.incursions import TrackPoint, ZoneInterval, find_incursions
from fleet.services.map_client import MapClient
from fleet.vehicle.rules import CORE_TOL_M
from sim_agents.vehicle.driver import KinematicDriver
from sim_agents.vehicle.kinematics import Limits
from tests.conftest import FRAME, MapServiceRunner, Router, square_zone, wait_until
from tests.fleet_fixtures import UavBus, mission, read_track, uav_bus_fixture, zone_polygon
from tests.test_mavsdk_plan import path_through
from tests.test_vehicle_driver import UAV, InProcessAgent
from tests.test_vehicle_separation import publish

uav_bus = uav_bus_fixture(UAV)
#: the zone around the pad: its south edge is the escape's end, 100 m south
HALF_M = 100.0
LIMITS = Limits(max_speed_m_s=12.0, max_accel_m_s2=1.0, climb_rate_m_s=5.0)
TIME_SCALE = 2.0


def _path(bus: UavBus, revision: int, map_revision: int, legs_through: list[tuple[float, float]],
          escape: list[tuple[float, float]] | None = None) -> wire.Path:
    path = path_through(legs_through, {}, lands=False)
    return path.model_copy(update={
        "fleet": bus.fleet, "uav_id": UAV, "mission_id": "m1", "altitude_m": 10.0,
        "path_revision": revision, "map_revision": map_revision,
        "legs": [] if escape else path.legs, "final_reachable": not escape,
        "escape": [FRAME.to_wgs84(*p) for p in escape] if escape else None})


def _escaping(session: zenoh.Session, bus: UavBus, map_client: MapClient, router: Router,
              tmp_path: Path, monkeypatch: pytest.MonkeyPatch, time_scale: float = TIME_SCALE
              ) -> tuple[KinematicDriver, InProcessAgent, int]:
    """In the air over its pad (0, 0), then a zone around it and the planner's escape south
    to the zone's edge, valid for that map; returns the driver, the agent, the map revision."""
    driver = KinematicDriver(FRAME.to_wgs84(0.0, 0.0), limits=LIMITS, time_scale=time_scale)
    agent = InProcessAgent(router, bus.fleet, driver, monkeypatch, tmp_path / "track.jsonl")
    try:
        agent.wait("connected", 10)
        bus.send_mission(mission(bus.fleet, UAV, [(0.0, 0.0), (0.0, 0.0)], hover_s=0.0,
                                 altitude_m=10.0, speed_m_s=12.0))
        publish(session, bus.fleet, _path(bus, 1, 0, [(0.0, 0.0), (0.0, 0.0)]))
        agent.wait("started", 30)
        reply = map_client.add(square_zone("Z", side_m=2 * HALF_M))
        assert reply.accepted
        wait_until(lambda: agent.node._map_revision >= reply.revision, 10, "Z heard")
        publish(session, bus.fleet, _path(bus, 2, reply.revision, [(0.0, 0.0), (0.0, 0.0)],
                                          escape=[(0.0, 0.0), (0.0, -HALF_M)]))
        agent.wait("repair", 10)
    except BaseException:
        agent.stop()
        raise
    return driver, agent, reply.revision


def _track(tmp_path: Path) -> list[TrackPoint]:
    return [TrackPoint(float(p["t"]), float(p["xy"][0]), float(p["xy"][1]))  # type: ignore[index,arg-type]
            for p in read_track(tmp_path / "track.jsonl")]


def _another_zone(map_client: MapClient, agent: InProcessAgent, zone_id: str) -> int:
    """A zone far away: the escape is no longer valid for the map (nothing else changes)."""
    reply = map_client.add(square_zone(zone_id, east_m=2000.0, north_m=2000.0, side_m=40.0))
    assert reply.accepted
    wait_until(lambda: agent.node._map_revision >= reply.revision, 10, f"{zone_id} heard")
    return reply.revision


def _hold_for(agent: InProcessAgent, map_revision: int) -> dict[str, Any]:
    """The agent's hold for ``map_revision`` (waited for)."""
    wait_until(lambda: any(h["map_revision"] == map_revision for h in agent.of("hold")), 10,
               f"a hold for map revision {map_revision}")
    return next(h for h in agent.of("hold") if h["map_revision"] == map_revision)


def test_a_hold_inside_near_the_escapes_end_stops_at_the_edge_never_flies_back_in(
        session: zenoh.Session, uav_bus: UavBus, map_service: MapServiceRunner,
        map_client: MapClient, router: Router, tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch) -> None:
    driver, agent, _rev = _escaping(session, uav_bus, map_client, router, tmp_path,
                                    monkeypatch)
    try:
        # in the escape's braking phase: 40 m to the edge (braking from ~8.9 m/s takes 40 m)
        wait_until(lambda: driver.xy[1] < -(HALF_M - 40.0), 60, "40 m before the edge")
        assert driver.speed_m_s > 1.0
        revision = _another_zone(map_client, agent, "Far1")
        hold = _hold_for(agent, revision)
        assert "inside zone Z" in hold["reason"]
        # held at the escape's end (the zone's edge), not where it was (40 m inside: it would
        # brake out to the edge and fly back in)
        assert math.dist(FRAME.to_local(*hold["at"]), (0.0, -HALF_M)) < 1e-6
        wait_until(lambda: driver.mode == "HOLD" and driver.speed_m_s == 0.0
                   and agent.node.phase.value == "holding", 60, "holding")
        # where braking ended: at the escape's end, the zone's edge (out of its interior)
        assert math.dist(driver.xy, (0.0, -HALF_M)) < 1e-6
        assert driver.hold_xy is not None and math.dist(driver.hold_xy, (0.0, -HALF_M)) < 1e-6
    finally:
        agent.stop()
    track = _track(tmp_path)
    zone = ZoneInterval("Z", zone_polygon(square_zone("Z", side_m=2 * HALF_M)), -math.inf)
    assert find_incursions({UAV: track}, [zone], grace_s=0.0) == []
    last = track[-1]
    assert not zone.shape.buffer(-CORE_TOL_M).contains(Point(last.x, last.y))


def test_a_hold_inside_early_in_the_escape_stops_ahead_and_the_next_path_flies_out(
        session: zenoh.Session, uav_bus: UavBus, map_service: MapServiceRunner,
        map_client: MapClient, router: Router, tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch) -> None:
    """The valid twin: held deep inside (braking ends inside the zone), it stands there on
    its route -- never back toward where the hold was decided -- and the next escape, valid
    for the map, takes it out."""
    driver, agent, _rev = _escaping(session, uav_bus, map_client, router, tmp_path,
                                    monkeypatch)
    try:
        wait_until(lambda: driver.xy[1] < -10.0, 60, "10 m into the escape")
        revision = _another_zone(map_client, agent, "Far1")
        hold = _hold_for(agent, revision)
        assert "inside zone Z" in hold["reason"]
        wait_until(lambda: driver.mode == "HOLD" and driver.speed_m_s == 0.0, 60, "standing")
        held = driver.xy
        assert -HALF_M + 1.0 < held[1] < -10.0  # inside Z, on the escape, ahead of -10 m
        publish(session, uav_bus.fleet, _path(uav_bus, 3, revision, [held, held],
                                              escape=[held, (0.0, -HALF_M)]))
        # the mission's last item: the edge in 1e-7 degrees (within ~6 mm; this in-process
        # agent has no ``know_exact``, the sim process's map back to the exact point)
        wait_until(lambda: math.dist(driver.xy, (0.0, -HALF_M)) < 0.01
                   and driver.speed_m_s == 0.0, 60, "at the zone's edge")
    finally:
        agent.stop()
    track = _track(tmp_path)
    ys = [p.y for p in track]
    assert all(b <= a + 1e-9 for a, b in itertools.pairwise(ys)), "it flew back"
    assert all(abs(p.x) < 1e-6 for p in track)  # on the escape's line throughout
    zone = ZoneInterval("Z", zone_polygon(square_zone("Z", side_m=2 * HALF_M)), -math.inf)
    assert find_incursions({UAV: track}, [zone], grace_s=0.0) == []


def test_a_zone_across_the_escape_beyond_braking_stops_the_hold_before_it(
        session: zenoh.Session, uav_bus: UavBus, map_service: MapServiceRunner,
        map_client: MapClient, router: Router, tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch) -> None:
    """Review NOTE V-a: the stop ahead (braking after the 0.5 s reaction) was not checked
    against the zone whose edit made the path not valid: a zone W across the escape, beyond
    the braking distance but within the reaction's metres, was flown into. The stop is now
    before W (its buffer, or the braking distance if W is nearer): the vehicle never enters
    W. The first test above is the twin (no zone ahead: the stop is the escape's end)."""
    # The simulated world runs at a quarter of wall time, so the 0.15 s of flight allowed
    # below until the edit acts are 0.6 s of wall time for the edit to be committed, heard
    # and decided on (review V1: at time scale 1, 0.15 s of wall time, a loaded machine made
    # the entry into W physically unavoidable, and the test failed although the code is right)
    driver, agent, _rev = _escaping(session, uav_bus, map_client, router, tmp_path,
                                    monkeypatch, time_scale=0.25)
    try:
        wait_until(lambda: driver.xy[1] < -20.0, 90, "20 m into the escape")
        y, v = driver.xy[1], driver.speed_m_s
        braking = v * v / (2 * LIMITS.max_accel_m_s2)
        # W's near edge beyond the braking distance, allowing 0.15 s of flight until the edit
        # acts (it flies v x 0.15 on, accelerating: its braking distance grows as much)
        near = y - braking - 2 * 0.15 * v - 0.2
        w = square_zone("W", east_m=0.0, north_m=near - 5.0, side_m=10.0)
        assert y - near < braking + 0.5 * v  # within the old stop's reach
        reply = map_client.add(w)
        assert reply.accepted
        hold = _hold_for(agent, reply.revision)
        assert "inside zone Z" in hold["reason"]
        wait_until(lambda: driver.mode == "HOLD" and driver.speed_m_s == 0.0, 90, "standing")
    finally:
        agent.stop()
    track = _track(tmp_path)
    w_zone = ZoneInterval("W", zone_polygon(w), -math.inf)
    assert find_incursions({UAV: track}, [w_zone], grace_s=0.0) == []
