"""The vehicle rules, one of each, for every driver (pure: shapely, no bus, no clock, no asyncio).

The simulated vehicle (``sim_agents.vehicle``) and the MAVSDK vehicle (``agents.mavsdk_vehicle``)
each had their own copy of these, and the copies had drifted. One rule now, the stricter value:

- **Path flattening** (:func:`flatten`): the path's ``escape`` (if any), then every leg's
  waypoints in order, in local metres; a point within ``ON_POINT_M`` of the previous one is
  dropped (the sim dropped only exact repeats, MAVSDK within 1e-6 m: now 1e-6 m everywhere,
  :class:`Polyline` too). A leg's last vertex carries its ``to_target`` (a :class:`Stop`);
  ``lands``: the path ends at the mission's final point; ``holds``: the deconfliction holds
  (``Path.holds``) as seconds to wait at the vertex where their leg starts.
- **The zone view** (:func:`zone_view`): the known zones active by the vehicle's own clock
  (``fleet.contract.zone_timing``: from 1 s before a validity window opens, not only once the
  map service announces it; the MAVSDK vehicle had only the service's set), converted one by
  one (a zone the conversion cannot handle is dropped and named, the others apply; with a
  :class:`ZoneCache`, only the zones a map change changed are converted again). A zone's
  interior (``Zone.core``) is its polygon shrunk by ``CORE_TOL_M``; :func:`at_altitude` keeps
  the zones whose band contains the flight altitude.
- **Clearance** (:func:`segment_clear`): exact (``relate_pattern(segment, core, "T********")``),
  ignoring the zones that contain the segment's start (the way out of one crosses it).
- **The join rule** (:func:`choose_join`): far (``JOIN_FAR_M``) from the new path's first point
  (a path not made from here, e.g. a cached one after a restart in flight), the vertex ahead of
  the vehicle's projection if the way to it is clear (the targets behind are taken as visited:
  :func:`passed_targets`; only MAVSDK had this); else the second point, else the first (the
  first one first if it carries a target not visited yet); else None: hold. MAVSDK flew to the
  second point from within 0.5 m of the first without checking a target there, and to the
  first unchecked: now every joining segment is checked.
- **The hold rule** (:func:`decide`): ahead on the route, the first entry into a known zone's
  interior (not counting the stretch of a zone the vehicle is in now: MAVSDK skipped such a
  zone altogether, so it could re-enter it further on) makes it stop ``HOLD_BUFFER_M`` = 2.0 m
  before the entry (the sim had 1.0), or at its braking distance if that is farther; the hold
  point never moves forward while it holds (MAVSDK re-evaluated it from scratch). Inside a zone
  with a path not valid for the map it knows: stop (braking). A path valid for the map is flown
  out of a zone (the planner's way out).
- **The lease hold** (:class:`LeaseHold`): while the map lease is out, stop at a point fixed
  when it ran out (per route), until it is fresh again.

``Stop``, ``VEHICLE_ROLE`` (the liveliness role) and the geometry types live here once too.
"""

from __future__ import annotations

import bisect
import itertools
import math
from collections.abc import Callable, Collection, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import datetime

import shapely
from shapely.geometry import LineString, Point, Polygon
from shapely.geometry.base import BaseGeometry

from fleet.contract import messages as wire
from fleet.contract.geodesy import LocalFrame
from fleet.contract.to_planner import planner_zone
from fleet.contract.zone_geometry import LocalCircle, local_geometry
from fleet.contract.zone_timing import active_by_own_clock, next_change

XY = tuple[float, float]
ToLocal = Callable[[float, float], XY]
#: the liveliness role of every vehicle agent (``alive/vehicle/<id>``)
VEHICLE_ROLE = "vehicle"
#: A zone's interior for the vehicle: the polygon shrunk by this (numerical tolerance).
CORE_TOL_M = 1e-6
#: How far before a zone's first entry point a hold stops (the stricter of the old 1.0 / 2.0).
HOLD_BUFFER_M = 2.0
#: Two points closer than this are one (flattening, polylines, joins).
ON_POINT_M = 1e-6
#: Farther than this from a path's first point, the vehicle is not where the path starts.
JOIN_FAR_M = 50.0
_EPS_M = 1e-9


def same_point(a: XY, b: XY) -> bool:
    """The duplicate-point rule: ``a`` and ``b`` are one point (within ``ON_POINT_M``)."""
    return math.dist(a, b) <= ON_POINT_M


