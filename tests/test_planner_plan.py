"""plan(): statuses, infeasibility, escape, orderings (paper / best / brute force), bad input."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest
import shapely
from shapely.geometry import Point

from planner_core import (
    Bounds,
    InvalidProblemError,
    InvalidZoneError,
    PlannerError,
    PlanStatus,
    Problem,
    Zone,
    plan,
)
from tests.planner_reference import (
    ReferenceField,
    brute_force_order,
    check_plan,
    greedy_order,
    paper_cost,
    tour_length,
)

NAN, INF = float("nan"), float("inf")
RING = (Zone.rect("s", 40, 40, 60, 42), Zone.rect("n", 40, 58, 60, 60),
        Zone.rect("w", 40, 42, 42, 58), Zone.rect("e", 58, 42, 60, 58))


def test_no_zones_is_one_straight_leg_per_stop() -> None:
    p = plan(Problem((0, 0), (10, 0), ((5, 5),)))
    assert p.status is PlanStatus.EXACT and p.order == (0,)
    assert [lg.waypoints for lg in p.legs] == [((0, 0), (5, 5)), ((5, 5), (10, 0))]
    assert p.length == pytest.approx(2 * math.hypot(5, 5))


def test_target_inside_zone_and_sealed_off_are_unreachable_rest_planned() -> None:
    zones = (*RING, Zone.rect("blk", 10, 10, 20, 20))
    pb = Problem((0, 0), (100, 0), ((50, 50), (15, 15), (80, 30), (30, 80)), zones,
                 ordering="best")
    p = plan(pb)
    assert p.unreachable == (0, 1)
    assert sorted(p.order) == [2, 3] and p.status is PlanStatus.PARTIAL
    check_plan(p)


def test_target_on_zone_boundary_is_reachable() -> None:
    pb = Problem((0, 0), (30, 0), ((10, 15),), (Zone.rect("z", 10, 10, 20, 20),))
    p = plan(pb)
    assert p.order == (0,) and p.status is PlanStatus.EXACT
    check_plan(p)


def test_target_outside_bounds_is_unreachable() -> None:
    pb = Problem((1, 1), (9, 9), ((5, 5), (12, 5)), bounds=Bounds(0, 0, 10, 10))
    p = plan(pb)
    assert p.unreachable == (1,) and p.order == (0,)
    check_plan(p)


def test_final_unreachable() -> None:
    p = plan(Problem((0, 0), (50, 50), ((10, 0),), RING))
    assert p.status is PlanStatus.FINAL_UNREACHABLE
    assert p.order == (0,) and len(p.legs) == 1 and p.legs[-1].to == 0
    check_plan(p)


def test_start_inside_zone_escapes_to_the_nearest_boundary_point() -> None:
    z = Zone.rect("z", 0, 0, 10, 4)
    p = plan(Problem((3, 1), (20, 0), ((5, 10),), (z,)))
    assert p.escape == ((3, 1), (3.0, 0.0))
    assert p.legs[0].waypoints[0] == (3.0, 0.0)
    assert p.length == pytest.approx(1 + sum(lg.length for lg in p.legs))
    check_plan(p)


def test_escape_of_overlapping_zones_leaves_the_union() -> None:
    zones = (Zone.rect("a", 0, 0, 10, 10), Zone.rect("b", 5, 5, 20, 20))
    p = plan(Problem((9, 9), (30, 0), (), zones))
    assert p.escape is not None
    start, exit_ = p.escape
    union = shapely.union_all([z.shape for z in zones])
    assert union.boundary.distance(Point(exit_)) == 0
    assert math.dist(start, exit_) == pytest.approx(union.boundary.distance(Point(start)))
    check_plan(p)


def test_escape_point_stays_inside_bounds() -> None:
    """Regression (bug in commit 39af369): the exit was the nearest boundary point of the
    zone even outside the bounds, here (-1, 50)."""
    pb = Problem((0.5, 50), (50, 50), ((30, 80),), (Zone.rect("z", -1, 40, 20, 60),),
                 bounds=Bounds(0, 0, 100, 100))
    p = plan(pb)
    assert p.escape is not None and pb.bounds is not None
    assert pb.bounds.covers(p.escape[1])
    assert p.status is PlanStatus.EXACT


def test_no_assertion_error_when_escape_and_final_have_no_region() -> None:
    """Regression (bug in commit 39af369): AssertionError 'legs join mutually reachable
    stops' when the exit point and the final point both had no free region (None == None)."""
    pb = Problem((0.5, 50), (0, 0), (), (Zone.rect("a", -1, 40, 20, 60),
                                          Zone.rect("b", 0, 0, 10, 10)),
                 bounds=Bounds(0, 0, 100, 100))
    p = plan(pb)  # must not raise
    assert p.status in (PlanStatus.EXACT, PlanStatus.FINAL_UNREACHABLE)


