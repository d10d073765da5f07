"""The operator console in a real Chromium, on a real fleet: router, map service, three planner
agents and sim vehicles (each its own process), and ``fleet console`` as a process.

The page is driven like an operator drives it: mouse clicks on the map draw zones, buttons
remove them. What the page shows is checked against the bus (the paths the planners publish)
and against ``fleet zones list``; the invalid zone's rejection against the journal.
"""

from __future__ import annotations

import json
import subprocess
import urllib.error
import urllib.request
from collections.abc import Iterator
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import pytest
import zenoh

from fleet.console.replay import read_journal
from fleet.contract import messages as wire
from fleet.services.map_client import MapClient
from tests.conftest import (
    FRAME,
    REPO,
    MapServiceRunner,
    Processes,
    Router,
    fleet_argv,
    square_zone,
    wait_until,
)
from tests.fleet_fixtures import UavBus, mission, start_planner, vehicle_argv, wait_ready_line
from tests.test_console_support import (
    browser_page,
    click_lonlat,
    require_chromium,
    start_console,
)

UAVS = ["c1", "c2", "c3"]
SPACING_M = 400.0
#: each UAV flies north: start (x, 0) -> T1 (x, 1200) -> final (x, 2400), x = i * SPACING_M
LEG_M = 1200.0


def stops(i: int) -> list[tuple[float, float]]:
    x = i * SPACING_M
    return [(x, 0.0), (x, LEG_M), (x, 2 * LEG_M)]


def zones_list(router: Router, fleet: str) -> wire.MapSnapshot:
    done = subprocess.run(fleet_argv("zones", "list", *router.bus_flags(fleet), "--json"),
                          capture_output=True, text=True, timeout=60, cwd=REPO)
    assert done.returncode == 0, done.stderr
    return wire.MapSnapshot.model_validate_json(done.stdout)


@pytest.fixture
def buses(session: zenoh.Session, fleet_name: str) -> Iterator[dict[str, UavBus]]:
    out = {u: UavBus(session, fleet_name, u) for u in UAVS}
    try:
        yield out
    finally:
        for bus in out.values():
            bus.close()


@pytest.fixture
def console_url(router: Router, fleet_name: str, map_service: MapServiceRunner,
                processes: Processes, buses: dict[str, UavBus], tmp_path: Path) -> str:
    require_chromium()
    for i, uav in enumerate(UAVS):
        start_planner(processes, router, fleet_name, uav, tmp_path / f"planner-{uav}.log")
        lon, lat = FRAME.to_wgs84(*stops(i)[0])
        proc = processes.start(vehicle_argv(router, fleet_name, uav, "--start", f"{lon},{lat}",
                                            "--time-scale", "1"),
                               tmp_path / f"vehicle-{uav}.log")
        wait_ready_line(proc, 30)
    for i, uav in enumerate(UAVS):
        buses[uav].send_mission(mission(fleet_name, uav, stops(i), speed_m_s=15.0))
    return start_console(processes, router, fleet_name, tmp_path / "console.log")


def page_uavs(page: Any) -> dict[str, Any]:
    out: dict[str, Any] = page.evaluate("fleetConsole.state.uavs")
    return out


def marker_positions(page: Any) -> dict[str, list[float]]:
    out: dict[str, list[float]] = page.evaluate(
        "Object.fromEntries(Object.entries(fleetConsole.markers)"
        ".map(([k, m]) => [k, [m.getLatLng().lng, m.getLatLng().lat]]))")
    return out


def wait_reply(page: Any, previous: int, timeout_s: float = 10.0) -> dict[str, Any]:
    page.wait_for_function(f"fleetConsole.replies.length > {previous}",
                           timeout=timeout_s * 1e3)
    reply: dict[str, Any] = page.evaluate("fleetConsole.replies[fleetConsole.replies.length-1]")
    return reply


def highlighted_legs(page: Any, uav: str) -> list[list[list[float]]]:
    out: list[list[list[float]]] = page.evaluate(
        "(uav) => { const p = fleetConsole.paths[uav]; if (!p) return [];"
        " return p.group.getLayers().filter((l) => (l.options.className || '')"
        ".includes('leg-recomputed')).map((l) => l.getLatLngs().map((x) => [x.lng, x.lat])); }",
        uav)
    return out


@pytest.fixture
def bare_console_url(router: Router, fleet_name: str, map_service: MapServiceRunner,
                     processes: Processes, tmp_path: Path) -> str:
    """The console of a fleet with no UAV yet: the token check needs no flying fleet."""
    return start_console(processes, router, fleet_name, tmp_path / "console.log")


