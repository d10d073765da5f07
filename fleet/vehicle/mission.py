"""Paths → PX4 missions, the hold rule and the geofence (pure: no MAVSDK, no bus, no clock).

**Mission.** A path is flattened by the rule every vehicle shares
(``fleet.vehicle.rules.flatten``: escape, then every leg's waypoints, local metres, duplicate
points dropped); a leg's last vertex carries its ``to_target``. The mission flown from polyline
vertex ``v`` is::

    0      DO_CHANGE_SPEED  param1=1 (ground speed) param2=path speed  (current=1)
    1..n   NAV_WAYPOINT     vertices v.., GLOBAL_RELATIVE_ALT_INT at the path altitude;
                            param1 = hover time (s) at a hover target not visited yet, else 0;
                            param2 = acceptance radius; param3 = 0 (fly through); yaw NaN
    n+1    NAV_LAND         at the last vertex, if the path ends at the mission's final point

A ``pass`` target is a fly-through waypoint; a ``hover`` target a waypoint with a hold time
(PX4: ``NAV_WAYPOINT`` param1). ``window`` caps the waypoints of one upload (an autopilot that
rejects a long mission gets it in windows; the next window is uploaded on the way).

**Hold rule** (every vehicle's, ``fleet.vehicle.rules.decide``): the vehicle never flies into
the interior of a known active zone at its altitude. Ahead of it on the route flown (its
position, then the mission's remaining vertices), the first entry into such a zone makes it hold
``HOLD_BUFFER_M`` before the entry point (or where it is, if that point is within its braking
distance; :func:`decide_hold` says how PX4 flies it). Inside a zone, a path valid for the
current map (the planner's way out) is flown; an invalid one holds.

**Geofence.** Active zones at the flight altitude, nearest first, as PX4 exclusion fences within
``MAX_FENCE_ITEMS`` items in total: a circle is one item, a polygon one item per vertex. A
polygon too big for the budget is simplified conservatively (the result contains the zone): its
convex hull, then its minimum rotated rectangle; every polygon is grown by ``FENCE_GROWTH_M``
so that rounding to 1e-7 degrees keeps it containing the zone. Zones containing the vehicle
are left out (PX4 drops a fence the vehicle is inside; the planner's way out gets it out).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import LineString, Point, Polygon

from fleet.vehicle.driver import CMD_DO_CHANGE_SPEED as CMD_DO_CHANGE_SPEED
from fleet.vehicle.driver import CMD_FENCE_CIRCLE_EXCLUSION as CMD_FENCE_CIRCLE_EXCLUSION
from fleet.vehicle.driver import CMD_FENCE_POLYGON_EXCLUSION as CMD_FENCE_POLYGON_EXCLUSION
from fleet.vehicle.driver import CMD_NAV_LAND as CMD_NAV_LAND
from fleet.vehicle.driver import CMD_NAV_TAKEOFF as CMD_NAV_TAKEOFF
from fleet.vehicle.driver import CMD_NAV_WAYPOINT as CMD_NAV_WAYPOINT
from fleet.vehicle.driver import FRAME_GLOBAL_INT as FRAME_GLOBAL_INT
from fleet.vehicle.driver import FRAME_GLOBAL_RELATIVE_ALT_INT as FRAME_GLOBAL_RELATIVE_ALT_INT
from fleet.vehicle.driver import FRAME_MISSION as FRAME_MISSION
from fleet.vehicle.driver import MISSION_TYPE_FENCE as MISSION_TYPE_FENCE
from fleet.vehicle.driver import RouteItem as RouteItem
from fleet.vehicle.rules import (
    HOLD_BUFFER_M,
    XY,
    Flat,
    Polyline,
    Zone,
    at_altitude,
    decide,
    zone_intervals,
)

MAX_FENCE_ITEMS = 64
DEFAULT_ACCEPTANCE_M = 2.0
#: A hold is commanded only once the hold point is this close (seconds at the current speed,
#: plus metres): farther away, the vehicle flies on and a repair usually arrives first.
HOLD_LOOKAHEAD_S = 2.0
HOLD_LOOKAHEAD_M = 10.0
#: fence polygons are grown by this before their vertices are rounded to 1e-7 degrees
FENCE_GROWTH_M = 0.05


#: one mission item (the driver interface's route item)
Spec = RouteItem


@dataclass(frozen=True)
class MissionPlan:
    """The items uploaded and, per item, the polyline vertex it flies to (None: no position).

    ``start`` is the item the mission starts at: always a navigation item (PX4 executes a DO_
    item at once and never reports it as current, so a set-current to one is never confirmed).
    It goes up as the item flagged ``current`` (PX4 takes it as its current index on upload)."""

    specs: list[Spec]
    vertices: list[int | None]
    targets: list[str | None]  # the target an item completes (None: none)
    first_vertex: int
    last_vertex: int  # the last vertex in this upload
    complete: bool  # the upload reaches the end of the path
    lands: bool
    cut: bool = False  # ends at a hold point (before a zone), not where the path goes
    start: int = 1
    takeoff: bool = False  # item 0 is a NAV_TAKEOFF (the first flight)


#: the smallest acceptance radius the agent asks for (PX4 needs some room to switch items)
MIN_ACCEPTANCE_M = 0.5
#: the braking (m/s²) counted on when a corner's acceptance radius is chosen (PX4's MPC_ACC_HOR
#: is 3 m/s² by default; its corner overshoot at cruise is far below the full braking distance)
CORNER_DECEL_M_S2 = 4.0


def _cut_region(flat: Flat, v: int, radius_m: float, overshoot_m: float) -> Polygon:
    """Where the vehicle may fly around vertex ``v`` with this acceptance radius: it leaves
    the incoming segment ``radius_m`` before the vertex and flies straight to the next one,
    so it stays in the triangle (leave point, vertex, next vertex), grown by the overshoot.
    The first and last vertices: the disk of ``radius_m`` (grown)."""
    pts = flat.points
    here = pts[v]
    if 0 < v < len(pts) - 1:
        prev, nxt = pts[v - 1], pts[v + 1]
        seg = math.dist(prev, here)
        t = min(radius_m, seg) / seg if seg > 0 else 0.0
        leave = (here[0] + (prev[0] - here[0]) * t, here[1] + (prev[1] - here[1]) * t)
        tri = Polygon([leave, here, nxt])
        if tri.area > 0:
            grown = tri.buffer(overshoot_m, join_style="mitre")
            assert isinstance(grown, Polygon)
            return grown
        line = LineString([leave, here, nxt]).buffer(overshoot_m)
        assert isinstance(line, Polygon)
        return line
    disk = Point(here).buffer(radius_m + overshoot_m)
    assert isinstance(disk, Polygon)
    return disk


def _radius_candidates(most_m: float) -> list[float]:
    out, r = [], most_m
    while r > MIN_ACCEPTANCE_M:
        out.append(r)
        r *= 0.75
    return [*out, MIN_ACCEPTANCE_M]


def acceptance_radii(flat: Flat, zones: Sequence[Zone], speed_m_s: float,
                     most_m: float = DEFAULT_ACCEPTANCE_M,
                     overshoot_m: float | None = None) -> list[float]:
    """Per polyline vertex, the largest acceptance radius (at most ``most_m``, down to
    ``MIN_ACCEPTANCE_M``) whose corner cut, grown by PX4's overshoot, stays out of every zone
    (exact: :func:`_cut_region` against the zones' interiors). PX4 switches to the next
    waypoint once within the radius of a fly-through one and flies straight on: a radius as
    big as the clearance cuts the corner into the zone. A vertex no radius keeps clear gets the
    smallest (:func:`corner_shortfalls` names them: the path has too little margin)."""
    b = overshoot_m if overshoot_m is not None else corner_overshoot_m(speed_m_s)
    near = _ZoneBoxes(zones)
    out: list[float] = []
    for v in range(len(flat.points)):
        chosen = MIN_ACCEPTANCE_M
        for r in _radius_candidates(most_m):
            region = _cut_region(flat, v, r, b)
            if not near.entered(region, flat.points[v]):
                chosen = r
                break
        out.append(chosen)
    return out


class _ZoneBoxes:
    """The zones with their bounding boxes: a region is tested (exactly) only against the
    zones whose box meets its box (a zone's interior lies in its box: the others cannot meet
    it). Issue 17, session 10: every region against every zone cost 37 ms per path of ~10
    vertices at 184 zones, the same answer."""

    def __init__(self, zones: Sequence[Zone]) -> None:
        self.zones = list(zones)
        self.boxes = np.array([z.shape.bounds for z in self.zones], dtype=float).reshape(-1, 4)

    def entered(self, region: Polygon, vertex: XY) -> bool:
        """``region`` meets the interior of a zone that does not contain ``vertex``."""
        if not self.zones or region.is_empty:
            return False
        x0, y0, x1, y1 = region.bounds
        bx = self.boxes
        hit = np.flatnonzero((bx[:, 0] <= x1) & (bx[:, 2] >= x0) & (bx[:, 1] <= y1)
                             & (bx[:, 3] >= y0))
        here = Point(vertex)
        return any(shapely.relate_pattern(region, z.core, "T********")
                   for z in (self.zones[int(i)] for i in hit) if not z.shape.contains(here))


def corner_overshoot_m(speed_m_s: float) -> float:
    """How far beyond the straight cut PX4 may swing at a corner at this speed: a tenth of
    the braking distance at ``CORNER_DECEL_M_S2``, at least half a metre (1.25 m at 10 m/s;
    what PX4 SIH did is in docs/px4.md)."""
    return max(0.5, 0.1 * speed_m_s * speed_m_s / (2 * CORNER_DECEL_M_S2))


def corner_shortfalls(flat: Flat, zones: Sequence[Zone], speed_m_s: float) -> list[int]:
    """The vertices whose corner cut enters a zone even with the smallest radius."""
    b = corner_overshoot_m(speed_m_s)
    near = _ZoneBoxes(zones)
    return [v for v in range(len(flat.points))
            if near.entered(_cut_region(flat, v, MIN_ACCEPTANCE_M, b), flat.points[v])]


def build_mission(flat: Flat, first_vertex: int, altitude_m: float, speed_m_s: float,
                  done: Collection[str], window: int | None = None,
                  acceptance_m: float | Sequence[float] = DEFAULT_ACCEPTANCE_M,
                  takeoff: bool = False, stop_vertex: int | None = None) -> MissionPlan:
    """The mission from ``first_vertex``. ``acceptance_m``: one radius, or one per polyline
    vertex (:func:`acceptance_radii`). ``takeoff``: the first flight, item 0 is a
    ``NAV_TAKEOFF`` to ``altitude_m`` above home (relative frame: unambiguous, unlike the
    takeoff command's param7 that PX4 reads as AMSL) at the first vertex. ``stop_vertex``: a
    deconfliction hold still due there (``separation_hold.hold_vertex``): the mission ends at
    it (the autopilot holds at a mission's end) and the agent uploads the rest once the hold's
    wall-clock ``until`` has passed, like the next window."""
    n = len(flat.points)
    last = n - 1 if window is None else min(n - 1, first_vertex + max(window, 1) - 1)
    if stop_vertex is not None and stop_vertex >= first_vertex:
        last = min(last, stop_vertex)

    def radius(v: int) -> float:
        return float(acceptance_m) if isinstance(acceptance_m, (int, float)) \
            else float(acceptance_m[v])

    specs: list[Spec] = []
    vertices: list[int | None] = []
    targets: list[str | None] = []
    if takeoff:
        lon, lat = flat.lonlat[first_vertex]
        specs.append(Spec(CMD_NAV_TAKEOFF, FRAME_GLOBAL_RELATIVE_ALT_INT, round(lat * 1e7),
                          round(lon * 1e7), altitude_m, param4=math.nan))
        vertices.append(None)
        targets.append(None)
    specs.append(Spec(CMD_DO_CHANGE_SPEED, FRAME_MISSION, param1=1.0, param2=speed_m_s,
                      param3=-1.0))
    vertices.append(None)
    targets.append(None)
    stop_at = {st.vertex: st for st in flat.stops if st.target_id not in done}
    for v in range(first_vertex, last + 1):
        lon, lat = flat.lonlat[v]
        st = stop_at.get(v)
        # a deconfliction hold is no hover time: it ends at a wall-clock instant (stop_vertex)
        hover = st.hover_s if st is not None and st.hover_s is not None else 0.0
        specs.append(Spec(CMD_NAV_WAYPOINT, FRAME_GLOBAL_RELATIVE_ALT_INT, round(lat * 1e7),
                          round(lon * 1e7), altitude_m, param1=hover, param2=radius(v),
                          param3=0.0, param4=math.nan))
        vertices.append(v)
        targets.append(st.target_id if st is not None else None)
    complete = last == n - 1
    lands = complete and flat.lands
    if lands:
        lon, lat = flat.lonlat[last]
        specs.append(Spec(CMD_NAV_LAND, FRAME_GLOBAL_RELATIVE_ALT_INT, round(lat * 1e7),
                          round(lon * 1e7), 0.0, param4=math.nan))
        vertices.append(last)
        targets.append(None)
    return MissionPlan(specs, vertices, targets, first_vertex, last, complete, lands,
                       start=0 if takeoff else 1, takeoff=takeoff)


def hold_mission(flat: Flat, first_vertex: int, vertices: int, hold_xy: XY, altitude_m: float,
                 speed_m_s: float, done: Collection[str],
                 acceptance_m: float | Sequence[float],
                 to_wgs84: Callable[[float, float], tuple[float, float]]) -> MissionPlan:
    """The mission flown from ``first_vertex`` through ``vertices`` path vertices, then to
    ``hold_xy``, where it ends (PX4 holds at the end of a mission)."""
    base = build_mission(flat, first_vertex, altitude_m, speed_m_s, done, max(vertices, 1),
                         acceptance_m)
    specs, vs, ts = list(base.specs), list(base.vertices), list(base.targets)
    if base.lands:  # never land at a hold
        specs, vs, ts = specs[:-1], vs[:-1], ts[:-1]
    lon, lat = to_wgs84(*hold_xy)
    specs.append(Spec(CMD_NAV_WAYPOINT, FRAME_GLOBAL_RELATIVE_ALT_INT, round(lat * 1e7),
                      round(lon * 1e7), altitude_m, param1=0.0, param2=MIN_ACCEPTANCE_M,
                      param3=0.0, param4=math.nan))
    vs.append(None)
    ts.append(None)
    return MissionPlan(specs, vs, ts, first_vertex, base.last_vertex, False, False, cut=True)


@dataclass(frozen=True)
class HoldDecision:
    hold_at: XY | None  # None: fly on
    reason: str = ""
    inside: tuple[str, ...] = ()
    vertices_before: int = 0  # route vertices (of ``ahead``) to fly before the hold point
    distance_m: float = 0.0  # along the route, from the vehicle to the hold point


def decide_hold(position: XY, ahead: Sequence[XY], zones: Sequence[Zone],
                path_valid: bool, speed_m_s: float = 0.0, accel_m_s2: float = 4.0,
                prev_hold_at: XY | None = None) -> HoldDecision:
    """The shared hold rule (``fleet.vehicle.rules.decide``) on the route ``position →
    ahead...``, as PX4 flies it: a hold point within the braking distance is "where it is"
    (a reposition there: PX4 brakes). ``prev_hold_at``: the hold point of the previous
    decision on the same path (it never moves forward)."""
    line = Polyline([position, *ahead])
    prev_s = line.project(prev_hold_at) if prev_hold_at is not None else None
    d = decide(zone_intervals(line, zones), zones, position, 0.0, speed_m_s, accel_m_s2,
               path_valid, prev_s)
    here = tuple(sorted(d.inside))
    if d.hold_s is None:
        return HoldDecision(None, "", here)
    if d.at_braking:
        return HoldDecision(position, d.reason, here)
    before, run, prev = 0, 0.0, position
    for q in ahead:  # the unfiltered route, so that the count indexes ``ahead``
        run += math.dist(prev, q)
        prev = q
        if run >= d.hold_s:
            break
        before += 1
    return HoldDecision(line.at(d.hold_s), d.reason, here, before, d.hold_s)


# --- geofence ----------------------------------------------------------------------------

@dataclass(frozen=True)
class Fence:
    specs: list[Spec]
    zone_ids: list[str]
    simplified: list[str]  # zones uploaded as a containing shape (hull or rectangle)
    left_out: list[str]  # zones at altitude not uploaded (budget, or the vehicle is inside)


def _ring(poly: Polygon) -> list[XY]:
    coords = list(poly.exterior.coords)[:-1]
    return [(float(x), float(y)) for x, y in coords]


def _hull(poly: Polygon) -> object:
    return poly.convex_hull


def _rectangle(poly: Polygon) -> object:
    return poly.minimum_rotated_rectangle


def select_fence(zones: Sequence[Zone], position: XY, alt_m: float,
                 to_wgs84: Callable[[float, float], tuple[float, float]],
                 max_items: int = MAX_FENCE_ITEMS) -> Fence:
    """The zones at ``alt_m`` (the flight altitude), chosen nearest first within the item
    budget, then written in a stable order (by zone id): the same *set* of zones gives the
    same fence, so the fence is re-uploaded only when the set changes (each upload makes
    PX4 re-check its mission)."""
    here = Point(position)
    candidates = sorted(at_altitude(zones, alt_m), key=lambda z: z.shape.distance(here))
    chosen: dict[str, list[Spec]] = {}
    simplified: list[str] = []
    left: list[str] = []
    budget = max_items
    for z in candidates:
        if z.shape.contains(here) or z.shape.boundary.distance(here) < HOLD_BUFFER_M:
            left.append(z.id)
            continue
        if z.circle is not None:
            if budget < 1:
                left.append(z.id)
                continue
            lon, lat = to_wgs84(*z.circle.center)
            radius = z.circle.radius_m * 1.0001 + 0.01
            chosen[z.id] = [Spec(CMD_FENCE_CIRCLE_EXCLUSION, FRAME_GLOBAL_INT, round(lat * 1e7),
                                 round(lon * 1e7), 0.0, param1=radius,
                                 mission_type=MISSION_TYPE_FENCE)]
            budget -= 1
            continue
        shape: Polygon = Polygon(z.shape.exterior)
        ring = _ring(shape)
        simpler = False
        for make in (_hull, _rectangle):
            if len(ring) <= min(budget, MAX_FENCE_ITEMS):
                break
            grown = make(shape)
            if not isinstance(grown, Polygon) or grown.contains(here):
                break
            shape, ring, simpler = grown, _ring(grown), True
        if len(ring) > budget or len(ring) < 3:
            left.append(z.id)
            continue
        grown = shape.buffer(FENCE_GROWTH_M, join_style="mitre", mitre_limit=10.0)
        if isinstance(grown, Polygon) and len(_ring(grown)) == len(ring) \
                and not grown.contains(here):
            ring = _ring(grown)  # outward by more than the degE7 rounding (~1 cm)
        items = []
        for x, y in ring:
            lon, lat = to_wgs84(x, y)
            items.append(Spec(CMD_FENCE_POLYGON_EXCLUSION, FRAME_GLOBAL_INT, round(lat * 1e7),
                              round(lon * 1e7), 0.0, param1=float(len(ring)),
                              mission_type=MISSION_TYPE_FENCE))
        chosen[z.id] = items
        if simpler:
            simplified.append(z.id)
        budget -= len(ring)
    ids = sorted(chosen)
    specs = [spec for zid in ids for spec in chosen[zid]]
    return Fence(specs, ids, sorted(simplified), sorted(left))
