"""The independent incursion check on hand-made tracks (exact geometry)."""

from __future__ import annotations

import itertools
import math

import shapely

from fleet.operator.launch.incursions import TrackPoint, ZoneInterval, find_incursions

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


def _brute_force(tracks: dict[str, list[TrackPoint]], zones: list[ZoneInterval],
                 grace_s: float) -> list[tuple[str, str, float]]:
    """The reference: every segment against every zone."""
    from shapely.geometry import LineString, Point

    out = []
    for uav, pts in sorted(tracks.items()):
        for a, b in itertools.pairwise(pts):
            for z in zones:
                if not (z.active_from + grace_s <= a.t and b.t <= z.active_to):
                    continue
                if shapely.contains_properly(z.shape, Point(a.x, a.y)):
                    continue
                seg = LineString([(a.x, a.y), (b.x, b.y)]) if (a.x, a.y) != (b.x, b.y) \
                    else Point(a.x, a.y)
                if shapely.relate_pattern(seg, z.shape, "T********"):
                    out.append((uav, z.zone_id, b.t))
    return out


def test_the_indexed_check_finds_exactly_what_the_brute_force_finds() -> None:
    import random

    rng = random.Random(3)
    total = 0
    for _ in range(10):
        zones = []
        for i in range(12):
            x, y = rng.uniform(0, 500), rng.uniform(0, 500)
            zones.append(ZoneInterval(f"z{i}", shapely.box(x, y, x + rng.uniform(5, 80),
                                                           y + rng.uniform(5, 80)),
                                      rng.choice([-math.inf, rng.uniform(0, 50)]),
                                      rng.choice([math.inf, rng.uniform(50, 100)])))
        tracks = {}
        for u in range(3):
            t, pts = 0.0, []
            for _ in range(50):
                t += rng.uniform(0.1, 3)
                pts.append(TrackPoint(t, rng.uniform(0, 600), rng.uniform(0, 600)))
                if rng.random() < 0.1:  # standing still: a zero-length segment
                    pts.append(TrackPoint(t + 0.1, pts[-1].x, pts[-1].y))
            tracks[f"u{u}"] = pts
        got = [(i.uav_id, i.zone_id, i.t)
               for i in find_incursions(tracks, zones, 1.0, tol_m=0.0)]
        assert got == _brute_force(tracks, zones, 1.0)
        total += len(got)
    assert total > 50  # the twin of the clean cases above: plenty of incursions were found


def test_a_corner_touch_within_the_round_trip_error_is_not_an_incursion() -> None:
    """A path routed through the zone's corner (10, 5), landing 2e-9 m inside it after the
    WGS84 round trip, as seen in 100-UAV runs: not an entry; 1 mm inside it is one."""
    zones = [ZoneInterval("z", SQUARE, -math.inf)]
    touch = track((0, 0, 15), (1, 10 + 2e-9, 5 - 2e-9), (2, 0, -5))
    assert find_incursions({"u": touch}, zones, grace_s=0.0) == []
    assert len(find_incursions({"u": touch}, zones, grace_s=0.0, tol_m=0.0)) == 1  # strict
    deep = track((0, 0, 15), (1, 10 + 1e-3, 5 - 1e-3), (2, 0, -5))
    assert len(find_incursions({"u": deep}, zones, grace_s=0.0)) == 1
