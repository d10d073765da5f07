"""The tiny-field path (``planner_core.tiny``) against the general path and the reference.

The tiny path must give exactly the general path's answers: the same shortest paths between
every pair of stops (``StopPaths`` over the field's graph), and the same plans (order, legs
byte for byte, statuses), on random fields with touching zones and pinches; and every leg
must be exact against the brute-force reference.
"""

from __future__ import annotations

import contextlib
import itertools
from collections.abc import Iterator

import numpy as np
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from planner_core import Plan, Problem, StopPaths, Zone, graph_of, plan
from planner_core import tiny as tiny_mod
from planner_core.planner import _tiny, escape_point
from planner_core.tiny import tiny_paths
from tests.planner_reference import check_plan
from tests.test_planner_properties import SETTINGS, point, problems, ref_of, touching_rects


@contextlib.contextmanager
def tiny_bound(pairs: int) -> Iterator[None]:
    """``TINY_MAX_PAIRS`` set to ``pairs`` (-1: the tiny path never taken)."""
    old = tiny_mod.TINY_MAX_PAIRS
    tiny_mod.TINY_MAX_PAIRS = pairs
    try:
        yield
    finally:
        tiny_mod.TINY_MAX_PAIRS = old


def as_tuple(p: Plan) -> tuple[object, ...]:
    return (p.order, p.legs, p.status, p.unreachable, p.escape)


def stops_of(pb: Problem) -> list[tuple[float, float]]:
    fld = pb.field()
    ex = escape_point(fld, pb.start)
    return [*pb.targets, ex if ex is not None else pb.start, pb.final]


def assert_same_paths(pb: Problem) -> None:
    """tiny_paths == StopPaths over the field's graph: distances, straight pairs, every path."""
    fld = pb.field()
    xy = stops_of(pb)
    want = StopPaths(graph_of(fld), xy)
    got = tiny_paths(pb.field(), xy)
    assert np.array_equal(got.dist, want.dist)
    assert np.array_equal(got.straight, want.straight)
    for a, b in itertools.permutations(range(len(xy)), 2):
        assert got.path(a, b) == want.path(a, b)


def assert_plan_same_as_general(pb: Problem) -> None:
    fld = pb.field()
    assume(_tiny(fld, len(pb.targets) + 2))  # the field takes the tiny path
    got = plan(pb)
    with tiny_bound(-1):
        want = plan(pb)
    assert as_tuple(got) == as_tuple(want)
    check_plan(got, ref_of(pb))


@settings(SETTINGS, max_examples=150)
@given(problems(ordering="best", max_targets=5))
def test_tiny_paths_equal_the_graphs(pb: Problem) -> None:
    assert_same_paths(pb)


@settings(SETTINGS, max_examples=150)
@given(problems(ordering="best", max_targets=5))
def test_tiny_plan_equals_the_general_plan(pb: Problem) -> None:
    assert_plan_same_as_general(pb)


@settings(SETTINGS, max_examples=200)
@given(touching_rects(), point, point, st.lists(point, min_size=1, max_size=5))
def test_tiny_plan_on_touching_and_pinched_rects(zones: tuple[Zone, ...], start: tuple[
        float, float], final: tuple[float, float], targets: list[tuple[float, float]]) -> None:
    pb = Problem(start, final, tuple(targets), zones, ordering="best")
    assert_same_paths(pb)
    assert_plan_same_as_general(pb)


def pinched_field() -> Problem:
    """Two squares touching at a corner (a pinch) and a third sharing an edge, five targets."""
    zones = (Zone.rect("a", 2, 2, 4, 4), Zone.rect("b", 4, 4, 6, 6), Zone.rect("c", 6, 4, 8, 6))
    targets = ((5.0, 1.0), (3.0, 7.0), (9.0, 5.0), (1.0, 5.0), (7.0, 8.0))
    return Problem((0.0, 0.0), (10.0, 10.0), targets, zones, ordering="best")


def test_a_pinched_field_takes_the_tiny_path_with_the_general_answer() -> None:
    pb = pinched_field()
    fld = pb.field()
    assert fld.pinch_set  # the field does have a pinch
    assert _tiny(fld, len(pb.targets) + 2)
    assert_same_paths(pb)
    got = plan(pb)
    with tiny_bound(-1):
        want = plan(pb)
    assert as_tuple(got) == as_tuple(want)
    assert any(not leg.straight for leg in got.legs)  # the zones do bend the tour
    check_plan(got, ref_of(pb))


def test_the_tiny_path_is_refused_above_its_bound_and_taken_below() -> None:
    pb = pinched_field()
    fld = pb.field()
    n = len(pb.targets) + 2
    pairs = tiny_mod.node_pairs(fld, n)
    with tiny_bound(pairs - 1):
        assert not _tiny(fld, n)  # one pair over: the general path
    with tiny_bound(pairs):
        assert _tiny(fld, n)  # its twin at the bound: tiny


def test_a_field_with_many_corners_is_not_tiny_whatever_the_pair_bound() -> None:
    # 40 squares: 160 corners, above the bound on which repair never routes on a graph
    zones = tuple(Zone.rect(f"z{i}", 3 * (i % 8), 3 * (i // 8), 3 * (i % 8) + 2,
                            3 * (i // 8) + 2) for i in range(40))
    big = Problem((-1.0, -1.0), (30.0, 20.0), ((12.5, 7.5),), zones, ordering="best")
    few = Problem((-1.0, -1.0), (30.0, 20.0), ((12.5, 7.5),), zones[:4], ordering="best")
    with tiny_bound(10**9):
        assert not _tiny(big.field(), 3)
        assert _tiny(few.field(), 3)  # its twin: four squares are tiny
        assert as_tuple(plan(few)) == as_tuple(_general(few))


def _general(pb: Problem) -> Plan:
    with tiny_bound(-1):
        return plan(pb)


def test_a_field_whose_graph_is_built_takes_the_general_path() -> None:
    pb = pinched_field()
    fld = pb.field()
    n = len(pb.targets) + 2
    assert _tiny(fld, n)  # a fresh field: tiny
    graph_of(fld)
    assert not _tiny(fld, n)  # its graph built: read it instead
