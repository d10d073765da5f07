"""Interop files, offline: plans exported for QGC / MAVLink / Google Earth and read back by
independent readers (pymavlink's WPL loader, fastkml, the QGC JSON fields), zone files from
QGC plans and KML/KMZ, and the published JSON Schemas of every bus message."""

from __future__ import annotations

import json
import math
import subprocess
import zipfile
from pathlib import Path

import jsonschema
import pytest
from fastkml import kml
from fastkml.features import Placemark
from fastkml.utils import find_all
from pymavlink import mavwp
from shapely.geometry import Point, Polygon

from fleet.contract import messages as wire
from fleet.contract.geodesy import LocalFrame
from fleet.contract.mission_formats import from_path, qgc_plan, wpl_text
from fleet.contract.zone_formats import ZoneFormatError
from fleet.contract.zone_formats_gcs import read_zone_bytes
from fleet.operator.commands import schema_cmd
from fleet.operator.formats.export_files import geojson_document
from fleet.operator.scenarios.scenario import load_bundled
from tests.conftest import REPO, fleet_argv

ORIGIN = (11.5, 48.1)
FRAME = LocalFrame.at(ORIGIN)
CM = 0.01


def run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(fleet_argv(*args), capture_output=True, text=True, timeout=120)


def local(lon: float, lat: float) -> tuple[float, float]:
    return FRAME.to_local(lon, lat)


