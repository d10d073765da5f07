"""Interop files against the real services: KML / QGC zone imports through ``fleet zones
import`` into a running map service (a broken file applies nothing, its valid twin applies),
zone export, and ``fleet export --uav`` of a live planner's path."""

from __future__ import annotations

import json
import math
import subprocess
import zipfile
from pathlib import Path

from pymavlink import mavwp

from fleet.services.map_client import MapClient
from tests.conftest import (
    AREA_RADIUS_M,
    FRAME,
    ORIGIN,
    MapServiceRunner,
    Processes,
    Router,
    fleet_argv,
    wait_until,
)
from tests.fleet_fixtures import UavBus, mission, start_planner


def zones_cli(router: Router, fleet: str, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(fleet_argv("zones", *args, *router.bus_flags(fleet)),
                          capture_output=True, text=True, timeout=60)


def square(e: float, n: float, side: float) -> str:
    h = side / 2
    ring = [FRAME.to_wgs84(e + dx, n + dy) for dx, dy in ((-h, -h), (h, -h), (h, h), (-h, h))]
    ring.append(ring[0])
    return " ".join(f"{x!r},{y!r}" for x, y in ring)


def kml_of(placemarks: list[tuple[str, str]]) -> str:
    body = "".join(f"<Placemark><name>{name}</name><Polygon><outerBoundaryIs><LinearRing>"
                   f"<coordinates>{ring}</coordinates></LinearRing></outerBoundaryIs>"
                   "</Polygon></Placemark>" for name, ring in placemarks)
    return f'<kml xmlns="http://www.opengis.net/kml/2.2"><Document>{body}</Document></kml>'


def test_kml_import_applies_and_a_broken_twin_applies_nothing(
        router: Router, fleet_name: str, map_service: MapServiceRunner,
        map_client: MapClient, tmp_path: Path) -> None:
    before = map_client.status().revision
    broken = tmp_path / "broken.kml"
    # second placemark self-intersects (a bow tie): the whole import must be refused
    bow = square(300, 0, 50).split()
    bow[1], bow[2] = bow[2], bow[1]
    broken.write_text(kml_of([("Z-ok", square(0, 0, 50)), ("Z-bow", " ".join(bow))]))
    refused = zones_cli(router, fleet_name, "import", str(broken))
    assert refused.returncode in (1, 2), refused.stdout + refused.stderr
    assert "Z-bow" in refused.stdout + refused.stderr
    assert map_client.status().revision == before
    assert map_client.snapshot().zones == []
    good = tmp_path / "good.kmz"
    with zipfile.ZipFile(good, "w") as archive:
        archive.writestr("doc.kml", kml_of([("Z-ok", square(0, 0, 50)),
                                            ("Z-two", square(300, 0, 50))]))
    applied = zones_cli(router, fleet_name, "import", str(good))
    assert applied.returncode == 0, applied.stderr
    assert sorted(z.id for z in map_client.snapshot().zones) == ["Z-ok", "Z-two"]


def test_thousand_zone_kml_is_one_atomic_import_and_exports_back(
        router: Router, fleet_name: str, map_service: MapServiceRunner,
        map_client: MapClient, tmp_path: Path) -> None:
    marks = [(f"B{i:04d}", square(40.0 * (i % 40), 40.0 * (i // 40), 20)) for i in range(1000)]
    big = tmp_path / "city.kml"
    big.write_text(kml_of(marks))
    too_big = tmp_path / "too-big.kml"
    too_big.write_text(kml_of([*marks, ("B-extra", square(-500, -500, 20))]))
    refused = zones_cli(router, fleet_name, "import", str(too_big))
    assert refused.returncode == 2 and "1000" in refused.stderr
    assert map_client.snapshot().zones == []
    applied = zones_cli(router, fleet_name, "import", str(big), "--timeout-s", "30")
    if applied.returncode == 0:  # the map service takes 1,000 zones in one atomic import
        assert len(map_client.snapshot().zones) == 1000
    else:  # or refuses it with its byte limit, and then nothing at all was applied
        assert applied.returncode == 1 and "too_large" in applied.stderr, applied.stderr
        assert map_client.snapshot().zones == []
        part = tmp_path / "part.kml"
        part.write_text(kml_of(marks[:300]))
        twin = zones_cli(router, fleet_name, "import", str(part), "--timeout-s", "30")
        assert twin.returncode == 0, twin.stderr
    count = len(map_client.snapshot().zones)
    assert count in (300, 1000)
    out = tmp_path / "export.kml"
    exported = zones_cli(router, fleet_name, "export", str(out))
    assert exported.returncode == 0, exported.stderr
    assert out.read_text().count("<Placemark>") == count
    geo = tmp_path / "export.geojson"
    assert zones_cli(router, fleet_name, "export", str(geo)).returncode == 0
    assert len(json.loads(geo.read_text())["features"]) == count
    bad = zones_cli(router, fleet_name, "export", str(tmp_path / "x.docx"))
    assert bad.returncode == 2


def test_export_a_live_uav_path(router: Router, fleet_name: str, map_service: MapServiceRunner,
                                processes: Processes, session: object,
                                tmp_path: Path) -> None:
    uav = "uav1"
    bus = UavBus(session, fleet_name, uav)  # type: ignore[arg-type]
    try:
        nothing = subprocess.run(fleet_argv("export", "--uav", uav, str(tmp_path / "a.plan"),
                                            "--timeout-s", "1", *router.bus_flags(fleet_name)),
                                 capture_output=True, text=True, timeout=60)
        assert nothing.returncode == 3 and "no path" in nothing.stderr
        start_planner(processes, router, fleet_name, uav, tmp_path / "planner.log")
        bus.send_mission(mission(fleet_name, uav, [(0, 0), (300, 200), (600, 0)]))
        wait_until(lambda: bool(bus.snapshot("paths")), 30, "a first path")
        done = subprocess.run(fleet_argv("export", "--uav", uav, str(tmp_path / "u.waypoints"),
                                         "--hover-s", "3", *router.bus_flags(fleet_name)),
                              capture_output=True, text=True, timeout=60)
        assert done.returncode == 0, done.stderr
        path = bus.snapshot("paths")[-1].message
        loader = mavwp.MAVWPLoader()
        count = loader.load(str(tmp_path / "u.waypoints"))
        verts = [p for leg in path.legs for p in leg.waypoints]  # type: ignore[attr-defined]
        got = [(loader.wp(i).y, loader.wp(i).x) for i in range(1, count)]
        assert got[-1] == verts[-1] and got[1] in verts
        holds = [loader.wp(i).param1 for i in range(1, count)]
        assert 3.0 in holds
        # The QGC plan of the same path: the map service's operating area is the one inclusion
        # fence (a circle about the fleet origin), and the path lies inside it.
        plan = subprocess.run(fleet_argv("export", "--uav", uav, str(tmp_path / "u.plan"),
                                         *router.bus_flags(fleet_name)),
                              capture_output=True, text=True, timeout=60)
        assert plan.returncode == 0, plan.stderr
        fence = json.loads((tmp_path / "u.plan").read_text())["geoFence"]
        assert fence["polygons"] == []  # no zone on this map
        assert fence["circles"] == [{"circle": {"center": [ORIGIN[1], ORIGIN[0]],
                                                "radius": AREA_RADIUS_M},
                                     "inclusion": True, "version": 1}]
        assert all(math.hypot(*FRAME.to_local(*p)) < AREA_RADIUS_M for p in verts)
    finally:
        bus.close()
