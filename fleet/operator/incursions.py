"""An independent check of flown tracks against the zone timeline: were zones entered?

A track is a UAV's telemetry positions in order; vehicles publish a sample at every vertex of
the path they follow, so the straight line between two consecutive samples is the flown track
(the check is exact with shapely, no sampling along segments).

An **incursion** is an entry: a track segment that starts outside a zone's interior and meets
it, while the zone was active and known for at least ``grace_s`` (the time to learn of a new
zone and brake). Leaving a zone the UAV was inside when it appeared is not an incursion.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import shapely
from shapely.geometry import LineString, Point, Polygon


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


def find_incursions(tracks: dict[str, list[TrackPoint]], zones: list[ZoneInterval],
                    grace_s: float) -> list[Incursion]:
    found: list[Incursion] = []
    for uav, track in sorted(tracks.items()):
        for a, b in itertools.pairwise(track):
            for z in zones:
                if not (z.active_from + grace_s <= a.t and b.t <= z.active_to):
                    continue
                if shapely.contains_properly(z.shape, Point(a.x, a.y)):
                    continue  # already inside (caught by the zone): leaving is allowed
                seg = LineString([(a.x, a.y), (b.x, b.y)]) if (a.x, a.y) != (b.x, b.y) \
                    else Point(a.x, a.y)
                if shapely.relate_pattern(seg, z.shape, "T********"):
                    found.append(Incursion(uav, z.zone_id, b.t, (b.x, b.y)))
    return found
