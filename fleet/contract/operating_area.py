"""Range checks against the fleet's operating area: the one gate every position passes.

The map service announces the operating area (``MapStatus.area``: the fleet origin, centre of
the local frame, and a radius). Every role reads it from the service's status before it serves
and checks each incoming message with :meth:`AreaCheck.problems` *before* it converts a single
coordinate. The invariant (a property test holds every message type to it):

    ``AreaCheck(area).problems(message) == []``  ⇒  every position in ``message`` converts to
    finite local metres with ``LocalFrame.at(area.origin).to_local``, and lies within the
    limit below.

Two limits, because a UAV may leave the disc to go round a zone that overhangs its edge:

- **task points** (a mission's start, final and targets, a fleet mission's UAV homes and
  targets) must lie inside the area: within ``radius_m`` of the origin;
- **flight points** (path waypoints, an escape, a vehicle's telemetry position, the vertices
  of a UAV's 4-D intent) within ``FLIGHT_REACH_FACTOR × radius_m``.

Zones are checked by the map service (``fleet.services.zone_validation``); a map change or
snapshot comes from it, so roles do not re-check zones here.

Pure functions of the messages; no I/O, no clock.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field

from fleet.contract import messages as wire
from fleet.contract.geodesy import GeodesyError, LocalFrame

#: How far beyond the area's radius a flight point (waypoint, escape, telemetry) may lie.
FLIGHT_REACH_FACTOR = 2.0

_Points = Iterator[tuple[str, wire.LonLat, bool]]  # (where, lon/lat, is a task point)


@dataclass(frozen=True)
class AreaCheck:
    """Checks messages against one operating area (build once per process, check many)."""

    area: wire.OperatingArea
    frame: LocalFrame = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "frame", LocalFrame.at(self.area.origin))

    @property
    def task_limit_m(self) -> float:
        return self.area.radius_m

    @property
    def flight_limit_m(self) -> float:
        return FLIGHT_REACH_FACTOR * self.area.radius_m

    def point_problem(self, where: str, lon_lat: wire.LonLat, task: bool = True) -> str | None:
        """Why ``lon_lat`` is not a usable position (``None`` if it is)."""
        try:
            east, north = self.frame.to_local(*lon_lat)
        except GeodesyError as error:
            return f"{where}: {error}"
        distance = math.hypot(east, north)
        limit = self.task_limit_m if task else self.flight_limit_m
        if not (math.isfinite(distance) and distance <= limit):
            kind = "inside the operating area" if task else "within the flight reach"
            return (f"{where}: ({lon_lat[0]}, {lon_lat[1]}) is {distance:.0f} m from the "
                    f"fleet origin; it must be {kind} ({limit:.0f} m)")
        return None

    def problems(self, message: wire.WireModel) -> list[str]:
        """Every position of ``message`` that is unusable, as ``"field: why"`` (empty: fine)."""
        return [problem for where, point, task in _points(message)
                if (problem := self.point_problem(where, point, task)) is not None]

    def problem(self, message: wire.WireModel) -> str | None:
        """The first of :meth:`problems` (with a count of the others), or ``None``."""
        found = self.problems(message)
        if not found:
            return None
        more = f" (and {len(found) - 1} more)" if len(found) > 1 else ""
        return found[0] + more


def _targets(prefix: str, targets: Iterable[wire.MissionTarget | wire.FleetTarget]) -> _Points:
    for i, target in enumerate(targets):
        yield f"{prefix}[{i}].position", target.position, True


def _points(message: wire.WireModel) -> _Points:
    """The positions a message carries, each with its field path and limit."""
    if isinstance(message, wire.Mission):
        yield "start", message.start, True
        yield "final", message.final, True
        yield from _targets("targets", message.targets)
    elif isinstance(message, wire.Path):
        yield from _targets("targets", message.targets)
        for i, leg in enumerate(message.legs):
            for j, point in enumerate(leg.waypoints):
                yield f"legs[{i}].waypoints[{j}]", point, False
        for j, point in enumerate(message.escape or ()):
            yield f"escape[{j}]", point, False
    elif isinstance(message, wire.Telemetry):
        yield "position", message.position, False
    elif isinstance(message, wire.Intent):
        for i, (lon, lat, _alt_m, _t_s) in enumerate(message.vertices):
            yield f"vertices[{i}]", (lon, lat), False
    elif isinstance(message, wire.FleetMission):
        for i, uav in enumerate(message.uavs):
            yield f"uavs[{i}].start", uav.start, True
            if uav.final is not None:
                yield f"uavs[{i}].final", uav.final, True
        yield from _targets("targets", message.targets)
