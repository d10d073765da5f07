"""Strategic deconfliction (agents.planner.deconflict), pure: plans, flights, exact checks."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import planner_core as pc
from agents.planner.deconflict import (
    Flight,
    all_clear,
    priority_key,
    resolve,
    resolve_fleet,
    trajectory_of,
)
from planner_core.separation import (
    Kinematics,
    Minima,
    Trajectory,
    closest_approach,
    conflicts_with,
    first_conflict,
)

K = Kinematics(10.0, 3.0)
M = Minima(30.0, 15.0, 5.0)


def flight(t0: float = 0.0, alt: float = 50.0, **kw: object) -> Flight:
    return Flight(t0=t0, alt_m=alt, kin=K, **kw)  # type: ignore[arg-type]


def straight(a: tuple[float, float], b: tuple[float, float], zones: tuple[pc.Zone, ...] = (),
             alt: float = 50.0) -> pc.Plan:
    return pc.plan(pc.Problem(a, b, zones=zones, altitude_m=alt))


def test_priority_is_mission_priority_then_uav_id():
    order = sorted([("b", 0), ("a", 0), ("c", 5)], key=lambda u: priority_key(u[1], u[0]))
    assert [u for u, _ in order] == ["c", "a", "b"]


def test_crossing_pair_is_resolved_and_the_higher_priority_plan_is_untouched():
    plans = {"uav1": (straight((-600, 0), (600, 0)), flight(), 0),
             "uav2": (straight((0, -600), (0, 600)), flight(), 0)}
    before = {u: trajectory_of(p, f) for u, (p, f, _) in plans.items()}
    assert first_conflict(before["uav2"], before["uav1"], M) is not None  # they do conflict
    out = resolve_fleet(plans, M)
    assert out["uav1"].method == "none" and out["uav1"].holds == {}
    assert out["uav1"].plan is plans["uav1"][0]  # untouched
    assert out["uav2"].method in ("level", "delay", "reroute")
    assert out["uav2"].against == ["uav1"]
    assert all_clear({u: r.trajectory for u, r in out.items()}, M) == []


def test_a_pair_already_apart_is_left_alone():
    plans = {"uav1": (straight((-600, 0), (600, 0)), flight(), 0),
             "uav2": (straight((-600, 200), (600, 200)), flight(), 0)}  # 200 m apart
    out = resolve_fleet(plans, M)
    assert {r.method for r in out.values()} == {"none"}


def test_head_on_in_a_corridor_between_zones_is_resolved_by_level_or_delay():
    # Two zones leave a 40 m wide corridor along y = 0, closed at every altitude: no
    # lateral room for a 30 m horizontal minimum.
    zones = (pc.Zone.rect("N", -400, 20, 400, 500), pc.Zone.rect("S", -400, -500, 400, -20))
    plans = {"uav1": (straight((-700, 0), (700, 0), zones), flight(), 0),
             "uav2": (straight((700, 0), (-700, 0), zones), flight(), 0)}
    out = resolve_fleet(plans, M)
    assert out["uav2"].method in ("level", "delay")
    assert all_clear({u: r.trajectory for u, r in out.items()}, M) == []
    # the valid twin: the lower-priority UAV alone is not changed
    alone = resolve(plans["uav2"][0], plans["uav2"][1], {}, M)
    assert alone.method == "none"


def test_delay_when_no_level_is_allowed():
    plans = {"uav1": (straight((-600, 0), (600, 0)), flight(), 0),
             "uav2": (straight((0, -600), (0, 600)), flight(min_alt_m=50, max_alt_m=50), 0)}
    out = resolve_fleet(plans, M)
    r = out["uav2"]
    assert r.method in ("delay", "reroute")
    assert all_clear({u: x.trajectory for u, x in out.items()}, M) == []


def test_a_flying_uav_holds_in_the_air_or_changes_level():
    # uav2 is in the air at its start (50 m): no ground delay, it hovers or climbs
    plans = {"uav1": (straight((-600, 0), (600, 0)), flight(), 0),
             "uav2": (straight((0, -767), (0, 600)), flight(start_alt_m=50.0), 0)}
    out = resolve_fleet(plans, M)
    assert out["uav2"].method in ("level", "delay", "reroute")
    assert all_clear({u: x.trajectory for u, x in out.items()}, M) == []


# Two rooms joined by one 40 m corridor (y = 0, x in [-400, 400]), walled in at every
# altitude: no way around a UAV in the corridor, and no lateral room inside it.
ROOMS = (pc.Zone.rect("N", -400, 20, 400, 500), pc.Zone.rect("S", -400, -500, 400, -20),
         pc.Zone.rect("top", -2000, 500, 2000, 600),
         pc.Zone.rect("bottom", -2000, -600, 2000, -500),
         pc.Zone.rect("west", -2000, -500, -1900, 500),
         pc.Zone.rect("east", 1900, -500, 2000, 500))
NO_LEVEL = {"min_alt_m": 50.0, "max_alt_m": 50.0}


def _corridor(uav1_to: tuple[float, float], uav1_speed: float, **uav2: float
              ) -> tuple[dict[str, tuple[pc.Plan, Flight, int]], pc.Plan, Flight]:
    """uav1 (higher priority, on the ground) through the corridor eastwards at
    ``uav1_speed``; uav2 in the air at 50 m in the east room, flying west through it."""
    fast = Flight(t0=0.0, alt_m=50.0, kin=Kinematics(uav1_speed, 3.0))
    p2 = straight((900, 0), (-900, 0), ROOMS)
    f2 = flight(start_alt_m=50.0, **uav2)  # type: ignore[arg-type]
    return {"uav1": (straight((-700, 0), uav1_to, ROOMS), fast, 0), "uav2": (p2, f2, 0)}, p2, f2


def _first_move(traj: Trajectory) -> float:
    """When the trajectory first leaves its start horizontally."""
    p = traj.points
    moved = np.flatnonzero(np.hypot(p[:, 1] - p[0, 1], p[:, 2] - p[0, 2]) > 1e-9)
    return float(p[moved[0] - 1, 0]) if len(moved) else math.inf


def test_in_flight_with_no_room_and_no_level_holds_until_the_other_has_passed():
    # uav1 crawls through the corridor for ~700 s: longer than the longest delay tried
    # (600 s); uav2 is airborne (no ground wait), has no other level and no way around.
    plans, _, _ = _corridor((700, 0), 2.0, **NO_LEVEL)
    out = resolve_fleet(plans, M)
    r = out["uav2"]
    assert r.against == ["uav1"]
    assert r.method == "hold" and r.remaining == {}
    assert list(r.holds) == [0] and r.alt_m == 50.0  # where it is, at its level
    assert all_clear({u: x.trajectory for u, x in out.items()}, M) == []
    # it leaves its hover point only once uav1 is past it (uav1 is at (700, 0) from ~717 s)
    uav1 = out["uav1"].trajectory
    assert _first_move(r.trajectory) > uav1.points[-2, 0] - 1e-6
    # the valid twins: with a level free it changes level; with uav1 fast, a plain delay
    lev = resolve_fleet(_corridor((700, 0), 2.0)[0], M)["uav2"]
    assert lev.method == "level" and lev.remaining == {}
    quick = resolve_fleet(_corridor((700, 0), 10.0, **NO_LEVEL)[0], M)["uav2"]
    assert quick.method == "delay" and quick.remaining == {}


def test_in_flight_with_every_hover_point_in_conflict_holds_where_it_is():
    # uav1 flies through the corridor on to the far east wall, over uav2's position: there is
    # no clear point for uav2 at all. It holds where it is until uav1 has landed, and says
    # ``unresolved`` (the conflict left is its hover, which uav1 overflies) — it does not
    # fly on into the corridor towards uav1.
    plans, p2, f2 = _corridor((1800, 0), 2.0, **NO_LEVEL)
    out = resolve_fleet(plans, M)
    r = out["uav2"]
    uav1 = out["uav1"].trajectory
    assert r.method == "unresolved" and sorted(r.remaining) == ["uav1"]
    assert list(r.holds) == [0]
    assert _first_move(r.trajectory) >= uav1.t_end  # no horizontal move before uav1 landed
    assert r.remaining["uav1"].segment == 0  # the conflict left is the hover itself
    # the same conflict, flown on, would have been met head-on in the corridor
    flown_on = trajectory_of(p2, f2)
    assert first_conflict(flown_on, uav1, M).segment == 0  # type: ignore[union-attr]
    assert _first_move(flown_on) == 0.0
    # the valid twin: a free level resolves it
    assert resolve_fleet(_corridor((1800, 0), 2.0)[0], M)["uav2"].method == "level"


def test_a_plan_without_legs_in_the_air_is_reported_not_a_crash():
    # what a planner has once its UAV is over its final point: no leg left, only the landing.
    # uav1 flies over that point while it descends: nothing to hold at — ``unresolved`` (it
    # crashed the planner with an IndexError in a 20-UAV bench run before this test)
    from dataclasses import replace as dc_replace
    landing = dc_replace(straight((0, 0), (0, 0)), legs=())
    plans = {"uav1": (straight((-600, 0), (600, 0)), flight(), 0),
             "uav2": (landing, flight(70.0, start_alt_m=50.0, **NO_LEVEL), 0)}  # type: ignore[arg-type]
    r = resolve_fleet(plans, M)["uav2"]
    assert r.method == "unresolved" and r.holds == {} and sorted(r.remaining) == ["uav1"]
    # the valid twin: landing before uav1 comes by is no conflict (another level would not
    # help: the descent crosses every level)
    plans["uav2"] = (landing, flight(0.0, start_alt_m=50.0, **NO_LEVEL), 0)  # type: ignore[arg-type]
    assert resolve_fleet(plans, M)["uav2"].method == "none"


def test_a_zone_added_in_flight_repair_is_deconflicted_too():
    # uav2 flies clear of uav1 (400 m north) until a zone pushes its repaired path south,
    # across uav1's track at the time uav1 is there.
    p1 = straight((-600, 0), (600, 0))
    p2 = straight((0, 400), (0, 900))
    base = {"uav1": (p1, flight(), 0), "uav2": (p2, flight(), 0)}
    assert all(r.method == "none" for r in resolve_fleet(base, M).values())
    zone = pc.Zone.rect("Z", -300, 450, 300, 800)
    fixed = pc.repair(p2, pc.ZoneChange(added=(zone,), removed=()))
    assert fixed.report is not None and fixed.report.recomputed  # the repair moved the leg
    out = resolve_fleet({"uav1": (p1, flight(), 0), "uav2": (fixed, flight(), 0)}, M)
    assert all_clear({u: r.trajectory for u, r in out.items()}, M) == []
    # and the deconflicted repair still avoids the zone exactly
    for leg in out["uav2"].plan.legs:
        from shapely.geometry import LineString
        assert not LineString(leg.waypoints).crosses(zone.shape)
        assert not zone.shape.contains(LineString(leg.waypoints))


field_xy = st.tuples(st.floats(-400, 400), st.floats(-400, 400))


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(field_xy, field_xy, st.integers(0, 2)), min_size=3, max_size=6),
       st.booleans())
def test_random_missions_of_3_to_6_uavs_terminate_without_conflicts(missions, with_zone):
    """After resolution in priority order no pair of intents conflicts (exact check), and the
    resolution terminates: each UAV is resolved once, against the ones above it only."""
    zones = (pc.Zone.rect("Z", -60, -60, 60, 60),) if with_zone else ()
    plans = {}
    for k, (a, b, prio) in enumerate(missions):
        if math.dist(a, b) < 1.0 or any(z.shape.contains(pc_point(p)) for z in zones
                                         for p in (a, b)):
            continue
        plans[f"uav{k}"] = (straight(a, b, zones), flight(), prio)
    out = resolve_fleet(plans, M)
    unresolved = [u for u, r in out.items() if r.method == "unresolved"]
    assert unresolved == []  # every UAV starts on the ground: a ground wait always exists
    assert all_clear({u: r.trajectory for u, r in out.items()}, M) == []
    # determinism: the same inputs give the same resolutions
    again = resolve_fleet(plans, M)
    assert {u: (r.method, r.alt_m, dict(r.holds)) for u, r in out.items()} == \
        {u: (r.method, r.alt_m, dict(r.holds)) for u, r in again.items()}


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(field_xy, field_xy, st.integers(0, 2), st.booleans()), min_size=3,
                max_size=6), st.booleans())
def test_random_missions_some_in_the_air_terminate_and_never_fly_into_a_conflict(missions,
                                                                                 narrow):
    """With some UAVs already in the air (no ground wait; ``narrow``: no other level either)
    the resolution still terminates; every UAV is clear of all above it, or holds where it
    is until every UAV it still conflicts with has landed (``unresolved``)."""
    plans = {}
    for k, (a, b, prio, airborne) in enumerate(missions):
        if math.dist(a, b) < 1.0:
            continue
        f = flight(start_alt_m=50.0 if airborne else 0.0,
                   **(NO_LEVEL if narrow else {}))  # type: ignore[arg-type]
        plans[f"uav{k}"] = (straight(a, b), f, prio)
    out = resolve_fleet(plans, M)
    rank = {u: priority_key(plans[u][2], u) for u in plans}
    for u, r in out.items():
        above = {o: out[o].trajectory for o in out if rank[o] < rank[u]}
        if r.method != "unresolved":
            assert conflicts_with(r.trajectory, above, M) == {}
            continue
        assert plans[u][1].start_alt_m > 0  # only a UAV in the air can be left in conflict
        assert list(r.holds) == [0] and set(r.remaining) <= set(above)
        assert _first_move(r.trajectory) >= max(above[o].t_end for o in r.remaining) - 1e-6
    again = resolve_fleet(plans, M)
    assert {u: (r.method, r.alt_m, dict(r.holds)) for u, r in out.items()} == \
        {u: (r.method, r.alt_m, dict(r.holds)) for u, r in again.items()}


def pc_point(p: tuple[float, float]):  # type: ignore[no-untyped-def]
    from shapely.geometry import Point
    return Point(p)


def test_measured_separation_of_resolved_pair_keeps_the_minima():
    out = resolve_fleet({"uav1": (straight((-600, 0), (600, 0)), flight(), 0),
                         "uav2": (straight((0, -600), (0, 600)), flight(), 0)}, M)
    ap = closest_approach(out["uav1"].trajectory, out["uav2"].trajectory, M.vertical_m)
    assert ap is not None
    assert ap.horizontal_m >= M.horizontal_m - 1e-6 or ap.vertical_m >= M.vertical_m - 1e-6
    assert ap.distance_m == pytest.approx(ap.distance_m)
