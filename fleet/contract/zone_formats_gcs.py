"""Zone files from ground-control and GIS tools: QGroundControl ``.plan`` geofences and KML/KMZ.

:func:`read_zone_bytes` is the one entry point for every zone file a user brings: it picks the
format (by ``fmt``, else by the file name and content) and hands JSON zone files (GeoJSON,
ED-269) to :mod:`fleet.contract.zone_formats`.

QGroundControl ``.plan`` (JSON, ``"fileType": "Plan"``): every **exclusion** fence of
``geoFence`` becomes a zone — ``polygons[i].polygon`` (``[lat, lon]`` pairs, QGC's order) a
polygon zone ``<prefix>-fence-<n>``, ``circles[i].circle`` (``center`` ``[lat, lon]``,
``radius`` m) a circle zone ``<prefix>-circle-<n>``; no altitude band (a 2-D fence is a whole
column). Inclusion fences are operating-area limits, not no-fly zones: skipped with a warning,
as are mission items and rally points.

KML 2.2 (``.kml``) and KMZ (``.kmz``: a zip holding the KML, ``doc.kml`` or the first ``.kml``),
read with fastkml: every Placemark with a ``Polygon`` (holes kept) or a ``MultiGeometry`` of
polygons becomes a zone; the Placemark's ``name`` is the id (characters an id cannot hold become
``-``; the full name is kept as the zone's name; a MultiGeometry gives ``<id>-1``, ``<id>-2``…).
Altitude: with ``altitudeMode`` ``absolute`` the zone spans the ground to the highest vertex
altitude AMSL, ``relativeToGround`` to that height AGL; ``clampToGround`` (KML's default) or no
altitudes: the whole column. Placemarks without polygons (pins, lines) are skipped with a warning.
"""

from __future__ import annotations

import io
import json
import re
import zipfile
from typing import Any

from fleet.contract.zone_formats import ImportResult, ZoneFormatError, _zone, read_zone_file

FORMATS = ("auto", "geojson", "ed269", "qgc", "kml", "kmz")
_ID_BAD = re.compile(r"[^A-Za-z0-9_.:-]+")


def _pair(value: Any, where: str) -> tuple[float, float]:
    """A QGC ``[lat, lon]`` pair as (lon, lat)."""
    if (not isinstance(value, list) or len(value) < 2
            or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in value[:2])):
        raise ZoneFormatError(f"{where}: not a [lat, lon] pair: {value!r}")
    return float(value[1]), float(value[0])


def read_qgc_plan(document: dict[str, Any], prefix: str = "qgc") -> ImportResult:
    """The exclusion geofences of a QGroundControl ``.plan`` document as zones."""
    result = ImportResult(format="qgc")
    fence = document.get("geoFence")
    if not isinstance(fence, dict):
        raise ZoneFormatError("geoFence: a QGC plan needs a geoFence object")
    polygons, circles = fence.get("polygons", []), fence.get("circles", [])
    if not isinstance(polygons, list) or not isinstance(circles, list):
        raise ZoneFormatError("geoFence: polygons and circles must be lists")
    for index, item in enumerate(polygons):
        where = f"geoFence.polygons[{index}]"
        if not isinstance(item, dict) or not isinstance(item.get("polygon"), list):
            raise ZoneFormatError(f"{where}: needs a polygon list of [lat, lon]")
        if item.get("inclusion", True):
            result.warnings.append(f"{where}: inclusion fence skipped (not a no-fly zone)")
            continue
        ring = [_pair(p, f"{where}.polygon[{k}]") for k, p in enumerate(item["polygon"])]
        if ring and ring[0] != ring[-1]:
            ring.append(ring[0])
        zone_id = f"{prefix}-fence-{index + 1}"
        result.zones.append(_zone({"id": zone_id, "name": zone_id,
                                   "geometry": {"type": "Polygon", "coordinates": [ring]}},
                                  where))
    for index, item in enumerate(circles):
        where = f"geoFence.circles[{index}]"
        circle = item.get("circle") if isinstance(item, dict) else None
        if not isinstance(circle, dict):
            raise ZoneFormatError(f"{where}: needs a circle object with center and radius")
        if item.get("inclusion", True):
            result.warnings.append(f"{where}: inclusion fence skipped (not a no-fly zone)")
            continue
        zone_id = f"{prefix}-circle-{index + 1}"
        geometry = {"type": "Circle", "center": _pair(circle.get("center"), f"{where}.center"),
                    "radius_m": circle.get("radius")}
        result.zones.append(_zone({"id": zone_id, "name": zone_id, "geometry": geometry}, where))
    mission = document.get("mission")
    if isinstance(mission, dict) and mission.get("items"):
        result.warnings.append(f"mission: {len(mission['items'])} mission items not imported "
                               "(zones only)")
    return result


def _kml_id(name: str, where: str) -> str:
    ident = _ID_BAD.sub("-", name.strip()).strip("-._:")[:128]
    if not ident:
        raise ZoneFormatError(f"{where}: a Placemark needs a name (it becomes the zone id)")
    return ident


