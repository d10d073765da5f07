"""The shared vehicle rules (``fleet.vehicle.rules``), one test group per rule, each refusal
with its valid twin; the one vehicle agent calls them for every driver."""

from __future__ import annotations

import math
from datetime import timedelta

import pytest
from shapely.geometry import Polygon, box

from fleet.contract import messages as wire
from fleet.vehicle import mission as pl
from fleet.vehicle import rules
from fleet.vehicle.rules import (
    HOLD_BUFFER_M,
    JOIN_FAR_M,
    ON_POINT_M,
    LeaseHold,
    Polyline,
    Zone,
    ZoneCache,
    at_altitude,
    choose_join,
    decide,
    flatten,
    passed_targets,
    prefers_first,
    same_point,
    segment_clear,
    zone_intervals,
    zone_view,
)
from tests.conftest import FRAME, square_zone
from tests.test_sim_vehicle_unit import ident, make_path

WALL = Zone("w", box(100, -50, 200, 50))


# --- one duplicate-point rule ---------------------------------------------------------------

def test_duplicate_points_within_the_tolerance_are_one() -> None:
    assert same_point((0.0, 0.0), (ON_POINT_M / 2, 0.0))
    assert not same_point((0.0, 0.0), (ON_POINT_M * 2, 0.0))  # the twin: two points
    line = Polyline([(0.0, 0.0), (ON_POINT_M / 2, 0.0), (10.0, 0.0)])
    assert line.points == [(0.0, 0.0), (10.0, 0.0)]
    kept = Polyline([(0.0, 0.0), (ON_POINT_M * 2, 0.0), (10.0, 0.0)])
    assert len(kept.points) == 3
    path = make_path([("A", [(0.0, 0.0), (ON_POINT_M / 2, 0.0), (10.0, 0.0)])])
    assert flatten(path, ident).points == [(0.0, 0.0), (10.0, 0.0)]


# --- path flattening ------------------------------------------------------------------------

def test_flatten_escape_legs_stops_lands_and_holds() -> None:
    tasks = {"A": wire.Task(type="hover", duration_s=3.0), "B": wire.Task(type="pass")}
    path = make_path([("A", [(0, 0), (100, 0)]), ("B", [(100, 0), (100, 100)]),
                      (None, [(100, 100), (0, 100)])], tasks=tasks,
                     escape=[(-10, 0), (0, 0)])
    path = path.model_copy(update={"holds": [wire.PathHold(
        leg=1, wait_s=4.0, until=wire.utc_now() + timedelta(seconds=4))]})
    flat = flatten(path, ident)
    assert flat.points == [(-10, 0), (0, 0), (100, 0), (100, 100), (0, 100)]
    assert flat.seg_legs == [None, 0, 1, 2]
    assert [(s.vertex, s.target_id, s.hover_s) for s in flat.stops] == [
        (2, "A", 3.0), (3, "B", None)]
    assert flat.lands
    assert flat.holds == {2: 4.0}  # leg 1 starts at vertex 2
    assert flat.lonlat[0] == (-10.0, 0.0)
    # the twin: a path whose last leg goes to a target does not land
    assert not flatten(make_path([("A", [(0, 0), (100, 0)])]), ident).lands


# --- the zone view ----------------------------------------------------------------------------

def test_zone_view_counts_a_window_by_the_vehicles_own_clock() -> None:
    now = wire.utc_now()
    soon = square_zone("SOON", side_m=50.0, validity={"start": now + timedelta(seconds=0.5)})
    later = square_zone("LATER", east_m=500.0, side_m=50.0,
                        validity={"start": now + timedelta(seconds=30)})
    view = zone_view({"SOON": soon, "LATER": later}, set(), FRAME, now)
    assert [z.id for z in view.zones] == ["SOON"]  # within the 1 s margin: active already
    assert view.next_change is not None and view.next_change > now
    # the twin: at the later window (own clock), that zone is active too, no announcement
    at = zone_view({"SOON": soon, "LATER": later}, set(), FRAME, now + timedelta(seconds=30))
    assert [z.id for z in at.zones] == ["LATER", "SOON"]


