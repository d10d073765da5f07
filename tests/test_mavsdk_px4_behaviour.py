"""What PX4 really does (seen on PX4 SITL), taught to the emulator, and the agent living with it.

Each behaviour has a test of the emulator's model here (pure, fast) and, where the agent used
to break on it, an end-to-end regression test in ``test_mavsdk_px4_regressions.py``; the
agent's own answers (acceptance radius per corner, stable fence, phase table, zone guard) are
tested here too. The behaviours:

- DO_ items are never current (a set-current to item 0, ``DO_CHANGE_SPEED``, was never
  confirmed, MAVSDK resent it forever, each resend restarted the mission);
- the takeoff command's param7 read as AMSL (a home at 500 m AMSL: "Already higher than takeoff
  altitude", the vehicle stayed on the ground while the agent said "climbing");
- a mode change as PX4's takeoff completes ends the mission (hold over home for good);
- corner cutting by the acceptance radius (a path near a zone corner flown into the zone);
- braking overshoot on a hold.
"""

from __future__ import annotations

import math

import pytest
from shapely.geometry import LineString

from fleet.contract import messages as wire
from fleet.vehicle import mission as pl
from fleet.vehicle.rules import flatten, zone_view
from fleet.vehicle.states import TRANSITIONS, Event, Phase, flight_machine
from sim_agents.autopilot.model import (
    AUTO_DISARM_S,
    BRAKE_M_S2,
    CMD_DO_CHANGE_SPEED,
    CMD_NAV_LAND,
    CMD_NAV_TAKEOFF,
    CMD_NAV_WAYPOINT,
    Item,
    Vehicle,
)
from tests.conftest import FRAME, square_zone
from tests.test_mavsdk_plan import path_through, zones_of

# --- the emulator's model ---------------------------------------------------------------------


def _mission(*items: tuple[int, tuple[float, float] | None, float, float, float]) -> list[Item]:
    return [Item(i, cmd, xy, alt, p1, p2) for i, (cmd, xy, alt, p1, p2) in enumerate(items)]


def test_do_items_are_executed_at_once_and_never_current() -> None:
    v = Vehicle(speed_m_s=5.0)
    v.set_items(_mission((CMD_DO_CHANGE_SPEED, None, 0.0, 1.0, 12.0),
                         (CMD_NAV_WAYPOINT, (100.0, 0.0), 0.0, 0.0, 2.0),
                         (CMD_NAV_WAYPOINT, (200.0, 0.0), 0.0, 3.0, 2.0)), current=0)
    v.arm(True)
    assert v.start_mission()
    assert v.current == 1 and v.speed_m_s == 12.0  # executed, and the next item is current
    v.speed_m_s = 5.0
    assert v.set_current(0) and v.current == 1  # a set-current to it: never reported as 0
    assert v.speed_m_s == 12.0
    # a set-current to a later item replays the speed set before it (PX4 on activation)
    v.speed_m_s = 5.0
    assert v.set_current(2) and v.current == 2 and v.speed_m_s == 12.0
    # the valid twin: a navigation item is current as asked
    assert v.set_current(1) and v.current == 1


def test_a_new_mission_keeps_the_old_index_unless_one_is_flagged() -> None:
    v = Vehicle()
    items = _mission(*[(CMD_NAV_WAYPOINT, (10.0 * k, 0.0), 0.0, 0.0, 2.0) for k in range(5)])
    v.set_items(items, current=3)
    assert v.current == 3
    v.set_items(items[:2])  # no item flagged: carried over, constrained
    assert v.current == 1
    v.set_items(items, current=0)
    assert v.current == 0


def test_takeoff_not_above_the_vehicle_is_refused_and_it_disarms() -> None:
    v = Vehicle()
    assert v.arm(True)
    assert not v.takeoff(-440.0)  # 60 "AMSL" at a home 500 m AMSL
    assert v.refused == "Already higher than takeoff altitude" and v.mode == "ready"
    for _ in range(int(AUTO_DISARM_S / 0.1) + 2):
        v.step(0.1)
    assert not v.armed and v.landed
    # the valid twin: a target above the vehicle climbs
    assert v.arm(True) and v.takeoff(20.0)
    for _ in range(200):
        v.step(0.1)
    assert math.isclose(v.alt_m, 20.0) and v.mode == "hold"


