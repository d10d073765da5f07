"""The acceptance radii and corner shortfalls (``fleet.vehicle.mission``) test each corner's
region only against the zones whose bounding box meets the region's (issue 17, session 10: 37
-> 6 ms per path at 184 zones). The answer must be the one of every zone tested: checked here
exactly against that brute force on seeded random fields, with zones whose boxes meet a region
while their interiors do not (diamonds), zones that contain a vertex (not counted for it) and
zones that cut corners (a smaller radius, or a shortfall)."""

from __future__ import annotations

import math
import random

import shapely
from shapely.geometry import Point, Polygon

from fleet.vehicle import mission as pl
from fleet.vehicle.rules import Flat, Zone


def _brute_radii(flat: Flat, zones: list[Zone], speed: float, most: float) -> list[float]:
    b = pl.corner_overshoot_m(speed)
    out = []
    for v in range(len(flat.points)):
        chosen = pl.MIN_ACCEPTANCE_M
        for r in pl._radius_candidates(most):
            region = pl._cut_region(flat, v, r, b)
            if not any(shapely.relate_pattern(region, z.core, "T********")
                       for z in zones if not z.shape.contains(Point(flat.points[v]))):
                chosen = r
                break
        out.append(chosen)
    return out


def _brute_shortfalls(flat: Flat, zones: list[Zone], speed: float) -> list[int]:
    b = pl.corner_overshoot_m(speed)
    return [v for v in range(len(flat.points))
            if any(shapely.relate_pattern(pl._cut_region(flat, v, pl.MIN_ACCEPTANCE_M, b),
                                          z.core, "T********")
                   for z in zones if not z.shape.contains(Point(flat.points[v])))]


def _field(rnd: random.Random, n: int) -> list[Zone]:
    zones = []
    for k in range(n):
        cx, cy, h = rnd.uniform(0, 400), rnd.uniform(0, 400), rnd.uniform(1.0, 12.0)
        if k % 2:  # a diamond: its box is much larger than its interior near the corners
            ring = [(cx + h, cy), (cx, cy + h), (cx - h, cy), (cx, cy - h)]
        else:
            ring = [(cx - h, cy - h), (cx + h, cy - h), (cx + h, cy + h), (cx - h, cy + h)]
        zones.append(Zone(f"Z{k}", Polygon(ring)))
    return zones


def _zigzag(rnd: random.Random, zones: list[Zone], n: int) -> Flat:
    pts = [(rnd.uniform(0, 400), rnd.uniform(0, 400)) for _ in range(n)]
    # a vertex exactly on a zone's corner and one inside a zone: the cases the rule names
    z0 = zones[0].shape
    pts[1] = tuple(z0.exterior.coords[0])
    c = zones[2].shape.centroid
    pts[2] = (c.x, c.y)
    return Flat(pts, [(0.0, 0.0)] * n, [0] * (n - 1), [], False)


def test_radii_and_shortfalls_equal_the_brute_force_over_every_zone() -> None:
    rnd = random.Random(17)
    compared = cut = short = 0
    for _field_no in range(8):
        zones = _field(rnd, 120)
        for _path_no in range(6):
            flat = _zigzag(rnd, zones, 12)
            for speed in (5.0, 12.0):
                got = pl.acceptance_radii(flat, zones, speed, 4.0)
                want = _brute_radii(flat, zones, speed, 4.0)
                assert got == want
                assert pl.corner_shortfalls(flat, zones, speed) == \
                    _brute_shortfalls(flat, zones, speed)
                compared += len(got)
                cut += sum(1 for r in got if r < 4.0)
                short += len(_brute_shortfalls(flat, zones, speed))
    # the field exercised both answers: corners cut to a smaller radius and full radii
    assert compared > 1000 and 0 < cut < compared and short > 0


def test_no_zone_and_a_zone_far_away_keep_the_full_radius() -> None:
    """The valid twin of the cut corners above: nothing near, every vertex gets the most."""
    flat = Flat([(0.0, 0.0), (50.0, 0.0), (50.0, 50.0)], [(0.0, 0.0)] * 3, [0, 1], [], False)
    far = Zone("far", Polygon([(1000, 1000), (1010, 1000), (1010, 1010), (1000, 1010)]))
    assert pl.acceptance_radii(flat, [], 12.0, 2.0) == [2.0, 2.0, 2.0]
    assert pl.acceptance_radii(flat, [far], 12.0, 2.0) == [2.0, 2.0, 2.0]
    assert pl.corner_shortfalls(flat, [far], 12.0) == []
    assert math.isclose(pl.corner_overshoot_m(12.0), 1.8)