def test_zone_view_drops_a_zone_it_cannot_convert_and_keeps_the_others() -> None:
    good = square_zone("GOOD", side_m=50.0)
    bad = good.model_copy(update={"id": "BAD", "geometry": good.geometry.model_copy(
        update={"coordinates": [[[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]]]})})
    free = square_zone("FREE", side_m=50.0, restriction="NO_RESTRICTION")
    view = zone_view({"GOOD": good, "BAD": bad, "FREE": free}, {"GOOD", "BAD", "FREE"},
                     FRAME, wire.utc_now())
    assert [z.id for z in view.zones] == ["GOOD"]
    assert [d[0] for d in view.dropped] == ["BAD"]


def test_a_cached_zone_view_is_the_view_and_converts_only_the_changed_zones() -> None:
    """``ZoneCache``: the same view as without it (shapes exactly equal), each zone converted
    once per content; an edited zone (new revision) is converted again, a removed one forgotten,
    a zone that cannot be converted is dropped every time (never cached)."""
    now = wire.utc_now()
    a, b = square_zone("A", side_m=50.0), square_zone("B", east_m=300.0, side_m=40.0)
    bad = a.model_copy(update={"id": "BAD", "geometry": a.geometry.model_copy(
        update={"coordinates": [[[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]]]})})
    cache = ZoneCache()

    def same(zones: dict[str, wire.Zone]) -> list[str]:
        plain = zone_view(zones, set(zones), FRAME, now)
        cached = zone_view(zones, set(zones), FRAME, now, cache=cache)
        assert [z.id for z in cached.zones] == [z.id for z in plain.zones]
        for p, c in zip(plain.zones, cached.zones, strict=True):
            assert c.shape.equals_exact(p.shape, 0.0) and c.core.equals_exact(p.core, 0.0)
            assert (c.floor_m, c.ceiling_m) == (p.floor_m, p.ceiling_m)
        assert cached.dropped == plain.dropped and cached.active_ids == plain.active_ids
        return [z.id for z in cached.zones]

    assert same({"A": a, "B": b, "BAD": bad}) == ["A", "B"]
    assert cache.conversions == 3
    assert same({"A": a, "B": b, "BAD": bad}) == ["A", "B"]  # nothing changed
    assert cache.conversions == 4  # only the bad zone again (it raised: not kept)
    a2 = square_zone("A", east_m=-200.0, side_m=60.0).model_copy(update={"revision": 7})
    assert same({"A": a2, "B": b.model_copy()}) == ["A", "B"]  # an equal copy of B: reused
    assert cache.conversions == 5
    assert same({"B": b}) == ["B"]  # A removed
    assert same({"A": a2, "B": b}) == ["A", "B"]  # A back: converted again
    assert cache.conversions == 6


def test_zone_band_at_altitude() -> None:
    low = Zone("low", box(0, 0, 1, 1), floor_m=0.0, ceiling_m=20.0)
    high = Zone("high", box(0, 0, 1, 1), floor_m=50.0, ceiling_m=100.0)
    assert [z.id for z in at_altitude([low, high], 30.0)] == []
    assert [z.id for z in at_altitude([low, high], 20.0)] == ["low"]
    assert [z.id for z in at_altitude([low, high], 60.0)] == ["high"]


# --- clearance --------------------------------------------------------------------------------

def test_segment_clear_is_exact() -> None:
    assert not segment_clear((0, 0), (300, 0), [WALL])
    assert segment_clear((0, 50), (300, 50), [WALL])  # along the edge: not inside
    assert not segment_clear((0, 49.999), (300, 49.999), [WALL])
    # leaving a zone the vehicle is in is allowed (the way out crosses it)
    assert segment_clear((150, 0), (150, 300), [WALL])
    assert not segment_clear((150, 300), (150, 0), [WALL])  # the twin: entering it


