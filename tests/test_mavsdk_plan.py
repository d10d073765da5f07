"""Unit tests of the MAVSDK vehicle agent's pure parts (paths → missions, the hold rule, the
geofence) and of the emulated autopilot's vehicle model; plus who may import ``mavsdk``."""

from __future__ import annotations

import asyncio
import math
from datetime import UTC, datetime
from pathlib import Path

import pytest
from shapely.geometry import Point, Polygon

from agents.mavsdk_vehicle.link import UploadRejected
from fleet.contract import messages as wire
from fleet.vehicle import mission as pl
from fleet.vehicle.agent import Options as NodeOptions
from fleet.vehicle.agent import VehicleAgent
from fleet.vehicle.rules import HOLD_BUFFER_M, Zone, choose_join, flatten, known_zone
from sim_agents.autopilot.model import (
    CMD_DO_CHANGE_SPEED,
    CMD_NAV_LAND,
    CMD_NAV_WAYPOINT,
    Item,
    Vehicle,
)
from tests.conftest import FRAME, circle_zone, square_zone
from tests.test_architecture import ROOT, imported_roots, sources


def zones_of(zones: list[wire.Zone]) -> list[Zone]:
    """The wire zones as the vehicle sees them (``fleet.vehicle.rules.known_zone``)."""
    return [k for k in (known_zone(z, FRAME) for z in zones) if k is not None]


def path_through(points: list[tuple[float, float]], targets: dict[int, wire.Task],
                 lands: bool = True) -> wire.Path:
    """A path with one leg per segment; ``targets``: vertex index → task of a target there."""
    ll = [FRAME.to_wgs84(*p) for p in points]
    legs = []
    for k in range(len(ll) - 1):
        to = f"T{k + 1}" if (k + 1) in targets else None
        legs.append(wire.PathLeg(from_target=None, to_target=to, waypoints=[ll[k], ll[k + 1]],
                                 length_m=math.dist(points[k], points[k + 1])))
    mission_targets = [wire.MissionTarget(id=f"T{v}", position=ll[v], task=t)
                       for v, t in sorted(targets.items())]
    return wire.Path(fleet="f", uav_id="u", mission_id="m", mission_revision=0, path_revision=1,
                     map_revision=0, altitude_m=30.0, speed_m_s=12.0, legs=legs,
                     targets=mission_targets, length_m=0.0, final_reachable=lands,
                     repair=wire.RepairInfo(full_plan=True, compute_ms=0.0),
                     planned_at=datetime.now(UTC))


def test_mission_items_from_a_path() -> None:
    pts = [(0.0, 0.0), (100.0, 0.0), (100.0, 100.0), (200.0, 100.0)]
    path = path_through(pts, {1: wire.Task(type="hover", duration_s=4.0),
                              2: wire.Task(type="pass")})
    flat = flatten(path, FRAME.to_local)
    assert len(flat.points) == 4 and flat.lands
    m = pl.build_mission(flat, 0, 30.0, 12.0, done=set())
    commands = [s.command for s in m.specs]
    assert commands == [pl.CMD_DO_CHANGE_SPEED] + [pl.CMD_NAV_WAYPOINT] * 4 + [pl.CMD_NAV_LAND]
    assert m.specs[0].param2 == 12.0
    wps = m.specs[1:5]
    assert [s.param1 for s in wps] == [0.0, 4.0, 0.0, 0.0]  # hover time at T1 only
    assert all(s.param2 == pl.DEFAULT_ACCEPTANCE_M and s.z == 30.0 for s in wps)
    assert all(s.frame == pl.FRAME_GLOBAL_RELATIVE_ALT_INT for s in wps)
    lon, lat = FRAME.to_wgs84(*pts[2])
    assert (wps[2].x, wps[2].y) == (round(lat * 1e7), round(lon * 1e7))
    assert m.targets == [None, None, "T1", "T2", None, None]
    # from vertex 2, T1 done: no hover left, no T1
    later = pl.build_mission(flat, 2, 30.0, 12.0, done={"T1"})
    assert later.vertices == [None, 2, 3, 3] and later.targets == [None, "T2", None, None]
    # a window of two waypoints: no landing yet
    window = pl.build_mission(flat, 0, 30.0, 12.0, done=set(), window=2)
    assert window.last_vertex == 1 and not window.complete and not window.lands
    # a path that does not reach the final point does not land
    open_end = flatten(path_through(pts, {}, lands=False), FRAME.to_local)
    assert not pl.build_mission(open_end, 0, 30.0, 12.0, set()).lands


