"""route(): exact Euclidean shortest paths on the lazily grown visibility graph."""

from __future__ import annotations

import math

import pytest

from planner_core import ObstacleField, Problem, Zone, plan, route
from tests.planner_reference import ReferenceField


def _check(zones: list[Zone], a, b, want: float | None = None) -> None:
    fld = ObstacleField(zones)
    ref = ReferenceField(zones)
    r = route(fld, a, b)
    best = ref.shortest(a, b)
    if want is not None:
        assert best == pytest.approx(want, abs=1e-9)
    if math.isinf(best):
        assert r is None
        return
    assert r is not None
    assert r.waypoints[0] == a and r.waypoints[-1] == b
    assert ref.leg_clear(r.waypoints), r.waypoints
    assert r.length == pytest.approx(best, abs=1e-9), (r.waypoints, best)


def test_clear_straight_leg_stays_straight() -> None:
    r = route(ObstacleField([Zone.rect("a", 2, 2, 4, 4)]), (0, 0), (10, 1))
    assert r is not None and r.straight and r.waypoints == ((0, 0), (10, 1))


def test_zero_length_leg() -> None:
    r = route(ObstacleField([Zone.rect("a", 2, 2, 4, 4)]), (1, 1), (1, 1))
    assert r is not None and r.length == 0


def test_around_one_rectangle_analytic() -> None:
    zones = [Zone.rect("a", 4, -2, 6, 2)]
    r = route(ObstacleField(zones), (0, 0), (10, 0))
    assert r is not None
    assert r.length == pytest.approx(2 * math.hypot(4, 2) + 2, abs=1e-12)
    assert r.waypoints in (((0, 0), (4, -2), (6, -2), (10, 0)),
                           ((0, 0), (4, 2), (6, 2), (10, 0)))
    _check(zones, (0, 0), (10, 0))


def test_along_an_edge_is_allowed() -> None:
    _check([Zone.rect("a", 2, 0, 4, 2)], (0, 0), (6, 0), want=6.0)


def test_shared_edge_is_not_a_corridor() -> None:
    # two touching rectangles: the straight line along the shared edge is blocked
    zones = [Zone.rect("a", 0, 0, 2, 4), Zone.rect("b", 2, 0, 4, 4)]
    _check(zones, (2, -1), (2, 5), want=2 * math.hypot(2, 1) + 4)


def test_overlapping_zones_use_only_union_corners() -> None:
    zones = [Zone.rect("a", 0, 0, 4, 4), Zone.rect("b", 2, 2, 6, 6)]
    _check(zones, (-1, 5), (5, -1))
    _check(zones, (-1, 2), (7, 4))


def test_circle_and_u_shape() -> None:
    _check([Zone.disc("c", (5, 0), 2.0)], (0, 0), (10, 0))
    u = Zone.polygon("u", [(0, 0), (6, 0), (6, 6), (4, 6), (4, 2), (2, 2), (2, 6), (0, 6)])
    _check([u], (3, 4), (3, -2))  # from inside the U out around it
    _check([u], (3, 4), (-1, 7))


def test_sealed_off_goal_has_no_route() -> None:
    ring = [Zone.rect("s", 0, 0, 6, 1), Zone.rect("n", 0, 5, 6, 6), Zone.rect("w", 0, 1, 1, 5),
            Zone.rect("e", 5, 1, 6, 5)]
    assert route(ObstacleField(ring), (3, 3), (10, 3)) is None
    _check(ring, (3, 3), (10, 3))


def test_maze() -> None:
    walls = [Zone.rect("w0", 0, 0, 10, 1), Zone.rect("w1", 0, 9, 10, 10),
             Zone.rect("w2", 2, 1, 3, 7), Zone.rect("w3", 5, 3, 6, 9), Zone.rect("w4", 7, 1, 8, 7)]
    _check(walls, (1, 2), (9, 8))
    _check(walls, (1, 8), (9, 2))


def test_pinch_neighbour_must_be_considered() -> None:
    """Regression (fixed in 92139a5): only the components the path entered were activated; the
    A-only graph could not bend at the pinch and returned the 39 m detour round A."""
    zones = [Zone.rect("A", 0, 0, 10, 10), Zone.rect("B", 10, 10, 10.1, 10.1)]
    _check(zones, (9.5, 10.3), (10.3, 9.5), want=2 * math.hypot(0.6, 0.2))


