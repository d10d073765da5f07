"""Zone files a user brings: GeoJSON FeatureCollections and ED-269 JSON, read into :class:`Zone`.

GeoJSON (RFC 7946): each Feature is one zone. ``Polygon`` geometries become polygon zones,
``MultiPolygon`` one zone per part (ids ``<id>-1``, ``<id>-2``, ...), a ``Point`` with a
``radius_m`` property a circle. The id is ``feature.id`` or ``properties.id``. Other properties
(all optional): ``name``, ``restriction`` (ED-269 values), ``lower`` / ``upper``
(``{"value", "reference", "unit"}``, or a number in metres AGL), ``validity``
(``{"start", "end"}``, ISO 8601 UTC).

ED-269 (EUROCAE UAS geographical zones, JSON encoding): ``{"features": [UASZone, ...]}``. A zone's
``identifier``, ``name``, ``restriction``, ``geometry`` (a list of UASZone volumes: each with
``horizontalProjection`` a GeoJSON ``Polygon`` or a ``Circle`` ``{"center", "radius"}``,
``lowerLimit`` / ``upperLimit``, ``lowerVerticalReference`` / ``upperVerticalReference``
(``AGL``, ``AMSL``; ``SFC`` means 0 AGL) and ``uomDimensions`` (``M`` or ``FT``, for the
limits and the circle radius)) and
``applicability`` (``startDateTime`` / ``endDateTime`` and a weekly ``schedule`` of
``DailyPeriod`` — ``day``, ``startTime``, ``endTime`` — which the map service enforces: the zone
is active only during its periods). A zone with several volumes becomes one zone per volume
(``<id>-1``, ...). ``country``, ``type``, ``reason``, ``otherReasonInfo``, ``message``,
``restrictionConditions`` and ``zoneAuthority`` are kept in the zone's ``info``; only the first
applicability window is kept (a warning says so). :func:`ed269_document` writes zones back as
ED-269 (a round trip keeps every field above).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from typing import Any

from pydantic import ValidationError

from fleet.contract.errors import UsageError
from fleet.contract.messages import FEET_TO_M, Zone


class ZoneFormatError(UsageError):
    """The file is not a zone file we can read; the message says where and why."""


@dataclass
class ImportResult:
    zones: list[Zone] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    format: str = ""


def _zone(data: dict[str, Any], where: str,
          field_path: Callable[[tuple[int | str, ...]], str] | None = None) -> Zone:
    """The zone, or a ZoneFormatError naming the field: ``field_path`` turns the model's
    location into the file format's own path (``where`` prefixes it)."""
    try:
        return Zone.model_validate(data)
    except ValidationError as error:
        first = error.errors(include_url=False)[0]
        if field_path is not None:
            raise ZoneFormatError(f"{where}{field_path(tuple(first['loc']))}: "
                                  f"{first['msg']}") from None
        path = ".".join(str(part) for part in first["loc"])
        raise ZoneFormatError(f"{where}: {path}: {first['msg']}") from None


def _limit(value: Any) -> Any:
    return {"value": value} if isinstance(value, int | float) else value


def _split_ids(base: str, count: int) -> list[str]:
    return [base] if count == 1 else [f"{base}-{index}" for index in range(1, count + 1)]


def _geojson_geometries(geometry: dict[str, Any], props: dict[str, Any],
                        where: str) -> list[dict[str, Any]]:
    kind = geometry.get("type")
    if kind == "Polygon":
        return [{"type": "Polygon", "coordinates": geometry.get("coordinates")}]
    if kind == "MultiPolygon":
        return [{"type": "Polygon", "coordinates": part} for part in geometry["coordinates"]]
    if kind == "Point":
        if "radius_m" not in props:
            raise ZoneFormatError(f"{where}: a Point zone needs a radius_m property")
        return [{"type": "Circle", "center": geometry.get("coordinates"),
                 "radius_m": props["radius_m"]}]
    raise ZoneFormatError(f"{where}: geometry type {kind!r} is not Polygon, MultiPolygon, Point")


