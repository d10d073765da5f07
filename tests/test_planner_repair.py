"""repair(): keep still-clear legs byte-identical, recompute invalid ones, re-optimise legs a
removed zone may have bent, repair from a position part-way along a leg, idempotence, and
agreement with planning from scratch in the same order."""

from __future__ import annotations

import math

import pytest

from planner_core import InvalidProblemError, Plan, Problem, Zone, ZoneChange, plan, repair
from tests.planner_reference import ReferenceField, check_plan

ZONES = (Zone.rect("a", 20, -10, 30, 10), Zone.rect("b", 50, 32, 60, 50))
TARGETS = ((40, 0), (40, 30), (70, 30))


def base() -> Plan:
    return plan(Problem((0, 0), (100, 30), TARGETS, ZONES, ordering="fixed"))


def fresh_fixed(r: Plan) -> Plan:
    pb = r.problem
    return plan(Problem(pb.start, pb.final, tuple(pb.targets[t] for t in r.order), pb.zones,
                        bounds=pb.bounds, margin_m=pb.margin_m, altitude_m=pb.altitude_m,
                        ordering="fixed"))


def assert_equals_fresh(r: Plan) -> None:
    f = fresh_fixed(r)
    assert [lg.length for lg in r.legs] == pytest.approx([lg.length for lg in f.legs],
                                                         abs=1e-6)


def test_base_plan_shape() -> None:
    p = base()
    assert [lg.straight for lg in p.legs] == [False, True, True, True]
    check_plan(p)


def test_added_zone_recomputes_only_the_legs_it_blocks() -> None:
    p = base()
    r = repair(p, ZoneChange(added=(Zone.rect("new", 75, 25, 80, 40),)))
    assert r.report is not None
    assert r.report.recomputed == (3,) and r.report.kept == (0, 1, 2)
    for k in (0, 1, 2):
        assert r.legs[k] is p.legs[k] or r.legs[k].waypoints == p.legs[k].waypoints
    assert not r.legs[3].straight
    check_plan(r)
    assert_equals_fresh(r)


def test_removed_zone_reoptimises_the_leg_bent_around_it() -> None:
    p = base()
    r = repair(p, ZoneChange(removed=("a",)))
    assert r.report is not None
    assert r.report.reoptimised == (0,) and r.report.recomputed == (0,)
    assert r.legs[0].waypoints == ((0, 0), (40, 0))
    assert r.report.kept == (1, 2, 3)
    check_plan(r)


def test_removed_far_zone_keeps_bent_legs() -> None:
    p = plan(Problem((0, 0), (100, 30), TARGETS, (*ZONES, Zone.rect("far", 0, 80, 5, 85)),
                     ordering="fixed"))
    r = repair(p, ZoneChange(removed=("far",)))
    assert r.report is not None and r.report.kept == (0, 1, 2, 3)
    assert [lg.waypoints for lg in r.legs] == [lg.waypoints for lg in p.legs]


def test_replaced_zone_by_id() -> None:
    p = base()
    smaller = Zone.rect("a", 20, -3, 30, 3)
    r = repair(p, ZoneChange(added=(smaller,)))
    assert r.report is not None and 0 in r.report.reoptimised
    assert [z for z in r.problem.zones if z.id == "a"] == [smaller]
    check_plan(r)
    assert_equals_fresh(r)


def test_idempotent() -> None:
    p = base()
    change = ZoneChange(added=(Zone.rect("new", 75, 25, 80, 40),), removed=("b",))
    r = repair(p, change)
    for again in (repair(r, ZoneChange()), repair(r, change)):
        assert again.report is not None
        assert again.report.kept == tuple(range(len(r.legs)))
        assert [lg.waypoints for lg in again.legs] == [lg.waypoints for lg in r.legs]


def test_target_made_unreachable_is_dropped_and_neighbours_joined() -> None:
    p = base()
    r = repair(p, ZoneChange(added=(Zone.rect("cover", 35, 25, 45, 35),)))
    assert r.unreachable == (1,) and r.order == (0, 2)
    assert r.status.name == "PARTIAL"
    check_plan(r)
    assert_equals_fresh(r)


def test_target_made_reachable_again_is_inserted() -> None:
    pb = Problem((0, 0), (100, 30), TARGETS, (*ZONES, Zone.rect("cover", 35, 25, 45, 35)),
                 ordering="fixed")
    p = plan(pb)
    assert p.unreachable == (1,)
    r = repair(p, ZoneChange(removed=("cover",)))
    assert r.unreachable == () and sorted(r.order) == [0, 1, 2]
    check_plan(r)
    assert_equals_fresh(r)


def test_new_zone_over_the_start_gives_an_escape() -> None:
    p = base()
    r = repair(p, ZoneChange(added=(Zone.rect("home", -2, -1, 3, 5),)))
    assert r.escape == ((0.0, 0.0), (0.0, -1.0))
    assert r.report is not None and 0 in r.report.recomputed
    check_plan(r)


