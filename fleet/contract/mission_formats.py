"""A UAV's path as the files ground-control tools read: QGroundControl ``.plan``, MAVLink WPL 110
text missions and KML for Google Earth.

One neutral description, :class:`MissionExport` (WGS84 lon/lat, altitude relative to home), is
built from a wire :class:`~fleet.contract.messages.Path` (a live UAV) or from a local-metre plan
(``fleet plan``), then written by :func:`qgc_plan`, :func:`wpl_text` or :func:`kml_bytes`.

Conventions (what a reader can rely on):

- Mission items: ``NAV_TAKEOFF`` (22) at home, one ``NAV_WAYPOINT`` (16) per path vertex (a
  target's waypoint carries the hover time as its hold, param1), ``NAV_LAND`` (21) at the last
  vertex. Frame 3 (``GLOBAL_RELATIVE_ALT``): altitudes are metres above home, as the path's
  ``altitude_m``; the planned home position carries the home's AMSL altitude.
- Coordinates are written with full double precision (a round trip is exact to far below a
  centimetre); QGC's JSON is ``[lat, lon, alt]`` (its own order), WPL lines ``lat lon alt``.
- Zones become **exclusion** geofences: polygons by their exterior ring (a hole would make the
  fence laxer than the zone, so holes are dropped: the fence is the stricter shape), circles as
  circles. A 2-D fence has no altitude band, so every restrictive zone is written whatever its
  band (stricter, never laxer). The operating area is the **inclusion** fence: a circle about
  the fleet origin for a live UAV, the scenario's ``bounds`` rectangle (its four corners in
  lon/lat) for a ``fleet plan`` export; a scenario without bounds has no inclusion fence.
"""

from __future__ import annotations

import io
import math
import zipfile
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

from fleet.contract import messages as wire

MAV_CMD_NAV_WAYPOINT = 16
MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_TAKEOFF = 22
MAV_FRAME_GLOBAL = 0
MAV_FRAME_GLOBAL_RELATIVE_ALT = 3
MAV_AUTOPILOT_PX4 = 12
MAV_TYPE_QUADROTOR = 2
KML_NS = "http://www.opengis.net/kml/2.2"


@dataclass(frozen=True)
class ExportWaypoint:
    lon: float
    lat: float
    target_id: str | None = None  #: set on the vertex where a target is visited


@dataclass(frozen=True)
class MissionExport:
    """A mission to write: home, the waypoints in flying order, the zones it avoids."""

    name: str
    home: tuple[float, float]
    altitude_m: float  #: flight altitude above home
    speed_m_s: float
    waypoints: tuple[ExportWaypoint, ...]
    hover_s: float = 0.0
    home_amsl_m: float = 0.0
    zones: tuple[wire.Zone, ...] = ()
    area: tuple[tuple[float, float], float] | None = None  #: (centre lon/lat, radius m)
    #: a polygonal operating area (lon/lat ring, open), written as an inclusion polygon
    area_ring: tuple[tuple[float, float], ...] = ()
    notes: tuple[str, ...] = field(default=())


def _dedup(points: Iterable[ExportWaypoint]) -> list[ExportWaypoint]:
    """Consecutive repeated vertices merged (a leg's end is the next leg's start)."""
    out: list[ExportWaypoint] = []
    for p in points:
        if out and (out[-1].lon, out[-1].lat) == (p.lon, p.lat):
            if p.target_id is not None:
                out[-1] = p
            continue
        out.append(p)
    return out


def from_path(path: wire.Path, zones: Sequence[wire.Zone] = (), hover_s: float = 0.0,
              area: tuple[tuple[float, float], float] | None = None,
              home_amsl_m: float = 0.0) -> MissionExport:
    """The export of a live UAV's path: escape (if any), then every leg, targets marked."""
    points: list[ExportWaypoint] = []
    if path.escape:
        points += [ExportWaypoint(lon, lat) for lon, lat in path.escape]
    for leg in path.legs:
        *body, (lon, lat) = leg.waypoints
        points += [ExportWaypoint(x, y) for x, y in body]
        points.append(ExportWaypoint(lon, lat, leg.to_target))
    points = _dedup(points)
    if not points:
        raise ValueError("the path has no waypoint")
    home = (points[0].lon, points[0].lat)
    return MissionExport(name=f"{path.fleet}-{path.uav_id}", home=home,
                         altitude_m=path.altitude_m, speed_m_s=path.speed_m_s,
                         waypoints=tuple(points), hover_s=hover_s,
                         home_amsl_m=home_amsl_m, zones=tuple(zones), area=area)


