"""``PlannerCore`` in-process: the planner agent's decisions without a bus or a process.

The same scenarios as ``test_planner_agent`` (which keeps the thin end-to-end layer: the real
process on a real router and map service), fed straight to the core: map states, a mission,
telemetry. Geometry is checked exactly (shapely), the clock is an argument.
"""

from __future__ import annotations

import math
from dataclasses import replace
from datetime import UTC, datetime
from types import MappingProxyType

import shapely
from shapely.geometry import LineString, Polygon

from agents.planner.core import PlannerCore
from fleet.contract import messages as wire
from fleet.services.map_client import MapState
from tests.conftest import FRAME, square_zone
from tests.fleet_fixtures import mission as fleet_mission
from tests.test_planner_agent import UAV, local_legs, mission, zone_polygon

FLEET = "core"


def _state(revision: int, *zones: wire.Zone) -> MapState:
    return MapState(revision, MappingProxyType({z.id: z for z in zones}),
                    frozenset(z.id for z in zones))


def _enters(line: LineString, poly: Polygon) -> bool:
    return bool(shapely.relate_pattern(line, poly, "T********"))


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def _planned(settle_s: float = 0.0, clock: Clock | None = None) -> tuple[PlannerCore, wire.Path]:
    core = PlannerCore(FLEET, UAV, FRAME, settle_s=settle_s, perf_clock=clock or Clock())
    assert core.on_map(_state(1)) is None  # no mission yet: nothing to plan
    path = core.on_mission(mission(FLEET))
    assert path is not None
    return core, path


def test_a_mission_is_planned_in_full_for_the_current_map() -> None:
    _, first = _planned()
    assert first.repair.full_plan and first.map_revision == 1
    assert len(first.legs) == 6 and all(len(leg.waypoints) == 2 for leg in first.legs)
    assert [t.id for t in first.targets] == ["T1", "T2", "T3", "T4", "T5"]


def test_new_zone_across_one_leg_recomputes_exactly_that_leg() -> None:
    core, first = _planned()
    mid = local_legs(first)[2].interpolate(0.5, normalized=True)
    zone = square_zone("cut", mid.x, mid.y, side_m=60.0)
    poly = zone_polygon(zone)
    assert [k for k, line in enumerate(local_legs(first)) if line.intersects(poly)] == [2]
    second = core.on_map(_state(2, zone))
    assert second is not None and second.map_revision == 2
    assert second.path_revision > first.path_revision and not second.repair.full_plan
    assert second.repair.recomputed == [2] and second.repair.kept == [0, 1, 3, 4, 5]
    for k in (0, 1, 3, 4, 5):
        assert wire.to_json_bytes(second.legs[k]) == wire.to_json_bytes(first.legs[k])
    assert len(second.legs[2].waypoints) > 2
    assert not any(_enters(line, poly) for line in local_legs(second))


def test_zone_touching_no_leg_gives_no_path_but_the_status_moves_on() -> None:
    core, _ = _planned()
    assert core.on_map(_state(2, square_zone("far", 1200, -2000, side_m=100.0))) is None
    status = core.status()
    assert status.map_revision == 2 and status.path_map_revision == 1
    assert status.state == "planned" and status.repairs == 0
    # the valid twin: a zone across a leg does give a path
    assert core.on_map(_state(3, square_zone("near", 400, 300, side_m=60.0))) is not None


def test_a_jump_of_several_revisions_is_planned_for_the_latest_zone_set() -> None:
    core, start = _planned()
    mids = [local_legs(start)[k].interpolate(0.5, normalized=True) for k in (1, 5)]
    z1, z5 = (square_zone(f"z{k}", p.x, p.y, side_m=40.0) for k, p in zip((1, 5), mids,
                                                                         strict=True))
    latest = core.on_map(_state(5, z1, z5))  # revisions 2..4 never seen (z3 came, went)
    assert latest is not None and latest.map_revision == 5
    for zone in (z1, z5):
        assert not any(_enters(line, zone_polygon(zone)) for line in local_legs(latest))