def test_altitude_band_filters_zones() -> None:
    low = Zone.rect("low", 4, -5, 6, 5, floor_m=0, ceiling_m=30)
    for alt, straight in [(10.0, False), (30.0, False), (31.0, True), (None, False)]:
        pb = Problem((0, 0), (10, 0), zones=(low,), altitude_m=alt)
        p = plan(pb)
        assert p.legs[0].straight is straight
        check_plan(p)


def test_margin_keeps_distance_from_the_original_zone() -> None:
    zones = (Zone.rect("r", 4, -2, 6, 2), Zone.disc("c", (12, 0), 1.5),
             Zone.polygon("t", [(17, -3), (19, 0), (17, 3)]))
    pb = Problem((0, 0), (24, 0), ((12, 4),), zones, margin_m=1.0)
    p = plan(pb)
    check_plan(p)
    for lg in p.legs:
        line = shapely.LineString(lg.waypoints)
        for z in zones:
            if z.circle is not None:
                (cx, cy), r = z.circle
                assert line.distance(Point(cx, cy)) - r >= 1.0 - 1e-9
            else:
                assert shapely.distance(line, z.shape) >= 1.0 - 1e-9


def _random_instance(seed: int, n_targets: int, n_zones: int = 8) -> Problem:
    rng = random.Random(seed)
    zones = []
    for i in range(n_zones):
        x, y = rng.uniform(5, 85), rng.uniform(5, 85)
        zones.append(Zone.rect(f"z{i}", x, y, x + rng.uniform(4, 15), y + rng.uniform(4, 15)))
    ref = ReferenceField(zones)
    targets: list[tuple[float, float]] = []
    while len(targets) < n_targets:
        t = (rng.uniform(0, 100), rng.uniform(0, 100))
        if ref.free_point(t):
            targets.append(t)
    return Problem((0.0, 0.0), (100.0, 100.0), tuple(targets), tuple(zones))


@pytest.mark.parametrize("n", [5, 9, 12, 16])
@pytest.mark.parametrize("seed", range(6))
def test_best_is_not_worse_than_paper(seed: int, n: int) -> None:
    pb = _random_instance(seed, n)
    best = plan(pb)
    paper = plan(Problem(pb.start, pb.final, pb.targets, pb.zones, ordering="paper"))
    assert best.length <= paper.length + 1e-9
    assert sorted(best.order) == sorted(paper.order) == list(range(n))


@pytest.mark.parametrize("seed", range(6))
def test_paper_order_is_the_greedy_order_on_the_paper_cost(seed: int) -> None:
    pb = _random_instance(100 + seed, 7)
    p = plan(Problem(pb.start, pb.final, pb.targets, pb.zones, ordering="paper"))
    want = greedy_order(pb.start, pb.targets, range(7),
                        lambda a, b: paper_cost(pb.zones, 0.0, None, a, b))
    assert list(p.order) == want
    check_plan(p)


GAPS: dict[int, float] = {}


@pytest.mark.parametrize("seed", range(5))
def test_best_is_near_the_brute_force_optimum(seed: int) -> None:
    pb = _random_instance(200 + seed, 6 + seed % 2)
    ref = ReferenceField(pb.zones)
    opt, _ = brute_force_order(ref, pb.start, pb.targets, range(len(pb.targets)), pb.final)
    p = plan(pb)
    got = tour_length(ref, pb.start, pb.targets, p.order, pb.final)
    assert got == pytest.approx(p.length, rel=1e-9)
    gap = got / opt - 1
    GAPS[seed] = gap
    assert gap <= 0.03, f"best is {100 * gap:.2f} % above the optimum"


def test_fixed_order_is_the_given_order() -> None:
    pb = _random_instance(7, 6)
    p = plan(Problem(pb.start, pb.final, pb.targets, pb.zones, ordering="fixed"))
    assert p.order == tuple(range(6))
    check_plan(p)


@pytest.mark.parametrize(("kwargs", "words"), [
    ({"start": (NAN, 0)}, "start: coordinates must be finite"),
    ({"final": (0, INF)}, "final: coordinates must be finite"),
    ({"targets": ((1, 1), (2, NAN))}, r"targets\[1\]"),
    ({"targets": ((1, 1, 1),)}, r"targets\[0\]: expected \[x, y\]"),
    ({"ordering": "tsp"}, "ordering"),
    ({"zones": (Zone.rect("a", 0, 0, 1, 1), Zone.rect("a", 2, 2, 3, 3))}, "duplicate ids"),
    ({"bounds": Bounds(0, 0, 5, 5), "start": (6, 1)}, "start .* outside the bounds"),
    ({"bounds": Bounds(0, 0, NAN, 5)}, "bounds"),
    ({"bounds": Bounds(5, 0, 0, 5)}, "bounds"),
    ({"margin_m": -1.0}, "margin"),
    ({"margin_m": NAN}, "margin"),
    ({"skip": (3,)}, "skip"),
])
def test_bad_problems_raise_invalid_problem_error(kwargs: dict, words: str) -> None:
    args = {"start": (1, 1), "final": (2, 2), **kwargs}
    with pytest.raises(InvalidProblemError, match=words) as info:
        Problem(**args)
    assert isinstance(info.value, PlannerError)


