"""Property tests: random fields checked against the brute-force reference (exact geometry).

Fields of 1-8 rectangles, polygons (convex and not) and circles on a 0.5 m grid (shared edges,
collinear vertices, touching corners) plus some float coordinates. Every leg must be clear,
exactly as long as the reference shortest path, straight when the straight segment is clear;
a target is unreachable iff the reference finds no path; repair must agree with planning from
scratch in the same order, keep untouched legs byte-identical, and be idempotent.
"""

from __future__ import annotations

import contextlib
import itertools
import math

from hypothesis import HealthCheck, Phase, assume, given, settings
from hypothesis import strategies as st

from planner_core import (
    Bounds,
    InvalidZoneError,
    Plan,
    Problem,
    Zone,
    ZoneChange,
    plan,
    repair,
)
from tests.planner_reference import (
    ReferenceField,
    brute_force_order,
    check_plan,
    greedy_order,
    paper_cost,
    tour_length,
)

SETTINGS = settings(max_examples=200, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])

grid = st.integers(0, 28).map(lambda k: k / 2)  # 0 .. 14 on a 0.5 m grid
size = st.integers(2, 12).map(lambda k: k / 2)
floaty = st.floats(0, 14, allow_nan=False, allow_infinity=False).map(
    lambda v: v if v > 1e-6 else 0.0)  # no denormals: GEOS warns on them
coord = st.one_of(grid, grid, grid, floaty)


@st.composite
def rects(draw: st.DrawFn, zid: str) -> Zone:
    x, y = draw(coord), draw(coord)
    return Zone.rect(zid, x, y, x + draw(size), y + draw(size))


@st.composite
def star_polygons(draw: st.DrawFn, zid: str) -> Zone:
    """A star-shaped polygon around a grid centre (convex or not), vertices on the grid."""
    cx, cy = draw(grid), draw(grid)
    k = draw(st.integers(3, 7))
    angles = sorted(draw(st.lists(st.integers(0, 23), min_size=k, max_size=k, unique=True)))
    radii = draw(st.lists(st.integers(1, 8), min_size=k, max_size=k))
    pts = [(round(2 * (cx + r / 2 * math.cos(a * math.pi / 12))) / 2,
            round(2 * (cy + r / 2 * math.sin(a * math.pi / 12))) / 2)
           for a, r in zip(angles, radii, strict=True)]
    try:
        return Zone.polygon(zid, pts)
    except InvalidZoneError:
        assume(False)
        raise


@st.composite
def u_shapes(draw: st.DrawFn, zid: str) -> Zone:
    x, y = draw(grid), draw(grid)
    t = draw(st.integers(1, 2))
    w, h = draw(st.integers(2 * t + 1, 10)), draw(st.integers(t + 1, 10))
    pts = [(0, 0), (w, 0), (w, h), (w - t, h), (w - t, t), (t, t), (t, h), (0, h)]
    return Zone.polygon(zid, [(x + px / 2, y + py / 2) for px, py in pts])


@st.composite
def circles(draw: st.DrawFn, zid: str) -> Zone:
    c = (draw(coord), draw(coord))
    r = draw(st.sampled_from([0.5, 1.0, 1.5, 2.0, 2.5]))
    return Zone.disc(zid, c, r, chord_error_m=draw(st.sampled_from([0.25, 0.5])))


def zone(zid: str) -> st.SearchStrategy[Zone]:
    return st.one_of(rects(zid), rects(zid), rects(zid), star_polygons(zid), u_shapes(zid),
                     circles(zid))


@st.composite
def zone_lists(draw: st.DrawFn, lo: int = 1, hi: int = 8) -> tuple[Zone, ...]:
    n = draw(st.integers(lo, hi))
    return tuple(draw(zone(f"z{i}")) for i in range(n))


point = st.tuples(st.one_of(grid, grid, floaty), st.one_of(grid, grid, floaty))


@st.composite
def problems(draw: st.DrawFn, ordering: str = "fixed", max_targets: int = 4,
             extras: bool = True) -> Problem:
    zones = draw(zone_lists())
    targets = tuple(draw(st.lists(point, min_size=0, max_size=max_targets)))
    start, final = draw(point), draw(point)
    margin, altitude, bounds = 0.0, None, None
    if extras:
        margin = draw(st.sampled_from([0.0, 0.0, 0.0, 0.5]))
        if draw(st.booleans()):
            altitude = draw(st.sampled_from([10.0, 50.0]))
            zones = tuple(Zone(z.id, z.shape, floor_m=draw(st.sampled_from([0.0, 20.0])),
                               ceiling_m=draw(st.sampled_from([30.0, 100.0])),
                               circle=z.circle, chord_error_m=z.chord_error_m) for z in zones)
        if draw(st.integers(0, 3)) == 0:
            # Off the grid: whether the zero-width gap between a zone edge flush with the
            # bounds edge is usable is not settled (the reference allows it).
            lo = draw(st.sampled_from([-0.25, 2.25]))
            hi = draw(st.sampled_from([11.25, 14.75]))
            bounds = Bounds(lo, lo, hi, hi)
            assume(bounds.covers(start) and bounds.covers(final))
    return Problem(start, final, targets, zones, bounds=bounds, margin_m=margin,
                   altitude_m=altitude, ordering=ordering)


