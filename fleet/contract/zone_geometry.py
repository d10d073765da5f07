"""A wire zone's outline in the local metric frame (east/north metres about the fleet origin).

The bridge from the bus (WGS84 ``Zone``) to planning: a planner agent converts each zone once
with :func:`local_shape` and builds its planner zones from the plain coordinates.
"""

from __future__ import annotations

from dataclasses import dataclass

from fleet.contract.geodesy import LocalFrame
from fleet.contract.messages import CircleGeometry, PolygonGeometry, Zone

EastNorth = tuple[float, float]


@dataclass(frozen=True)
class LocalPolygon:
    """Exterior ring then holes, each closed (first == last), in metres."""

    exterior: list[EastNorth]
    holes: list[list[EastNorth]]


@dataclass(frozen=True)
class LocalCircle:
    center: EastNorth
    radius_m: float


def local_shape(zone: Zone, frame: LocalFrame) -> LocalPolygon | LocalCircle:
    """``zone``'s outline in ``frame``; raises ``GeodesyError`` for unsupported coordinates."""
    return local_geometry(zone.geometry, frame)


def local_geometry(geometry: PolygonGeometry | CircleGeometry,
                   frame: LocalFrame) -> LocalPolygon | LocalCircle:
    if isinstance(geometry, CircleGeometry):
        return LocalCircle(frame.to_local(*geometry.center), geometry.radius_m)
    rings = [frame.ring_to_local(list(ring)) for ring in geometry.coordinates]
    return LocalPolygon(rings[0], rings[1:])