def test_a_restarted_core_waits_for_telemetry_and_resumes_the_remaining_targets() -> None:
    clock = Clock()
    core = PlannerCore(FLEET, UAV, FRAME, settle_s=1.0, perf_clock=clock)
    core.on_map(_state(1))
    assert core.on_mission(mission(FLEET)) is None  # deferred: the UAV may be flying
    assert core.next_tick_in_s() == 1.0
    _, first = _planned()
    here = local_legs(first)[2].interpolate(0.3, normalized=True)
    resumed = core.on_telemetry(wire.Telemetry(
        fleet=FLEET, uav_id=UAV, seq=0, time=datetime.now(UTC),
        position=FRAME.to_wgs84(here.x, here.y), alt_m=60.0, velocity_m_s=(8.0, -6.0, 0.0),
        state=wire.VehicleState.EN_ROUTE, mission_id="m1", path_revision=first.path_revision,
        leg_index=2, next_target="T3", targets_done=["T1", "T2"]))
    assert resumed is not None
    assert [t.id for t in resumed.targets] == ["T3", "T4", "T5"]
    assert sorted(resumed.done_targets) == ["T1", "T2"]
    assert shapely.Point(FRAME.to_local(*resumed.legs[0].waypoints[0])).distance(here) < 1e-6
    assert resumed.legs[-1].to_target is None


def test_without_telemetry_the_deferred_plan_is_made_when_the_settling_time_is_over() -> None:
    clock = Clock()
    core = PlannerCore(FLEET, UAV, FRAME, settle_s=1.0, perf_clock=clock)
    core.on_map(_state(1))
    assert core.on_mission(mission(FLEET)) is None
    clock.t += 0.5
    assert core.tick() is None  # not yet
    clock.t += 0.5
    path = core.tick()
    assert path is not None and path.repair.full_plan
    assert [t.id for t in path.targets] == ["T1", "T2", "T3", "T4", "T5"]
    assert core.next_tick_in_s() is None


def test_a_replayed_or_older_mission_is_not_planned_again() -> None:
    core, first = _planned()
    assert core.on_mission(mission(FLEET)) is None  # the same revision again
    newer = core.on_mission(mission(FLEET, revision=2))  # the valid twin
    assert newer is not None and newer.path_revision > first.path_revision


# --- a UAV inside a zone: its escape plan (issue 17) ---------------------------------------

ESCAPE_STOPS = [(-300.0, 0.0), (0.0, 200.0), (300.0, 0.0)]


def _escaping(*zones: wire.Zone) -> tuple[PlannerCore, wire.Path]:
    """A UAV flying at (-150, 60), caught by a 200 m square zone centred at (-150, 100) (its
    nearest way out: south), with ``zones`` also active: the plan it gets (an escape)."""
    core = PlannerCore(FLEET, UAV, FRAME, settle_s=0.0, perf_clock=Clock())
    core.on_map(_state(1))
    assert core.on_mission(fleet_mission(FLEET, UAV, ESCAPE_STOPS)) is not None
    core.on_telemetry(wire.Telemetry(
        fleet=FLEET, uav_id=UAV, seq=1, time=datetime.now(UTC),
        position=FRAME.to_wgs84(-150.0, 60.0), alt_m=40.0, velocity_m_s=(10.0, 0.0, 0.0),
        state=wire.VehicleState.EN_ROUTE, mission_id="m1", path_revision=1))
    path = core.on_map(_state(2, square_zone("caught", -150.0, 100.0, side_m=200.0), *zones))
    assert path is not None and path.escape is not None and path.repair.cause == "escape"
    (x0, y0), (x1, y1) = (FRAME.to_local(*p) for p in path.escape)
    assert (x0, y0) == (-150.0, 60.0) or math.dist((x0, y0), (-150.0, 60.0)) < 1e-6
    assert abs(x1 + 150.0) < 1e-6 and abs(y1) < 1e-6  # out to the south, its boundary
    return core, path


def test_an_escape_plan_stays_when_a_zone_meets_neither_its_legs_nor_its_escape() -> None:
    core, path = _escaping()
    assert path.legs  # the rest of the mission is reachable from the exit
    assert core.on_map(_state(3, square_zone("caught", -150.0, 100.0, side_m=200.0),
                              square_zone("far", 1200, -2000, side_m=100.0))) is None
    assert core.status().map_revision == 3
    # the valid twin: a small zone across the escape segment (inside the zone the UAV is in,
    # so it meets no leg) is planned for: a new path, its legs clear of it
    cut = square_zone("cut", -150.0, 40.0, side_m=2.0)
    poly = zone_polygon(cut)
    assert not any(line.intersects(poly.buffer(5.0)) for line in local_legs(path))
    again = core.on_map(_state(4, square_zone("caught", -150.0, 100.0, side_m=200.0),
                               square_zone("far", 1200, -2000, side_m=100.0), cut))
    assert again is not None and again.map_revision == 4 and again.escape is not None
    assert LineString([FRAME.to_local(*p) for p in again.escape]).intersects(poly)
    assert not any(_enters(line, poly) for line in local_legs(again))


