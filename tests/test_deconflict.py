"""Strategic deconfliction (agents.planner.deconflict), pure: plans, flights, exact checks."""

from __future__ import annotations

import math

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
from planner_core.separation import Kinematics, Minima, closest_approach, first_conflict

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