def read_geojson(document: dict[str, Any]) -> ImportResult:
    result = ImportResult(format="geojson")
    features = document.get("features")
    if not isinstance(features, list):
        raise ZoneFormatError("a GeoJSON FeatureCollection needs a 'features' list")
    for index, feature in enumerate(features):
        where = f"features[{index}]"
        if not isinstance(feature, dict) or not isinstance(feature.get("geometry"), dict):
            raise ZoneFormatError(f"{where}: not a Feature with a geometry")
        props = dict(feature.get("properties") or {})
        base_id = str(feature.get("id") or props.pop("id", "") or "")
        if not base_id:
            raise ZoneFormatError(f"{where}: no id (feature.id or properties.id)")
        geometries = _geojson_geometries(feature["geometry"], props, where)
        common: dict[str, Any] = {"name": props.get("name", base_id)}
        for key in ("restriction", "validity"):
            if key in props:
                common[key] = props[key]
        for key in ("lower", "upper"):
            if key in props:
                common[key] = _limit(props[key])
        for zone_id, geometry in zip(_split_ids(base_id, len(geometries)), geometries,
                                     strict=True):
            result.zones.append(_zone({"id": zone_id, "geometry": geometry, **common}, where))
    return result


_ED269_REFERENCE = {"AGL": "AGL", "SFC": "AGL", "AMSL": "AMSL", "MSL": "AMSL"}
_ED269_UNIT = {"M": "m", "FT": "ft"}


def _ed269_limit(volume: dict[str, Any], which: str, default: float, where: str) -> Any:
    value = volume.get(f"{which}Limit", default)
    reference = str(volume.get(f"{which}VerticalReference", "AGL")).upper()
    unit = str(volume.get("uomDimensions", "M")).upper()
    if reference not in _ED269_REFERENCE:
        raise ZoneFormatError(f"{where}.{which}VerticalReference: {reference!r} is not AGL or "
                              "AMSL")
    if unit not in _ED269_UNIT:
        raise ZoneFormatError(f"{where}.uomDimensions: {unit!r} is not M or FT")
    if reference == "SFC":
        value = 0.0
    return {"value": value, "reference": _ED269_REFERENCE[reference], "unit": _ED269_UNIT[unit]}


def _ed269_projection(volume: dict[str, Any], where: str) -> dict[str, Any]:
    projection = volume.get("horizontalProjection") or {}
    if not isinstance(projection, dict):
        raise ZoneFormatError(f"{where}.horizontalProjection: not a Polygon or Circle object")
    kind = projection.get("type")
    if kind == "Polygon":
        return {"type": "Polygon", "coordinates": projection.get("coordinates")}
    if kind == "Circle":
        radius = projection.get("radius")
        if isinstance(radius, int | float) and str(volume.get("uomDimensions")).upper() == "FT":
            radius *= FEET_TO_M  # uomDimensions applies to the radius too
        return {"type": "Circle", "center": projection.get("center"), "radius_m": radius}
    raise ZoneFormatError(f"{where}.horizontalProjection.type: {kind!r} is not Polygon or "
                          "Circle")


def _ed269_schedule(window: dict[str, Any], where: str) -> list[dict[str, Any]] | None:
    schedule = window.get("schedule")
    if not schedule:
        return None
    if not isinstance(schedule, list):
        raise ZoneFormatError(f"{where}.applicability[0].schedule: not a list of DailyPeriod")
    periods = []
    for k, period in enumerate(schedule):
        if not isinstance(period, dict):
            raise ZoneFormatError(f"{where}.applicability[0].schedule[{k}]: not a DailyPeriod")
        periods.append({"days": period.get("day"), "start_time": period.get("startTime"),
                        "end_time": period.get("endTime")})
    return periods


def _ed269_validity(zone: dict[str, Any], where: str, warnings: list[str]) -> Any:
    windows = zone.get("applicability") or []
    if not windows:
        return None
    if not isinstance(windows, list) or not isinstance(windows[0], dict):
        raise ZoneFormatError(f"{where}.applicability: not a list of TimePeriod objects")
    if len(windows) > 1:
        warnings.append(f"{where}: only the first of {len(windows)} applicability windows kept")
    window = windows[0]
    schedule = _ed269_schedule(window, where)
    permanent = str(window.get("permanent", "NO")).upper() == "YES"
    if permanent and schedule is None:
        return None
    out: dict[str, Any] = {} if permanent else {"start": window.get("startDateTime"),
                                                "end": window.get("endDateTime")}
    if schedule is not None:
        out["schedule"] = schedule
    return out


_AUTHORITY_KEYS = {"name": "name", "service": "service", "email": "email",
                   "contactName": "contact_name", "siteURL": "site_url", "phone": "phone",
                   "purpose": "purpose", "intervalBefore": "interval_before"}