def test_mission_mode_as_the_takeoff_completes_ends_the_mission() -> None:
    items = _mission((CMD_NAV_WAYPOINT, (100.0, 0.0), 20.0, 0.0, 2.0),
                     (CMD_NAV_LAND, (100.0, 0.0), 0.0, 0.0, 0.0))
    v = Vehicle(climb_rate_m_s=2.0)
    v.set_items(items, current=0)
    v.arm(True)
    v.takeoff(20.0)
    while v.alt_m < 19.5:
        v.step(0.05)
    assert v.mode == "takeoff" and v.start_mission()
    assert v.mission_finished and v.mode == "hold" and v.current == len(items)
    for _ in range(100):
        v.step(0.1)
    assert v.xy == (0.0, 0.0)  # over home, for good
    # the valid twin: asked once the takeoff is over (in hold), the mission is flown
    w = Vehicle(climb_rate_m_s=2.0)
    w.set_items(items, current=0)
    w.arm(True)
    w.takeoff(20.0)
    while w.mode == "takeoff":
        w.step(0.05)
    assert w.start_mission() and not w.mission_finished and w.mode == "mission"


def test_a_mission_takeoff_item_climbs_then_flies_on() -> None:
    v = Vehicle(climb_rate_m_s=3.0)
    v.set_items(_mission((CMD_NAV_TAKEOFF, (0.0, 0.0), 30.0, 0.0, 0.0),
                         (CMD_DO_CHANGE_SPEED, None, 0.0, 1.0, 8.0),
                         (CMD_NAV_WAYPOINT, (50.0, 0.0), 30.0, 0.0, 2.0)), current=0)
    v.arm(True)
    assert v.start_mission() and v.current == 0
    done: list[int] = []
    for _ in range(2000):
        done += v.step(0.02)
    assert done == [0, 2] and v.speed_m_s == 8.0 and v.mode == "hold"
    assert math.isclose(v.alt_m, 30.0) and math.dist(v.xy, (50.0, 0.0)) <= 2.0


@pytest.mark.parametrize("brake", [BRAKE_M_S2, 2.0])
def test_a_hold_while_moving_brakes_past_the_point_first(brake: float) -> None:
    v = Vehicle(speed_m_s=10.0, brake_m_s2=brake)
    v.set_items(_mission((CMD_NAV_WAYPOINT, (500.0, 0.0), 0.0, 0.0, 2.0)), current=0)
    v.arm(True)
    v.start_mission()
    for _ in range(100):
        v.step(0.01)
    here = v.xy
    v.hold(here, brake=True)
    farthest = here[0]
    for _ in range(1000):
        v.step(0.01)
        farthest = max(farthest, v.xy[0])
    overshoot = farthest - here[0]
    assert math.isclose(overshoot, 10.0 ** 2 / (2 * brake), rel_tol=0.02)
    assert math.dist(v.xy, here) < 1e-6  # then back to the hold point
    # the valid twin: a hold without braking (the end of a mission) stays put
    w = Vehicle(speed_m_s=10.0)
    w.hold((0.0, 0.0))
    w.step(0.1)
    assert w.xy == (0.0, 0.0)


def _fly_model(m: pl.MissionPlan, speed_m_s: float) -> LineString:
    """The model's track flying mission ``m`` (already in the air), every 10 ms."""
    items = [Item(i, s.command, FRAME.to_local(s.y / 1e7, s.x / 1e7) if s.x or s.y else None,
                  s.z, s.param1, s.param2) for i, s in enumerate(m.specs)]
    v = Vehicle(speed_m_s=speed_m_s, xy=items[1].xy or (0.0, 0.0), alt_m=30.0, armed=True)
    v.set_items(items, current=m.start)
    v.start_mission()
    track = [v.xy]
    for _ in range(20000):
        v.step(0.01)
        track.append(v.xy)
        if not v.armed:
            break
    return LineString(track)


