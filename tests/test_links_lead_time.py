"""Planners plan in 4-D for zones with lead time (``agents.planner.lead_time``), in process.

A zone the map knows but whose validity window opens later is an obstacle to the plan when it
opens before the UAV would have flown the plan to its end (conservatively, for the whole plan);
it is routed around *before* it activates (in process, and end to end: the planner agent's
path avoids it before it opens, and the sim vehicle never holds for it). The valid twins: a
zone that opens only after the mission's end, or whose window has closed, is flown through as
before. Paths are checked
exactly against the zone (shapely), never by sampling.
"""

from __future__ import annotations

import itertools
from datetime import UTC, datetime, timedelta
from pathlib import Path
from types import MappingProxyType

import pytest
from shapely.geometry import LineString

from agents.planner.core import PlannerCore
from agents.planner.lead_time import due, opens_at
from fleet.contract import messages as wire
from fleet.services.map_client import MapClient, MapState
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
    start_planner,
    start_vehicle_at,
    uav_bus_fixture,
    zone_polygon,
)

NOW = datetime(2026, 6, 1, 12, 0, tzinfo=UTC)
SPEED_M_S = 15.0
STOPS = [(0.0, 0.0), (2000.0, 0.0), (2000.0, 0.0)]  # 2 km east: 133 s at 15 m/s


def _zone(start_s: float | None, end_s: float | None = None) -> wire.Zone:
    window = {k: (NOW + timedelta(seconds=v)).isoformat()
              for k, v in (("start", start_s), ("end", end_s)) if v is not None}
    return square_zone("Z", 1000.0, 0.0, side_m=200.0, validity=window)


def _plan(zone: wire.Zone, active: bool = False) -> wire.Path:
    core = PlannerCore("f", "u", FRAME, wall_clock=lambda: NOW.timestamp(),
                       perf_clock=itertools.count().__next__, settle_s=0.0)
    state = MapState(1, MappingProxyType({zone.id: zone}),
                     frozenset({zone.id}) if active else frozenset())
    assert core.on_map(state) is None  # no mission yet
    path = core.on_mission(mission("f", "u", STOPS, hover_s=1.0, speed_m_s=SPEED_M_S))
    assert path is not None
    return path


def _track(path: wire.Path) -> list[tuple[float, float]]:
    return [local(p) for leg in path.legs for p in leg.waypoints]


def test_a_zone_opening_before_the_uav_gets_there_is_routed_around_before_it_opens() -> None:
    zone = _zone(start_s=30.0)  # it opens 30 s from now; the UAV is there at ~60 s
    assert not zone.is_active(NOW)
    track = _track(_plan(zone))
    never_enters(track, zone_polygon(zone))  # exact: the path goes around it
    assert LineString(track).length > 2000.0 + 1.0  # a detour, not the straight leg


def test_the_valid_twin_a_zone_opening_after_the_mission_is_flown_through() -> None:
    zone = _zone(start_s=1000.0)  # the plan ends at ~134 s: it is not there yet
    track = _track(_plan(zone))
    assert LineString(track).length == pytest.approx(2000.0, abs=1e-6)  # straight on
    assert LineString(track).intersects(zone_polygon(zone))


def test_a_closed_window_is_no_obstacle_and_an_active_zone_still_is() -> None:
    closed = _zone(start_s=-100.0, end_s=-10.0)
    assert LineString(_track(_plan(closed))).length == pytest.approx(2000.0, abs=1e-6)
    active = _zone(start_s=-10.0)
    never_enters(_track(_plan(active, active=True)), zone_polygon(active))


def test_the_horizon_rule_is_the_stated_overlap() -> None:
    zone = _zone(start_s=100.0)
    at = opens_at(zone, NOW)
    assert at == NOW + timedelta(seconds=100.0)
    planner_zone = object()
    pending = [(at, planner_zone)]
    # due when it opens (less the 1 s margin) within the plan's remaining time
    assert due(pending, NOW, horizon_s=99.0) == (planner_zone,)  # type: ignore[arg-type]
    assert due(pending, NOW, horizon_s=98.9) == ()  # type: ignore[arg-type]
    assert opens_at(_zone(start_s=-5.0), NOW) is None  # already open: not "pending"


# --- end to end: planner agent + sim vehicle on a router -----------------------------------

UAV = "lt1"
LINE = [(0.0, 0.0), (1300.0, 0.0), (1300.0, 150.0)]
uav_bus = uav_bus_fixture(UAV)


def test_e2e_a_lead_time_zone_is_routed_around_before_it_opens_and_never_held_for(
        uav_bus: UavBus, map_service: MapServiceRunner, map_client: MapClient,
        processes: Processes, router: Router, tmp_path: Path) -> None:
    start_planner(processes, router, uav_bus.fleet, UAV, tmp_path / "planner.log")
    start_vehicle_at(processes, router, uav_bus.fleet, UAV, LINE[0], tmp_path / "vehicle.log",
                     "--time-scale", "5", "--track-file", str(tmp_path / "track.jsonl"))
    uav_bus.send_mission(mission(uav_bus.fleet, UAV, LINE, hover_s=1.0))
    wait_until(lambda: uav_bus.en_route_past(100.0), 30, "the vehicle en route")
    here = local(uav_bus.last_telemetry().position)  # type: ignore[union-attr]
    opens = wire.utc_now() + timedelta(seconds=6)
    zone = square_zone("lead", here[0] + 600.0, 0.0, side_m=100.0,
                       validity={"start": opens.isoformat()})
    poly = zone_polygon(zone)
    reply = map_client.add(zone)
    assert reply.accepted
    wait_until(lambda: any(s.message.map_revision >= reply.revision  # type: ignore[attr-defined]
                           for s in uav_bus.snapshot("paths")), 10, "a path for the zone")
    first = next(s for s in uav_bus.snapshot("paths")
                 if s.message.map_revision >= reply.revision)  # type: ignore[attr-defined]
    assert first.wall < opens.timestamp()  # planned around before the zone opened
    assert isinstance(first.message, wire.Path)
    never_enters(_track(first.message), poly)
    wait_until(lambda: uav_bus.events("mission_complete"), 60, "mission_complete")
    holds = [e for e in uav_bus.events("holding") if "lead" in e.detail]
    assert holds == []  # routed around: the vehicle never had to hold before it
    never_enters([tuple(p["xy"]) for p in read_track(tmp_path / "track.jsonl")],  # type: ignore[misc]
                 poly)
