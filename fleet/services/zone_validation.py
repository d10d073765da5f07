"""Is this edit request acceptable? Decoding and checking, with a precise reason when not.

Pure functions: bytes or models in, a model or a :class:`Rejection` out. Nothing here touches
the store or the bus, so every rejection reason is a unit test.

Limits (documented in docs/mapservice.md):

- a request payload is at most ``max_request_bytes`` (default 4 MiB: 1,000 zones of 64
  vertices);
- a batch holds at most ``MAX_OPS_PER_REQUEST`` (1000) operations;
- a polygon has at most ``MAX_VERTICES`` (10,000) positions over all its rings;
- a circle's radius is in ``(0, MAX_RADIUS_M]``.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
from collections.abc import Iterable, Mapping, Sequence

import shapely
from pydantic import ValidationError
from shapely.geometry import Point, Polygon

from fleet.contract.geodesy import GeodesyError, LocalFrame
from fleet.contract.messages import (
    SCHEMA_VERSION,
    CircleGeometry,
    EditRequest,
    OperatingArea,
    PolygonGeometry,
    Rejection,
    RejectionCode,
    Zone,
)
from fleet.contract.zone_geometry import LocalPolygon, local_geometry, sliver_problem

#: 4 MiB: one request holds the documented 1,000 zones of 64 full-precision vertices each
#: (about 2.9 MB; ``tests/test_bad_input_mapservice.py`` checks it), so an import of up to
#: 1,000 zones is one atomic request.
DEFAULT_MAX_REQUEST_BYTES = 4 * 1024 * 1024
MAX_VERTICES = 10_000
MAX_RADIUS_M = 500_000.0


def _reject(
    code: RejectionCode, message: str, op_index: int | None = None, zone_id: str | None = None
) -> Rejection:
    return Rejection(code=code, message=message, op_index=op_index, zone_id=zone_id)


def _from_validation_error(error: ValidationError) -> Rejection:
    details = error.errors(include_url=False)
    first = details[0]
    if first["type"] == "json_invalid":
        return _reject(RejectionCode.MALFORMED, f"not valid JSON: {first['msg']}")
    for item in details:
        if item["loc"] == ("kind",) and item["type"] == "literal_error":
            return _reject(RejectionCode.WRONG_KIND,
                           f"kind {item['input']!r} is not 'edit_request'")
    for item in details:
        if item["type"] == "finite_number":
            path = ".".join(str(part) for part in item["loc"])
            return _reject(RejectionCode.NON_FINITE, f"NaN or infinite number at {path}")
    summary = "; ".join(
        f"{'.'.join(str(p) for p in item['loc']) or 'message'}: {item['msg']}"
        for item in details[:3]
    )
    more = f" (+{len(details) - 3} more)" if len(details) > 3 else ""
    return _reject(RejectionCode.MALFORMED, f"invalid edit request: {summary}{more}")


def decode_edit_request(
    payload: bytes, max_request_bytes: int = DEFAULT_MAX_REQUEST_BYTES
) -> EditRequest | Rejection:
    """Bytes from the wire → an :class:`EditRequest`, or why not."""
    if len(payload) > max_request_bytes:
        return _reject(
            RejectionCode.TOO_LARGE,
            f"request is {len(payload)} bytes, over the limit of {max_request_bytes} bytes",
        )
    try:
        message = EditRequest.model_validate_json(payload)
    except ValidationError as error:
        return _from_validation_error(error)
    if message.schema_version != SCHEMA_VERSION:
        return _reject(
            RejectionCode.UNSUPPORTED_SCHEMA,
            f"schema_version {message.schema_version} is not supported (expected "
            f"{SCHEMA_VERSION})",
        )
    return message


_SNIFF_BYTES = 1024
_REQUEST_ID = re.compile(rb'"request_id"\s*:\s*"([^"\\]{0,128})"')


def sniff_request_id(payload: bytes) -> str:
    """The ``request_id`` of a request that may not decode (too large, malformed), read from
    its first KiB (where ``to_json_bytes`` puts it, before the ops); "" if not there."""
    match = _REQUEST_ID.search(payload[:_SNIFF_BYTES])
    if match is None:
        return ""
    try:
        return match.group(1).decode()
    except UnicodeDecodeError:
        return ""


def request_digest(request: EditRequest) -> str:
    """SHA-256 of the request's operations in canonical JSON: what a retry must repeat."""
    ops = json.dumps([op.model_dump(mode="json") for op in request.ops], sort_keys=True,
                     separators=(",", ":"))
    return hashlib.sha256(ops.encode()).hexdigest()