def braking_distance(speed_m_s: float, accel_m_s2: float) -> float:
    """Distance to stop from ``speed_m_s`` at constant deceleration ``accel_m_s2``."""
    return speed_m_s * speed_m_s / (2.0 * accel_m_s2)


class Polyline:
    """A polyline in local metres with its cumulative arc lengths (a point that is the same as
    the previous one, :func:`same_point`, is dropped). ``at(cum[i]) == points[i]`` exactly."""

    def __init__(self, points: Sequence[XY]) -> None:
        pts: list[XY] = []
        for p in points:
            q = (float(p[0]), float(p[1]))
            if not pts or not same_point(pts[-1], q):
                pts.append(q)
        if not pts:
            raise ValueError("a polyline needs at least one point")
        self.points: list[XY] = pts
        cum = [0.0]
        for a, b in itertools.pairwise(pts):
            cum.append(cum[-1] + math.dist(a, b))
        self.cum: list[float] = cum

    @property
    def length(self) -> float:
        return self.cum[-1]

    def segment(self, s: float) -> int:
        """The segment ``[points[j], points[j+1]]`` that ``s`` lies on (outgoing at vertices)."""
        if len(self.points) < 2:
            return 0
        j = bisect.bisect_right(self.cum, s) - 1
        return min(max(j, 0), len(self.points) - 2)

    def at(self, s: float) -> XY:
        if len(self.points) == 1 or s <= 0:
            return self.points[0]
        if s >= self.cum[-1]:
            return self.points[-1]
        j = self.segment(s)
        a, b = self.points[j], self.points[j + 1]
        if s == self.cum[j]:
            return a
        t = (s - self.cum[j]) / (self.cum[j + 1] - self.cum[j])
        return (a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]))

    def direction(self, s: float) -> XY:
        """Unit direction of travel at ``s`` ((0, 0) for a single point)."""
        if len(self.points) < 2:
            return (0.0, 0.0)
        j = self.segment(s)
        a, b = self.points[j], self.points[j + 1]
        d = math.dist(a, b)
        return ((b[0] - a[0]) / d, (b[1] - a[1]) / d)

    def project(self, xy: XY) -> float:
        """The arc length of the point of the polyline nearest ``xy``."""
        if len(self.points) < 2:
            return 0.0
        return float(LineString(self.points).project(Point(xy)))


# --- the path as a vehicle flies it -----------------------------------------------------------

@dataclass(frozen=True)
class Stop:
    """A target on the route: at polyline vertex ``vertex``; ``hover_s`` None = pass."""

    vertex: int
    target_id: str
    hover_s: float | None


@dataclass(frozen=True)
class Flat:
    """A path flattened (module docstring): the polyline (local metres and the path's own
    lon/lat), each segment's leg (``seg_legs[j]``: ``points[j] -> points[j+1]``; None: escape),
    the stops, whether it lands, the deconfliction holds (vertex -> seconds to wait there)."""

    points: list[XY]
    lonlat: list[tuple[float, float]]
    seg_legs: list[int | None]
    stops: list[Stop]
    lands: bool
    holds: dict[int, float] = field(default_factory=dict)


def flatten(path: wire.Path, to_local: ToLocal) -> Flat:
    """Flatten ``path`` (see the module docstring)."""
    tasks = {t.id: t.task for t in path.targets}
    pts: list[XY] = []
    lls: list[tuple[float, float]] = []
    seg_legs: list[int | None] = []
    stops: list[Stop] = []

    def add(ll: tuple[float, float], leg: int | None) -> None:
        x, y = to_local(*ll)
        p = (float(x), float(y))
        if pts and same_point(pts[-1], p):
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


# --- the zones the vehicle knows ----------------------------------------------------------------

class Zone:
    """An active zone as a vehicle sees it: its exact polygon (local metres; a circle: the
    planner's containing polygon, and ``circle`` the circle itself) and its altitude band.

    ``core`` is the interior the vehicle never enters: ``shape`` shrunk by ``CORE_TOL_M``."""

    __slots__ = ("ceiling_m", "circle", "core", "floor_m", "id", "shape")

    def __init__(self, zone_id: str, shape: Polygon, floor_m: float = -math.inf,
                 ceiling_m: float = math.inf, circle: LocalCircle | None = None) -> None:
        self.id = zone_id
        self.shape = shape
        self.floor_m = floor_m
        self.ceiling_m = ceiling_m
        self.circle = circle
        shrunk = shape.buffer(-CORE_TOL_M, join_style="mitre")
        core: BaseGeometry = shape if shrunk.is_empty else shrunk
        shapely.prepare(core)
        self.core = core

    def __repr__(self) -> str:
        return f"Zone({self.id!r}, floor={self.floor_m}, ceiling={self.ceiling_m})"

    def applies_at(self, altitude_m: float) -> bool:
        return self.floor_m <= altitude_m <= self.ceiling_m

    def contains(self, xy: XY) -> bool:
        """True iff ``xy`` is in the zone's interior."""
        return bool(self.core.contains(Point(xy)))