def _ed269_info(feature: dict[str, Any], source: str | None) -> dict[str, Any]:
    conditions = feature.get("restrictionConditions") or []
    if isinstance(conditions, str):
        conditions = [conditions]
    authorities = [{ours: a[theirs] for theirs, ours in _AUTHORITY_KEYS.items()
                    if a.get(theirs) is not None}
                   for a in feature.get("zoneAuthority") or [] if isinstance(a, dict)]
    info = {"country": feature.get("country"), "zone_type": feature.get("type"),
            "reason": list(feature.get("reason") or []),
            "other_reason_info": feature.get("otherReasonInfo"),
            "message": feature.get("message"), "restriction_conditions": conditions,
            "authority": authorities, "source": source}
    return {k: v for k, v in info.items() if v not in (None, [])}


_ED269_INFO = {"country": "country", "zone_type": "type", "reason": "reason",
               "other_reason_info": "otherReasonInfo", "message": "message",
               "restriction_conditions": "restrictionConditions"}
_ED269_PERIOD = {"days": "day", "start_time": "startTime", "end_time": "endTime"}
_ED269_LIMIT = {"value": "Limit", "reference": "VerticalReference"}
_ED269_GEOMETRY = {"coordinates": "coordinates", "center": "center", "radius_m": "radius"}


def _indexed(parts: tuple[int | str, ...]) -> str:
    """``(0, 1)`` as ``[0][1]``; names as ``.name``."""
    return "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in parts)


def ed269_field_path(loc: tuple[int | str, ...], volume: int) -> str:
    """Where in an ED-269 feature the zone model's field ``loc`` came from (the feature's
    ``volume``-th geometry for the shape and limits), e.g. ``('validity', 'schedule', 0,
    'days', 1)`` → ``.applicability[0].schedule[0].day[1]``. Unknown fields keep the model's
    path (after ``: zone ``)."""
    head, rest = (loc[0], loc[1:]) if loc else ("", ())
    vol = f".geometry[{volume}]"
    if head == "id":
        return ".identifier"
    if head in ("name", "restriction"):
        return f".{head}"
    if head == "geometry":
        tail = rest[1:] if rest and rest[0] in ("Polygon", "Circle") else rest
        if tail and tail[0] in _ED269_GEOMETRY:
            return (f"{vol}.horizontalProjection.{_ED269_GEOMETRY[str(tail[0])]}"
                    f"{_indexed(tail[1:])}")
        return f"{vol}.horizontalProjection"
    if head in ("lower", "upper"):
        if rest and rest[0] == "unit":
            return f"{vol}.uomDimensions"
        suffix = _ED269_LIMIT.get(str(rest[0]) if rest else "value", "Limit")
        return f"{vol}.{head}{suffix}"
    if head == "validity":
        window = ".applicability[0]"
        if rest and rest[0] in ("start", "end"):
            return f"{window}.{rest[0]}DateTime"
        if rest and rest[0] == "schedule":
            period = rest[1:2]
            field = rest[2:3]
            out = f"{window}.schedule{_indexed(period)}"
            if field:
                out += f".{_ED269_PERIOD.get(str(field[0]), str(field[0]))}{_indexed(rest[3:])}"
            return out
        return window
    if head == "info" and rest:
        if rest[0] == "authority":
            theirs = {ours: their for their, ours in _AUTHORITY_KEYS.items()}
            out = f".zoneAuthority{_indexed(rest[1:2])}"
            if len(rest) > 2:
                out += f".{theirs.get(str(rest[2]), str(rest[2]))}"
            return out
        if rest[0] in _ED269_INFO:
            return f".{_ED269_INFO[str(rest[0])]}{_indexed(rest[1:])}"
    return ": zone " + ".".join(str(part) for part in loc)


def read_ed269(document: dict[str, Any], source: str | None = None) -> ImportResult:
    result = ImportResult(format="ed269")
    for index, feature in enumerate(document.get("features") or []):
        where = f"features[{index}]"
        if not isinstance(feature, dict) or not feature.get("identifier"):
            raise ZoneFormatError(f"{where}: an ED-269 zone needs an identifier")
        volumes = feature.get("geometry") or []
        if not isinstance(volumes, list) or not volumes:
            raise ZoneFormatError(f"{where}: an ED-269 zone needs a list of geometry volumes")
        common = {
            "name": feature.get("name", feature["identifier"]),
            "restriction": feature.get("restriction", "PROHIBITED"),
            "validity": _ed269_validity(feature, where, result.warnings),
        }
        info = _ed269_info(feature, source)
        if info:
            common["info"] = info
        ids = _split_ids(str(feature["identifier"]), len(volumes))
        for k, (zone_id, volume) in enumerate(zip(ids, volumes, strict=True)):
            at = f"{where}.geometry[{k}]"
            if not isinstance(volume, dict):
                raise ZoneFormatError(f"{at}: not a UASZone volume object")
            data = {
                "id": zone_id, **common,
                "geometry": _ed269_projection(volume, at),
                "lower": _ed269_limit(volume, "lower", 0.0, at),
                "upper": _ed269_limit(volume, "upper", 10_000.0, at),
            }
            result.zones.append(_zone(data, where, partial(ed269_field_path, volume=k)))
    return result