def _check_polygon(geometry: PolygonGeometry, frame: LocalFrame) -> tuple[str, str] | Polygon:
    rings = geometry.coordinates
    if sum(len(ring) for ring in rings) > MAX_VERTICES:
        return RejectionCode.TOO_LARGE, f"polygon has more than {MAX_VERTICES} positions"
    for index, ring in enumerate(rings):
        name = "exterior ring" if index == 0 else f"hole {index}"
        if len(ring) < 4:
            return RejectionCode.INVALID_GEOMETRY, f"{name} has {len(ring)} positions, needs 4+"
        if ring[0] != ring[-1]:
            return RejectionCode.INVALID_GEOMETRY, f"{name} is not closed (first != last)"
        for lon, lat in ring:
            if not (-180.0 <= lon <= 180.0 and -90.0 <= lat <= 90.0):
                return (
                    RejectionCode.INVALID_GEOMETRY,
                    f"({lon}, {lat}) in {name} is not a (lon, lat) in degrees",
                )
    try:
        local = local_geometry(geometry, frame)
    except GeodesyError as error:
        return RejectionCode.OUTSIDE_AREA, f"{error}{swap_hint(rings[0], frame)}"
    assert isinstance(local, LocalPolygon)
    polygon = Polygon(local.exterior, local.holes)
    if not polygon.is_valid:
        reason = _in_lon_lat(shapely.is_valid_reason(polygon), frame)
        hint = swap_hint(rings[0], frame)
        if "Self-intersection" in reason or "Ring Self-intersection" in reason:
            return (RejectionCode.SELF_INTERSECTING,
                    f"polygon is self-intersecting: {reason}{hint}")
        return RejectionCode.INVALID_GEOMETRY, f"invalid polygon: {reason}{hint}"
    sliver = sliver_problem(polygon)
    if sliver is not None:
        return RejectionCode.INVALID_GEOMETRY, _in_lon_lat(sliver, frame)
    return polygon


_REASON_POINT = re.compile(r"\[(-?[0-9.eE+-]+) (-?[0-9.eE+-]+)\]")


def _in_lon_lat(reason: str, frame: LocalFrame) -> str:
    """GEOS's reason with its local point (``Self-intersection[east north]``) given as the
    user's (lon, lat) instead."""
    match = _REASON_POINT.search(reason)
    if match is None:
        return reason
    try:
        lon, lat = frame.to_wgs84(float(match.group(1)), float(match.group(2)))
    except (ValueError, GeodesyError):
        return reason
    return f"{reason[:match.start()]} at lon {lon:.7f}, lat {lat:.7f}"


def swap_hint(ring: Sequence[tuple[float, float]], frame: LocalFrame) -> str:
    """A hint when the ring's points read as (lat, lon) lie nearer the fleet origin than
    as given (a common mistake: GeoJSON order is [lon, lat])."""
    def spread(points: Iterable[tuple[float, float]]) -> float:
        try:
            return max(math.hypot(*frame.to_local(lon, lat)) for lon, lat in points)
        except GeodesyError:
            return math.inf
    if not ring:
        return ""
    as_given = spread(ring)
    swapped = spread((lat, lon) for lon, lat in ring if -90 <= lon <= 90)
    if swapped < as_given and math.isfinite(swapped):
        return ("; hint: read as [lat, lon] these points lie near the fleet origin — GeoJSON "
                "order is [lon, lat]")
    return ""