def test_token_is_required_and_opens_the_page(bare_console_url: str) -> None:
    console_url = bare_console_url
    parts = urlsplit(console_url)
    bare = f"{parts.scheme}://{parts.netloc}/"
    with pytest.raises(urllib.error.HTTPError) as refused:
        urllib.request.urlopen(bare, timeout=10)
    assert refused.value.code == 403
    refused.value.close()
    wrong = f"{bare}?token=not-the-token"
    with pytest.raises(urllib.error.HTTPError) as refused_wrong:
        urllib.request.urlopen(wrong, timeout=10)
    assert refused_wrong.value.code == 403
    refused_wrong.value.close()
    with urllib.request.urlopen(console_url, timeout=10) as page:  # the valid twin
        assert page.status == 200 and b"fleet console" in page.read()
    assert parts.hostname == "127.0.0.1"


def test_live_fleet_in_the_browser(console_url: str, buses: dict[str, UavBus], router: Router,
                                   fleet_name: str, map_client: MapClient,
                                   map_service: MapServiceRunner, tmp_path: Path) -> None:
    with browser_page(tmp_path / "chrome") as page:
        page.goto(console_url)
        # --- every UAV on the map, moving ---------------------------------------------
        page.wait_for_function(
            "Object.values(fleetConsole.state.uavs).filter((u) => u.path && u.telemetry"
            f" && u.telemetry.state === 'en-route').length === {len(UAVS)}", timeout=60_000)
        page.evaluate("fleetConsole.fitFleet()")
        assert page.locator(".uav-marker").count() == len(UAVS)
        first = marker_positions(page)
        wait_until(lambda: all(marker_positions(page)[u] != first[u] for u in UAVS), 10,
                   "every marker to move")
        assert sorted(first) == UAVS

        # --- a zone across c1's next leg (T1 -> final), drawn with two clicks -------------
        x0 = stops(0)[0][0]
        corners = [FRAME.to_wgs84(x0 - 80, 1.45 * LEG_M), FRAME.to_wgs84(x0 + 80, 1.55 * LEG_M)]
        path_before = buses["c1"].snapshot("paths")[-1].message
        assert isinstance(path_before, wire.Path)
        page.fill("#zone-id", "drawn1")
        page.fill("#zone-ceiling", "500")
        page.click("[data-tool=rect]")
        for lon, lat in corners:
            click_lonlat(page, lon, lat)
        reply = wait_reply(page, 0)
        assert reply["accepted"], reply
        revision = reply["revision"]
        # --- within 2 s of the reply: c1's repaired path, the recomputed leg highlighted ----
        page.wait_for_function(
            "(rev) => { const u = fleetConsole.state.uavs.c1; return u.path && "
            "u.path.map_revision >= rev && !u.path.full_plan && u.path.recomputed.length > 0"
            " && document.querySelectorAll('path.leg-recomputed').length > 0; }",
            arg=revision, timeout=2_000)
        # what the page shows now: the highlight fades after 8 s (HIGHLIGHT_S in console.js),
        # and the checks against the bus and `fleet zones list` below can take that long
        page_path = page_uavs(page)["c1"]["path"]
        highlighted = {u: highlighted_legs(page, u) for u in UAVS}
        assert "accepted at revision" in page.inner_text("#reply")
        listed = zones_list(router, fleet_name)
        drawn = next(z for z in listed.zones if z.id == "drawn1")
        assert drawn.upper.value == 500.0
        # what the page drew is the zone the service holds
        poly = page.evaluate("fleetConsole.state.zones.zones.find((z) => z.id === 'drawn1')")
        assert wire.Zone.model_validate(poly) == drawn
        wait_until(lambda: any(s.message.path_revision == page_path["path_revision"]  # type: ignore[attr-defined]
                               for s in buses["c1"].snapshot("paths")), 5, "the path on the bus")
        on_bus = next(s.message for s in buses["c1"].snapshot("paths")
                      if s.message.path_revision == page_path["path_revision"])  # type: ignore[attr-defined]
        assert isinstance(on_bus, wire.Path) and on_bus.map_revision >= revision
        assert page_path["legs"] == [[list(w) for w in leg.waypoints] for leg in on_bus.legs]
        assert page_path["recomputed"] == on_bus.repair.recomputed
        assert highlighted["c1"] == [
            [list(w) for w in on_bus.legs[i].waypoints] for i in on_bus.repair.recomputed]
        assert highlighted["c2"] == highlighted["c3"] == []
        assert on_bus.path_revision > path_before.path_revision
        # the journal records who made the edit
        _, journal = read_journal(map_service.db_path)
        assert journal[-1].revision == revision
        assert journal[-1].request_id.startswith("console:tester:")
        (REPO / "out").mkdir(exist_ok=True)
        page.screenshot(path=str(REPO / "out" / "console-live.png"))

        # --- an invalid (self-intersecting) polygon: the service's reason, nothing changed --
        rows_before = len(read_journal(map_service.db_path)[1])
        status_before = map_client.status().revision
        x2 = SPACING_M / 2  # between c1's and c2's paths: no path is touched
        bowtie = [(x2 - 60, 500), (x2 + 60, 600), (x2 + 60, 500), (x2 - 60, 600)]
        page.fill("#zone-id", "bowtie")
        page.click("[data-tool=polygon]")
        for e, n in bowtie:
            click_lonlat(page, *FRAME.to_wgs84(e, n))
        page.click("#finish")
        rejected = wait_reply(page, 1)
        assert not rejected["accepted"]
        assert rejected["rejection"]["code"] == "self_intersecting"
        assert rejected["rejection"]["message"] in page.inner_text("#reply")
        assert "self_intersecting" in page.inner_text("#reply")
        assert len(read_journal(map_service.db_path)[1]) == rows_before
        assert map_client.status().revision == status_before
        assert "bowtie" not in {z.id for z in zones_list(router, fleet_name).zones}
        # the valid twin: the same four clicks in ring order make a zone
        page.fill("#zone-id", "square2")
        page.click("[data-tool=polygon]")
        for e, n in (bowtie[0], bowtie[2], bowtie[1], bowtie[3]):
            click_lonlat(page, *FRAME.to_wgs84(e, n))
        page.click("#finish")
        twin = wait_reply(page, 2)
        assert twin["accepted"], twin
        assert "square2" in {z.id for z in zones_list(router, fleet_name).zones}

        # --- a future zone: dashed, with a countdown ---------------------------------------
        start = datetime.now(UTC) + timedelta(hours=1)
        later = square_zone("later", 2 * SPACING_M + 1000, 3000, 100,
                            validity={"start": start.isoformat()})
        assert map_client.add(later).accepted
        page.wait_for_selector("#zones li.future[data-zone=later]", timeout=5_000)
        assert "starts in" in page.inner_text("#zones li[data-zone=later]")
        assert page.locator("path.zone-future").count() == 1
        assert page.locator("path.zone-active").count() == 2  # drawn1, square2

        # --- import a zone file: a broken one is refused, nothing changed; a GeoJSON is added --
        broken = tmp_path / "broken.geojson"
        broken.write_text('{"type": "FeatureCollection", "features": [')
        rows_before = len(read_journal(map_service.db_path)[1])
        page.set_input_files("#import-file", str(broken))
        refused = wait_reply(page, 3)
        assert not refused["accepted"] and refused["rejection"]["code"] == "malformed"
        assert "broken.geojson" in page.inner_text("#reply")
        assert len(read_journal(map_service.db_path)[1]) == rows_before
        ring = [list(FRAME.to_wgs84(e, n)) for e, n in
                ((-900, 3000), (-800, 3000), (-800, 3100), (-900, 3100), (-900, 3000))]
        good = tmp_path / "zones.geojson"
        good.write_text(json.dumps({"type": "FeatureCollection", "features": [
            {"type": "Feature", "id": "gj1", "properties": {"name": "imported"},
             "geometry": {"type": "Polygon", "coordinates": [ring]}}]}))
        page.set_input_files("#import-file", str(good))
        imported = wait_reply(page, 4)
        assert imported["accepted"] and imported["imported"]["zones"] == 1, imported
        assert "1 zones, geojson" in page.inner_text("#reply")
        assert "gj1" in {z.id for z in zones_list(router, fleet_name).zones}

        # --- remove a zone from the page -------------------------------------------------
        page.click("#zones li[data-zone=square2] button.remove")
        removed = wait_reply(page, 5)
        assert removed["accepted"], removed
        ids = {z.id for z in zones_list(router, fleet_name).zones}
        assert "square2" not in ids and {"drawn1", "later", "gj1"} <= ids
        page.wait_for_function("!fleetConsole.state.zones.zones.some((z) => z.id === 'square2')",
                               timeout=5_000)

        # --- a circle: the centre, then a point on the edge ------------------------------
        page.fill("#zone-id", "circle1")
        page.click("[data-tool=circle]")
        click_lonlat(page, *FRAME.to_wgs84(-600, 1000))
        click_lonlat(page, *FRAME.to_wgs84(-500, 1000))
        circled = wait_reply(page, 6)
        assert circled["accepted"], circled
        circle = next(z for z in zones_list(router, fleet_name).zones if z.id == "circle1")
        assert isinstance(circle.geometry, wire.CircleGeometry)
        centre = FRAME.to_local(*circle.geometry.center)
        assert abs(centre[0] + 600) < 10 and abs(centre[1] - 1000) < 10  # a few pixels
        assert abs(circle.geometry.radius_m - 100) < 10

        # --- the per-UAV panel ---------------------------------------------------------
        page.click("#uavs tr[data-uav=c1]")
        panel = page.inner_text("#uav-panel")
        repairs = page_uavs(page)["c1"]["repairs"]
        assert repairs >= 1 and f"repairs {repairs}," in panel
        assert "c1" in panel and "telemetry age" in panel
        assert page.console_errors == []
        json.dumps(page_uavs(page))  # the page's model is plain JSON
