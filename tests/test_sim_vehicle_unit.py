"""The simulated vehicle's pure parts: its kinematics, the shared vehicle rules on its routes
(``fleet.vehicle.rules``), and the kinematic driver (``sim_agents.vehicle.driver``) stopping
where the shared hold rule (``fleet.vehicle.mission.decide_hold``, the agent's) tells it: a zone
learned beyond the braking distance is never entered, one learned within it costs no more
than the braking distance. In process, no bus, stepped by hand (deterministic)."""

from __future__ import annotations

import asyncio
import itertools
import math
import random
from datetime import UTC, datetime

import pytest
import shapely
from shapely.geometry import LineString, box

from fleet.contract import messages as wire
from fleet.vehicle import mission as pl
from fleet.vehicle.driver import CMD_DO_CHANGE_SPEED, CMD_NAV_TAKEOFF, CMD_NAV_WAYPOINT, RouteItem
from fleet.vehicle.rules import (
    HOLD_BUFFER_M,
    Polyline,
    Zone,
    braking_distance,
    choose_join,
    decide,
    first_entry,
    hold_distance,
    segment_clear,
    zone_intervals,
)
from sim_agents.vehicle.driver import KinematicDriver
from sim_agents.vehicle.kinematics import Limits, advance
from tests.test_vehicle_fake import FRAME, HOME, item

LIMITS = Limits(max_speed_m_s=15.0, max_accel_m_s2=4.0, climb_rate_m_s=3.0)


def ident(lon: float, lat: float) -> tuple[float, float]:
    """A 'frame' for pure tests: (lon, lat) are taken as local metres."""
    return (lon, lat)


def make_path(legs: list[tuple[str | None, list[tuple[float, float]]]],
              tasks: dict[str, wire.Task] | None = None, revision: int = 1,
              map_revision: int = 0, mission_id: str = "m", escape: list | None = None,
              speed: float = 15.0, altitude: float = 30.0) -> wire.Path:
    tasks = tasks or {}
    targets = [wire.MissionTarget(id=t, position=pts[-1], task=tasks.get(t, wire.Task()))
               for t, pts in legs if t is not None]
    return wire.Path(
        fleet="f", uav_id="u", mission_id=mission_id, mission_revision=0,
        path_revision=revision, map_revision=map_revision, altitude_m=altitude,
        speed_m_s=speed, legs=[wire.PathLeg(from_target=None, to_target=t, waypoints=pts,
                                            length_m=LineString(pts).length)
                               for t, pts in legs],
        targets=targets, escape=escape, length_m=1.0,
        repair=wire.RepairInfo(full_plan=True, compute_ms=0.0),
        planned_at=datetime.now(UTC))


# --- kinematics ------------------------------------------------------------------------------

def test_accelerates_to_max_speed_and_never_exceeds_it() -> None:
    v, moved = advance(0.0, math.inf, 2.0, 15.0, 4.0)
    assert v == pytest.approx(8.0) and moved == pytest.approx(8.0)  # 1/2 a t^2
    v, _ = advance(v, math.inf, 10.0, 15.0, 4.0)
    assert v == pytest.approx(15.0)


def test_brakes_to_stop_exactly_at_the_stop_point() -> None:
    v, s, stop = 15.0, 0.0, 100.0
    speeds = []
    while not (v == 0.0 and s == stop):
        v, ds = advance(v, stop - s, 0.05, 15.0, 4.0)
        s = stop if ds >= stop - s else s + ds
        speeds.append(v)
        assert s <= stop
    # it braked at about a = 4: the speed drops by at most a*dt (+ the final snap) per step
    drops = [a - b for a, b in itertools.pairwise(speeds)]
    assert max(drops[:-1]) <= 4.0 * 0.05 + 1e-9
    assert braking_distance(15.0, 4.0) == pytest.approx(28.125)


def test_polyline_is_exact_at_vertices() -> None:
    line = Polyline([(0, 0), (0, 0), (3, 4), (3, 10)])
    assert line.points == [(0.0, 0.0), (3.0, 4.0), (3.0, 10.0)]
    assert line.length == pytest.approx(11.0)
    assert line.at(5.0) == (3.0, 4.0) and line.at(8.0) == pytest.approx((3.0, 7.0))
    assert line.direction(5.0) == pytest.approx((0.0, 1.0))


# --- the shared rules on a route -------------------------------------------------------------

ZONE = Zone("z", box(400, -50, 500, 50))