def _kml_polygons(geometry: Any) -> list[Any]:
    from fastkml import geometry as kg

    if isinstance(geometry, kg.Polygon):
        return [geometry]
    if isinstance(geometry, kg.MultiGeometry):
        out: list[Any] = []
        for part in geometry.kml_geometries:
            out += _kml_polygons(part)
        return out
    return []


def _kml_band(polygon: Any, rings: list[list[tuple[float, ...]]]) -> dict[str, Any]:
    from fastkml.enums import AltitudeMode

    heights = [p[2] for ring in rings for p in ring if len(p) > 2]
    mode = polygon.altitude_mode
    if not heights or mode in (None, AltitudeMode.clamp_to_ground, AltitudeMode.clamp_to_sea_floor):
        return {}
    reference = "AMSL" if mode is AltitudeMode.absolute else "AGL"
    return {"upper": {"value": max(heights), "reference": reference, "unit": "m"}}


def read_kml(data: bytes) -> ImportResult:
    """Every polygon Placemark of a KML document as a zone (see the module docstring)."""
    from fastkml import kml
    from fastkml.features import Placemark
    from fastkml.utils import find_all

    result = ImportResult(format="kml")
    try:
        document = kml.KML.from_string(data)  # type: ignore[arg-type]  # bytes: lxml needs them
    except Exception as error:  # lxml/fastkml raise many types for a broken document
        raise ZoneFormatError(f"not a KML document: {error}") from None
    seen: set[str] = set()
    placemarks: list[Any] = list(find_all(document, of_type=Placemark))
    for index, placemark in enumerate(placemarks):
        label = placemark.name or ""
        where = f"Placemark[{index}] {label!r}" if label else f"Placemark[{index}]"
        polygons = _kml_polygons(placemark.kml_geometry)
        if not polygons:
            result.warnings.append(f"{where}: no Polygon, skipped")
            continue
        base = _kml_id(label, where)
        ids = [base] if len(polygons) == 1 else [f"{base}-{k}" for k in
                                                 range(1, len(polygons) + 1)]
        for zone_id, polygon in zip(ids, polygons, strict=True):
            if zone_id in seen:
                raise ZoneFormatError(f"{where}: zone id {zone_id!r} is used twice in the file")
            seen.add(zone_id)
            shape = polygon.geometry
            if shape is None:
                raise ZoneFormatError(f"{where}: a Polygon without an outer boundary")
            rings = [list(shape.exterior.coords), *(list(r.coords) for r in shape.interiors)]
            coordinates = [[(p[0], p[1]) for p in ring] for ring in rings]
            result.zones.append(_zone({"id": zone_id, "name": label[:256] or zone_id,
                                       "geometry": {"type": "Polygon",
                                                    "coordinates": coordinates},
                                       **_kml_band(polygon, rings)}, where))
    if not result.zones:
        raise ZoneFormatError("no Placemark with a Polygon in the KML document")
    return result


def read_kmz(data: bytes) -> ImportResult:
    """A KMZ archive: its ``doc.kml`` (or first ``.kml``) read as :func:`read_kml`."""
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as archive:
            names = [n for n in archive.namelist() if n.lower().endswith(".kml")]
            if not names:
                raise ZoneFormatError("a KMZ needs a .kml file inside (doc.kml)")
            name = "doc.kml" if "doc.kml" in names else names[0]
            if archive.getinfo(name).file_size > 64 * 1024 * 1024:
                raise ZoneFormatError(f"{name}: larger than 64 MiB")
            result = read_kml(archive.read(name))
    except zipfile.BadZipFile as error:
        raise ZoneFormatError(f"not a KMZ (zip) archive: {error}") from None
    result.format = "kmz"
    return result


def _sniff(data: bytes, filename: str) -> str:
    lower = filename.lower()
    for ext, fmt in ((".kmz", "kmz"), (".kml", "kml"), (".plan", "qgc")):
        if lower.endswith(ext):
            return fmt
    if data[:2] == b"PK":
        return "kmz"
    if data.lstrip()[:1] == b"<":
        return "kml"
    return "auto"


def read_zone_bytes(data: bytes, fmt: str = "auto", filename: str = "",
                    prefix: str = "qgc") -> ImportResult:
    """Parse any supported zone file; raises :class:`ZoneFormatError` naming where and why."""
    if fmt not in FORMATS:
        raise ZoneFormatError(f"unknown format {fmt!r} (one of {', '.join(FORMATS)})")
    chosen = _sniff(data, filename) if fmt == "auto" else fmt
    if chosen == "kmz":
        return read_kmz(data)
    if chosen == "kml":
        return read_kml(data)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise ZoneFormatError("not UTF-8 text (a zone file is JSON, KML or KMZ)") from None
    if chosen in ("auto", "qgc"):
        try:
            document = json.loads(text)
        except json.JSONDecodeError as error:
            raise ZoneFormatError(f"not JSON: {error}") from None
        if chosen == "qgc" or (isinstance(document, dict) and document.get("fileType") == "Plan"):
            if not isinstance(document, dict):
                raise ZoneFormatError("a QGC plan is a JSON object")
            return read_qgc_plan(document, prefix)
    return read_zone_file(text, chosen)