def test_acceptance_radius_per_waypoint_keeps_the_corner_cut_out_of_the_zone() -> None:
    # a path around a zone corner, 1.5 m from its edges
    zone = square_zone("Z", east_m=50.0, north_m=-50.0, side_m=100.0)  # corner at (100, 0)
    known = zones_of([zone])
    path = path_through([(-50.0, 1.5), (101.5, 1.5), (101.5, -150.0)], {})
    flat = flatten(path, FRAME.to_local)
    core = known[0].core
    assert not LineString(flat.points).intersects(core)  # the planned path is clear
    speed = 10.0
    radii = pl.acceptance_radii(flat, known, speed, 2.0)
    assert radii[1] == pl.MIN_ACCEPTANCE_M  # tight corner: the smallest radius
    # 1.5 m is less than PX4 needs at 10 m/s (the smallest radius plus its overshoot)
    assert pl.corner_shortfalls(flat, known, speed) == [1]
    safe = _fly_model(pl.build_mission(flat, 0, 30.0, speed, set(), None, radii), speed)
    assert not safe.intersects(core), "the corner cut entered the zone"
    # what the agent did before: 2 m everywhere: the cut enters the zone
    old = _fly_model(pl.build_mission(flat, 0, 30.0, speed, set(), None, 2.0), speed)
    assert old.intersects(core)
    # a vertex far from any zone keeps the agent's radius
    far = pl.acceptance_radii(flatten(path_through([(0.0, 500.0), (300.0, 500.0)], {}),
                                         FRAME.to_local), known, speed, 2.0)
    assert far == [2.0, 2.0]


def test_the_mission_starts_at_a_navigation_item_and_the_takeoff_is_relative() -> None:
    path = path_through([(0.0, 0.0), (100.0, 0.0), (200.0, 0.0)], {1: wire.Task(type="pass")})
    flat = flatten(path, FRAME.to_local)
    first = pl.build_mission(flat, 0, 60.0, 12.0, set(), takeoff=True)
    assert first.start == 0 and first.specs[0].command == pl.CMD_NAV_TAKEOFF
    assert first.specs[0].frame == pl.FRAME_GLOBAL_RELATIVE_ALT_INT and first.specs[0].z == 60.0
    repair = pl.build_mission(flat, 1, 60.0, 12.0, set())
    assert repair.specs[repair.start].command == pl.CMD_NAV_WAYPOINT
    assert repair.specs[0].command == pl.CMD_DO_CHANGE_SPEED and repair.start == 1


def test_fence_is_the_same_for_the_same_set_of_zones() -> None:
    zones = zones_of([square_zone(f"Z{k}", east_m=300.0 * k, north_m=200.0, side_m=50.0)
                            for k in range(4)])
    fences = [pl.select_fence(zones, (x, 0.0), 30.0, FRAME.to_wgs84) for x in (0.0, 900.0)]
    assert fences[0].zone_ids == fences[1].zone_ids == ["Z0", "Z1", "Z2", "Z3"]
    assert fences[0].specs == fences[1].specs  # nearest-first changed, the fence did not
    # the valid twin: a zone less (the set changed): another fence
    assert pl.select_fence(zones[1:], (0.0, 0.0), 30.0, FRAME.to_wgs84).specs != fences[0].specs


def test_one_bad_zone_is_dropped_and_the_others_kept() -> None:
    good = square_zone("GOOD", east_m=0.0, north_m=0.0, side_m=50.0)
    bad = good.model_copy(update={"id": "BAD", "geometry": good.geometry.model_copy(
        update={"coordinates": [[[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]]]})})
    view = zone_view({"GOOD": good, "BAD": bad}, {"GOOD", "BAD"}, FRAME, wire.utc_now())
    assert [z.id for z in view.zones] == ["GOOD"] and [d[0] for d in view.dropped] == ["BAD"]
    with pytest.raises(Exception):  # noqa: B017 - whatever the conversion raises
        zones_of([bad])


def test_phase_table() -> None:
    seen: list[tuple[Phase, Event, Phase, str]] = []
    m = flight_machine(lambda a, e, b, why: seen.append((a, e, b, why)))
    assert m.fire(Event.TAKEOFF, "path 1")
    assert m.fire(Event.TAKEOFF_DONE, "takeoff done")
    assert not m.fire(Event.TAKEOFF, "not from the air")  # refused, not raised
    assert m.state is Phase.FLYING and [b for _a, _e, b, _w in seen] == [Phase.TAKING_OFF,
                                                                         Phase.FLYING]
    assert {p for p, _e in TRANSITIONS} == set(Phase)