def ref_of(pb: Problem) -> ReferenceField:
    return ReferenceField(pb.zones, pb.margin_m, pb.altitude_m, pb.bounds)


# -- planning ------------------------------------------------------------------------------

@SETTINGS
@given(problems())
def test_every_leg_is_clear_exact_and_straight_when_possible(pb: Problem) -> None:
    check_plan(plan(pb), ref_of(pb))


@settings(SETTINGS, max_examples=100)
@given(problems(extras=False), st.sampled_from(["best", "paper"]))
def test_orderings_route_exact_legs(pb: Problem, ordering: str) -> None:
    pb = Problem(pb.start, pb.final, pb.targets, pb.zones, ordering=ordering)
    check_plan(plan(pb), ref_of(pb))


@settings(SETTINGS, max_examples=100)
@given(problems(ordering="paper", extras=False))
def test_paper_order_is_greedy_on_the_paper_cost(pb: Problem) -> None:
    got = plan(pb)
    begin = got.escape[1] if got.escape else pb.start
    want = greedy_order(begin, pb.targets, got.order,
                        lambda a, b: paper_cost(pb.zones, pb.margin_m, pb.altitude_m, a, b))
    assert list(got.order) == want


@st.composite
def touching_rects(draw: st.DrawFn) -> tuple[Zone, ...]:
    """Integer-grid rectangles that share edges or corners (the union's degeneracies)."""
    n = draw(st.integers(2, 7))
    zones = []
    for i in range(n):
        x, y = draw(st.integers(0, 8)), draw(st.integers(0, 8))
        zones.append(Zone.rect(f"t{i}", x, y, x + draw(st.integers(1, 3)),
                               y + draw(st.integers(1, 3))))
    return tuple(zones)


@settings(SETTINGS, max_examples=300)
@given(touching_rects(), st.lists(st.tuples(st.integers(-1, 12), st.integers(-1, 12)).map(
    lambda p: (p[0] * 1.0, p[1] * 1.0)), min_size=2, max_size=5))
def test_touching_and_overlapping_rects_on_the_integer_grid(zones: tuple[Zone, ...],
                                                             pts: list[tuple[float, float]]
                                                             ) -> None:
    pb = Problem(pts[0], pts[1], tuple(pts[2:]), zones, ordering="fixed")
    check_plan(plan(pb), ref_of(pb))


# -- repair --------------------------------------------------------------------------------

def fixed_replan(r: Plan) -> Plan:
    """Plan ``r``'s problem from scratch, fixed order = r's order (only its reachable targets)."""
    pb = r.problem
    return plan(Problem(pb.start, pb.final, tuple(pb.targets[t] for t in r.order), pb.zones,
                        bounds=pb.bounds, margin_m=pb.margin_m, altitude_m=pb.altitude_m,
                        ordering="fixed"))


def assert_same_as_fixed_replan(r: Plan) -> None:
    fresh = fixed_replan(r)
    assert len(fresh.legs) == len(r.legs)
    assert (r.status.name == "FINAL_UNREACHABLE") == (fresh.status.name == "FINAL_UNREACHABLE")
    assert r.escape == fresh.escape
    for a, b in zip(r.legs, fresh.legs, strict=True):
        assert abs(a.length - b.length) <= 1e-6 * max(1.0, b.length), (a, b)


def assert_report_partition(r: Plan) -> None:
    assert r.report is not None
    assert sorted([*r.report.kept, *r.report.recomputed]) == list(range(len(r.legs)))
    assert set(r.report.reoptimised) <= set(r.report.recomputed)


