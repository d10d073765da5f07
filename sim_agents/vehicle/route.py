"""A path from the planner as the simulated vehicle flies it: one route from where it joined.

The path is flattened by ``fleet.vehicle.rules.flatten`` (the rule every vehicle shares).
:func:`join` makes the route the vehicle actually flies from where it is, by the shared join
rule (``fleet.vehicle.rules.choose_join``): straight to the new polyline's second point if
that is clear of every known zone, else to its first point, else nothing (the vehicle holds);
far from the path's first point, to the vertex ahead of it. It never restarts the mission:
visited targets are dropped.
"""

from __future__ import annotations

from collections.abc import Collection, Sequence
from dataclasses import dataclass, field
from typing import Any

from fleet.contract import messages as wire
from fleet.vehicle.rules import (
    XY,
    Flat,
    Polyline,
    Stop,
    Zone,
    at_altitude,
    choose_join,
    prefers_first,
    same_point,
)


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
    joined_at: int | None = field(default=None)  # the path point it joined (k, 0) or None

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


def _route(path: wire.Path, points: list[XY], seg_legs: list[int | None], stops: list[Stop],
           lands: bool, joined_at: int | None) -> Route:
    return Route(Polyline(points), seg_legs, stops, lands, path.mission_id, path.path_revision,
                 path.map_revision, path.altitude_m, path.speed_m_s, path.escape is not None,
                 joined_at)


def join(position: XY, path: wire.Path, flat: Flat, zones: Sequence[Zone],
         done: Collection[str]) -> Route | None:
    """The route from ``position`` onto ``flat`` (module docstring), or None: no clear join.

    ``zones``: the known active zones (filtered here at the path's altitude); ``done``: targets
    visited (or being visited) that the route must not visit again. A join at vertex ``k`` > 1
    (far ahead) leaves the stops behind it off the route
    (``fleet.vehicle.rules.passed_targets``: the caller takes them as visited)."""
    zones = at_altitude(zones, path.altitude_m)
    pts, seg_legs = flat.points, flat.seg_legs
    stops = [st for st in flat.stops if st.target_id not in done]
    if not pts:
        return _route(path, [position], [], [], False, None)
    k = choose_join(position, pts, zones, prefer_first=prefers_first(flat, done))
    if k is None:
        return None
    if k >= 1:
        new_pts = [position, *pts[k:]]
        new_stops = [Stop(st.vertex - (k - 1), st.target_id, st.hover_s)
                     for st in stops if st.vertex >= k]
        legs = list(seg_legs[k - 1:])
    else:
        new_pts = [position, *pts]
        new_stops = [Stop(st.vertex + 1, st.target_id, st.hover_s) for st in stops]
        legs = [seg_legs[0] if seg_legs else (None if path.escape else 0), *seg_legs]
    if len(new_pts) >= 2 and same_point(new_pts[0], new_pts[1]):  # already on the joined point
        new_pts = new_pts[1:]
        legs = legs[1:]
        new_stops = [Stop(max(st.vertex - 1, 0), st.target_id, st.hover_s) for st in new_stops]
    return _route(path, new_pts, legs, new_stops, flat.lands, k)