def known_zone(z: wire.Zone, frame: LocalFrame, ground_amsl_m: float = 0.0) -> Zone | None:
    """One wire zone in the local frame (None: it restricts nothing). May raise on a zone the
    conversion cannot handle (:func:`zone_view` drops that zone)."""
    if z.restriction is wire.Restriction.NO_RESTRICTION:
        return None
    pz = planner_zone(z, frame, ground_amsl_m)
    geom = local_geometry(z.geometry, frame)
    return Zone(z.id, pz.shape, pz.floor_m, pz.ceiling_m,
                geom if isinstance(geom, LocalCircle) else None)


@dataclass(frozen=True)
class ZoneView:
    """The zones a vehicle treats as active at one instant of its own clock."""

    zones: tuple[Zone, ...]  # sorted by id
    active_ids: frozenset[str]  # by the vehicle's own clock
    dropped: tuple[tuple[str, str], ...]  # (zone id, why its conversion failed)
    next_change: datetime | None  # when the view may change by itself (a window)


class ZoneCache:
    """:func:`known_zone` results by zone id, reused while the wire zone is the same one (the
    same object, or an equal one: a zone's content, ``revision`` included) in the same frame
    and ground: a map change converts only the zones it changed. A zone whose conversion raises
    is not kept (it raises again)."""

    def __init__(self) -> None:
        self._by_id: dict[str, tuple[wire.Zone, LocalFrame, float, Zone | None]] = {}
        self.conversions = 0  # how many times known_zone ran (tests)

    def known(self, z: wire.Zone, frame: LocalFrame, ground_amsl_m: float) -> Zone | None:
        got = self._by_id.get(z.id)
        if got is not None and got[1] == frame and got[2] == ground_amsl_m \
                and (got[0] is z or got[0] == z):
            return got[3]
        self.conversions += 1
        k = known_zone(z, frame, ground_amsl_m)
        self._by_id[z.id] = (z, frame, ground_amsl_m, k)
        return k

    def keep(self, zone_ids: Collection[str]) -> None:
        """Forget the zones not in ``zone_ids`` (those the map no longer has)."""
        for zone_id in [i for i in self._by_id if i not in zone_ids]:
            del self._by_id[zone_id]


def zone_view(zones: Mapping[str, wire.Zone], service_active: Iterable[str],
              frame: LocalFrame, now: datetime, ground_amsl_m: float = 0.0,
              cache: ZoneCache | None = None) -> ZoneView:
    """The zone view (module docstring) of a map state (``zones`` by id, the service's active
    set) at ``now`` (the vehicle's clock); ``cache``: reuse the conversions of the zones that
    did not change (the same view as without it)."""
    active = active_by_own_clock(zones, service_active, now)
    out: list[Zone] = []
    dropped: list[tuple[str, str]] = []
    for zone_id in sorted(active):
        z = zones.get(zone_id)
        if z is None:
            continue
        try:
            k = (known_zone(z, frame, ground_amsl_m) if cache is None
                 else cache.known(z, frame, ground_amsl_m))
        except Exception as error:  # one bad zone must not blind the vehicle to the others
            dropped.append((zone_id, f"{type(error).__name__}: {error}"[:300]))
            continue
        if k is not None:
            out.append(k)
    if cache is not None:
        cache.keep(zones.keys())
    return ZoneView(tuple(out), active, tuple(dropped), next_change(zones, now))


def at_altitude(zones: Iterable[Zone], altitude_m: float) -> tuple[Zone, ...]:
    """The zones whose band contains ``altitude_m``."""
    return tuple(z for z in zones if z.applies_at(altitude_m))


def inside(zones: Iterable[Zone], xy: XY) -> tuple[str, ...]:
    """The ids of the zones whose interior contains ``xy``."""
    return tuple(z.id for z in zones if z.contains(xy))