@settings(SETTINGS, max_examples=120)
@given(problems(max_targets=4), zone("new"))
def test_repair_after_adding_a_zone(pb: Problem, new: Zone) -> None:
    p = plan(pb)
    r = repair(p, ZoneChange(added=(new,)))
    ref = ref_of(r.problem)
    check_plan(r, ref)
    assert_report_partition(r)
    assert_same_as_fixed_replan(r)
    old = {(lg.frm, lg.to): lg for lg in p.legs}
    same_start = p.escape == r.escape
    for k, leg in enumerate(r.legs):
        prev = old.get((leg.frm, leg.to))
        if k in r.report.kept:
            assert prev is not None and leg.waypoints == prev.waypoints
        elif prev is not None and (k > 0 or same_start):
            # recomputed although the old leg was still there: it must have been invalid
            assert not ref.leg_clear(prev.waypoints), f"leg {k} recomputed but still clear"
        if prev is not None and (k > 0 or same_start) and ref.leg_clear(prev.waypoints):
            assert k in r.report.kept, f"untouched leg {k} was not kept"
    # idempotent: nothing more to do
    for change in (ZoneChange(), ZoneChange(added=(new,))):
        again = repair(r, change)
        assert again.report is not None
        assert again.report.kept == tuple(range(len(r.legs)))
        assert [lg.waypoints for lg in again.legs] == [lg.waypoints for lg in r.legs]
        assert again.order == r.order


@settings(SETTINGS, max_examples=120)
@given(problems(max_targets=4), st.data())
def test_repair_after_removing_a_zone_reoptimises(pb: Problem, data: st.DataObject) -> None:
    p = plan(pb)
    gone = data.draw(st.sampled_from([z.id for z in pb.zones]))
    r = repair(p, ZoneChange(removed=(gone,)))
    assert all(z.id != gone for z in r.problem.zones)
    check_plan(r, ref_of(r.problem))
    assert_report_partition(r)
    assert_same_as_fixed_replan(r)
    old = {(lg.frm, lg.to): lg for lg in p.legs}
    for k, leg in enumerate(r.legs):
        prev = old.get((leg.frm, leg.to))
        if prev is not None and prev.straight and p.escape == r.escape:
            assert k in r.report.kept and leg.waypoints == prev.waypoints


@settings(SETTINGS, max_examples=100)
@given(problems(max_targets=4, extras=False), zone("new"), st.data())
def test_repair_from_a_position_along_a_leg(pb: Problem, new: Zone,
                                            data: st.DataObject) -> None:
    p = plan(pb)
    assume(p.legs and p.escape is None)
    k = data.draw(st.integers(0, len(p.legs) - 1))
    wps = p.legs[k].waypoints
    i = data.draw(st.integers(0, len(wps) - 2))
    t = data.draw(st.sampled_from([0.0, 0.25, 0.5]))
    (ax, ay), (bx, by) = wps[i], wps[i + 1]
    pos = (ax + t * (bx - ax), ay + t * (by - ay))
    r = repair(p, ZoneChange(added=(new,)), position=pos, leg=k)
    assert r.report is not None
    done = sorted(lg.to for lg in p.legs[:k] if lg.to is not None)
    assert list(r.report.done_targets) == done
    assert r.problem.start == pos
    check_plan(r, ref_of(r.problem))
    assert_same_as_fixed_replan(r)
    again = repair(r, ZoneChange())
    assert again.report is not None and again.report.kept == tuple(range(len(r.legs)))
    assert [lg.waypoints for lg in again.legs] == [lg.waypoints for lg in r.legs]
    assert again.report.done_targets == r.report.done_targets


@settings(SETTINGS, max_examples=150, phases=[Phase.explicit, Phase.generate])  # no shrinking
@given(problems(max_targets=3, extras=False), st.data())
def test_repair_with_a_zone_touching_a_used_corner(pb: Problem, data: st.DataObject) -> None:
    """Regression (fixed in 84578a0): legs bending at a new pinch were kept."""
    p = plan(pb)
    bent = [lg for lg in p.legs if not lg.straight]
    assume(bent)
    leg = data.draw(st.sampled_from(bent))
    cx, cy = data.draw(st.sampled_from(leg.waypoints[1:-1]))
    sx, sy = data.draw(st.sampled_from([-1, 1])), data.draw(st.sampled_from([-1, 1]))
    w, h = data.draw(size), data.draw(size)
    xs, ys = sorted((cx, cx + sx * w)), sorted((cy, cy + sy * h))
    new = Zone.rect("touch", xs[0], ys[0], xs[1], ys[1])
    r = repair(p, ZoneChange(added=(new,)))
    check_plan(r, ref_of(r.problem))
    assert_same_as_fixed_replan(r)