def test_entry_point_and_stop_point() -> None:
    line = Polyline([(0, 0), (1000, 0)])
    ivs = zone_intervals(line, [ZONE])
    assert len(ivs) == 1 and ivs[0].s_in == pytest.approx(400.0) \
        and ivs[0].s_out == pytest.approx(500.0)
    assert first_entry(ivs, 100.0) == ivs[0]
    assert first_entry(ivs, 600.0) is None
    d = decide(ivs, [ZONE], (100.0, 0.0), 100.0, 15.0, 4.0, path_valid=False)
    assert d.hold_s == pytest.approx(400.0 - HOLD_BUFFER_M) and d.entry_zone == "z"
    # learned too late to stop before: stop at the braking distance
    assert hold_distance(400.0, 390.0, 15.0, 4.0) == pytest.approx(390.0 + 28.125)


def test_boundary_is_allowed_interior_is_not() -> None:
    along = Polyline([(0, 50), (1000, 50)])  # along the top edge
    assert zone_intervals(along, [ZONE]) == []
    corner = Polyline([(0, 0), (400, 50), (1000, 100)])  # touches a corner only
    assert zone_intervals(corner, [ZONE]) == []
    assert segment_clear((0, 0), (400, 50), [ZONE])
    assert not segment_clear((0, 0), (450, 0), [ZONE])
    # from inside, the way out is allowed (it crosses the zone it is in)
    assert segment_clear((450, 0), (450, 50), [ZONE])


def test_inside_a_zone_waits_for_a_valid_path_then_leaves() -> None:
    line = Polyline([(450, 0), (450, 50), (450, 200)])
    ivs = zone_intervals(line, [ZONE])
    waiting = decide(ivs, [ZONE], (450.0, 0.0), 0.0, 0.0, 4.0, path_valid=False)
    assert waiting.hold_s == 0.0 and waiting.inside == {"z"}
    leaving = decide(ivs, [ZONE], (450.0, 0.0), 0.0, 0.0, 4.0, path_valid=True)
    assert leaving.hold_s is None


def test_join_prefers_the_second_point_and_avoids_zones() -> None:
    pts = [(90.0, 0.0), (300.0, 100.0), (600.0, 100.0)]
    assert choose_join((100.0, 0.0), pts, [ZONE]) == 1
    blocker = Zone("b", box(150, 20, 250, 80))
    assert choose_join((100.0, 0.0), pts, [blocker]) == 0
    assert choose_join((100.0, 0.0), pts, [blocker, Zone("c", box(92, -5, 98, 5))]) is None


# --- the kinematic driver holding where the shared rule says ---------------------------------

ALT_M = 30.0


def _flying(points: list[tuple[float, float]]) -> KinematicDriver:
    """A kinematic driver flying ``points`` (local metres, flown exactly: ``know_exact``) at
    15 m/s and ``ALT_M``, past its climb, with its turn points kept (as under a track log)."""
    d = KinematicDriver(HOME, limits=LIMITS)
    d.on_position = lambda: None
    d.know_exact([FRAME.to_wgs84(*p) for p in points])
    route = [item(CMD_NAV_TAKEOFF, points[0], z=ALT_M), item(CMD_DO_CHANGE_SPEED, param2=15.0),
             *[item(CMD_NAV_WAYPOINT, p, z=ALT_M) for p in points[1:]]]
    asyncio.run(d.upload_mission(route, 0))
    asyncio.run(d.arm())
    asyncio.run(d.start_mission())
    while d.alt_m < ALT_M:
        d.step(0.1)
    return d


def _ahead(d: KinematicDriver) -> list[tuple[float, float]]:
    """The route still to fly: the driver's waypoints from its current item on."""
    return [d._item_xy(it) for it in d.items[d.current:] if it.command == CMD_NAV_WAYPOINT]


def _hold_as_the_agent_does(d: KinematicDriver, decision: pl.HoldDecision) -> None:
    """The agent's two ways to hold (``VehicleAgent._hold`` / ``_hold_ahead``): a reposition
    onto the point, or, beyond the next waypoint(s), the mission cut at the point."""
    assert decision.hold_at is not None
    lon, lat = FRAME.to_wgs84(*decision.hold_at)
    if decision.vertices_before == 0:
        asyncio.run(d.goto(lat, lon, d.state.abs_alt_m))
        return
    d.know_exact([(lon, lat)])
    cut: list[RouteItem] = [item(CMD_DO_CHANGE_SPEED, param2=15.0),
                            *[item(CMD_NAV_WAYPOINT, p, z=ALT_M)
                              for p in _ahead(d)[:decision.vertices_before]],
                            item(CMD_NAV_WAYPOINT, decision.hold_at, z=ALT_M)]
    asyncio.run(d.upload_mission(cut, 0))


