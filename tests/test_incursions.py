"""The independent incursion check on hand-made tracks (exact geometry)."""

from __future__ import annotations

import math

import shapely

from fleet.operator.incursions import TrackPoint, ZoneInterval, find_incursions

SQUARE = shapely.box(10, -5, 20, 5)


def track(*pts: tuple[float, float, float]) -> list[TrackPoint]:
    return [TrackPoint(t, x, y) for t, x, y in pts]


def test_a_segment_through_an_active_zone_is_an_incursion() -> None:
    got = find_incursions({"u": track((0, 0, 0), (1, 30, 0))},
                          [ZoneInterval("z", SQUARE, -math.inf)], grace_s=0.0)
    assert [(i.uav_id, i.zone_id) for i in got] == [("u", "z")]


def test_sliding_along_the_edge_is_not() -> None:
    got = find_incursions({"u": track((0, 0, 5), (1, 30, 5))},
                          [ZoneInterval("z", SQUARE, -math.inf)], grace_s=0.0)
    assert got == []


def test_before_the_zone_and_within_the_grace_it_is_not() -> None:
    zones = [ZoneInterval("z", SQUARE, active_from=5.0)]
    assert find_incursions({"u": track((0, 0, 0), (1, 30, 0))}, zones, grace_s=0.0) == []
    assert find_incursions({"u": track((5.5, 0, 0), (6, 30, 0))}, zones, grace_s=1.0) == []
    assert len(find_incursions({"u": track((6.5, 0, 0), (7, 30, 0))}, zones, grace_s=1.0)) == 1


def test_leaving_a_zone_it_was_caught_in_is_not_but_re_entering_is() -> None:
    zones = [ZoneInterval("z", SQUARE, active_from=0.0)]
    out = track((1, 15, 0), (2, 15, 20))  # starts inside: the way out
    assert find_incursions({"u": out}, zones, grace_s=0.0) == []
    back = track((1, 15, 0), (2, 15, 20), (3, 15, 0))
    assert len(find_incursions({"u": back}, zones, grace_s=0.0)) == 1


def test_after_removal_it_is_not() -> None:
    zones = [ZoneInterval("z", SQUARE, active_from=-math.inf, active_to=3.0)]
    assert find_incursions({"u": track((4, 0, 0), (5, 30, 0))}, zones, grace_s=0.0) == []