# --- the join rule ----------------------------------------------------------------------------

def test_join_second_point_then_first_then_none() -> None:
    pts = [(0.0, 0.0), (300.0, 0.0)]
    assert choose_join((0.0, 10.0), pts, []) == 1
    assert choose_join((0.0, 10.0), pts, [Zone("z", box(100, -5, 200, 20))]) == 0
    assert choose_join((0.0, 10.0), pts, [Zone("z", box(-50, -5, 350, 5))]) is None
    assert choose_join((0.0, 10.0), pts, [], prefer_first=True) == 0


def test_join_far_ahead_and_its_twin() -> None:
    pts = [(0.0, 0.0), (100.0, 0.0), (200.0, 0.0), (300.0, 0.0)]
    far = (150.0, 5.0)
    assert math.dist(far, pts[0]) > JOIN_FAR_M
    assert choose_join(far, pts, []) == 2
    # ahead blocked: the second point, as near the path's start
    blocker = Zone("b", box(170, -20, 180, 20))
    assert choose_join(far, pts, [blocker]) == 1
    # near the start: never the far branch
    assert choose_join((10.0, 5.0), pts, []) == 1


def test_targets_behind_a_far_join_are_taken_as_visited() -> None:
    path = make_path([("A", [(0, 0), (100, 0)]), ("B", [(100, 0), (200, 0)]),
                      (None, [(200, 0), (300, 0)])])
    flat = flatten(path, ident)
    assert passed_targets(flat, 2, set()) == ["A"]
    assert passed_targets(flat, 1, set()) == []
    at_start = flatten(make_path([("A", [(0, 0), (0, 0)]), (None, [(0, 0), (9, 0)])]), ident)
    assert [(st.vertex, st.target_id) for st in at_start.stops] == [(0, "A")]
    assert prefers_first(at_start, set())
    assert not prefers_first(at_start, {"A"})  # the twin: visited, the second point first


# --- the hold rule ----------------------------------------------------------------------------

def test_hold_buffer_is_the_stricter_two_metres() -> None:
    assert HOLD_BUFFER_M == 2.0
    line = Polyline([(0.0, 0.0), (300.0, 0.0)])
    ivs = zone_intervals(line, [WALL])
    d = decide(ivs, [WALL], (0.0, 0.0), 0.0, 0.0, 4.0, path_valid=False)
    assert d.hold_s == pytest.approx(100.0 - HOLD_BUFFER_M) and d.entry_zone == "w"
    # fast: the braking distance is farther than the buffer
    fast = decide(ivs, [WALL], (90.0, 0.0), 90.0, 15.0, 4.0, path_valid=False)
    assert fast.hold_s == pytest.approx(90.0 + 15.0 ** 2 / 8.0) and fast.at_braking
    # the twin: a clear route, no hold
    clear = Polyline([(0.0, 60.0), (300.0, 60.0)])
    assert decide(zone_intervals(clear, [WALL]), [WALL], (0.0, 60.0), 0.0, 10.0, 4.0,
                  False).hold_s is None


def test_hold_point_never_creeps_forward() -> None:
    line = Polyline([(0.0, 0.0), (300.0, 0.0)])
    ivs = zone_intervals(line, [WALL])
    first = decide(ivs, [WALL], (50.0, 0.0), 50.0, 15.0, 4.0, False)
    assert first.hold_s == pytest.approx(98.0)
    # later, faster on a discretised braking curve: the braking term says 99.5, it stays at 98
    later = decide(ivs, [WALL], (71.375, 0.0), 71.375, 15.0, 4.0, False, first.hold_s)
    assert later.hold_s == pytest.approx(98.0)
    # the twin: without the previous hold point (a new route) it is re-evaluated
    fresh = decide(ivs, [WALL], (71.375, 0.0), 71.375, 15.0, 4.0, False)
    assert fresh.hold_s == pytest.approx(71.375 + 15.0 ** 2 / 8.0)


