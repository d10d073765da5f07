"""A path from the planner as the vehicle flies it: one polyline with its targets (pure).

The polyline is the path's ``escape`` (if any), then every leg's waypoints in order, consecutive
duplicates dropped, in local metres. A leg's last vertex carries the leg's ``to_target`` (a
``Stop``: hover for ``duration_s``, or pass). ``lands``: the path ends at the mission's final
point (its last leg goes to no target and the planner says the final point is reachable).

:func:`join` makes the route the vehicle actually flies from where it is: straight to the new
polyline's second point if that is clear of every known zone, else to its first point, else
nothing (the vehicle holds). It never restarts the mission: visited targets are dropped.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass, field
from typing import Any

from fleet.contract import messages as wire
from sim_agents.vehicle.kinematics import XY, Polyline
from sim_agents.vehicle.safety import SafeZone, at_altitude, choose_join

ToLocal = Callable[[float, float], XY]
#: Closer than this to the new polyline's first point, the vehicle is on it (no join segment).
ON_POINT_M = 1e-6


@dataclass(frozen=True)
class Stop:
    """A target on the route: at polyline vertex ``vertex``; ``hover_s`` None = pass."""

    vertex: int
    target_id: str
    hover_s: float | None


@dataclass(frozen=True)
class PathPoints:
    """A path flattened: the polyline, each segment's leg index (None: escape), the stops."""

    points: list[XY]
    seg_legs: list[int | None]
    stops: list[Stop]
    lands: bool


@dataclass
class Route:
    """The polyline the vehicle flies, starting where it joined, with the path's metadata."""

    line: Polyline
    seg_legs: list[int | None]
    stops: list[Stop]
    lands: bool
    mission_id: str
    path_revision: int
    map_revision: int
    altitude_m: float
    speed_m_s: float
    escape: bool = False
    joined_at: int | None = field(default=None)  # the path point it joined (1, 0) or None

    def leg_at(self, s: float) -> int | None:
        if not self.seg_legs:
            return None
        return self.seg_legs[self.line.segment(s)]

    def to_dict(self) -> dict[str, Any]:
        return {
            "points": [list(p) for p in self.line.points], "seg_legs": self.seg_legs,
            "stops": [[st.vertex, st.target_id, st.hover_s] for st in self.stops],
            "lands": self.lands, "mission_id": self.mission_id,
            "path_revision": self.path_revision, "map_revision": self.map_revision,
            "altitude_m": self.altitude_m, "speed_m_s": self.speed_m_s, "escape": self.escape,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Route:
        line = Polyline([(float(p[0]), float(p[1])) for p in d["points"]])
        if len(line.points) != len(d["points"]):
            raise ValueError("stored route has duplicate consecutive points")
        return cls(line, list(d["seg_legs"]),
                   [Stop(int(v), str(t), None if h is None else float(h))
                    for v, t, h in d["stops"]],
                   bool(d["lands"]), str(d["mission_id"]), int(d["path_revision"]),
                   int(d["map_revision"]), float(d["altitude_m"]), float(d["speed_m_s"]),
                   bool(d["escape"]))


def path_points(path: wire.Path, to_local: ToLocal) -> PathPoints:
    """Flatten ``path`` (see the module docstring)."""
    tasks = {t.id: t.task for t in path.targets}
    pts: list[XY] = []
    seg_legs: list[int | None] = []
    stops: list[Stop] = []

    def add(lon_lat: tuple[float, float], leg: int | None) -> None:
        p = to_local(*lon_lat)
        p = (float(p[0]), float(p[1]))
        if pts and pts[-1] == p:
            return
        if pts:
            seg_legs.append(leg)
        pts.append(p)

    for ll in path.escape or []:
        add(ll, None)
    for k, leg in enumerate(path.legs):
        for ll in leg.waypoints:
            add(ll, k)
        if leg.to_target is not None:
            task = tasks.get(leg.to_target, wire.Task(type="pass"))
            stops.append(Stop(len(pts) - 1, leg.to_target,
                              task.duration_s if task.type == "hover" else None))
    lands = bool(path.final_reachable and path.legs and path.legs[-1].to_target is None)
    return PathPoints(pts, seg_legs, stops, lands)


def _route(path: wire.Path, points: list[XY], seg_legs: list[int | None], stops: list[Stop],
           lands: bool, joined_at: int | None) -> Route:
    return Route(Polyline(points), seg_legs, stops, lands, path.mission_id, path.path_revision,
                 path.map_revision, path.altitude_m, path.speed_m_s, path.escape is not None,
                 joined_at)


def join(position: XY, path: wire.Path, flat: PathPoints, zones: Sequence[SafeZone],
         done: Collection[str]) -> Route | None:
    """The route from ``position`` onto ``flat`` (module docstring), or None: no clear join.

    ``zones``: the known active zones (filtered here at the path's altitude); ``done``: targets
    visited (or being visited) that the route must not visit again."""
    zones = at_altitude(zones, path.altitude_m)
    pts, seg_legs = flat.points, flat.seg_legs
    stops = [st for st in flat.stops if st.target_id not in done]
    if not pts:
        return _route(path, [position], [], [], False, None)
    if math.dist(position, pts[0]) <= ON_POINT_M:
        return _route(path, [position, *pts[1:]], list(seg_legs), stops, flat.lands, 0)
    prefer_first = any(st.vertex == 0 for st in stops)
    k = choose_join(position, pts, zones, prefer_first=prefer_first)
    if k is None:
        return None
    if k == 1:
        new_pts = [position, *pts[1:]]
        new_stops = [st for st in stops if st.vertex >= 1]
        legs = list(seg_legs)
    else:
        new_pts = [position, *pts]
        new_stops = [Stop(st.vertex + 1, st.target_id, st.hover_s) for st in stops]
        legs = [seg_legs[0] if seg_legs else (None if path.escape else 0), *seg_legs]
    if len(new_pts) >= 2 and new_pts[0] == new_pts[1]:  # already on the joined point
        new_pts = new_pts[1:]
        legs = legs[1:]
        new_stops = [Stop(max(st.vertex - 1, 0), st.target_id, st.hover_s) for st in new_stops]
    return _route(path, new_pts, legs, new_stops, flat.lands, k)