@pytest.fixture(scope="module")
def exported(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("export")
    done = run("plan", "fig7a", "--out", str(out / "plan.json"), "--origin", "11.5,48.1",
               "--export", str(out / "m.plan"), "--export", str(out / "m.waypoints"),
               "--export", str(out / "m.kml"), "--export", str(out / "m.kmz"))
    assert done.returncode == 0, done.stderr
    return out


def plan_vertices(out: Path) -> list[tuple[float, float]]:
    """The plan's path vertices in local metres, consecutive duplicates merged."""
    plan = json.loads((out / "plan.json").read_text())
    pts: list[tuple[float, float]] = []
    for leg in plan["legs"]:
        for x, y in leg["waypoints"]:
            if not pts or pts[-1] != (x, y):
                pts.append((x, y))
    return pts


def close_cm(a: tuple[float, float], b: tuple[float, float]) -> bool:
    return math.dist(a, b) < CM


def test_wpl_round_trip_through_pymavlink(exported: Path) -> None:
    loader = mavwp.MAVWPLoader()
    count = loader.load(str(exported / "m.waypoints"))
    items = [loader.wp(i) for i in range(count)]
    assert items[0].seq == 0 and items[0].frame == 0  # home, global (AMSL)
    assert [w.command for w in items[1:]][:1] == [22]  # takeoff first
    assert items[-1].command == 21  # land at the final point
    verts = plan_vertices(exported)
    flown = [local(w.y, w.x) for w in items[1:]]  # pymavlink: x = lat, y = lon
    # takeoff stands at the start; then every vertex after the start, the last one is the land
    assert close_cm(flown[0], verts[0])
    assert len(flown) - 1 == len(verts) - 1
    for got, want in zip(flown[1:], verts[1:], strict=True):
        assert close_cm(got, want), (got, want)
    assert all(w.frame == 3 and w.z == 50.0 for w in items[1:-1])


def test_qgc_plan_fields_and_waypoints(exported: Path) -> None:
    doc = json.loads((exported / "m.plan").read_text())
    assert doc["fileType"] == "Plan" and doc["mission"]["version"] == 2
    items = doc["mission"]["items"]
    assert all(i["type"] == "SimpleItem" and len(i["params"]) == 7 for i in items)
    assert [i["doJumpId"] for i in items] == list(range(1, len(items) + 1))
    flown = [local(i["params"][5], i["params"][4]) for i in items]  # params: lat, lon
    verts = plan_vertices(exported)
    assert all(close_cm(a, b) for a, b in zip(flown[1:], verts[1:], strict=True))
    home_lat, home_lon, _ = doc["mission"]["plannedHomePosition"]
    assert close_cm(local(home_lon, home_lat), verts[0])
    # fig7a's zones are exclusion fences, each exactly its zone's ring in lon/lat (QGC rings
    # are open [lat, lon] lists; shapely closes them), in the scenario's order.
    sc = load_bundled("fig7a")
    polygons = doc["geoFence"]["polygons"]
    fences = [f for f in polygons if not f["inclusion"]]
    assert len(fences) == len(sc.zones) and not doc["geoFence"]["circles"]
    for zone, fence in zip(sc.zones, fences, strict=True):
        want = Polygon([FRAME.to_wgs84(x, y) for x, y in zone.shape.exterior.coords])
        got = Polygon([(lon, lat) for lat, lon in fence["polygon"]])
        assert got.equals_exact(want, 0.0), zone.id
        assert Polygon([local(*p) for p in got.exterior.coords]).equals_exact(zone.shape, 1e-6)
    # The scenario's bounds are the one inclusion fence (the operating area), and every
    # mission item lies inside it (its edge allowed).
    (area,) = [f for f in polygons if f["inclusion"]]
    b = sc.bounds
    assert b is not None
    corners = [(b.xmin, b.ymin), (b.xmax, b.ymin), (b.xmax, b.ymax), (b.xmin, b.ymax)]
    assert area["polygon"] == [[lat, lon] for lon, lat in (FRAME.to_wgs84(*c) for c in corners)]
    fence = Polygon([(lon, lat) for lat, lon in area["polygon"]])
    assert Polygon([local(*p) for p in fence.exterior.coords]).equals_exact(
        Polygon(corners), 1e-6)
    assert all(fence.buffer(1e-9).covers(Point(i["params"][5], i["params"][4])) for i in items)


def test_kml_and_kmz_parse_with_fastkml(exported: Path) -> None:
    verts = plan_vertices(exported)
    for data in ((exported / "m.kml").read_bytes(),
                 zipfile.ZipFile(exported / "m.kmz").read("doc.kml")):
        doc = kml.KML.from_string(data)
        marks = list(find_all(doc, of_type=Placemark))
        lines = [m for m in marks if m.geometry is not None
                 and m.geometry.geom_type == "LineString"]
        assert len(lines) == 1
        coords = [local(c[0], c[1]) for c in lines[0].geometry.coords]
        assert len(coords) == len(verts)
        assert all(close_cm(a, b) for a, b in zip(coords, verts, strict=True))


def test_export_needs_an_origin_and_a_known_format(tmp_path: Path) -> None:
    no_origin = run("plan", "fig7a", "--out", str(tmp_path / "p.json"),
                    "--export", str(tmp_path / "m.plan"))
    assert no_origin.returncode == 2 and "--origin" in no_origin.stderr
    bad_ext = run("plan", "fig7a", "--out", str(tmp_path / "p.json"), "--origin", "11.5,48.1",
                  "--export", str(tmp_path / "m.docx"))
    assert bad_ext.returncode == 2 and "unknown format" in bad_ext.stderr
    assert not (tmp_path / "p.json").exists()
    twin = run("plan", "fig7a", "--out", str(tmp_path / "p.json"), "--origin", "11.5,48.1",
               "--export", str(tmp_path / "m.plan"))
    assert twin.returncode == 0 and (tmp_path / "m.plan").exists()


# -- a wire path: escape, legs, targets -----------------------------------------------------
def wire_path() -> wire.Path:
    ll = [FRAME.to_wgs84(x, y) for x, y in ((0, 0), (50, 0), (50, 40), (100, 40))]
    return wire.Path(
        fleet="f", uav_id="uav1", mission_id="m", mission_revision=1, path_revision=7,
        map_revision=3, altitude_m=40.0, speed_m_s=12.0,
        legs=[wire.PathLeg(from_target=None, to_target="T1", waypoints=ll[:3], length_m=90),
              wire.PathLeg(from_target="T1", to_target=None, waypoints=ll[2:], length_m=50)],
        targets=[wire.MissionTarget(id="T1", position=ll[2])], length_m=140.0,
        repair=wire.RepairInfo(full_plan=True, compute_ms=1.0), planned_at=wire.utc_now())


def test_wire_path_exports_targets_with_hover() -> None:
    m = from_path(wire_path(), hover_s=4.0)
    items = qgc_plan(m)["mission"]["items"]
    assert [i["command"] for i in items] == [22, 16, 16, 21]
    assert [i["params"][0] for i in items] == [0.0, 0.0, 4.0, 0.0]  # hold at T1 only
    lines = wpl_text(m).splitlines()
    assert lines[0] == "QGC WPL 110" and len(lines) == 2 + len(items)


# -- zone imports ------------------------------------------------------------------------------
def square_ll(e: float, n: float, side: float) -> list[tuple[float, float]]:
    h = side / 2
    ring = [FRAME.to_wgs84(e + dx, n + dy) for dx, dy in ((-h, -h), (h, -h), (h, h), (-h, h))]
    return [*ring, ring[0]]


def test_qgc_plan_geofences_become_zones() -> None:
    ring = square_ll(0, 0, 100)
    doc = {"fileType": "Plan", "version": 1,
           "geoFence": {"version": 2, "polygons": [
               {"inclusion": False, "polygon": [[lat, lon] for lon, lat in ring[:-1]],
                "version": 1},
               {"inclusion": True, "polygon": [[lat, lon] for lon, lat in square_ll(0, 0, 900)],
                "version": 1}],
               "circles": [{"inclusion": False, "version": 1,
                            "circle": {"center": [ORIGIN[1], ORIGIN[0]], "radius": 30.0}}]},
           "mission": {"items": [{"command": 16}]}}
    result = read_zone_bytes(json.dumps(doc).encode(), filename="x.plan")
    assert result.format == "qgc"
    assert [z.id for z in result.zones] == ["qgc-fence-1", "qgc-circle-1"]
    poly = result.zones[0].geometry
    assert isinstance(poly, wire.PolygonGeometry)
    assert Polygon(poly.coordinates[0]).equals(Polygon(ring))
    circle = result.zones[1].geometry
    assert isinstance(circle, wire.CircleGeometry) and circle.radius_m == 30.0
    assert any("inclusion" in w for w in result.warnings)
    assert any("mission" in w for w in result.warnings)


def test_exported_plan_fences_import_back(exported: Path) -> None:
    result = read_zone_bytes((exported / "m.plan").read_bytes(), filename="m.plan")
    doc = json.loads((exported / "m.plan").read_text())
    exclusion = [f for f in doc["geoFence"]["polygons"] if not f["inclusion"]]
    assert len(result.zones) == len(exclusion) == len(doc["geoFence"]["polygons"]) - 1
    assert [w for w in result.warnings if "inclusion fence skipped" in w]  # the area
    for zone, fence in zip(result.zones, exclusion, strict=True):
        assert isinstance(zone.geometry, wire.PolygonGeometry)
        assert [list(p) for p in zone.geometry.coordinates[0][:-1]] == \
            [[lon, lat] for lat, lon in fence["polygon"]]


KML_GOOD = """<?xml version="1.0" encoding="UTF-8"?>
<kml xmlns="http://www.opengis.net/kml/2.2"><Document><name>zones</name>
<Placemark><name>Stadium North</name><Polygon><altitudeMode>absolute</altitudeMode>
<outerBoundaryIs><LinearRing><coordinates>{outer}</coordinates></LinearRing></outerBoundaryIs>
<innerBoundaryIs><LinearRing><coordinates>{hole}</coordinates></LinearRing></innerBoundaryIs>
</Polygon></Placemark>
<Folder><name>more</name>
<Placemark><name>pair</name><MultiGeometry>
<Polygon><altitudeMode>relativeToGround</altitudeMode><outerBoundaryIs><LinearRing>
<coordinates>{a}</coordinates></LinearRing></outerBoundaryIs></Polygon>
<Polygon><outerBoundaryIs><LinearRing><coordinates>{b}</coordinates></LinearRing>
</outerBoundaryIs></Polygon></MultiGeometry></Placemark>
<Placemark><name>a pin</name><Point><coordinates>11.5,48.1</coordinates></Point></Placemark>
</Folder></Document></kml>"""


def coords(ring: list[tuple[float, float]], alt: float | None = None) -> str:
    return " ".join(f"{x!r},{y!r}" + (f",{alt!r}" if alt is not None else "") for x, y in ring)


def good_kml() -> str:
    return KML_GOOD.format(outer=coords(square_ll(0, 0, 200), 620.0),
                           hole=coords(square_ll(0, 0, 50), 620.0),
                           a=coords(square_ll(500, 0, 80), 120.0),
                           b=coords(square_ll(-500, 0, 80)))


def test_kml_import_keeps_holes_altitude_modes_and_names() -> None:
    result = read_zone_bytes(good_kml().encode(), filename="zones.kml")
    by_id = {z.id: z for z in result.zones}
    assert sorted(by_id) == ["Stadium-North", "pair-1", "pair-2"]
    stadium = by_id["Stadium-North"]
    assert stadium.name == "Stadium North"
    assert isinstance(stadium.geometry, wire.PolygonGeometry)
    assert len(stadium.geometry.coordinates) == 2  # the hole is kept
    assert Polygon(stadium.geometry.coordinates[0], [stadium.geometry.coordinates[1]]).equals(
        Polygon(square_ll(0, 0, 200), [square_ll(0, 0, 50)]))
    assert (stadium.upper.value_m, stadium.upper.reference) == (620.0,
                                                                wire.AltitudeReference.AMSL)
    assert (by_id["pair-1"].upper.value_m, by_id["pair-1"].upper.reference) == (
        120.0, wire.AltitudeReference.AGL)
    assert by_id["pair-2"].upper.value_m == 10_000.0  # clampToGround: the whole column
    assert any("a pin" in w for w in result.warnings)


def test_kmz_import_reads_doc_kml(tmp_path: Path) -> None:
    kmz = tmp_path / "z.kmz"
    with zipfile.ZipFile(kmz, "w") as archive:
        archive.writestr("doc.kml", good_kml())
    result = read_zone_bytes(kmz.read_bytes(), filename="z.kmz")
    assert result.format == "kmz" and len(result.zones) == 3


@pytest.mark.parametrize(("data", "name", "needle"), [
    (b"<kml><Document>", "x.kml", "not a KML document"),
    (b"PK\x03\x04 broken", "x.kmz", "not a KMZ"),
    (KML_GOOD.replace("<name>Stadium North</name>", "").encode(), "x.kml", "needs a name"),
    (b'<kml xmlns="http://www.opengis.net/kml/2.2"><Document><Placemark><name>p</name>'
     b"<Point><coordinates>1,2</coordinates></Point></Placemark></Document></kml>", "x.kml",
     "no Placemark with a Polygon"),
    (json.dumps({"fileType": "Plan", "geoFence": {"polygons": [
        {"inclusion": False, "polygon": [[48.1, "x"]]}]}}).encode(), "x.plan",
     "geoFence.polygons[0].polygon[0]"),
    (json.dumps({"fileType": "Plan", "mission": {}}).encode(), "x.plan", "geoFence"),
    (b"\xff\xfe\x00binary", "x.json", "not UTF-8"),
])
def test_broken_zone_files_name_the_defect(data: bytes, name: str, needle: str) -> None:
    template = data.decode("utf-8", "replace")
    if "{outer}" in template:  # the KML template with a defect: fill in its coordinates
        data = template.format(outer=coords(square_ll(0, 0, 200), 620.0),
                               hole=coords(square_ll(0, 0, 50), 620.0),
                               a=coords(square_ll(500, 0, 80)),
                               b=coords(square_ll(-500, 0, 80))).encode()
    with pytest.raises(ZoneFormatError, match=None) as caught:
        read_zone_bytes(data, filename=name)
    assert needle in str(caught.value)


def test_geojson_export_reads_back_the_same_zones() -> None:
    result = read_zone_bytes(good_kml().encode(), filename="zones.kml")
    again = read_zone_bytes(json.dumps(geojson_document(result.zones)).encode(),
                            filename="z.geojson")
    assert again.zones == result.zones


# -- schemas -----------------------------------------------------------------------------------
SCHEMA_DIR = REPO / "docs" / "schemas"


def test_published_schemas_are_current() -> None:
    kinds = schema_cmd.kinds()
    want = {schema_cmd.schema_file_name(k) for k in kinds}
    assert {p.name for p in SCHEMA_DIR.glob("*.schema.json")} == want
    for kind in kinds:
        path = SCHEMA_DIR / schema_cmd.schema_file_name(kind)
        assert path.read_text() == schema_cmd.schema_text(kind), (
            f"{path} is stale: run `fleet schema --out-dir docs/schemas`")


@pytest.mark.parametrize("example", sorted((REPO / "tests/contract_examples").glob("*.json")),
                         ids=lambda p: p.stem)
def test_every_example_validates_against_its_schema(example: Path) -> None:
    doc = json.loads(example.read_text())
    schema = json.loads((SCHEMA_DIR / schema_cmd.schema_file_name(doc["kind"])).read_text())
    jsonschema.Draft202012Validator.check_schema(schema)
    jsonschema.Draft202012Validator(schema).validate(doc)
    wrong = {**doc, "unexpected_field": 1}  # the schema is as strict as the model
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.Draft202012Validator(schema).validate(wrong)


def test_schema_cli_lists_prints_and_refuses_unknown() -> None:
    listed = run("schema")
    assert listed.returncode == 0 and "path" in listed.stdout.split()
    one = run("schema", "path")
    assert one.returncode == 0 and json.loads(one.stdout)["title"] == "Path"
    bad = run("schema", "nosuch")
    assert bad.returncode == 2 and "unknown message" in bad.stderr


def test_a_scenario_without_bounds_exports_no_inclusion_fence(tmp_path: Path) -> None:
    """The twin of the bounds fence: no operating area given, none invented; the zones are
    still exclusion fences."""
    sc = json.loads((REPO / "fleet/scenarios/fig7a.json").read_text())
    del sc["bounds"]
    (tmp_path / "open.json").write_text(json.dumps(sc))
    done = run("plan", str(tmp_path / "open.json"), "--out", str(tmp_path / "p.json"),
               "--origin", "11.5,48.1", "--export", str(tmp_path / "m.plan"))
    assert done.returncode == 0, done.stderr
    fence = json.loads((tmp_path / "m.plan").read_text())["geoFence"]
    assert not any(f["inclusion"] for f in fence["polygons"] + fence["circles"])
    assert len(fence["polygons"]) == len(sc["zones"])
