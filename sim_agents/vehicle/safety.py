"""The vehicle's own safety rule, independent of the planner (pure: shapely, no clock, no bus).

What is guaranteed (the vehicle agent applies :func:`decide` whenever its route or map changes, on
the zones of the latest map state its loop has applied, at the path's flight altitude):

1. **No entry after learning of a zone.** From the loop step at which the vehicle has applied a
   map state in which a zone is active ("learned of it": the event-driven loop wakes as soon as
   its own map subscription delivered that state), its position never enters
   that zone's interior, except within the braking distance ``v^2 / (2 a)`` from the speed it
   had at that step. A stop point is put ``HOLD_BUFFER_M`` before the first entry along the
   remaining polyline, or at the braking distance if that is farther, it never moves forward
   while the hold lasts, and the kinematics never passes a stop point. This holds whatever the
   planner sends: a path that is valid for the current map revision but enters a zone anyway
   is refused the same way (the node logs it after a grace period).
2. **Joins are checked.** Switching to a new path, the straight joining segment is flown only if
   it is clear of every known active zone (``relate_pattern(segment, zone, "T********")`` is
   False); otherwise the vehicle holds where it is.
3. **Inside a zone** (it appeared around the vehicle, or the vehicle could not brake in time):
   the vehicle brakes at ``a`` and stops; it moves again only along a path valid for the current
   map revision (the planner's way out, ``escape``, comes first), and never into another zone
   nor back into this one once out (rule 1). It trusts that path to lead out: it does not check
   that the way out is the shortest one.
4. When the path is not valid for the map it knows (``path.map_revision`` older) but does not
   enter any known zone, it goes on flying it: a change that does not touch the path does not
   stop the vehicle.

What is *not* guaranteed: zones the vehicle has not learned of (map messages in flight, the map
service down, a zone active outside the vehicle's knowledge); the altitude band during the
vertical climb and landing (zones are checked at the path's flight altitude only); exactness
below ``CORE_TOL_M`` (1 µm): a zone's interior is taken as the polygon shrunk by that much,
because paths the planner routes *along* a zone's boundary (allowed) come back from the WGS84
round trip within ~1e-9 m of it, on either side; and when the loop is overloaded the simulated
time runs slower than ``--time-scale`` (wall dt per step is capped), never faster.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import shapely
from shapely.geometry import LineString, Point, Polygon
from shapely.geometry.base import BaseGeometry

from sim_agents.vehicle.kinematics import XY, Polyline, braking_distance

#: A zone's interior for the vehicle: the polygon shrunk by this (numerical tolerance).
CORE_TOL_M = 1e-6
#: How far before a zone's first entry point a hold stops.
HOLD_BUFFER_M = 1.0
_EPS_M = 1e-9


class SafeZone:
    """An active zone as the vehicle sees it: its exact polygon (local metres) and its band.

    ``core`` is the interior the vehicle never enters: ``shape`` shrunk by ``CORE_TOL_M``."""

    __slots__ = ("ceiling_m", "core", "floor_m", "id", "shape")

    def __init__(self, zone_id: str, shape: Polygon, floor_m: float = -math.inf,
                 ceiling_m: float = math.inf) -> None:
        self.id = zone_id
        self.shape = shape
        self.floor_m = floor_m
        self.ceiling_m = ceiling_m
        shrunk = shape.buffer(-CORE_TOL_M, join_style="mitre")
        core: BaseGeometry = shape if shrunk.is_empty else shrunk
        shapely.prepare(core)
        self.core = core

    def __repr__(self) -> str:
        return f"SafeZone({self.id!r}, floor={self.floor_m}, ceiling={self.ceiling_m})"

    def applies_at(self, altitude_m: float) -> bool:
        return self.floor_m <= altitude_m <= self.ceiling_m

    def contains(self, xy: XY) -> bool:
        """True iff ``xy`` is in the zone's interior."""
        return bool(self.core.contains(Point(xy)))


def at_altitude(zones: Iterable[SafeZone], altitude_m: float) -> tuple[SafeZone, ...]:
    return tuple(z for z in zones if z.applies_at(altitude_m))


def segment_enters(a: XY, b: XY, zone: SafeZone) -> bool:
    """Exact: does the segment ``a -> b`` meet the zone's interior?"""
    if a == b:
        return zone.contains(a)
    return bool(shapely.relate_pattern(LineString([a, b]), zone.core, "T********"))


def segment_clear(a: XY, b: XY, zones: Iterable[SafeZone]) -> bool:
    """The segment meets no zone's interior, except zones that contain ``a`` (being inside one,
    the way out necessarily crosses it)."""
    return not any(segment_enters(a, b, z) for z in zones if not z.contains(a))


@dataclass(frozen=True)
class Interval:
    """Where a polyline is inside a zone: arc lengths ``[s_in, s_out]``."""

    s_in: float
    s_out: float
    zone_id: str