def test_hold_rule() -> None:
    zone = zones_of([square_zone("Z", east_m=150.0, north_m=0.0, side_m=40.0)])
    ahead = [(100.0, 0.0), (300.0, 0.0)]
    d = pl.decide_hold((0.0, 0.0), ahead, zone, path_valid=False)
    assert d.hold_at is not None and "Z" in d.reason
    assert math.isclose(d.hold_at[0], 130.0 - HOLD_BUFFER_M, abs_tol=1e-4)
    assert d.vertices_before == 1  # fly to (100, 0) first, then to the hold point
    # a route that stays clear: fly on
    assert pl.decide_hold((0.0, 0.0), [(0.0, 100.0)], zone, path_valid=False).hold_at is None
    # inside a zone: an invalid path holds where it is, a valid one (the way out) is flown
    inside = pl.decide_hold((150.0, 0.0), [(150.0, 50.0)], zone, path_valid=False)
    assert inside.hold_at == (150.0, 0.0) and inside.inside == ("Z",)
    assert pl.decide_hold((150.0, 0.0), [(150.0, 50.0)], zone, path_valid=True).hold_at is None
    # the entry closer than the braking distance: hold at once
    close = pl.decide_hold((127.0, 0.0), ahead[1:], zone, path_valid=False, speed_m_s=10.0)
    assert close.hold_at == (127.0, 0.0)
    # a hold mission: the route up to the hold point, ending there
    path = path_through([(0.0, 0.0), (100.0, 0.0), (300.0, 0.0)], {1: wire.Task(type="pass")})
    flat = flatten(path, FRAME.to_local)
    cut = pl.hold_mission(flat, 1, d.vertices_before, d.hold_at, 30.0, 12.0, set(), 2.0,
                          FRAME.to_wgs84)
    assert cut.cut and not cut.lands and cut.vertices == [None, 1, None]
    assert cut.targets == [None, "T1", None]


def test_geofence_budget_nearest_first_and_conservative() -> None:
    zones = [square_zone(f"S{i:02d}", east_m=200.0 * (i + 1), north_m=0.0, side_m=50.0)
             for i in range(20)]
    zones.append(circle_zone("C", east_m=-300.0, north_m=0.0, radius_m=40.0))
    # a 200-vertex "circle" polygon, near the vehicle
    ring = [FRAME.to_wgs84(100 * math.cos(a), 500 + 100 * math.sin(a))
            for a in (2 * math.pi * k / 200 for k in range(200))]
    ring.append(ring[0])
    zones.append(wire.Zone.model_validate({"id": "P", "name": "P", "geometry": {
        "type": "Polygon", "coordinates": [[list(p) for p in ring]]}}))
    zones.append(square_zone("HERE", east_m=0.0, north_m=0.0, side_m=60.0))
    known = zones_of(zones)
    fence = pl.select_fence(known, (0.0, 0.0), 30.0, FRAME.to_wgs84)
    assert len(fence.specs) <= pl.MAX_FENCE_ITEMS
    assert "HERE" in fence.left_out  # PX4 would drop a fence the vehicle is inside
    assert "C" in fence.zone_ids and "P" in fence.zone_ids and "P" in fence.simplified
    circles = [s for s in fence.specs if s.command == pl.CMD_FENCE_CIRCLE_EXCLUSION]
    assert len(circles) == 1 and circles[0].param1 >= 40.0
    # the simplified polygon contains the zone
    p_items = [s for s in fence.specs if s.command == pl.CMD_FENCE_POLYGON_EXCLUSION
               and math.dist(FRAME.to_local(s.y / 1e7, s.x / 1e7), (0.0, 500.0)) < 200.0]
    assert 3 <= len(p_items) <= 8
    p_zone = next(z for z in known if z.id == "P")
    p_poly = Polygon([FRAME.to_local(s.y / 1e7, s.x / 1e7) for s in p_items])
    assert p_poly.buffer(1e-3).contains(p_zone.shape)
    # nearest first: the squares kept are the nearest ones
    squares = [z for z in fence.zone_ids if z.startswith("S")]
    assert squares == [f"S{i:02d}" for i in range(len(squares))]
    assert set(fence.left_out) >= {f"S{i:02d}" for i in range(len(squares), 20)}
    # a zone out of the flight altitude band is not fenced
    high = square_zone("HIGH", east_m=0.0, north_m=-300.0, side_m=50.0,
                       lower={"value": 100.0, "reference": "AGL"})
    assert "HIGH" not in pl.select_fence(zones_of([high]), (0.0, 0.0), 30.0,
                                         FRAME.to_wgs84).zone_ids