def test_an_escape_plan_without_legs_stays_when_a_zone_does_not_meet_its_escape() -> None:
    blocked = (square_zone("t1", 0.0, 200.0, side_m=60.0),
               square_zone("final", 300.0, 0.0, side_m=60.0))
    core, path = _escaping(*blocked)
    assert not path.legs and not path.final_reachable  # nothing reachable: the escape only
    caught = square_zone("caught", -150.0, 100.0, side_m=200.0)
    # on every map change it re-published the same escape (27 of 48 planners at 50 UAVs)
    assert core.on_map(_state(3, caught, *blocked,
                              square_zone("far", 1200, -2000, side_m=100.0))) is None
    # the valid twin: a zone across the escape is planned for (a new path)
    cut = square_zone("cut", -150.0, 40.0, side_m=2.0)
    again = core.on_map(_state(4, caught, *blocked, cut))
    assert again is not None and again.map_revision == 4 and again.escape is not None
    assert LineString([FRAME.to_local(*p) for p in again.escape]).intersects(zone_polygon(cut))


def _telemetry(position: tuple[float, float], state: wire.VehicleState, path_revision: int,
               alt_m: float = 0.0, done: tuple[str, ...] = ()) -> wire.Telemetry:
    return wire.Telemetry(
        fleet=FLEET, uav_id=UAV, seq=0, time=datetime.now(UTC), position=position, alt_m=alt_m,
        velocity_m_s=(0.0, 0.0, 0.0), state=state, mission_id="m1", path_revision=path_revision,
        leg_index=0, next_target="T1", targets_done=list(done))


def test_a_separation_replan_on_the_ground_keeps_the_plan_a_full_plan_would_remake() -> None:
    """A UAV on its pad (telemetry: idle at the mission's start) asked to re-plan for a
    conflicting intent gets its plan again, as a new path (for the deconfliction to resolve
    again), without planning it again: the same legs a full plan of the same problem makes."""
    core, first = _planned()
    m = core.mission
    assert m is not None
    assert core.on_telemetry(_telemetry(m.start, wire.VehicleState.IDLE,
                                        first.path_revision)) is None
    again = core.replan("separation")
    assert again is not None and again.path_revision > first.path_revision
    assert core.full_plans == 1 and core.replans_kept == 1
    assert not again.repair.full_plan and again.repair.cause == "separation"
    assert again.repair.recomputed == [] and again.repair.kept == list(range(len(first.legs)))
    assert [wire.to_json_bytes(leg) for leg in again.legs] == [
        wire.to_json_bytes(leg) for leg in first.legs]
    _, remade = _planned()  # a full plan of the same problem: the same legs
    assert [wire.to_json_bytes(leg) for leg in remade.legs] == [
        wire.to_json_bytes(leg) for leg in again.legs]
    assert again.targets == first.targets and again.map_revision == first.map_revision


def test_a_separation_replan_in_the_air_or_on_another_map_plans_in_full() -> None:
    """The twins: flying (the plan starts where the UAV is), before any telemetry (flying or
    not is unknown), and after a map change that repaired the plan then a zone gone (other
    zones than the plan's): each a full plan."""
    core, first = _planned()
    assert core.replan("separation") is not None  # no telemetry yet
    assert core.full_plans == 2 and core.replans_kept == 0
    here = local_legs(first)[2].interpolate(0.3, normalized=True)
    core.on_telemetry(_telemetry(FRAME.to_wgs84(here.x, here.y), wire.VehicleState.EN_ROUTE,
                                 first.path_revision, alt_m=60.0, done=("T1", "T2")))
    before = core.full_plans  # (the plan made blind was re-made from there at once)
    flying = core.replan("separation")
    assert flying is not None and flying.repair.full_plan and core.full_plans == before + 1
    assert shapely.Point(FRAME.to_local(*flying.legs[0].waypoints[0])).distance(here) < 1e-6
    assert core.replans_kept == 0
    grounded, path = _planned()
    m = grounded.mission
    assert m is not None
    grounded.on_telemetry(_telemetry(m.start, wire.VehicleState.IDLE, path.path_revision))
    mid = local_legs(path)[2].interpolate(0.5, normalized=True)
    assert grounded.on_map(_state(2, square_zone("cut", mid.x, mid.y, side_m=60.0)))
    assert grounded.replan("separation") is not None and grounded.replans_kept == 1  # same
    assert grounded.replans_kept == 1 and grounded.full_plans == 1
    grounded.zones = tuple(replace(z) for z in grounded.zones)  # the same zones, other objects
    assert grounded.replan("separation") is not None
    assert grounded.replans_kept == 1 and grounded.full_plans == 2  # not known the same