def test_a_zone_left_is_not_entered_again_further_on() -> None:
    """MAVSDK used to skip a zone the vehicle was in altogether; now only the stretch it is
    leaving is skipped: the route back into it holds before the second entry."""
    u = Zone("u", Polygon([(0, -10), (100, -10), (100, 100), (0, 100)]).difference(
        box(10, 0, 90, 100)))  # a U: leaving by the left arm, re-entering the right arm
    line = Polyline([(5.0, 50.0), (5.0, 110.0), (95.0, 110.0), (95.0, 50.0)])
    ivs = zone_intervals(line, [u])
    d = decide(ivs, [u], (5.0, 50.0), 0.0, 0.0, 4.0, path_valid=True)
    second = next(iv for iv in ivs if iv.s_in > 0.0)
    assert d.hold_s == pytest.approx(second.s_in - HOLD_BUFFER_M)
    # the twin: the way out alone is flown
    out = Polyline([(5.0, 50.0), (5.0, 110.0)])
    assert decide(zone_intervals(out, [u]), [u], (5.0, 50.0), 0.0, 0.0, 4.0, True).hold_s \
        is None


def test_the_agents_hold_point_is_the_rules_arc_length_on_its_route() -> None:
    """``mission.decide_hold`` (what the agent calls, for every driver) is ``rules.decide`` on
    the route from the vehicle: the same point."""
    zones = [Zone("z", box(140, -20, 160, 20))]
    ahead = [(100.0, 0.0), (300.0, 0.0)]
    agent = pl.decide_hold((0.0, 0.0), ahead, zones, path_valid=False)
    line = Polyline([(0.0, 0.0), *ahead])
    rule = decide(zone_intervals(line, zones), zones, (0.0, 0.0), 0.0, 0.0, 4.0, False)
    assert agent.hold_at is not None and rule.hold_s is not None
    assert agent.hold_at == line.at(rule.hold_s)
    assert agent.hold_at == pytest.approx((140.0 - HOLD_BUFFER_M, 0.0), abs=1e-5)
    # and both keep a hold point from creeping forward
    again = pl.decide_hold((60.0, 0.0), ahead, zones, False, speed_m_s=15.0,
                           prev_hold_at=(120.0, 0.0))
    assert again.hold_at == pytest.approx((120.0, 0.0))


# --- the lease hold ---------------------------------------------------------------------------

def test_lease_hold_fixes_its_stop_point_until_fresh() -> None:
    lease = LeaseHold()
    where = iter([40.0, 70.0, 90.0])
    first = lease.step(False, 1, lambda: next(where), lambda: "lease out")
    assert first.started and first.hold == (40.0, "lease out")
    again = lease.step(False, 1, lambda: next(where), lambda: "lease out")
    assert not again.started and again.hold == (40.0, "lease out")  # fixed, not re-evaluated
    moved = lease.step(False, 2, lambda: next(where), lambda: "lease out")
    assert moved.hold == (70.0, "lease out")  # another route joined while out: re-fixed
    back = lease.step(True, 2, lambda: next(where), lambda: "")
    assert back.ended and back.hold is None and not lease.holding
    # the twin: fresh all along, never a hold
    assert LeaseHold().step(True, 1, lambda: 0.0, lambda: "") == rules.LeaseStep(None)


def test_nearer_hold_wins() -> None:
    assert rules.nearer((5.0, "zone"), (9.0, "lease")) == (5.0, "zone")
    assert rules.nearer((9.0, "zone"), (5.0, "lease")) == (5.0, "lease")
    assert rules.nearer(None, (5.0, "lease")) == (5.0, "lease")
    assert rules.nearer(None, None) is None
