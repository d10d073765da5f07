"""Paths → PX4 missions, the hold rule and the geofence (pure: no MAVSDK, no bus, no clock).

**Mission.** A path is flattened into one polyline (escape, then every leg's waypoints, local
metres, consecutive duplicates dropped); a leg's last vertex carries its ``to_target``. The
mission flown from polyline vertex ``v`` is::

    0      DO_CHANGE_SPEED  param1=1 (ground speed) param2=path speed  (current=1)
    1..n   NAV_WAYPOINT     vertices v.., GLOBAL_RELATIVE_ALT_INT at the path altitude;
                            param1 = hover time (s) at a hover target not visited yet, else 0;
                            param2 = acceptance radius; param3 = 0 (fly through); yaw NaN
    n+1    NAV_LAND         at the last vertex, if the path ends at the mission's final point

A ``pass`` target is a fly-through waypoint; a ``hover`` target a waypoint with a hold time
(PX4: ``NAV_WAYPOINT`` param1). ``window`` caps the waypoints of one upload (an autopilot that
rejects a long mission gets it in windows; the next window is uploaded on the way).

**Hold rule** (the simulated vehicle's, ``sim_agents.vehicle.safety``): the vehicle never flies
into the interior of a known active zone at its altitude. Ahead of it on the route flown (its
position, then the mission's remaining vertices), the first entry into such a zone makes it hold
``HOLD_BUFFER_M`` before the entry point (or where it is, if that point is behind it). Inside a
zone, a path valid for the current map (the planner's way out) is flown; an invalid one holds.

**Geofence.** Active zones at the flight altitude, nearest first, as PX4 exclusion fences within
``MAX_FENCE_ITEMS`` items in total: a circle is one item, a polygon one item per vertex. A
polygon too big for the budget is simplified conservatively (the result contains the zone): its
convex hull, then its minimum rotated rectangle; every polygon is grown by ``FENCE_GROWTH_M``
so that rounding to 1e-7 degrees keeps it containing the zone. Zones containing the vehicle
are left out (PX4 drops a fence the vehicle is inside; the planner's way out gets it out).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Collection, Iterable, Sequence
from dataclasses import dataclass, field

import shapely
from shapely.geometry import LineString, Point, Polygon

from fleet.contract import messages as wire
from fleet.contract.geodesy import LocalFrame
from fleet.contract.to_planner import planner_zone
from fleet.contract.zone_geometry import LocalCircle, local_geometry

XY = tuple[float, float]
CMD_NAV_WAYPOINT = 16
CMD_NAV_LAND = 21
CMD_NAV_TAKEOFF = 22
CMD_DO_CHANGE_SPEED = 178
CMD_FENCE_POLYGON_EXCLUSION = 5002
CMD_FENCE_CIRCLE_EXCLUSION = 5004
FRAME_GLOBAL_INT = 5
FRAME_GLOBAL_RELATIVE_ALT_INT = 6
FRAME_MISSION = 2
MISSION_TYPE_MISSION = 0
MISSION_TYPE_FENCE = 1
MAX_FENCE_ITEMS = 64
DEFAULT_ACCEPTANCE_M = 2.0
HOLD_BUFFER_M = 2.0
#: A hold is commanded only once the hold point is this close (seconds at the current speed,
#: plus metres): farther away, the vehicle flies on and a repair usually arrives first.
HOLD_LOOKAHEAD_S = 2.0
HOLD_LOOKAHEAD_M = 10.0
CORE_TOL_M = 1e-6
#: fence polygons are grown by this before their vertices are rounded to 1e-7 degrees
FENCE_GROWTH_M = 0.05
ON_POINT_M = 1e-6


@dataclass(frozen=True)
class Spec:
    """One MAVLink mission item (``MISSION_ITEM_INT`` fields; x, y in degE7)."""

    command: int
    frame: int
    x: int = 0
    y: int = 0
    z: float = 0.0
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    mission_type: int = MISSION_TYPE_MISSION

    def key(self) -> tuple[int, int, int, int, float, float, float, float]:
        """What a download must give back (floats as 32-bit values round them)."""
        def f32(v: float) -> float:
            return 0.0 if math.isnan(v) else round(v, 3)
        return (self.command, self.frame, self.x, self.y, f32(self.z), f32(self.param1),
                f32(self.param2), f32(self.param3))


@dataclass(frozen=True)
class Stop:
    vertex: int
    target_id: str
    hover_s: float | None  # None: pass


@dataclass(frozen=True)
class Flat:
    points: list[XY]
    lonlat: list[tuple[float, float]]
    seg_legs: list[int | None]  # seg_legs[j]: leg of the segment points[j] -> points[j+1]
    stops: list[Stop]
    lands: bool
    #: deconfliction holds: polyline vertex -> seconds to wait there (``Path.holds``, flown
    #: as extra hold time on that waypoint: a hold, then on)
    holds: dict[int, float] = field(default_factory=dict)


def flatten(path: wire.Path, frame: LocalFrame) -> Flat:
    tasks = {t.id: t.task for t in path.targets}
    pts: list[XY] = []
    lls: list[tuple[float, float]] = []
    seg_legs: list[int | None] = []
    stops: list[Stop] = []

    def add(ll: tuple[float, float], leg: int | None) -> None:
        p = frame.to_local(*ll)
        if pts and math.dist(pts[-1], p) <= ON_POINT_M:
            return
        if pts:
            seg_legs.append(leg)
        pts.append(p)
        lls.append((float(ll[0]), float(ll[1])))

    for ll in path.escape or []:
        add(ll, None)
    leg_start: dict[int, int] = {}
    for k, leg in enumerate(path.legs):
        for i, ll in enumerate(leg.waypoints):
            add(ll, k)
            if i == 0:
                leg_start[k] = len(pts) - 1
        if leg.to_target is not None:
            task = tasks.get(leg.to_target, wire.Task(type="pass"))
            stops.append(Stop(len(pts) - 1, leg.to_target,
                              task.duration_s if task.type == "hover" else None))
    lands = bool(path.final_reachable and path.legs and path.legs[-1].to_target is None)
    holds: dict[int, float] = {}
    for h in path.holds:
        if h.leg in leg_start:
            holds[leg_start[h.leg]] = holds.get(leg_start[h.leg], 0.0) + h.wait_s
    return Flat(pts, lls, seg_legs, stops, lands, holds)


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


def acceptance_radii(flat: Flat, zones: Sequence[KnownZone], speed_m_s: float,
                     most_m: float = DEFAULT_ACCEPTANCE_M,
                     overshoot_m: float | None = None) -> list[float]:
    """Per polyline vertex, the largest acceptance radius (at most ``most_m``, down to
    ``MIN_ACCEPTANCE_M``) whose corner cut, grown by PX4's overshoot, stays out of every zone
    (exact: :func:`_cut_region` against the zones' interiors). PX4 switches to the next
    waypoint once within the radius of a fly-through one and flies straight on: a radius as
    big as the clearance cuts the corner into the zone. A vertex no radius keeps clear gets the
    smallest (:func:`corner_shortfalls` names them: the path has too little margin)."""
    b = overshoot_m if overshoot_m is not None else corner_overshoot_m(speed_m_s)
    out: list[float] = []
    for v in range(len(flat.points)):
        chosen = MIN_ACCEPTANCE_M
        for r in _radius_candidates(most_m):
            region = _cut_region(flat, v, r, b)
            if not any(shapely.relate_pattern(region, z.core, "T********")
                       for z in zones if not z.shape.contains(Point(flat.points[v]))):
                chosen = r
                break
        out.append(chosen)
    return out


def corner_overshoot_m(speed_m_s: float) -> float:
    """How far beyond the straight cut PX4 may swing at a corner at this speed: a tenth of
    the braking distance at ``CORNER_DECEL_M_S2``, at least half a metre (1.25 m at 10 m/s;
    what PX4 SIH did is in docs/px4.md)."""
    return max(0.5, 0.1 * speed_m_s * speed_m_s / (2 * CORNER_DECEL_M_S2))


def corner_shortfalls(flat: Flat, zones: Sequence[KnownZone], speed_m_s: float) -> list[int]:
    """The vertices whose corner cut enters a zone even with the smallest radius."""
    b = corner_overshoot_m(speed_m_s)
    bad = []
    for v in range(len(flat.points)):
        region = _cut_region(flat, v, MIN_ACCEPTANCE_M, b)
        if any(shapely.relate_pattern(region, z.core, "T********")
               for z in zones if not z.shape.contains(Point(flat.points[v]))):
            bad.append(v)
    return bad


def build_mission(flat: Flat, first_vertex: int, altitude_m: float, speed_m_s: float,
                  done: Collection[str], window: int | None = None,
                  acceptance_m: float | Sequence[float] = DEFAULT_ACCEPTANCE_M,
                  takeoff: bool = False) -> MissionPlan:
    """The mission from ``first_vertex``. ``acceptance_m``: one radius, or one per polyline
    vertex (:func:`acceptance_radii`). ``takeoff``: the first flight, item 0 is a
    ``NAV_TAKEOFF`` to ``altitude_m`` above home (relative frame: unambiguous, unlike the
    takeoff command's param7 that PX4 reads as AMSL) at the first vertex."""
    n = len(flat.points)
    last = n - 1 if window is None else min(n - 1, first_vertex + max(window, 1) - 1)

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
        hover = st.hover_s if st is not None and st.hover_s is not None else 0.0
        hover += flat.holds.get(v, 0.0)  # a deconfliction hold: wait there, then on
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


# --- zones the vehicle knows -----------------------------------------------------------------

@dataclass(frozen=True)
class KnownZone:
    id: str
    shape: Polygon  # exact polygon (a circle: the planner's containing polygon)
    core: Polygon  # interior (shrunk by CORE_TOL_M)
    floor_m: float
    ceiling_m: float
    circle: LocalCircle | None


def known_zone(z: wire.Zone, frame: LocalFrame, ground_amsl_m: float = 0.0) -> KnownZone | None:
    """One zone in the local frame (None: it restricts nothing). May raise on a zone the
    conversion cannot handle: the caller drops that zone (:func:`known_zones_guarded`)."""
    if z.restriction is wire.Restriction.NO_RESTRICTION:
        return None
    pz = planner_zone(z, frame, ground_amsl_m)
    geom = local_geometry(z.geometry, frame)
    shrunk = pz.shape.buffer(-CORE_TOL_M, join_style="mitre")
    core = pz.shape if shrunk.is_empty else shrunk
    shapely.prepare(core)
    return KnownZone(z.id, pz.shape, core, pz.floor_m, pz.ceiling_m,
                     geom if isinstance(geom, LocalCircle) else None)


def known_zones(zones: Iterable[wire.Zone], frame: LocalFrame,
                ground_amsl_m: float = 0.0) -> list[KnownZone]:
    out = [k for k in (known_zone(z, frame, ground_amsl_m) for z in zones) if k is not None]
    return sorted(out, key=lambda k: k.id)


def known_zones_guarded(zones: Iterable[wire.Zone], frame: LocalFrame,
                        ground_amsl_m: float = 0.0
                        ) -> tuple[list[KnownZone], list[tuple[str, str]]]:
    """As :func:`known_zones`, but a zone whose conversion fails is dropped, not fatal:
    returns (zones, [(id, reason)] dropped)."""
    out: list[KnownZone] = []
    dropped: list[tuple[str, str]] = []
    for z in zones:
        try:
            k = known_zone(z, frame, ground_amsl_m)
        except Exception as error:  # one bad zone must not stop the agent
            dropped.append((z.id, f"{type(error).__name__}: {error}"[:300]))
            continue
        if k is not None:
            out.append(k)
    return sorted(out, key=lambda k: k.id), dropped


def at_altitude(zones: Iterable[KnownZone], alt_m: float) -> list[KnownZone]:
    return [z for z in zones if z.floor_m <= alt_m <= z.ceiling_m]


def inside(zones: Iterable[KnownZone], xy: XY) -> list[str]:
    p = Point(xy)
    return [z.id for z in zones if z.core.contains(p)]


def segment_clear(a: XY, b: XY, zones: Iterable[KnownZone]) -> bool:
    """No zone's interior on a → b, except zones that contain ``a``."""
    pa = Point(a)
    line = LineString([a, b]) if a != b else None
    for z in zones:
        if z.core.contains(pa):
            continue
        if line is not None and shapely.relate_pattern(line, z.core, "T********"):
            return False
    return True


#: Farther than this from a path's first point, the vehicle is not where the path starts (a
#: repair starts where the planner saw it): it joins the path ahead of where it is instead.
JOIN_FAR_M = 50.0


def vertex_ahead(position: XY, flat: Flat) -> int:
    """The first polyline vertex ahead of ``position``'s projection on the polyline."""
    pts = flat.points
    if len(pts) < 2:
        return 0
    line = LineString(pts)
    s = line.project(Point(position))
    run = 0.0
    for k in range(1, len(pts)):
        run += math.dist(pts[k - 1], pts[k])
        if run > s + 1e-6:
            return k
    return len(pts) - 1


def choose_join(position: XY, flat: Flat, zones: Sequence[KnownZone],
                done: Collection[str]) -> int | None:
    """The vertex to fly to first from ``position`` (1, else 0), or None: no clear join.

    Far from the path's first point (``JOIN_FAR_M``: a path that was not made from here, e.g.
    the cached path an agent restarted in flight receives), the vertex ahead of the vehicle's
    projection on the path, if the way to it is clear."""
    pts = flat.points
    if not pts:
        return None
    if len(pts) > 1 and math.dist(position, pts[0]) > JOIN_FAR_M:
        k = vertex_ahead(position, flat)
        if k > 1 and segment_clear(position, pts[k], zones):
            return k
    if len(pts) == 1 or math.dist(position, pts[0]) <= 0.5:
        return 0 if len(pts) == 1 or not segment_clear(position, pts[1], zones) else 1
    prefer_first = any(st.vertex == 0 and st.target_id not in done for st in flat.stops)
    for k in ([0, 1] if prefer_first else [1, 0]):
        if segment_clear(position, pts[k], zones):
            return k
    return None


@dataclass(frozen=True)
class HoldDecision:
    hold_at: XY | None  # None: fly on
    reason: str = ""
    inside: tuple[str, ...] = ()
    vertices_before: int = 0  # route vertices (of ``ahead``) to fly before the hold point
    distance_m: float = 0.0  # along the route, from the vehicle to the hold point


def decide_hold(position: XY, ahead: Sequence[XY], zones: Sequence[KnownZone],
                path_valid: bool, speed_m_s: float = 0.0,
                accel_m_s2: float = 4.0) -> HoldDecision:
    """The hold rule (module docstring) for the route ``position → ahead...``."""
    here = tuple(inside(zones, position))
    if here and not path_valid:
        return HoldDecision(position, f"inside zone {', '.join(here)}: waiting for a way out",
                            here)
    pts = [position, *[p for p in ahead]]
    pts = [p for i, p in enumerate(pts) if i == 0 or math.dist(p, pts[i - 1]) > ON_POINT_M]
    if len(pts) < 2:
        return HoldDecision(None, "", here)
    line = LineString(pts)
    best: tuple[float, str] | None = None
    for z in zones:
        if z.id in here:
            continue
        if not shapely.relate_pattern(line, z.core, "T********"):
            continue
        inter = line.intersection(z.core)
        for part in getattr(inter, "geoms", [inter]):
            if part.is_empty:
                continue
            s = min(line.project(Point(c)) for c in part.coords) if hasattr(part, "coords") \
                else line.project(Point(part.centroid))
            if best is None or s < best[0]:
                best = (s, z.id)
    if best is None:
        return HoldDecision(None, "", here)
    entry_s, zone_id = best
    braking = speed_m_s * speed_m_s / (2 * accel_m_s2)
    s_hold = entry_s - HOLD_BUFFER_M
    why = f"path enters zone {zone_id}" + ("" if not path_valid else
                                          " although it is valid for the current map")
    if s_hold <= braking:
        return HoldDecision(position, why, here)
    p = line.interpolate(s_hold)
    before, run, prev = 0, 0.0, position
    for q in ahead:  # the unfiltered route, so that the count indexes ``ahead``
        run += math.dist(prev, q)
        prev = q
        if run >= s_hold:
            break
        before += 1
    return HoldDecision((p.x, p.y), why, here, before, s_hold)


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


def select_fence(zones: Sequence[KnownZone], position: XY, alt_m: float,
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