# Regressions: next to a pinch the relaxed (subset) graph must still be a lower bound. Each free
# sector of 180 degrees or more at a pinch is a corner of its own, so the exact path may bend
# there (or pass straight along it) without going between the touching zones. The lengths are
# the reference's (which models pinch sectors the same way, independently).
@pytest.mark.parametrize(("zones", "a", "b", "want"), [
    ([Zone.rect("top", 0, 11, 1.5, 12), Zone.polygon("tri", [(3.5, 9.5), (2.5, 10.5), (3, 9)]),
      Zone.rect("sq", 1.5, 9.5, 2.5, 10.5)], (0, 8), (3, 10.5),
     math.hypot(1.5, 2.5) + 1.5),
    # t0, t2 touch at (6,6); the exact path runs straight up x = 6, past the pinch on the
    # side of its 180-degree free sector
    ([Zone.polygon("t0", [(6, 6), (6, 7), (7, 6)]), Zone.polygon("t1", [(4, 0), (4, 1), (5, 1)]),
      Zone.polygon("t2", [(6, 3), (6, 6), (7, 3)])], (6, 0), (6, 7),
     7.0),
    # t, r5 touch at (1,3); the exact path runs along y = 3 under both, bending at the pinch
    # within its wide free sector
    ([Zone.rect("r0", 0, 0, 1, 2), Zone.polygon("t", [(0, 4), (0, 6), (1, 3)]),
      Zone.rect("r5", 1, 3, 2, 4)], (0, 3), (1, 4), 4.0),
], ids=["sq-tri", "triangles", "tri-rect"])
def test_paths_past_a_pinch_are_exact(zones, a, b, want) -> None:
    _check(zones, a, b, want=want)


def test_no_crash_when_only_non_vertex_bends_pass_a_pinch() -> None:
    zones = (Zone.rect("r", 0, 0, 1, 3), Zone.polygon("t", [(0, 4), (0, 6), (1, 3)]),
             Zone.rect("top", 0, 6, 1, 7))
    p = plan(Problem((0, 0), (1, 4), (), zones))
    ref = ReferenceField(zones)
    assert all(ref.leg_clear(lg.waypoints) for lg in p.legs)


def _random_zones(seed: int, n: int = 25) -> list[Zone]:
    import random

    rnd = random.Random(seed)
    zones = []
    for i in range(n):  # integer rectangles: touching edges and pinches are common
        x, y = rnd.randrange(0, 40), rnd.randrange(0, 40)
        zones.append(Zone.rect(f"z{i}", x, y, x + rnd.randrange(1, 8), y + rnd.randrange(1, 8)))
    return zones


@pytest.mark.parametrize("case", ["maze", "pinches", "sealed", "random1", "random2", "random3"])
def test_route_many_equals_route_leg_by_leg(case: str) -> None:
    """The batched lazy router (repair's) gives every leg exactly ``route``'s Route: the same
    waypoints, length, components and rounds; a sealed-off leg None beside reachable ones."""
    from planner_core.router import route_many

    if case == "maze":
        zones = [Zone.rect("w0", 0, 0, 10, 1), Zone.rect("w1", 0, 9, 10, 10),
                 Zone.rect("w2", 2, 1, 3, 7), Zone.rect("w3", 5, 3, 6, 9),
                 Zone.rect("w4", 7, 1, 8, 7)]
        pts = [(1, 2), (9, 8), (1, 8), (9, 2), (4, 2), (6.5, 8), (-1, -1), (11, 11)]
    elif case == "pinches":
        zones = [Zone.rect("r0", 0, 0, 1, 2), Zone.polygon("t", [(0, 4), (0, 6), (1, 3)]),
                 Zone.rect("r5", 1, 3, 2, 4), Zone.rect("A", 3, 0, 10, 10),
                 Zone.rect("B", 10, 10, 10.1, 10.1)]
        pts = [(0, 3), (1, 4), (9.5, 10.3), (10.3, 9.5), (-1, 8), (2.5, -1), (12, 5)]
    elif case == "sealed":
        zones = [Zone.rect("l", 0, 0, 1, 5), Zone.rect("r", 4, 0, 5, 5),
                 Zone.rect("b", 0, 0, 5, 1), Zone.rect("t", 0, 4, 5, 5)]
        pts = [(2.5, 2.5), (-1, 2), (6, 3), (2.5, 6), (2.5, 2.5)]
    else:
        zones = _random_zones(int(case[-1]))
        fld0 = ObstacleField(zones)
        import random

        rnd = random.Random(int(case[-1]) + 100)
        pts = []
        while len(pts) < 9:
            xy = (rnd.uniform(-5, 50), rnd.uniform(-5, 50))
            if fld0.containing(xy) is None:
                pts.append(xy)
    fld = ObstacleField(zones)
    legs = [(a, b) for a in pts for b in pts]
    got = route_many(fld, legs)
    want = [route(ObstacleField(zones), a, b) for a, b in legs]
    assert got == want
    assert any(r is None for r in want) == (case == "sealed")
    assert any(r is not None and not r.straight for r in want)  # detours, not only straight