def _restrictive(zones: Iterable[wire.Zone]) -> list[wire.Zone]:
    return [z for z in zones if z.restriction is not wire.Restriction.NO_RESTRICTION]


# -- QGroundControl .plan -----------------------------------------------------------------------
def _qgc_item(seq: int, command: int, lat: float, lon: float, alt: float,
              hold_s: float = 0.0) -> dict[str, object]:
    return {"type": "SimpleItem", "autoContinue": True, "command": command, "doJumpId": seq,
            "frame": MAV_FRAME_GLOBAL_RELATIVE_ALT, "AltitudeMode": 1, "Altitude": alt,
            "AMSLAltAboveTerrain": None,
            "params": [hold_s, 0, 0, None, lat, lon, alt]}


def _mission_rows(m: MissionExport) -> list[tuple[int, float, float, float, float]]:
    """(command, lat, lon, alt above home, hold) for every mission item after home."""
    alt = m.altitude_m
    rows = [(MAV_CMD_NAV_TAKEOFF, m.home[1], m.home[0], alt, 0.0)]
    last = len(m.waypoints) - 1
    for i, w in enumerate(m.waypoints):
        if i == 0 and (w.lon, w.lat) == m.home and w.target_id is None:
            continue  # the takeoff item already stands there
        hold = m.hover_s if w.target_id is not None else 0.0
        command = MAV_CMD_NAV_LAND if i == last else MAV_CMD_NAV_WAYPOINT
        rows.append((command, w.lat, w.lon, 0.0 if i == last else alt, hold))
    return rows


def qgc_plan(m: MissionExport) -> dict[str, object]:
    """The QGroundControl ``.plan`` document (JSON object) of the mission."""
    items = [_qgc_item(seq, cmd, lat, lon, alt, hold)
             for seq, (cmd, lat, lon, alt, hold) in enumerate(_mission_rows(m), start=1)]
    polygons: list[dict[str, object]] = []
    circles: list[dict[str, object]] = []
    for z in _restrictive(m.zones):
        g = z.geometry
        if isinstance(g, wire.CircleGeometry):
            circles.append({"circle": {"center": [g.center[1], g.center[0]],
                                       "radius": g.radius_m}, "inclusion": False, "version": 1})
        else:
            ring = list(g.coordinates[0])
            if len(ring) > 1 and ring[0] == ring[-1]:
                ring = ring[:-1]  # QGC polygons are open rings
            polygons.append({"polygon": [[lat, lon] for lon, lat in ring],
                             "inclusion": False, "version": 1})
    if m.area_ring:
        polygons.append({"polygon": [[lat, lon] for lon, lat in m.area_ring],
                         "inclusion": True, "version": 1})
    if m.area is not None:
        (lon, lat), radius = m.area
        circles.append({"circle": {"center": [lat, lon], "radius": radius},
                        "inclusion": True, "version": 1})
    return {
        "fileType": "Plan", "version": 1, "groundStation": "uav-fleet-planner",
        "mission": {"version": 2, "firmwareType": MAV_AUTOPILOT_PX4,
                    "vehicleType": MAV_TYPE_QUADROTOR, "cruiseSpeed": m.speed_m_s,
                    "hoverSpeed": m.speed_m_s, "globalPlanAltitudeMode": 1,
                    "plannedHomePosition": [m.home[1], m.home[0], m.home_amsl_m],
                    "items": items},
        "geoFence": {"version": 2, "polygons": polygons, "circles": circles},
        "rallyPoints": {"version": 2, "points": []},
    }


# -- MAVLink WPL 110 ----------------------------------------------------------------------------
def wpl_text(m: MissionExport) -> str:
    """The mission as a MAVLink ``QGC WPL 110`` text file (item 0 is home, AMSL)."""
    lines = ["QGC WPL 110"]
    fmt = "{}\t{}\t{}\t{}\t{!r}\t0\t0\t0\t{!r}\t{!r}\t{!r}\t1"
    lines.append(fmt.format(0, 1, MAV_FRAME_GLOBAL, MAV_CMD_NAV_WAYPOINT, 0.0,
                            m.home[1], m.home[0], float(m.home_amsl_m)))
    for seq, (cmd, lat, lon, alt, hold) in enumerate(_mission_rows(m), start=1):
        lines.append(fmt.format(seq, 0, MAV_FRAME_GLOBAL_RELATIVE_ALT, cmd, float(hold),
                                lat, lon, float(alt)))
    return "\n".join(lines) + "\n"


