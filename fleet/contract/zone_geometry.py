"""A wire zone's outline in the local metric frame (east/north metres about the fleet origin).

The bridge from the bus (WGS84 ``Zone``) to planning: a planner agent converts each zone once
with :func:`local_shape` and builds its planner zones from the plain coordinates.
:func:`sliver_problem` is the shape test every polygon passes before it becomes a zone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from shapely.geometry import Polygon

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


#: A polygon is a sliver (rejected) when its compactness ``4π·area / perimeter²`` (1 for a
#: disc, π/4 for a square, ≈ 3e-4 for a 10 km × 1 m strip) is below this ...
MIN_COMPACTNESS = 1e-6
#: ... or its mean width ``2·area / perimeter`` (the width of a thin strip) is below this ...
MIN_WIDTH_M = 0.1
#: ... or a part of it narrower than ``MIN_WIDTH_M`` (a needle, or a bridge between two real
#: parts) is longer than this. Reached only by a tip sharper than about 0.6° (a 90° corner's
#: thin part is 2 cm long), so no real outline is refused for its corners.
MAX_THIN_PART_M = 10.0
#: The opening below is computed in floating point: its outline may stray from the polygon's
#: by far less than this; a thin part is what lies farther out.
_OPENING_TOLERANCE_M = 1e-3


def sliver_problem(polygon: Polygon) -> str | None:
    """Why the (valid, local-metre) ``polygon`` is too thin to be a zone, or ``None``.

    Relative, so a collinear ring that the WGS84 round trip gave a few µm² of area (``area > 0``
    but no real extent) is caught at any size; and absolute in metres after projection: the
    mean width, then the minimum width (:func:`thin_part`), whose reason ends with a local
    point ``[east north]`` of the thin part.
    """
    area, perimeter = polygon.area, polygon.length
    if not perimeter > 0 or not area > 0:
        return "polygon has zero area"
    compactness = 4 * math.pi * area / perimeter**2
    width_m = 2 * area / perimeter
    if compactness < MIN_COMPACTNESS or width_m < MIN_WIDTH_M:
        return (f"polygon is a sliver (area {area:.3g} m², perimeter {perimeter:.3g} m: "
                f"mean width {width_m:.3g} m, under {MIN_WIDTH_M} m, or compactness "
                f"{compactness:.2g}, under {MIN_COMPACTNESS:g}); are its points collinear?")
    thin = thin_part(polygon)
    if thin is not None:
        length_m, (east, north) = thin
        return (f"polygon has a sliver: a part narrower than {MIN_WIDTH_M} m is {length_m:.3g} m "
                f"long (over {MAX_THIN_PART_M:g} m; a needle, or a bridge of nearly coincident "
                f"edges?)[{east:.3f} {north:.3f}]")  # a local point, as GEOS gives its own
    return None


def thin_part(polygon: Polygon) -> tuple[float, EastNorth] | None:
    """The longest part of ``polygon`` narrower than ``MIN_WIDTH_M``, as (its length in
    metres, a point of it), if that is longer than ``MAX_THIN_PART_M``; else ``None``.

    The minimum-width test: the morphological opening (erode by half the width, dilate back)
    keeps every part a disc of ``MIN_WIDTH_M`` fits in; what the polygon has beyond it is
    thinner. Its length is taken as half the perimeter of each piece (a strip's length).
    """
    radius = MIN_WIDTH_M / 2
    opened = polygon.buffer(-radius).buffer(radius)
    rest = polygon.difference(opened.buffer(_OPENING_TOLERANCE_M))
    pieces = getattr(rest, "geoms", [rest])
    longest: tuple[float, EastNorth] | None = None
    for piece in pieces:
        if piece.is_empty:
            continue
        length_m = piece.length / 2
        if length_m > MAX_THIN_PART_M and (longest is None or length_m > longest[0]):
            point = piece.representative_point()
            longest = (length_m, (point.x, point.y))
    return longest
