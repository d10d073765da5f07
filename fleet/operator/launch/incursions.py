"""An independent check of flown tracks against the zone timeline: were zones entered?

A track is a UAV's telemetry positions in order; vehicles publish a sample at every vertex of
the path they follow, so the straight line between two consecutive samples is the flown track
(the check is exact with shapely, no sampling along segments).

An **incursion** is an entry: a track segment that starts outside a zone's interior and meets
it, while the zone was active and known for at least ``grace_s`` (the time to learn of a new
zone and brake). Leaving a zone the UAV was inside when it appeared is not an incursion.

A zone's interior is its polygon shrunk by ``tol_m`` (default ``TOLERANCE_M``, 1 µm: the
vehicles' own ``CORE_TOL_M``): a path the planner routes through a zone's corner comes back from
the WGS84 round trip within ~1e-9 m of it, on either side, so an exact test with no tolerance
reports such corner touches (seen in 100-UAV runs: 13 "entries" 2e-9–7e-9 m long) although
nothing was entered. ``tol_m=0`` gives the strict test.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import shapely
from shapely.geometry import LineString, Point, Polygon

#: How far inside a zone's boundary its interior begins for this check (see the docstring).
TOLERANCE_M = 1e-6


@dataclass(frozen=True)
class ZoneInterval:
    zone_id: str
    shape: Polygon
    active_from: float  # wall time (monotonic seconds); -inf: from the start
    active_to: float = math.inf


@dataclass(frozen=True)
class TrackPoint:
    t: float  # wall time (monotonic seconds) the sample was received
    x: float
    y: float


@dataclass(frozen=True)
class Incursion:
    uav_id: str
    zone_id: str
    t: float
    at: tuple[float, float]


def _interior(shape: Polygon, tol_m: float) -> Polygon:
    if tol_m <= 0:
        return shape
    shrunk = shape.buffer(-tol_m, join_style="mitre")
    return shape if shrunk.is_empty else shrunk


def find_incursions(tracks: dict[str, list[TrackPoint]], zones: list[ZoneInterval],
                    grace_s: float, tol_m: float = TOLERANCE_M) -> list[Incursion]:
    """Every incursion, in (UAV, track order, zone order). Exact: each track segment is tested
    against every zone whose bounding box it meets (an STRtree query; a segment that misses a
    zone's box cannot meet its interior), with the exact DE-9IM test."""
    found: list[Incursion] = []
    if not zones:
        return found
    cores = [_interior(z.shape, tol_m) for z in zones]
    tree = shapely.STRtree(cores)
    for uav, track in sorted(tracks.items()):
        pairs = list(itertools.pairwise(track))
        if not pairs:
            continue
        segs = [LineString([(a.x, a.y), (b.x, b.y)]) if (a.x, a.y) != (b.x, b.y)
                else Point(a.x, a.y) for a, b in pairs]
        seg_idx, zone_idx = tree.query(segs)
        hits = sorted(zip(seg_idx.tolist(), zone_idx.tolist(), strict=True))
        for k, j in hits:
            a, b = pairs[k]
            z = zones[j]
            if not (z.active_from + grace_s <= a.t and b.t <= z.active_to):
                continue
            if shapely.contains_properly(cores[j], Point(a.x, a.y)):
                continue  # already inside (caught by the zone): leaving is allowed
            if shapely.relate_pattern(segs[k], cores[j], "T********"):
                found.append(Incursion(uav, z.zone_id, b.t, (b.x, b.y)))
    return found