def _iso(moment: Any) -> str:
    return str(moment.isoformat().replace("+00:00", "Z"))


def _ed269_time(t: Any) -> str:
    text: str = t.strftime("%H:%M:%S.00")
    offset: str = t.strftime("%z")
    return text + ("Z" if offset in ("", "+0000") else f"{offset[:3]}:{offset[3:]}")


def ed269_feature(zone: Zone) -> dict[str, Any]:
    """One zone as an ED-269 ``UASZoneVersion`` (the inverse of :func:`read_ed269`)."""
    g = zone.geometry
    projection: dict[str, Any] = (
        {"type": "Circle", "center": list(g.center), "radius": g.radius_m}
        if g.type == "Circle" else
        {"type": "Polygon", "coordinates": [[list(p) for p in ring] for ring in g.coordinates]})
    unit = "FT" if zone.lower.unit.value == "ft" and zone.upper.unit.value == "ft" else "M"

    def limit(lim: Any) -> float:
        return float(lim.value) if unit == "FT" else float(lim.value_m)

    if unit == "FT" and projection["type"] == "Circle":
        projection["radius"] = g.radius_m / FEET_TO_M  # type: ignore[union-attr]
    window = zone.validity
    applicability: dict[str, Any] = {"permanent": "YES"}
    if window is not None:
        applicability = {"permanent": "NO" if (window.start or window.end) else "YES"}
        if window.start is not None:
            applicability["startDateTime"] = _iso(window.start)
        if window.end is not None:
            applicability["endDateTime"] = _iso(window.end)
        if window.schedule:
            applicability["schedule"] = [
                {"day": [d.value for d in p.days], "startTime": _ed269_time(p.start_time),
                 "endTime": _ed269_time(p.end_time)} for p in window.schedule]
    info = zone.info
    feature: dict[str, Any] = {
        "identifier": zone.id, "name": zone.name or zone.id,
        "country": (info.country if info and info.country else "XXX"),
        "type": (info.zone_type if info and info.zone_type else "COMMON"),
        "restriction": zone.restriction.value,
        "reason": list(info.reason) if info else [],
        "applicability": [applicability],
        "zoneAuthority": [
            {theirs: getattr(a, ours) for theirs, ours in _AUTHORITY_KEYS.items()
             if getattr(a, ours) is not None} for a in (info.authority if info else [])],
        "geometry": [{"uomDimensions": unit,
                      "lowerLimit": limit(zone.lower),
                      "lowerVerticalReference": zone.lower.reference.value,
                      "upperLimit": limit(zone.upper),
                      "upperVerticalReference": zone.upper.reference.value,
                      "horizontalProjection": projection}],
    }
    if info is not None:
        for theirs, value in (("message", info.message),
                              ("otherReasonInfo", info.other_reason_info)):
            if value is not None:
                feature[theirs] = value
        if info.restriction_conditions:
            feature["restrictionConditions"] = list(info.restriction_conditions)
    return feature


def ed269_document(zones: list[Zone], title: str = "") -> dict[str, Any]:
    return {"title": title or "UAS zones", "features": [ed269_feature(z) for z in zones]}


def detect_format(document: Any) -> str:
    if not isinstance(document, dict):
        raise ZoneFormatError("a zone file is a JSON object")
    if document.get("type") == "FeatureCollection":
        return "geojson"
    features = document.get("features")
    if isinstance(features, list) and all(
        isinstance(f, dict) and "identifier" in f for f in features
    ):
        return "ed269"
    raise ZoneFormatError("neither a GeoJSON FeatureCollection nor an ED-269 zone document")


def read_zone_file(text: str, fmt: str = "auto") -> ImportResult:
    """Parse a zone file (``fmt``: ``auto``, ``geojson`` or ``ed269``)."""
    try:
        document = json.loads(text)
    except json.JSONDecodeError as error:
        raise ZoneFormatError(f"not JSON: {error}") from None
    chosen = detect_format(document) if fmt == "auto" else fmt
    if chosen == "geojson":
        return read_geojson(document)
    if chosen == "ed269":
        return read_ed269(document)
    raise ZoneFormatError(f"unknown format {fmt!r}")