@settings(SETTINGS, max_examples=60)
@given(problems(max_targets=5, extras=False))
def test_best_is_the_brute_force_optimum_for_few_targets(pb: Problem) -> None:
    """``best`` is documented exact (Held-Karp) up to 9 targets: compare with enumeration."""
    ref = ref_of(pb)
    p = plan(Problem(pb.start, pb.final, pb.targets, pb.zones, ordering="best"))
    begin = p.escape[1] if p.escape else pb.start
    if p.status.name == "FINAL_UNREACHABLE":  # the open path start -> targets
        opt = min(tour_length(ref, begin, pb.targets, perm, None)
                  for perm in itertools.permutations(p.order))
    else:
        opt, _ = brute_force_order(ref, begin, pb.targets, p.order, pb.final)
    got = sum(lg.length for lg in p.legs)
    assert got <= opt + 1e-6 * max(1.0, opt), (p.order, got, opt)


@settings(SETTINGS, max_examples=100)
@given(problems(max_targets=4), st.data())
def test_repair_after_replacing_a_zone_by_id(pb: Problem, data: st.DataObject) -> None:
    p = plan(pb)
    zid = data.draw(st.sampled_from([z.id for z in pb.zones]))
    new = data.draw(zone(zid))
    r = repair(p, ZoneChange(added=(new,)))
    assert [z for z in r.problem.zones if z.id == zid] == [new]
    check_plan(r, ref_of(r.problem))
    assert_report_partition(r)
    assert_same_as_fixed_replan(r)


@settings(SETTINGS, max_examples=80)
@given(problems(max_targets=4, extras=False), st.data())
def test_repair_from_a_position_after_removing_a_zone(pb: Problem, data: st.DataObject) -> None:
    p = plan(pb)
    assume(p.legs and p.escape is None)
    k = data.draw(st.integers(0, len(p.legs) - 1))
    wps = p.legs[k].waypoints
    pos = data.draw(st.sampled_from(wps[:-1]))
    gone = data.draw(st.sampled_from([z.id for z in pb.zones]))
    r = repair(p, ZoneChange(removed=(gone,)), position=pos, leg=k)
    assert r.report is not None
    assert list(r.report.done_targets) == sorted(lg.to for lg in p.legs[:k] if lg.to is not None)
    check_plan(r, ref_of(r.problem))
    assert_same_as_fixed_replan(r)


@settings(SETTINGS, max_examples=60)
@given(problems(max_targets=4, extras=False), zone("new"))
def test_repair_with_reorder(pb: Problem, new: Zone) -> None:
    p = plan(Problem(pb.start, pb.final, pb.targets, pb.zones, ordering="best"))
    r = repair(p, ZoneChange(added=(new,)), reorder=True)
    check_plan(r, ref_of(r.problem))
    assert_report_partition(r)
    olds = {(lg.frm, lg.to, lg.waypoints) for lg in p.legs}
    assert r.report is not None
    for k in r.report.kept:
        assert (r.legs[k].frm, r.legs[k].to, r.legs[k].waypoints) in olds
    fresh = plan(Problem(r.problem.start, pb.final, pb.targets, r.problem.zones,
                         ordering="best"))
    assert abs(r.length - fresh.length) <= 1e-6 * max(1.0, fresh.length)


@st.composite
def touching_rects_and_triangles(draw: st.DrawFn) -> tuple[Zone, ...]:
    """Integer-grid rectangles and triangles: many pinches between edges and vertices."""
    zones: list[Zone] = []
    for i in range(draw(st.integers(2, 8))):
        x, y = draw(st.integers(0, 8)), draw(st.integers(0, 8))
        if draw(st.booleans()):
            zones.append(Zone.rect(f"r{i}", x, y, x + draw(st.integers(1, 3)),
                                   y + draw(st.integers(1, 3))))
            continue
        pts = [(x, y), (x + draw(st.integers(-2, 2)), y + draw(st.integers(1, 3))),
               (x + draw(st.integers(1, 3)), y + draw(st.integers(-2, 2)))]
        with contextlib.suppress(InvalidZoneError):
            zones.append(Zone.polygon(f"t{i}", pts))
    assume(zones)
    return tuple(zones)


@settings(SETTINGS, max_examples=300)
@given(touching_rects_and_triangles(), st.lists(st.tuples(st.integers(-1, 11), st.integers(
    -1, 11)).map(lambda p: (p[0] * 1.0, p[1] * 1.0)), min_size=2, max_size=5))
def test_pinch_rich_fields_on_the_integer_grid(zones: tuple[Zone, ...],
                                               pts: list[tuple[float, float]]) -> None:
    pb = Problem(pts[0], pts[1], tuple(pts[2:]), zones, ordering="fixed")
    check_plan(plan(pb), ref_of(pb))