def _check_circle(geometry: CircleGeometry, frame: LocalFrame) -> tuple[str, str] | Polygon:
    lon, lat = geometry.center
    if not (-180.0 <= lon <= 180.0 and -90.0 <= lat <= 90.0):
        return RejectionCode.INVALID_GEOMETRY, f"centre ({lon}, {lat}) is not a (lon, lat)"
    if not 0.0 < geometry.radius_m <= MAX_RADIUS_M:
        return (
            RejectionCode.BAD_RADIUS,
            f"radius_m {geometry.radius_m} must be > 0 and <= {MAX_RADIUS_M:.0f}",
        )
    try:
        east_m, north_m = frame.to_local(lon, lat)
    except GeodesyError as error:
        return RejectionCode.OUTSIDE_AREA, f"{error}{swap_hint([(lon, lat)], frame)}"
    disc: Polygon = Point(east_m, north_m).buffer(geometry.radius_m, 32)
    return disc


def check_zone(zone: Zone, area: OperatingArea) -> Rejection | None:
    """Why ``zone`` cannot enter the zone set of a fleet operating in ``area``, or ``None``."""
    frame = LocalFrame.at(area.origin)
    if isinstance(zone.geometry, PolygonGeometry):
        checked = _check_polygon(zone.geometry, frame)
    else:
        checked = _check_circle(zone.geometry, frame)
    if isinstance(checked, tuple):
        return _reject(RejectionCode(checked[0]), checked[1], zone_id=zone.id)
    if zone.lower.reference == zone.upper.reference and zone.lower.value_m >= zone.upper.value_m:
        return _reject(
            RejectionCode.FLOOR_ABOVE_CEILING,
            f"floor {zone.lower.value} {zone.lower.unit} is not below ceiling "
            f"{zone.upper.value} {zone.upper.unit} ({zone.lower.reference})",
            zone_id=zone.id,
        )
    window = zone.validity
    if window and window.start and window.end and window.end <= window.start:
        return _reject(RejectionCode.BAD_VALIDITY, "validity end is not after its start",
                       zone_id=zone.id)
    if checked.distance(Point(0.0, 0.0)) > area.radius_m:
        points = (zone.geometry.coordinates[0] if isinstance(zone.geometry, PolygonGeometry)
                  else [zone.geometry.center])
        return _reject(
            RejectionCode.OUTSIDE_AREA,
            f"zone does not meet the fleet's operating area ({area.radius_m:.0f} m around "
            f"{area.origin[0]}, {area.origin[1]}){swap_hint(points, frame)}",
            zone_id=zone.id,
        )
    return None


def apply_request(
    zones: Mapping[str, Zone], request: EditRequest, area: OperatingArea
) -> dict[str, Zone | None] | Rejection:
    """The net effect of ``request``'s operations applied in order to ``zones``: each touched
    id → its new zone, or ``None`` if removed; or the first failing op's rejection.

    ``zones`` is never modified; a rejection means the request changes nothing. Cost is
    proportional to the request, not to the zone set.
    """
    touched: dict[str, Zone | None] = {}

    def exists(zone_id: str) -> bool:
        return touched[zone_id] is not None if zone_id in touched else zone_id in zones

    for index, op in enumerate(request.ops):
        if op.op == "remove":
            if not exists(op.zone_id):
                return _reject(RejectionCode.UNKNOWN_ID, f"no zone {op.zone_id!r} to remove",
                               index, op.zone_id)
            touched[op.zone_id] = None
            continue
        zone = op.zone
        if op.op == "add" and exists(zone.id):
            return _reject(RejectionCode.DUPLICATE_ID, f"zone {zone.id!r} already exists",
                           index, zone.id)
        if op.op == "replace" and not exists(zone.id):
            return _reject(RejectionCode.UNKNOWN_ID, f"no zone {zone.id!r} to replace",
                           index, zone.id)
        rejection = check_zone(zone, area)
        if rejection is not None:
            return rejection.model_copy(update={"op_index": index})
        touched[zone.id] = zone
    return touched