def test_join_prefers_the_second_point_unless_it_crosses_a_zone() -> None:
    path = path_through([(0.0, 0.0), (100.0, 0.0), (200.0, 0.0)], {})
    flat = flatten(path, FRAME.to_local)
    assert choose_join((10.0, 10.0), flat.points, []) == 1
    wall = zones_of([square_zone("W", east_m=50.0, north_m=5.0, side_m=10.0)])
    assert choose_join((10.0, 10.0), flat.points, wall) == 0
    # far from the path's start (a path not made from here): the vertex ahead
    longer = flatten(path_through([(0.0, 0.0), (100.0, 0.0), (200.0, 0.0), (300.0, 0.0)],
                                     {}), FRAME.to_local)
    assert choose_join((150.0, 5.0), longer.points, []) == 2


def test_autopilot_model_flies_a_mission() -> None:
    v = Vehicle(speed_m_s=10.0, climb_rate_m_s=5.0)
    v.set_items([Item(0, CMD_DO_CHANGE_SPEED, None, 0.0, 1.0, 20.0),
                 Item(1, CMD_NAV_WAYPOINT, (100.0, 0.0), 10.0, 0.0, 2.0),
                 Item(2, CMD_NAV_WAYPOINT, (100.0, 100.0), 10.0, 3.0, 2.0),
                 Item(3, CMD_NAV_LAND, (100.0, 100.0), 0.0)])
    assert not v.start_mission()  # not armed
    assert v.arm(True) and v.takeoff()
    for _ in range(100):
        v.step(0.05)
    assert v.mode == "hold" and math.isclose(v.alt_m, v.takeoff_alt_m)
    assert v.start_mission()
    done: list[int] = []
    t = 0.0
    while v.armed and t < 60:
        done += v.step(0.05)
        t += 0.05
    # item 0 (DO_CHANGE_SPEED) was executed at once on the start, never flown as an item
    assert done == [1, 2, 3] and v.mode == "ready" and v.landed and not v.armed
    assert v.speed_m_s == 20.0
    assert math.dist(v.xy, (100.0, 100.0)) < 1e-6
    # fly-through at 20 m/s over ~200 m, a 3 s hover, climbs and the landing
    assert 13.0 < t < 20.0


def test_autopilot_model_holds_and_resumes_at_the_current_item() -> None:
    v = Vehicle(speed_m_s=10.0)
    v.set_items([Item(0, CMD_NAV_WAYPOINT, (0.0, 0.0), 0.0),
                 Item(1, CMD_NAV_WAYPOINT, (100.0, 0.0), 0.0),
                 Item(2, CMD_NAV_WAYPOINT, (200.0, 0.0), 0.0)])
    v.arm(True)
    v.start_mission()
    for _ in range(40):
        v.step(0.1)
    v.hold((50.0, 10.0))
    for _ in range(40):
        v.step(0.1)
    assert math.dist(v.xy, (50.0, 10.0)) < 1e-6 and v.current == 1
    assert v.set_current(2) and v.start_mission()
    for _ in range(300):
        v.step(0.1)
    assert v.mode == "hold" and v.mission_finished and math.dist(v.xy, (200.0, 0.0)) < 2.1