def _fly_on(d: KinematicDriver, seconds: float, dt: float) -> list[tuple[float, float]]:
    """Step ``seconds``: every position, with the turn points between (the exact track)."""
    track = [d.xy]
    for _ in range(round(seconds / dt)):
        d.step(dt)
        track += [FRAME.to_local(lon, lat) for lon, lat, _alt in d.take_turn_points()]
        track.append(d.xy)
    return track


def _enters(track: list[tuple[float, float]], zone: Zone) -> bool:
    return bool(shapely.relate_pattern(LineString(track), zone.core, "T********"))


def test_a_zone_learned_midway_is_never_entered_and_without_the_hold_it_is() -> None:
    path = [(0.0, 0.0), (1000.0, 0.0)]
    d = _flying(path)
    _fly_on(d, 10.0, 0.1)  # learns of the zone here, at full speed
    assert d.speed_m_s == pytest.approx(15.0) and d.xy[0] < 400.0 - 2 * braking_distance(15, 4)
    decision = pl.decide_hold(d.xy, _ahead(d), [ZONE], False, d.speed_m_s, d.hold_decel_m_s2)
    assert decision.hold_at == pytest.approx((400.0 - HOLD_BUFFER_M, 0.0), abs=1e-5)
    _hold_as_the_agent_does(d, decision)
    track = _fly_on(d, 60.0, 0.1)
    assert d.mode == "HOLD" and d.speed_m_s == 0.0
    assert d.xy == pytest.approx(decision.hold_at, abs=1e-6)
    assert max(x for x, _ in track) == pytest.approx(decision.hold_at[0], abs=1e-6)
    assert not _enters(track, ZONE)
    twin = _flying(path)  # the twin: told nothing, it flies through the zone
    assert _enters(_fly_on(twin, 90.0, 0.1), ZONE)


def test_learned_within_braking_distance_it_stops_at_the_braking_distance() -> None:
    d = _flying([(0.0, 0.0), (1000.0, 0.0)])
    while d.xy[0] < 390.0:
        d.step(0.1)
    x0, v = d.xy[0], d.speed_m_s
    assert v == pytest.approx(15.0)
    decision = pl.decide_hold(d.xy, _ahead(d), [ZONE], False, v, d.hold_decel_m_s2)
    assert decision.hold_at == d.xy  # "where it is": it brakes, then stands back on it
    _hold_as_the_agent_does(d, decision)
    track = _fly_on(d, 60.0, 0.1)
    assert max(x for x, _ in track) == pytest.approx(x0 + braking_distance(v, 4.0), abs=1e-6)
    assert d.mode == "HOLD" and d.speed_m_s == 0.0 and d.xy == pytest.approx((x0, 0.0))


@pytest.mark.parametrize("seed", range(12))
def test_random_routes_never_enter_a_zone_learned_beyond_braking_distance(seed: int) -> None:
    """Random routes, zones learned at a random moment ahead of the vehicle (some within its
    braking distance), the shared rule decided once, flown as the agent flies a hold: beyond
    the braking distance, no zone is entered and it stands at least ``HOLD_BUFFER_M`` before
    the first entry; within it, it stops within the braking distance."""
    rng = random.Random(seed)
    pts = [(0.0, 0.0)]
    for _ in range(6):
        pts.append((pts[-1][0] + rng.uniform(50, 400), pts[-1][1] + rng.uniform(-300, 300)))
    d = _flying(pts)
    dt = rng.choice([0.05, 0.4, 1.0])
    _fly_on(d, rng.uniform(0, 30), dt)
    here, ahead, v_learn = d.xy, _ahead(d), d.speed_m_s
    assert ahead, "the mission is not over"
    line = Polyline([here, *ahead])
    shape = LineString(line.points)
    zones = []
    for k in range(3):  # zones across the route ahead, some possibly within braking distance
        c = shape.interpolate(rng.uniform(5, 1200))
        zones.append(Zone(f"z{k}", box(c.x - 40, c.y - 40, c.x + 40, c.y + 40)))
    decision = pl.decide_hold(here, ahead, zones, False, v_learn, d.hold_decel_m_s2)
    first = first_entry(zone_intervals(line, zones), 0.0)
    assert (decision.hold_at is None) == (first is None)
    if decision.hold_at is not None:
        _hold_as_the_agent_does(d, decision)
    track = _fly_on(d, 300.0, dt)
    allowance = braking_distance(v_learn, 4.0) + 1e-6
    if first is None:
        assert not any(_enters(track, z) for z in zones)
    elif first.s_in > allowance + HOLD_BUFFER_M:
        assert d.mode == "HOLD" and d.speed_m_s == 0.0
        assert line.project(d.xy) <= first.s_in - HOLD_BUFFER_M + 0.01
        for z in zones:
            assert not _enters(track, z), z.id
    else:
        assert max(line.project(p) for p in track) <= allowance + 1e-6