# -- KML (Google Earth) -------------------------------------------------------------------------
def _esc(text: str) -> str:
    return (text.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")
            .replace('"', "&quot;"))


def _coords(points: Iterable[tuple[float, float]], alt: float | None = None) -> str:
    if alt is None:
        return " ".join(f"{lon!r},{lat!r}" for lon, lat in points)
    return " ".join(f"{lon!r},{lat!r},{alt!r}" for lon, lat in points)


def _circle_ring(center: tuple[float, float], radius_m: float,
                 sides: int = 72) -> list[tuple[float, float]]:
    """A polygon *containing* the circle (vertices at radius / cos(pi / sides)), closed."""
    from fleet.contract.geodesy import LocalFrame

    frame = LocalFrame.at(center)
    r = radius_m / math.cos(math.pi / sides)
    ring = [frame.to_wgs84(r * math.cos(2 * math.pi * k / sides),
                           r * math.sin(2 * math.pi * k / sides)) for k in range(sides)]
    return [*ring, ring[0]]


def zone_placemark(z: wire.Zone) -> str:
    """One zone as a KML Placemark (name = id), extruded from its lower to its upper limit."""
    g = z.geometry
    rings = ([_circle_ring(g.center, g.radius_m)] if isinstance(g, wire.CircleGeometry)
             else [list(r) for r in g.coordinates])
    upper = z.upper.value_m
    mode = "absolute" if z.upper.reference is wire.AltitudeReference.AMSL else "relativeToGround"
    inner = "".join(f"<innerBoundaryIs><LinearRing><coordinates>{_coords(r, upper)}"
                    "</coordinates></LinearRing></innerBoundaryIs>" for r in rings[1:])
    return (f"<Placemark><name>{_esc(z.id)}</name><description>{_esc(z.name)} "
            f"({z.restriction.value}, {z.lower.value_m:g}-{upper:g} m {z.upper.reference.value})"
            "</description><styleUrl>#zone</styleUrl>"
            f"<Polygon><extrude>1</extrude><altitudeMode>{mode}</altitudeMode>"
            f"<outerBoundaryIs><LinearRing><coordinates>{_coords(rings[0], upper)}"
            f"</coordinates></LinearRing></outerBoundaryIs>{inner}</Polygon></Placemark>")


def kml_document(name: str, zones: Iterable[wire.Zone], mission: MissionExport | None) -> str:
    """A KML document: the zones (extruded polygons) and, if given, the mission's path."""
    parts = [f'<?xml version="1.0" encoding="UTF-8"?>\n<kml xmlns="{KML_NS}"><Document>',
             f"<name>{_esc(name)}</name>",
             '<Style id="zone"><LineStyle><color>ff0000ff</color></LineStyle>'
             "<PolyStyle><color>400000ff</color></PolyStyle></Style>",
             '<Style id="path"><LineStyle><color>ffff0000</color><width>3</width></LineStyle>'
             "</Style>"]
    parts += [zone_placemark(z) for z in zones]
    if mission is not None:
        pts = [(w.lon, w.lat) for w in mission.waypoints]
        parts.append(f"<Placemark><name>{_esc(mission.name)}</name><styleUrl>#path</styleUrl>"
                     "<LineString><altitudeMode>relativeToGround</altitudeMode><coordinates>"
                     f"{_coords(pts, mission.altitude_m)}</coordinates></LineString></Placemark>")
        for w in mission.waypoints:
            if w.target_id is not None:
                parts.append(f"<Placemark><name>{_esc(w.target_id)}</name><Point>"
                             f"<coordinates>{_coords([(w.lon, w.lat)])}</coordinates></Point>"
                             "</Placemark>")
    parts.append("</Document></kml>\n")
    return "".join(parts)


def kml_bytes(m: MissionExport) -> bytes:
    return kml_document(m.name, _restrictive(m.zones), m).encode()


def kmz_bytes(kml: str) -> bytes:
    """A KMZ: the KML as ``doc.kml`` in a zip."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as archive:
        archive.writestr("doc.kml", kml)
    return buf.getvalue()
