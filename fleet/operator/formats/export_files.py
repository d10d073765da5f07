"""Writing plans and zones to the files other tools read (by file extension).

============================  ===========================================================
``.plan``                     QGroundControl plan: mission, exclusion geofences, inclusion area
``.waypoints``, ``.txt``      MAVLink WPL 110 text mission (QGC, MAVProxy, pymavlink)
``.kml`` / ``.kmz``           Google Earth: zones as extruded polygons, the path as a line
``.ed269.json``               zones only: EUROCAE ED-269 (every field the importer keeps)
``.geojson``, ``.json``       zones only: a GeoJSON FeatureCollection (``fleet zones import``)
============================  ===========================================================

Formats and conventions: :mod:`fleet.contract.mission_formats`.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

from fleet.contract import messages as wire
from fleet.contract.geodesy import LocalFrame
from fleet.contract.mission_formats import (
    ExportWaypoint,
    MissionExport,
    kml_bytes,
    kml_document,
    kmz_bytes,
    qgc_plan,
    wpl_text,
)
from fleet.contract.zone_formats import ed269_document
from planner_core import Plan

MISSION_EXTENSIONS = (".plan", ".waypoints", ".txt", ".kml", ".kmz")
ZONE_EXTENSIONS = (".kml", ".kmz", ".ed269.json", ".geojson", ".json")


def _write(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)


def write_mission_file(path: Path, mission: MissionExport) -> None:
    """Write ``mission`` in the format its extension names (ValueError for an unknown one)."""
    ext = path.suffix.lower()
    if ext == ".plan":
        _write(path, (json.dumps(qgc_plan(mission), indent=2) + "\n").encode())
    elif ext in (".waypoints", ".txt"):
        _write(path, wpl_text(mission).encode())
    elif ext == ".kml":
        _write(path, kml_bytes(mission))
    elif ext == ".kmz":
        _write(path, kmz_bytes(kml_bytes(mission).decode()))
    else:
        raise ValueError(f"{path}: unknown mission format {ext!r} "
                         f"(one of {', '.join(MISSION_EXTENSIONS)})")


def geojson_document(zones: Sequence[wire.Zone]) -> dict[str, object]:
    """Zones as a GeoJSON FeatureCollection in the form ``fleet zones import`` reads back."""
    features: list[dict[str, object]] = []
    for z in zones:
        g = z.geometry
        if isinstance(g, wire.CircleGeometry):
            geometry: dict[str, object] = {"type": "Point", "coordinates": list(g.center)}
            extra: dict[str, object] = {"radius_m": g.radius_m}
        else:
            geometry = {"type": "Polygon", "coordinates": [[list(p) for p in ring]
                                                           for ring in g.coordinates]}
            extra = {}
        props = {"name": z.name, "restriction": z.restriction.value,
                 "lower": z.lower.model_dump(mode="json"),
                 "upper": z.upper.model_dump(mode="json"), **extra}
        if z.validity is not None:
            props["validity"] = z.validity.model_dump(mode="json", exclude_none=True)
        features.append({"type": "Feature", "id": z.id, "geometry": geometry,
                         "properties": props})
    return {"type": "FeatureCollection", "features": features}


def write_zones_file(path: Path, zones: Sequence[wire.Zone], name: str) -> None:
    ext = path.suffix.lower()
    if path.name.lower().endswith(".ed269.json"):
        _write(path, (json.dumps(ed269_document(list(zones), name), indent=1) + "\n").encode())
    elif ext in (".kml", ".kmz"):
        text = kml_document(name, zones, None)
        _write(path, text.encode() if ext == ".kml" else kmz_bytes(text))
    elif ext in (".geojson", ".json"):
        _write(path, (json.dumps(geojson_document(zones), indent=1) + "\n").encode())
    else:
        raise ValueError(f"{path}: unknown zone file format {ext!r} "
                         f"(one of {', '.join(ZONE_EXTENSIONS)})")


def wire_zone(zone_id: str, ring_lonlat: list[tuple[float, float]],
              holes: list[list[tuple[float, float]]], floor_m: float,
              ceiling_m: float) -> wire.Zone:
    lower = floor_m if floor_m > -1e300 else 0.0
    upper = ceiling_m if ceiling_m < 1e300 else 10_000.0
    return wire.Zone(id=zone_id, name=zone_id,
                     geometry=wire.PolygonGeometry(coordinates=[ring_lonlat, *holes]),
                     lower=wire.AltitudeLimit(value=max(lower, 0.0)),
                     upper=wire.AltitudeLimit(value=min(upper, 10_000.0)))


def plan_export(plan: Plan, name: str, origin: tuple[float, float], altitude_m: float,
                speed_m_s: float = 10.0, target_ids: Sequence[str] | None = None
                ) -> MissionExport:
    """A local-metre plan (``fleet plan``) as a mission about ``origin`` (lon, lat); the
    problem's ``bounds`` (if any) become the operating area (an inclusion fence)."""
    frame = LocalFrame.at(origin)
    points: list[ExportWaypoint] = []

    def add(xy: tuple[float, float], target: str | None = None) -> None:
        lon, lat = frame.to_wgs84(*xy)
        if points and (points[-1].lon, points[-1].lat) == (lon, lat):
            if target is not None:
                points[-1] = ExportWaypoint(lon, lat, target)
            return
        points.append(ExportWaypoint(lon, lat, target))

    for xy in plan.escape or ():
        add(xy)
    for leg in plan.legs:
        *body, last = leg.waypoints
        for xy in body:
            add(xy)
        label = None
        if leg.to is not None:
            label = target_ids[leg.to] if target_ids is not None else f"T{leg.to}"
        add(last, label)
    zones = []
    for z in plan.problem.zones:
        if plan.problem.altitude_m is not None and not z.applies_at(plan.problem.altitude_m):
            continue
        ring = [frame.to_wgs84(x, y) for x, y in z.shape.exterior.coords]
        holes = [[frame.to_wgs84(x, y) for x, y in r.coords] for r in z.shape.interiors]
        zones.append(wire_zone(z.id, ring, holes, z.floor_m, z.ceiling_m))
    b = plan.problem.bounds
    area = () if b is None else tuple(frame.to_wgs84(x, y) for x, y in (
        (b.xmin, b.ymin), (b.xmax, b.ymin), (b.xmax, b.ymax), (b.xmin, b.ymax)))
    home = (points[0].lon, points[0].lat)
    return MissionExport(name=name, home=home, altitude_m=altitude_m, speed_m_s=speed_m_s,
                         waypoints=tuple(points), zones=tuple(zones), area_ring=area)
