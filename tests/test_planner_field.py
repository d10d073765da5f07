"""ObstacleField: the union of zones and its exact clearance test, against the reference.

Exhaustive segment checks between all points of a small integer grid provoke every
degeneracy (along edges, through vertices, through pinches, along shared edges)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from planner_core import Bounds, ObstacleField, Problem, Zone, plan
from tests.planner_reference import ReferenceField

FIELDS = {
    "shared_edge": [Zone.rect("a", 1, 1, 3, 3), Zone.rect("b", 3, 1, 5, 3)],
    "corner_touch": [Zone.rect("a", 1, 1, 3, 3), Zone.rect("b", 3, 3, 5, 5)],
    "overlap": [Zone.rect("a", 1, 1, 4, 4), Zone.rect("b", 2, 2, 5, 5)],
    "u_shape": [Zone.polygon("u", [(1, 1), (5, 1), (5, 5), (4, 5), (4, 2), (2, 2), (2, 5),
                                   (1, 5)])],
    "circle": [Zone.disc("c", (3, 3), 1.5, chord_error_m=0.25)],
    "ring_with_pinch": [Zone.rect("s", 1, 1, 5, 2), Zone.rect("e", 4, 2, 5, 5),
                        Zone.rect("n", 1, 4, 4, 5), Zone.rect("w", 0, 2, 1, 4)],
    "t_junction": [Zone.rect("a", 0, 2, 6, 3), Zone.polygon("tri", [(2, 3), (4, 3), (3, 5)])],
}


def _grid(n: int) -> list[tuple[float, float]]:
    return [(float(x), float(y)) for x in range(n) for y in range(n)]


@pytest.mark.parametrize("name", sorted(FIELDS))
def test_clear_agrees_with_reference_on_every_grid_segment(name: str) -> None:
    zones = FIELDS[name]
    fld = ObstacleField(zones)
    ref = ReferenceField(zones)
    # routing only asks about segments between free points (route()'s precondition)
    pts = [xy for xy in _grid(7) if ref.free_point(xy)]
    pairs = list(itertools.combinations(pts, 2))
    p = np.array([a for a, _ in pairs])
    q = np.array([b for _, b in pairs])
    got = fld.clear(p, q)
    want = ref.allowed(p, q)
    bad = [pairs[i] for i in np.flatnonzero(got != want)]
    assert not bad, f"{len(bad)} segments disagree, e.g. {bad[:5]} (field says {got[0]})"
    assert want.sum() > 0 and (~want).sum() > 0  # the test exercises both answers


@pytest.mark.parametrize(("zones", "seg", "clear"), [
    # along a single zone's edge: touching its boundary is allowed
    ([Zone.rect("a", 1, 1, 3, 3)], ((0, 1), (4, 1)), True),
    ([Zone.rect("a", 1, 1, 3, 3)], ((1, 0), (1, 4)), True),
    # through the interior: not allowed
    ([Zone.rect("a", 1, 1, 3, 3)], ((0, 2), (4, 2)), False),
    # along the shared edge of two touching zones: the edge is interior to the union
    ([Zone.rect("a", 1, 1, 3, 3), Zone.rect("b", 3, 1, 5, 3)], ((3, 0), (3, 4)), False),
    # through the single point where two zones touch corner to corner
    ([Zone.rect("a", 1, 1, 3, 3), Zone.rect("b", 3, 3, 5, 5)], ((2, 4), (4, 2)), False),
    ([Zone.rect("a", 1, 1, 3, 3), Zone.rect("b", 3, 3, 5, 5)], ((3, 4), (3, 2)), False),
    # ... but ending at it is fine
    ([Zone.rect("a", 1, 1, 3, 3), Zone.rect("b", 3, 3, 5, 5)], ((2, 4), (3, 3)), True),
    # corner of one zone inside another: the segment through it enters the union
    ([Zone.rect("a", 1, 1, 4, 4), Zone.rect("b", 3, 3, 6, 6)], ((0, 6), (6, 0)), False),
])
def test_clearance_cases(zones: list[Zone], seg, clear: bool) -> None:
    fld = ObstacleField(zones)
    (a, b) = seg
    assert bool(fld.clear(np.array([a], float), np.array([b], float))[0]) is clear
    assert ReferenceField(zones).segment_clear(a, b) is clear


def test_union_drops_corners_inside_other_zones_and_pinches() -> None:
    fld = ObstacleField([Zone.rect("a", 0, 0, 4, 4), Zone.rect("b", 2, 2, 6, 6),
                         Zone.rect("c", 6, 6, 8, 8)])
    corners = {tuple(map(float, c)) for c in fld.corner_xy}
    assert (4.0, 4.0) not in corners and (2.0, 2.0) not in corners  # inside the union
    assert (6.0, 6.0) not in corners  # a pinch
    assert {(0.0, 0.0), (4.0, 0.0), (0.0, 4.0), (8.0, 8.0)} <= corners


def test_altitude_band_selects_zones() -> None:
    low = Zone.rect("low", 1, 1, 3, 3, floor_m=0, ceiling_m=30)
    high = Zone.rect("high", 5, 1, 7, 3, floor_m=60, ceiling_m=120)
    always = Zone.rect("all", 9, 1, 11, 3)
    for alt, want in [(None, {"low", "high", "all"}), (10, {"low", "all"}),
                      (30, {"low", "all"}), (45, {"all"}), (60, {"high", "all"})]:
        assert {z.id for z in ObstacleField([low, high, always], altitude_m=alt).zones} == want


def test_bounds_are_inclusive_for_routes() -> None:
    zones = (Zone.rect("z", 4, -1, 6, 3),)
    p = plan(Problem((0, 0), (10, 0), zones=zones, bounds=Bounds(0, 0, 10, 10)))
    assert p.legs[0].waypoints == ((0, 0), (4, 3), (6, 3), (10, 0))  # the only way, inside
    p = plan(Problem((0, 0), (10, 0), zones=zones, bounds=Bounds(0, 0, 10, 2)))
    assert p.status.name == "FINAL_UNREACHABLE"  # the way round leaves the bounds
    p = plan(Problem((0, 0), (10, 0), zones=zones, bounds=Bounds(0, 0, 10, 2.5)))
    assert p.status.name == "FINAL_UNREACHABLE" and p.legs == ()
    p = plan(Problem((0, 0), (10, 5), zones=zones, bounds=Bounds(0, 0, 10, 5)))
    assert p.legs[0].waypoints == ((0, 0), (4, 3), (10, 5))


@pytest.mark.parametrize(("bounds", "seg"), [
    (None, ((2, 2), (4, 2))),
    (None, ((3, 1.5), (3, 2.5))),
    (None, ((1.5, 1.5), (4.5, 2.5))),
    (Bounds(0, 0, 10, 10), ((5, 5), (11, 5))),  # leaves the bounds
])
def test_clear_contract_for_any_segment(bounds, seg) -> None:
    """Regression (fixed in 92139a5): a segment wholly inside the union crossed no edge and
    was reported clear."""
    zones = FIELDS["shared_edge"]
    a, b = seg
    assert not ReferenceField(zones, bounds=bounds).segment_clear(a, b)
    fld = ObstacleField(zones, bounds=bounds)
    assert not fld.clear(np.array([a], float), np.array([b], float))[0]


def test_zone_flush_with_the_bounds_edge_leaves_no_gap() -> None:
    """Documented in field.py: outside the bounds is an obstacle frame, so the zero-width gap
    between a zone and the bounds edge it is flush with is not a corridor (like two touching
    zones). (The brief's reference only asks segments to be covered by the bounds box and
    would allow the 7 m leg along y=0; the property tests keep bounds off the zone grid.)"""
    zones = (Zone.rect("z", 3, 0, 5, 4),)
    bounds = Bounds(0, 0, 10, 10)
    fld = ObstacleField(zones, bounds=bounds)
    assert not fld.clear(np.array([[1, 0]], float), np.array([[8, 0]], float))[0]
    assert fld.clear(np.array([[0, 0]], float), np.array([[0, 10]], float))[0]  # plain edge
    p = plan(Problem((1, 0), (8, 0), zones=zones, bounds=bounds))
    assert p.legs[0].waypoints == ((1, 0), (3, 4), (5, 4), (8, 0))
    assert p.legs[0].length == pytest.approx(math.hypot(2, 4) + 2 + 5)


@pytest.mark.parametrize("name", sorted(FIELDS))
@pytest.mark.parametrize("bounds", [None, Bounds(-0.5, -0.5, 6.5, 6.5)])
def test_regions_of_many_answers_each_point_as_regions_of(name: str,
                                                         bounds: Bounds | None) -> None:
    """One query for many points (and the memo) gives each point's own answer: inside a
    zone none, free one, a pinch two or more, beyond the zones the outside; repeats too."""
    inner = FIELDS[name][0].shape.representative_point()  # strictly inside a zone
    pts = [*_grid(7), (inner.x, inner.y), (-40.0, 2.0), (2.0, 99.0), (1.0, 1.0)]
    if bounds is not None:
        pts = [xy for xy in pts if bounds.covers(xy)]
    want = [ObstacleField(FIELDS[name], bounds=bounds).regions_of(xy) for xy in pts]
    fld = ObstacleField(FIELDS[name], bounds=bounds)
    assert fld.regions_of_many(pts) == want
    assert [fld.regions_of(xy) for xy in pts] == want  # from the memo now
    assert fld.regions_of_many(pts[::-1]) == want[::-1]
    sizes = {len(r) for r in want}
    assert 0 in sizes and 1 in sizes  # points inside zones and free ones were asked
    if name == "ring_with_pinch":
        assert max(sizes) >= 2  # and a pinch point between two pieces