def segment_enters(a: XY, b: XY, zone: Zone) -> bool:
    """Exact: does the segment ``a -> b`` meet the zone's interior?"""
    if a == b:
        return zone.contains(a)
    return bool(shapely.relate_pattern(LineString([a, b]), zone.core, "T********"))


def segment_clear(a: XY, b: XY, zones: Iterable[Zone]) -> bool:
    """The segment meets no zone's interior, except zones that contain ``a`` (being inside one,
    the way out necessarily crosses it)."""
    return not any(segment_enters(a, b, z) for z in zones if not z.contains(a))


# --- the join rule ------------------------------------------------------------------------------

def vertex_ahead(position: XY, points: Sequence[XY]) -> int:
    """The first polyline vertex ahead of ``position``'s projection on the polyline."""
    if len(points) < 2:
        return 0
    s = float(LineString(points).project(Point(position)))
    run = 0.0
    for k in range(1, len(points)):
        run += math.dist(points[k - 1], points[k])
        if run > s + ON_POINT_M:
            return k
    return len(points) - 1


def choose_join(position: XY, points: Sequence[XY], zones: Sequence[Zone],
                prefer_first: bool = False) -> int | None:
    """The join rule (module docstring): the index of the point to fly to straight from
    ``position``, or None if no joining segment is clear (then hold). ``prefer_first``: the
    first point carries a target not visited yet. ``zones``: those at the flight altitude."""
    if not points:
        return None
    if len(points) > 1 and math.dist(position, points[0]) > JOIN_FAR_M:
        k = vertex_ahead(position, points)
        if k > 1 and segment_clear(position, points[k], zones):
            return k
    order = [0] if len(points) == 1 else ([0, 1] if prefer_first else [1, 0])
    for k in order:
        if segment_clear(position, points[k], zones):
            return k
    return None


def prefers_first(flat: Flat, done: Collection[str]) -> bool:
    """The path's first point carries a target not in ``done``."""
    return any(st.vertex == 0 and st.target_id not in done for st in flat.stops)


def passed_targets(flat: Flat, joined_at: int, done: Collection[str]) -> list[str]:
    """The targets behind a join far ahead (vertex ``joined_at`` > 1): taken as visited."""
    if joined_at <= 1:
        return []
    return [st.target_id for st in flat.stops
            if st.vertex < joined_at and st.target_id not in done]


# --- the hold rule ------------------------------------------------------------------------------

@dataclass(frozen=True)
class Interval:
    """Where a polyline is inside a zone: arc lengths ``[s_in, s_out]``."""

    s_in: float
    s_out: float
    zone_id: str


def zone_intervals(line: Polyline, zones: Sequence[Zone]) -> list[Interval]:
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
                inside_ids: frozenset[str] = frozenset()) -> Interval | None:
    """The first stretch inside a zone that begins at or after ``s``, not counting the stretch
    of a zone in ``inside_ids`` (the zones the vehicle is in now) that ``s`` lies in."""
    for iv in intervals:
        if iv.s_out <= s + _EPS_M:
            continue  # behind
        if iv.zone_id in inside_ids and iv.s_in <= s + _EPS_M:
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
    """What the hold rule requires: stop at ``hold_s`` (arc length) or go freely (None)."""

    hold_s: float | None
    reason: str = ""
    inside: frozenset[str] = frozenset()
    entry_zone: str | None = None
    refused_valid_path: bool = False  # the path is valid for the map, yet enters a zone
    braking_s: float = 0.0  # the arc length the vehicle needs to stop (from its speed)

    @property
    def at_braking(self) -> bool:
        """The hold point is where braking now ends (the vehicle stops as soon as it can)."""
        return self.hold_s is not None and self.hold_s <= self.braking_s + _EPS_M


def decide(intervals: Sequence[Interval], zones: Sequence[Zone], position: XY, s: float,
           speed_m_s: float, accel_m_s2: float, path_valid: bool,
           prev_hold_s: float | None = None) -> Decision:
    """The hold rule (module docstring) for a vehicle at arc length ``s`` of its route.

    ``intervals`` are :func:`zone_intervals` of the route on ``zones`` (those at the flight
    altitude); ``path_valid``: the path was made for the map revision the vehicle knows (or a
    later one). ``prev_hold_s``: the hold point of the previous decision on the same route; a
    hold point never moves forward while it holds (else the braking-distance term, re-evaluated
    on a discretised braking curve, would creep ahead step after step)."""
    braking_s = s + braking_distance(speed_m_s, accel_m_s2)
    here = frozenset(inside(zones, position))
    if here and not path_valid:
        return Decision(_sticky(braking_s, s, prev_hold_s),
                        f"inside zone {', '.join(sorted(here))}: waiting for a way out",
                        here, braking_s=braking_s)
    entry = first_entry(intervals, s, here)
    if entry is None:
        return Decision(None, "", here, braking_s=braking_s)
    why = ("path enters zone " + entry.zone_id
           + ("" if not path_valid else " although it is valid for the current map"))
    hold_s = _sticky(hold_distance(entry.s_in, s, speed_m_s, accel_m_s2), s, prev_hold_s)
    return Decision(hold_s, why, here, entry.zone_id, refused_valid_path=path_valid,
                    braking_s=braking_s)