def zone_intervals(line: Polyline, zones: Sequence[SafeZone]) -> list[Interval]:
    """Every stretch of ``line`` inside a zone's interior, sorted by ``s_in`` (exact, per
    segment; touching the boundary is not inside)."""
    pts = line.points
    if len(pts) < 2 or not zones:
        return []
    segs = shapely.linestrings([[pts[j], pts[j + 1]] for j in range(len(pts) - 1)])
    tree = shapely.STRtree(segs)
    out: list[Interval] = []
    for zone in zones:
        core = zone.core
        pieces: list[tuple[float, float]] = []
        for j in sorted(int(k) for k in tree.query(core, predicate="intersects")):
            seg = segs[j]
            if not shapely.relate_pattern(seg, core, "T********"):
                continue
            a = pts[j]
            inter = seg.intersection(core)
            for part in getattr(inter, "geoms", [inter]):
                if not isinstance(part, LineString) or part.length <= 0:
                    continue
                d0 = math.dist(a, part.coords[0])
                d1 = math.dist(a, part.coords[-1])
                pieces.append((line.cum[j] + min(d0, d1), line.cum[j] + max(d0, d1)))
        pieces.sort()
        merged: list[list[float]] = []
        for lo, hi in pieces:
            if merged and lo <= merged[-1][1] + _EPS_M:
                merged[-1][1] = max(merged[-1][1], hi)
            else:
                merged.append([lo, hi])
        out.extend(Interval(lo, hi, zone.id) for lo, hi in merged)
    out.sort(key=lambda i: (i.s_in, i.zone_id))
    return out


def first_entry(intervals: Sequence[Interval], s: float,
                inside: frozenset[str] = frozenset()) -> Interval | None:
    """The first stretch inside a zone that begins at or after ``s``, not counting the stretch
    of a zone in ``inside`` (the zones the vehicle is in now) that ``s`` lies in."""
    for iv in intervals:
        if iv.s_out <= s + _EPS_M:
            continue  # behind
        if iv.zone_id in inside and iv.s_in <= s + _EPS_M:
            continue  # the one we are leaving
        return iv
    return None


def hold_distance(entry_s: float, s: float, speed_m_s: float, accel_m_s2: float,
                  buffer_m: float = HOLD_BUFFER_M) -> float:
    """Where to stop (arc length) before an entry at ``entry_s``: ``buffer_m`` before it, or the
    braking distance from the current speed if that is farther (never behind ``s``)."""
    return max(entry_s - buffer_m, s + braking_distance(speed_m_s, accel_m_s2), s)


@dataclass(frozen=True)
class Decision:
    """What safety requires for the next step: stop at ``hold_s`` (arc length) or go freely."""

    hold_s: float | None
    reason: str = ""
    inside: frozenset[str] = frozenset()
    entry_zone: str | None = None
    refused_valid_path: bool = False  # the path is valid for the map, yet enters a zone


def decide(intervals: Sequence[Interval], zones: Sequence[SafeZone], position: XY, s: float,
           speed_m_s: float, accel_m_s2: float, path_valid: bool,
           prev_hold_s: float | None = None) -> Decision:
    """The safety rule (module docstring) for a vehicle at arc length ``s`` of its route.

    ``intervals`` are :func:`zone_intervals` of the route on ``zones``; ``path_valid``: the path
    was made for the map revision the vehicle knows (or a later one). ``prev_hold_s``: the hold
    point of the previous step on the same route; a hold point never moves forward while it
    holds (else the braking-distance term, re-evaluated on a discretised braking curve, would
    creep ahead step after step)."""
    inside = frozenset(z.id for z in zones if z.contains(position))
    if inside and not path_valid:
        return Decision(_sticky(s + braking_distance(speed_m_s, accel_m_s2), s, prev_hold_s),
                        f"inside zone {', '.join(sorted(inside))}: waiting for a way out",
                        inside)
    entry = first_entry(intervals, s, inside)
    if entry is None:
        return Decision(None, "", inside)
    why = ("path enters zone " + entry.zone_id
           + ("" if not path_valid else " although it is valid for the current map"))
    hold_s = _sticky(hold_distance(entry.s_in, s, speed_m_s, accel_m_s2), s, prev_hold_s)
    return Decision(hold_s, why, inside, entry.zone_id, refused_valid_path=path_valid)


def _sticky(hold_s: float, s: float, prev_hold_s: float | None) -> float:
    if prev_hold_s is not None and s <= prev_hold_s + _EPS_M:
        return max(min(hold_s, prev_hold_s), s)
    return hold_s


def choose_join(position: XY, points: Sequence[XY], zones: Sequence[SafeZone],
                prefer_first: bool = False) -> int | None:
    """How to join a new polyline from ``position``: the index (1 or 0) of the point to fly to
    straight, or None if neither straight segment is clear (then hold).

    The second point comes first (the first one is where the planner last saw the vehicle,
    slightly behind it), unless ``prefer_first`` (the first point carries a target not yet
    visited). A polyline of one point: 0 if the way to it is clear."""
    if not points:
        return None
    order = [0] if len(points) == 1 else ([0, 1] if prefer_first else [1, 0])
    for k in order:
        if segment_clear(position, points[k], zones):
            return k
    return None