@pytest.mark.parametrize("package", ["planner_core", "fleet", "agents", "sim_agents"])
def test_only_the_mavsdk_modules_import_mavsdk(package: str) -> None:
    allowed = {ROOT / "agents" / "mavsdk_vehicle", ROOT / "sim_agents" / "autopilot"}
    for path in sources(package):
        if "mavsdk" in imported_roots(path):
            assert path.parent in allowed, f"{path.relative_to(ROOT)} imports mavsdk"


def test_agents_never_import_sim_agents() -> None:
    for path in sources("agents"):
        assert "sim_agents" not in imported_roots(path), str(path.relative_to(ROOT))


def test_mavsdk_agent_modules_without_mavsdk_stay_pure() -> None:
    plan_src = Path(pl.__file__)
    assert "mavsdk" not in imported_roots(plan_src)
    assert Point(0, 0).distance(Point(1, 0)) == 1.0


class _TooSmallAutopilot:
    """A stand-in for ``link.Link`` whose autopilot has room for ``slots`` mission items."""

    def __init__(self, slots: int) -> None:
        self.slots = slots
        self.uploads: list[int] = []

    async def upload_mission(self, specs: list[pl.Spec], current: int = 0
                             ) -> tuple[float, float]:
        self.uploads.append(len(specs))
        if len(specs) > self.slots:
            raise UploadRejected("mission upload: TOO_MANY_MISSION_ITEMS", too_many=True)
        return 0.001, 0.001


def test_a_rejected_long_mission_goes_up_in_windows() -> None:
    pts = [(100.0 * k, 0.0) for k in range(12)]
    path = path_through(pts, {3: wire.Task(type="hover", duration_s=1.0)})
    autopilot = _TooSmallAutopilot(slots=5)
    node = VehicleAgent(None, "f", "u", NodeOptions(), link=autopilot)  # type: ignore[arg-type]
    node.frame = FRAME
    mission = asyncio.run(node._upload(flatten(path, FRAME.to_local), 0, path))
    assert autopilot.uploads[0] == 1 + 12 + 1  # speed, 12 waypoints, land: rejected
    assert autopilot.uploads[-1] <= 5 and len(mission.specs) <= 5
    assert not mission.complete and mission.first_vertex == 0
    assert mission.specs[0].command == pl.CMD_DO_CHANGE_SPEED


def test_a_deconfliction_hold_ends_the_mission_at_the_leg_start_not_as_hover_time() -> None:
    """A hold ends at a wall-clock instant (the agent goes on after it): no hover time; with
    ``stop_vertex`` (a hold still due) the mission ends at the leg start. The valid twin: the
    same path without it is the whole path."""
    path = path_through([(0, 0), (100, 0), (200, 0)], {1: wire.Task(type="pass")})
    held = path.model_copy(update={"holds": [wire.PathHold(
        leg=1, wait_s=12.0, until=datetime(2030, 1, 1, tzinfo=UTC))]})
    flat = flatten(held, FRAME.to_local)
    plain = pl.build_mission(flat, 0, 30.0, 12.0, done=set())
    mission = pl.build_mission(flat, 0, 30.0, 12.0, done=set(), stop_vertex=1)
    assert [s.param1 for s in plain.specs if s.command == CMD_NAV_WAYPOINT] == [0.0, 0.0, 0.0]
    assert plain.complete and plain.lands
    assert [v for v in mission.vertices if v is not None] == [0, 1]
    assert not mission.complete and not mission.lands and mission.last_vertex == 1