def _sticky(hold_s: float, s: float, prev_hold_s: float | None) -> float:
    if prev_hold_s is not None and s <= prev_hold_s + _EPS_M:
        return max(min(hold_s, prev_hold_s), s)
    return hold_s


def nearer(a: tuple[float, str] | None, b: tuple[float, str] | None) -> tuple[float, str] | None:
    """Of two holds ``(arc length, why)`` (None: none), the one the vehicle meets first."""
    if a is None:
        return b
    if b is None or a[0] <= b[0]:
        return a
    return b


# --- the lease hold -----------------------------------------------------------------------------

@dataclass(frozen=True)
class LeaseStep:
    """What the lease rule says at one step: hold at ``hold`` (arc length, why) or not;
    ``started`` / ``ended``: the hold begins / ends at this step (log it, report it)."""

    hold: tuple[float, str] | None
    started: bool = False
    ended: bool = False


class LeaseHold:
    """The lost-link rule (``fleet.contract.lease``): while the map lease is not fresh, the
    vehicle stops at a point fixed when the lease ran out (or when it joined another route
    while it was out): that stretch of the route was checked against every zone it knew."""

    def __init__(self) -> None:
        self.held: tuple[int, float, str] | None = None  # (route id, stop arc length, why)

    @property
    def holding(self) -> bool:
        return self.held is not None

    def step(self, fresh: bool, route_id: int, stop_s: Callable[[], float],
             why: Callable[[], str]) -> LeaseStep:
        """One step: ``fresh`` the lease now; ``stop_s()`` where the vehicle can stop now
        (asked only when a stop point is fixed); ``why()`` the lease's reason."""
        if fresh:
            was, self.held = self.held, None
            return LeaseStep(None, ended=was is not None)
        started = self.held is None
        if self.held is None or self.held[0] != route_id:
            self.held = (route_id, stop_s(), why())
        _route, at, reason = self.held
        return LeaseStep((at, reason), started=started)


#: a lease stop counts this long of flight at the current speed before the brakes act (the
#: command's way to the autopilot: the shared agent's reposition), on top of the braking distance
LEASE_REACTION_S = 0.5


@dataclass(frozen=True)
class RouteStop:
    """A stop point on the route: ``xy``, after ``vertices_before`` of the route's vertices
    ahead, ``distance_m`` along the route from the vehicle."""

    xy: XY
    vertices_before: int
    distance_m: float


def lease_stop_m(speed_m_s: float, decel_m_s2: float, reaction_s: float = 0.0) -> float:
    """How far along its route a vehicle whose lease ran out stops: its braking distance at
    the driver's braking, after ``reaction_s`` at its speed (the sim node brakes in the same
    step: 0; an agent commanding an autopilot: ``LEASE_REACTION_S``)."""
    return speed_m_s * reaction_s + braking_distance(speed_m_s, decel_m_s2)


def stop_on_route(position: XY, ahead: Sequence[XY], distance_m: float) -> RouteStop:
    """The point ``distance_m`` along the route from ``position`` through the vertices
    ``ahead`` (exactly on one of its segments), or the route's last vertex if it is shorter
    (then ``vertices_before`` counts the vertices before that last one)."""
    left = max(distance_m, 0.0)
    here = position
    for i, p in enumerate(ahead):
        seg = math.dist(here, p)
        if seg >= left:
            if seg <= 0.0:
                return RouteStop(p, i, distance_m)
            t = left / seg
            return RouteStop((here[0] + t * (p[0] - here[0]), here[1] + t * (p[1] - here[1])),
                             i, distance_m)
        left -= seg
        here = p
    if not ahead:
        return RouteStop(position, 0, 0.0)
    return RouteStop(ahead[-1], len(ahead) - 1, distance_m - left)
