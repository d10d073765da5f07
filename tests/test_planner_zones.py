"""Zones: exact polygons, circles that contain the true circle, margins that contain the
Minkowski sum, altitude bands, and bad input rejected with a message naming the problem."""

from __future__ import annotations

import math

import pytest
import shapely
from shapely.geometry import Point, Polygon

from planner_core import InvalidZoneError, PlannerError, Zone

NAN, INF = float("nan"), float("inf")


def test_rect_is_the_exact_box() -> None:
    z = Zone.rect("r", 1, 2, 4, 7)
    assert shapely.equals(z.shape, shapely.box(1, 2, 4, 7))
    assert z.shape.area == 15


@pytest.mark.parametrize("closed", [False, True])
def test_polygon_accepts_open_and_closed_rings_and_non_convex(closed: bool) -> None:
    pts = [(0, 0), (6, 0), (6, 6), (4, 6), (4, 2), (2, 2), (2, 6), (0, 6)]  # a U
    z = Zone.polygon("u", [*pts, pts[0]] if closed else pts)
    assert shapely.equals(z.shape, Polygon(pts))
    assert z.shape.area == 36 - 8
    assert not shapely.equals(z.shape, z.shape.convex_hull)


@pytest.mark.parametrize(("radius", "chord"), [(0.5, 0.25), (3.0, 0.25), (10.0, 0.1),
                                               (100.0, 0.25), (7.5, 1.0)])
def test_disc_contains_the_true_circle_within_the_chord_error(radius: float,
                                                             chord: float) -> None:
    c = (3.25, -1.5)
    z = Zone.disc("c", c, radius, chord_error_m=chord)
    centre = Point(c)
    # contains the circle: every boundary point at least r from the centre (exact distance)
    assert shapely.distance(centre, z.shape.exterior) >= radius * (1 - 1e-12)
    # the gap (Hausdorff distance to the circle) is the farthest vertex minus r
    far = max(math.dist(c, v) for v in z.shape.exterior.coords)
    assert far - radius <= chord * (1 + 1e-9)
    assert z.circle == (c, radius)


@pytest.mark.parametrize("zone", [
    Zone.rect("r", 0, 0, 4, 3),
    Zone.polygon("sharp", [(0, 0), (10, 0), (0, 1)]),  # ~5.7 deg corner: the mitre is cut
    Zone.polygon("u", [(0, 0), (6, 0), (6, 6), (4, 6), (4, 2), (2, 2), (2, 6), (0, 6)]),
    Zone.polygon("star", [(0, 0), (3, 1), (6, 0), (5, 3), (6, 6), (3, 5), (0, 6), (1, 3)]),
], ids=lambda z: z.id)
@pytest.mark.parametrize("margin", [0.1, 0.5, 1.7])
def test_margin_contains_the_minkowski_sum(zone: Zone, margin: float) -> None:
    grown = zone.inflated(margin)
    assert grown.is_valid and grown.contains(zone.shape)
    # The Minkowski sum is {x : d(x, zone) <= m}; it is inside the grown polygon iff every
    # point of the grown boundary is at distance >= m from the zone.
    for ring in (grown.exterior, *grown.interiors):
        assert shapely.distance(ring, zone.shape) >= margin - 1e-9


@pytest.mark.parametrize("margin", [0.25, 2.0])
def test_disc_margin_grows_the_true_radius(margin: float) -> None:
    z = Zone.disc("c", (0, 0), 2.0, chord_error_m=0.2)
    grown = z.inflated(margin)
    assert shapely.distance(Point(0, 0), grown.exterior) >= (2.0 + margin) * (1 - 1e-12)
    assert max(math.dist((0, 0), v) for v in grown.exterior.coords) <= 2.0 + margin + 0.2 + 1e-9


def test_zero_margin_is_the_shape_itself() -> None:
    z = Zone.rect("r", 0, 0, 1, 1)
    assert z.inflated(0.0) is z.shape


def test_negative_margin_is_rejected() -> None:
    with pytest.raises(InvalidZoneError, match="margin"):
        Zone.rect("r", 0, 0, 1, 1).inflated(-1.0)


def test_altitude_band_is_inclusive() -> None:
    z = Zone.rect("r", 0, 0, 1, 1, floor_m=20, ceiling_m=50)
    assert [z.applies_at(h) for h in (None, 19.99, 20, 35, 50, 50.01)] == [
        True, False, True, True, True, False]


def test_equality_is_by_id_geometry_and_band() -> None:
    a = Zone.rect("a", 0, 0, 1, 1)
    assert a == Zone.rect("a", 0, 0, 1, 1)
    assert hash(a) == hash(Zone.rect("a", 0, 0, 1, 1))
    assert a != Zone.rect("a", 0, 0, 1, 2)
    assert a != Zone.rect("b", 0, 0, 1, 1)
    assert a != Zone.rect("a", 0, 0, 1, 1, floor_m=0)


@pytest.mark.parametrize(("make", "words"), [
    (lambda: Zone.rect("z", NAN, 0, 1, 1), "not a finite number"),
    (lambda: Zone.rect("z", 0, 0, INF, 1), "not a finite number"),
    (lambda: Zone.rect("z", 2, 0, 1, 1), "xmin < xmax"),
    (lambda: Zone.polygon("z", [(0, 0), (1, NAN), (1, 1)]), "not a finite number"),
    (lambda: Zone.polygon("z", [(0, 0), (-INF, 1), (1, 1)]), "not a finite number"),
    (lambda: Zone.polygon("z", [(0, 0), (3, 3), (3, 0), (0, 1)]), "Self-intersection"),
    (lambda: Zone.polygon("z", [(0, 0), (4, 0), (4, 4), (2, -1)]), "Self-intersection"),
    (lambda: Zone.polygon("z", [(0, 0), (1, 1), (0, 0)]), "3 distinct vertices"),
    (lambda: Zone.polygon("z", [(0, 0), (1, 1), (2, 2)]), "no area|self-intersect"),
    (lambda: Zone.polygon("z", [(0, 0, 1), (1, 0, 1), (1, 1, 1)]), "two coordinates"),
    (lambda: Zone.disc("z", (0, 0), 0.0), "radius must be > 0"),
    (lambda: Zone.disc("z", (0, 0), -1.0), "radius must be > 0"),
    (lambda: Zone.disc("z", (NAN, 0), 1.0), "not a finite number"),
    (lambda: Zone.disc("z", (0, 0), INF), "not a finite number"),
    (lambda: Zone.disc("z", (0, 0), 1.0, chord_error_m=0.0), "chord error"),
    (lambda: Zone.rect("z", 0, 0, 1, 1, floor_m=100, ceiling_m=50), "above ceiling"),
    (lambda: Zone.rect("z", 0, 0, 1, 1, floor_m=NAN), "NaN"),
    (lambda: Zone.disc("z", (0, 0), 1, floor_m=10, ceiling_m=5), "above ceiling"),
])
def test_bad_zones_raise_invalid_zone_error_naming_the_problem(make, words: str) -> None:
    with pytest.raises(InvalidZoneError, match=words) as info:
        make()
    assert isinstance(info.value, PlannerError)
    assert "zone z" in str(info.value) or "chord" in str(info.value) or "circle" in str(
        info.value)


def test_symmetric_bow_tie_is_reported_as_self_intersecting() -> None:
    """Regression (fixed in 92139a5): zero signed area was reported as 'no area'."""
    with pytest.raises(InvalidZoneError, match="Self-intersection"):
        Zone.polygon("z", [(0, 0), (2, 2), (2, 0), (0, 2)])