def test_bad_zones_are_zone_errors_not_problem_errors() -> None:
    with pytest.raises(InvalidZoneError):
        Problem((0, 0), (1, 1), zones=(Zone.polygon("x", [(0, 0), (3, 3), (3, 0), (0, 1)]),))


def test_nan_altitude_is_rejected() -> None:
    """Regression (fixed in 92139a5): NaN altitude silently disabled every zone."""
    with pytest.raises(InvalidProblemError, match="altitude"):
        Problem((0, 0), (5, 5), zones=(Zone.rect("z", 1, 1, 4, 4),), altitude_m=NAN)


def test_target_at_a_pinch_is_reachable_from_both_sides() -> None:
    """Regression (fixed in 84578a0): region_of returned one of the two regions at a pinch."""
    ring = (Zone.rect("s", 0, 0, 10, 1), Zone.rect("e", 9, 1, 10, 10),
            Zone.rect("n", 0, 9, 9, 10), Zone.rect("w", 0, 1, 1, 8), Zone.rect("c", 1, 8, 2, 9))
    for start in ((-5, 5), (5, 5)):
        p = plan(Problem(start, start, ((1, 8),), ring))
        assert p.unreachable == (), start
        check_plan(p)


def test_best_ordering_when_the_final_point_is_unreachable() -> None:
    """Regression (fixed in 84578a0): every order tied at inf; best
    returned (2,3,1,0) = 170 m against the optimum 90 m."""
    targets = ((10, 0), (90, 0), (20, 0), (80, 0))
    pb = Problem((0, 0), (50, 50), targets, RING)
    best = plan(pb)
    paper = plan(Problem(pb.start, pb.final, targets, RING, ordering="paper"))
    assert best.status is PlanStatus.FINAL_UNREACHABLE
    assert paper.length == pytest.approx(90.0)
    assert best.length <= paper.length + 1e-9


@pytest.mark.parametrize("bounds", [None, Bounds(-0.25, -0.25, 9.75, 9.75)])
def test_escape_from_a_circle_centre_reaches_the_final_point(bounds) -> None:
    """Regression (fixed in 4c6e864): the exit point, rounded to double precision, landed
    1e-17 m inside the octagon, so the final point was reported unreachable."""
    pb = Problem((0, 0), (3, 3), zones=(Zone.disc("c", (0, 0), 0.5),), bounds=bounds)
    p = plan(pb)
    assert p.escape is not None
    assert p.status is PlanStatus.EXACT
    check_plan(p)


@pytest.mark.parametrize("fam", ["small", "maze", "medium"])
def test_graph_choice_without_the_estimate_is_the_same_choice(fam: str) -> None:
    """``best`` skips sampling the graph's estimate when every corner pair is within its
    bounds: the same cheap/not-cheap answer as ``graph_is_cheap`` for every blocked-pair
    count, and the same graph as ``graph_if_within``. On the medium field (317 corners) the
    shortcut does not apply and both paths are the library's own."""
    from benchmarks.bench_planner import problem_of
    from planner_core.graph import graph_if_within, graph_is_cheap
    from planner_core.planner import _all_pairs, _graph_cheap, _graph_within

    pr = problem_of(fam, 1)
    pairs = _all_pairs(pr.field())
    for blocked in (0, 1, 5, 20, 41, 42, 100, 10_000):
        a, b = pr.field(), pr.field()
        got = _graph_cheap(a, blocked)
        # decided without building the cull (no estimate) iff every pair is within the bound
        assert (a.cull is None) == (pairs <= 60 * blocked), blocked
        assert got == graph_is_cheap(b, blocked), blocked
    a = pr.field()
    mine, lib = _graph_within(a), graph_if_within(pr.field())
    assert mine is not None and lib is not None
    assert np.array_equal(mine.edges, lib.edges) and np.array_equal(mine.weights, lib.weights)
    assert mine.tested == lib.tested
    # the build skipped the sample on the small fields only (medium: 317 corners, sampled)
    assert (pairs <= 20_000) == (fam != "medium")
    assert (a.cull.estimate is None) == (fam != "medium")