@pytest.mark.parametrize(("leg", "pos", "done"), [
    (0, (10.0, -5.0), ()),  # on the first segment of the bent leg
    (0, (20.0, -10.0), ()),  # exactly at its first corner
    (1, (40.0, 15.0), (0,)),
    (2, (55.0, 30.0), (0, 1)),
    (3, (100.0, 30.0), (0, 1, 2)),  # at the final point
])
def test_repair_from_a_position_along_a_leg(leg: int, pos, done) -> None:
    p = base()
    r = repair(p, ZoneChange(added=(Zone.rect("new", 75, 25, 80, 40),)), position=pos,
               leg=leg)
    assert r.report is not None and r.report.done_targets == done
    assert r.problem.start == pos
    assert r.legs[0].waypoints[0] == pos
    ref = ReferenceField(r.problem.zones)
    check_plan(r, ref)
    assert_equals_fresh(r)
    # the remaining part of the current leg is kept (a sub-path of a shortest path)
    if leg < 3:
        assert 0 in r.report.kept
        tail = p.legs[leg].waypoints
        assert r.legs[0].waypoints[-1] == tail[-1]
        assert set(r.legs[0].waypoints[1:]) <= set(tail)


def test_position_defaults_to_the_nearest_leg() -> None:
    p = base()
    r = repair(p, ZoneChange(), position=(40.0, 20.0))
    assert r.report is not None and r.report.done_targets == (0,)
    assert r.legs[0].to == 1


def test_repair_from_an_off_leg_position_is_exact() -> None:
    """Regression (fixed in 92139a5): the rest of the old polyline, prefixed by the position,
    was kept (11.57 m instead of 7.63 m)."""
    z = Zone.rect("z", 4, -2, 6, 2)
    p = plan(Problem((0, 0), (10, 0), zones=(z,)))
    assert p.legs[0].waypoints == ((0, 0), (4, -2), (6, -2), (10, 0))
    r = repair(p, ZoneChange(), position=(3.0, 3.0), leg=0)
    best = ReferenceField((z,)).shortest((3.0, 3.0), (10, 0))
    assert best == pytest.approx(math.hypot(3, 1) + math.hypot(4, 2))
    assert r.legs[0].length == pytest.approx(best, abs=1e-9)


def test_reorder_true_replans_and_reports_identical_legs_as_kept() -> None:
    p = base()
    r = repair(p, ZoneChange(added=(Zone.rect("new", 75, 25, 80, 40),)), reorder=True)
    assert r.report is not None
    assert sorted([*r.report.kept, *r.report.recomputed]) == list(range(len(r.legs)))
    for k in r.report.kept:
        assert any(r.legs[k].waypoints == lg.waypoints for lg in p.legs)
    check_plan(r)


def test_added_zone_making_a_used_corner_a_pinch_invalidates_the_leg() -> None:
    """Regression (fixed in 84578a0): the leg bending at the new pinch
    (6,-2) was kept."""
    a = Zone.rect("A", 4, -2, 6, 3)
    p = plan(Problem((0, 0), (10, 0), zones=(a,)))
    assert p.legs[0].waypoints == ((0, 0), (4, -2), (6, -2), (10, 0))
    n = Zone.rect("N", 6, -4, 8, -2)
    r = repair(p, ZoneChange(added=(n,)))
    ref = ReferenceField((a, n))
    assert not ref.leg_clear(p.legs[0].waypoints)
    assert r.report is not None and r.report.recomputed == (0,)
    assert r.legs[0].length == pytest.approx(12.0)
    check_plan(r, ref)


@pytest.mark.parametrize("leg", [99, 2, -1])
def test_repair_rejects_a_leg_index_out_of_range(leg: int) -> None:
    """Regression (fixed in 84578a0): IndexError for leg=99, and leg=-1
    silently marked unvisited targets done."""
    p = plan(Problem((0, 0), (10, 0), ((5, 5),), zones=(Zone.rect("A", 4, -2, 6, 3),)))
    assert len(p.legs) == 2
    with pytest.raises(InvalidProblemError, match="leg"):
        repair(p, ZoneChange(), position=(1.0, 0.0), leg=leg)


def test_repair_from_a_position_on_a_plan_without_legs() -> None:
    """Regression (fixed in 84578a0): ValueError from numpy argmin."""
    ring = (Zone.rect("s", 40, 40, 60, 42), Zone.rect("n", 40, 58, 60, 60),
            Zone.rect("w", 40, 42, 42, 58), Zone.rect("e", 58, 42, 60, 58))
    p = plan(Problem((50, 50), (0, 0), ((10, 10),), ring))
    assert p.legs == () and p.status.name == "FINAL_UNREACHABLE"
    r = repair(p, ZoneChange(removed=("s",)), position=(51.0, 50.0))
    assert r.problem.start == (51.0, 50.0)
    check_plan(r)
