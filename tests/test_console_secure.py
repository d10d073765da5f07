"""Edits from the console's page on a *secured* bus (mutual TLS and the fleet ACL), in a real
Chromium: a real secured router, map service and ``fleet console`` (each its own process).

The console run with an operator's credential edits on that operator's key: a rectangle drawn
with two clicks is accepted, and the journal names the console's operator. The twin: the same
console run with a vehicle's credential, whose ACL allows no edit, gets no answer from the map
service, the page says so, and the journal is unchanged.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from fleet.console.replay import read_journal
from fleet.services.map_client import MapClient
from tests.conftest import AREA_RADIUS_M, FRAME, ORIGIN, Processes, fleet_argv, wait_until
from tests.security_fixtures import SecureBus
from tests.test_console_support import (
    browser_page,
    click_lonlat,
    read_console_url,
    require_chromium,
)

FLEET = "secconsole"


@pytest.fixture
def bus(tmp_path: Path, processes: Processes) -> Iterator[SecureBus]:
    require_chromium()
    secured = SecureBus(tmp_path / "security", FLEET, processes).start()
    try:
        yield secured
    finally:
        secured.close()


def draw_rectangle(page: Any, zone_id: str, north_m: float, replies: int) -> dict[str, Any]:
    page.wait_for_function("fleetConsole.state.area !== undefined && fleetConsole.state.area",
                           timeout=30_000)
    lon, lat = FRAME.to_wgs84(0, north_m)
    page.evaluate("([lat, lon]) => fleetConsole.map.setView([lat, lon], 16)", [lat, lon])
    page.fill("#zone-id", zone_id)
    page.click("[data-tool=rect]")
    click_lonlat(page, *FRAME.to_wgs84(-50, north_m - 50))
    click_lonlat(page, *FRAME.to_wgs84(50, north_m + 50))
    page.wait_for_function(f"fleetConsole.replies.length > {replies}", timeout=30_000)
    reply: dict[str, Any] = page.evaluate(f"fleetConsole.replies[{replies}]")
    return reply


def test_edits_from_the_page_on_a_secured_bus(bus: SecureBus, processes: Processes,
                                              tmp_path: Path) -> None:
    db = tmp_path / "zones.db"
    service = processes.start(fleet_argv(
        "map-service", "--db", str(db), "--origin", f"{ORIGIN[0]},{ORIGIN[1]}",
        "--area-radius-m", str(AREA_RADIUS_M), *bus.flags("map-service")),
        tmp_path / "map-service.log")
    client = MapClient(bus.session("operator.alice"), FLEET, timeout_s=1.0)
    wait_until(lambda: service.poll() is None and client.answers(), 30, "the map service")

    # an operator's credential: the edit is accepted, the journal names the operator
    console = processes.start(fleet_argv("console", "--port", "0", "--operator", "alice",
                                         *bus.flags("operator.alice")),
                              tmp_path / "console-alice.log")
    with browser_page(tmp_path / "chrome-alice") as page:
        page.goto(read_console_url(console, 30))
        reply = draw_rectangle(page, "secured1", 500, 0)
        assert reply["accepted"], reply
        assert "accepted at revision" in page.inner_text("#reply")
        assert "secured1" in {z.id for z in client.snapshot().zones}
        page.wait_for_function("fleetConsole.state.zones.zones.some((z) => z.id === 'secured1')",
                               timeout=10_000)
        assert page.console_errors == []
    _, journal = read_journal(db)
    assert journal[-1].revision == reply["revision"]
    assert journal[-1].request_id.startswith("console:alice:")
    rows = len(journal)

    # the twin: a vehicle's credential may not edit; the page says so, nothing changed
    vehicle_console = processes.start(fleet_argv("console", "--port", "0", "--operator", "u1",
                                                 *bus.flags("vehicle.u1")),
                                      tmp_path / "console-vehicle.log")
    with browser_page(tmp_path / "chrome-vehicle") as page:
        page.goto(read_console_url(vehicle_console, 30))
        refused = draw_rectangle(page, "forbidden1", 900, 0)
        assert not refused["accepted"], refused
        assert refused["rejection"]["code"] == "unreachable"
        assert "rejected (unreachable)" in page.inner_text("#reply")
    assert len(read_journal(db)[1]) == rows
    assert "forbidden1" not in {z.id for z in client.snapshot().zones}
