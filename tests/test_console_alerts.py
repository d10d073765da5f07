"""The console's alerts and state labels in a real Chromium: a real router, map service and
``fleet console`` (each its own process); the test publishes on the bus what vehicles and the
coordinator publish (contract messages on their keys), so each case is set up exactly.

- a UAV inside an active zone, in its band: an incursion alert, its marker marked; the twins (the
  same spot above the band, a spot outside) raise none
- a vehicle whose map lease expired: a lease alert of its own, the lease and the hold reason in
  its panel; the twin (fresh lease) raises none
- the labels: flying, holding, landed, lost-link (telemetry older than 3 s)
- the coordinator's allocation in the UAV's panel
- a validity window typed into the form: the zone the map service holds has that window
- an ED-269 file dropped on the map: imported (a broken file dropped: refused, nothing changed)
- the marker's heading (the arrow turned to the velocity) and a repair's highlighted leg,
  which fades after 8 s while the path stays
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any, Literal

import pytest
import zenoh

from fleet.contract import keys
from fleet.contract import messages as wire
from fleet.contract.zone_formats import ed269_document
from fleet.services.map_client import MapClient
from tests.conftest import FRAME, MapServiceRunner, Processes, Router, square_zone
from tests.test_console_support import (
    BusPublisher,
    browser_page,
    click_lonlat,
    require_chromium,
    start_console,
)

Lease = Literal["fresh", "expired"]
LEASE_REASON = "map lease expired: no map heartbeat for 3.0 s"
#: uav -> (east, north, altitude, state, map lease, hold reason); published every 0.3 s
LIVE: dict[str, tuple[float, float, float, wire.VehicleState, Lease, str]] = {
    "in1": (10.0, 20.0, 40.0, wire.VehicleState.EN_ROUTE, "fresh", ""),
    "high1": (10.0, 20.0, 150.0, wire.VehicleState.EN_ROUTE, "fresh", ""),  # above the band
    "out1": (300.0, 20.0, 40.0, wire.VehicleState.EN_ROUTE, "fresh", ""),
    "hold1": (600.0, 0.0, 40.0, wire.VehicleState.HOLDING, "expired", LEASE_REASON),
    "land1": (900.0, 0.0, 0.0, wire.VehicleState.LANDED, "fresh", ""),
}


#: velocities (east, north, up) m/s; the others are at rest (no heading: the arrow points east)
VELOCITY = {"out1": (0.0, 5.0, 0.0), "high1": (5.0, -5.0, 0.0)}
#: the arrow glyph points east: rotated by heading - 90 degrees
ROTATION = {"out1": "rotate(-90deg)", "high1": "rotate(45deg)", "land1": "rotate(0deg)"}


class Vehicles(BusPublisher):
    """Publishes every UAV of ``LIVE`` (as its vehicle agent would), fresh, until closed; and
    one sample of ``lost1`` 10 s old."""

    def __init__(self, session: zenoh.Session, fleet: str) -> None:
        super().__init__()
        self.session, self.fleet = session, fleet
        self.seq = 0

    def sample(self, uav: str, east: float, north: float, alt: float, state: wire.VehicleState,
               lease: Lease, reason: str, at: datetime) -> wire.Telemetry:
        return wire.Telemetry(fleet=self.fleet, uav_id=uav, seq=self.seq, time=at,
                              position=FRAME.to_wgs84(east, north), alt_m=alt,
                              velocity_m_s=VELOCITY.get(uav, (0.0, 0.0, 0.0)), state=state,
                              map_lease=lease,
                              hold_reason=reason)

    def put(self, t: wire.Telemetry) -> None:
        self.session.put(keys.uav(self.fleet, t.uav_id, "telemetry"), wire.to_json_bytes(t))

    def publish(self) -> None:
        self.seq += 1
        now = datetime.now(UTC)
        for uav, case in LIVE.items():
            if self.seq <= 3 and uav == "hold1":  # flying first: then it starts holding
                case = (*case[:3], wire.VehicleState.EN_ROUTE, "fresh", "")
            self.put(self.sample(uav, *case, at=now))
        if self.seq % 5 == 1:
            self.put(self.sample("lost1", 1200.0, 0.0, 40.0, wire.VehicleState.EN_ROUTE,
                                 "fresh", "", now - timedelta(seconds=10)))


@pytest.fixture
def console_url(router: Router, fleet_name: str, map_service: MapServiceRunner,
                map_client: MapClient, processes: Processes, tmp_path: Path) -> str:
    require_chromium()
    assert map_client.add(square_zone("Z1", upper={"value": 100.0})).accepted  # 0-100 m
    return start_console(processes, router, fleet_name, tmp_path / "console.log")


@pytest.fixture
def vehicles(session: zenoh.Session, fleet_name: str) -> Iterator[Vehicles]:
    with Vehicles(session, fleet_name) as v:
        yield v


def alerts(page: Any) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = page.evaluate("fleetConsole.state.alerts")
    return out


def label(page: Any, uav: str) -> str:
    text: str = page.inner_text(f"#uavs tr[data-uav={uav}] td.state")
    return text


def test_alerts_labels_and_the_panel_in_the_browser(
        console_url: str, vehicles: Vehicles, session: zenoh.Session, fleet_name: str,
        map_client: MapClient, tmp_path: Path) -> None:
    with browser_page(tmp_path / "chrome") as page:
        page.goto(console_url)
        page.wait_for_function("fleetConsole.state.area && fleetConsole.state.zones.zones"
                               ".some((z) => z.id === 'Z1') && ['in1', 'high1', 'out1', "
                               "'hold1', 'land1', 'lost1'].every((u) => "
                               "fleetConsole.state.uavs[u] && fleetConsole.state.uavs[u]"
                               ".telemetry)", timeout=30_000)
        # --- incursion: in1 only (high1 is above the band, out1 outside) -----------------
        page.wait_for_selector("#alerts li[data-kind=incursion]", timeout=10_000)
        incursions = [a for a in alerts(page) if a["kind"] == "incursion"]
        assert [a["text"] for a in incursions] == ["in1 inside active zone Z1 at 40 m"]
        uavs = page.evaluate("fleetConsole.state.uavs")
        assert uavs["in1"]["inside"] == ["Z1"]
        assert uavs["high1"]["inside"] == uavs["out1"]["inside"] == []
        assert "in1 inside active zone Z1" in page.inner_text("#alerts")
        assert page.locator(".uav-marker.incursion").count() == 1
        assert page.locator(".uav-marker.incursion[data-uav=in1]").count() == 1

        # --- the map lease: its own alert, and the lease and the reason in the panel -------
        page.wait_for_selector("#alerts li[data-kind=lease]", timeout=10_000)
        leases = [a for a in alerts(page) if a["kind"] == "lease"]
        assert [(a["uav"], a["level"]) for a in leases] == [("hold1", "error")]
        assert "hold1: map lease expired" in page.inner_text("#alerts li[data-kind=lease]")
        holding = [a["text"] for a in alerts(page) if a["kind"] == "holding"]
        assert holding == [f"hold1 is holding: {LEASE_REASON}"]
        page.click("#uavs tr[data-uav=hold1]")
        page.wait_for_function("document.querySelector('#uav-panel').innerText"
                               ".includes('hold1')", timeout=5_000)  # the panel is drawn
        panel = page.inner_text("#uav-panel")
        assert "map lease expired" in panel and f"hold: {LEASE_REASON}" in panel
        page.click("#uavs tr[data-uav=out1]")  # the twin: a fresh lease, no hold
        panel = page.inner_text("#uav-panel")
        assert "map lease fresh" in panel and "hold:" not in panel

        # --- the state labels (table and marker) ---------------------------------------
        expected = {"in1": "flying", "high1": "flying", "out1": "flying", "hold1": "holding",
                    "land1": "landed", "lost1": "lost-link"}
        page.wait_for_function("(want) => Object.entries(want).every(([u, s]) => { const r ="
                               " document.querySelector(`#uavs tr[data-uav=${u}] td.state`);"
                               " return r && r.textContent === s; })", arg=expected,
                               timeout=10_000)
        for uav, state in expected.items():
            assert label(page, uav) == state
            classes = page.get_attribute(f".uav-marker[data-uav={uav}]", "class") or ""
            assert state in classes.split(), (uav, classes)

        # --- the heading: the arrow turned to the velocity (compass: 0 north, 90 east) -----
        for uav, rotation in ROTATION.items():
            transform = page.evaluate("(u) => document.querySelector(`.uav-marker[data-uav=${u}]"
                                      " .uav-icon`).style.transform", uav)
            assert transform == rotation, (uav, transform)

        # --- the coordinator's allocation in the panel ---------------------------------
        status = wire.CoordinatorStatus(
            fleet=fleet_name, revision=1, updated_at=datetime.now(UTC),
            uavs=[wire.UavAllocation(uav_id="out1", state="flying", targets=["T1", "T2"])])
        session.put(keys.coordinator_allocation(fleet_name), wire.to_json_bytes(status))
        page.wait_for_function("fleetConsole.state.uavs.out1.allocation !== null",
                               timeout=10_000)
        page.wait_for_function("document.querySelector('#uav-panel').textContent"
                               ".includes('allocation: flying, targets T1 T2')", timeout=5_000)
        page.click("#uavs tr[data-uav=in1]")  # the twin: no allocation for in1
        assert "allocation: –" in page.inner_text("#uav-panel")

        # --- a validity window typed into the form -------------------------------------
        start = (datetime.now(UTC) + timedelta(hours=1)).replace(microsecond=0)
        end = start + timedelta(hours=2)
        page.fill("#zone-id", "timed1")
        page.fill("#zone-start", start.isoformat().replace("+00:00", "Z"))
        page.fill("#zone-end", end.isoformat().replace("+00:00", "Z"))
        page.click("[data-tool=rect]")
        lon, lat = FRAME.to_wgs84(0, 1600)
        page.evaluate("([lat, lon]) => fleetConsole.map.setView([lat, lon], 15)", [lat, lon])
        click_lonlat(page, *FRAME.to_wgs84(-50, 1450))
        click_lonlat(page, *FRAME.to_wgs84(50, 1550))
        page.wait_for_function("fleetConsole.replies.length > 0", timeout=10_000)
        reply = page.evaluate("fleetConsole.replies[0]")
        assert reply["accepted"], reply
        timed = next(z for z in map_client.snapshot().zones if z.id == "timed1")
        assert timed.validity is not None
        assert (timed.validity.start, timed.validity.end) == (start, end)
        page.wait_for_selector("#zones li.future[data-zone=timed1]", timeout=5_000)
        assert "starts in" in page.inner_text("#zones li[data-zone=timed1]")
        # the twin: a window the service refuses (it ends before it starts), nothing changed
        revision = map_client.status().revision
        page.fill("#zone-id", "timed2")
        page.fill("#zone-start", end.isoformat())
        page.fill("#zone-end", start.isoformat())
        page.click("[data-tool=rect]")
        click_lonlat(page, *FRAME.to_wgs84(-50, 1650))
        click_lonlat(page, *FRAME.to_wgs84(50, 1750))
        page.wait_for_function("fleetConsole.replies.length > 1", timeout=10_000)
        refused = page.evaluate("fleetConsole.replies[1]")
        assert not refused["accepted"] and refused["rejection"]["code"] == "bad_validity"
        assert "validity end is not after its start" in page.inner_text("#reply")
        assert map_client.status().revision == revision
        assert "timed2" not in {z.id for z in map_client.snapshot().zones}

        # --- files dropped on the map: a broken one is refused, an ED-269 one imported ---
        def drop(name: str, text: str) -> None:
            page.evaluate("([name, text]) => { const dt = new DataTransfer();"
                          " dt.items.add(new File([text], name, {type: 'application/json'}));"
                          " document.querySelector('#map').dispatchEvent(new DragEvent('drop',"
                          " {dataTransfer: dt, bubbles: true, cancelable: true})); }",
                          [name, text])

        drop("broken.json", '{"title": "UAS zones", "features": [')
        page.wait_for_function("fleetConsole.replies.length > 2", timeout=10_000)
        broken = page.evaluate("fleetConsole.replies[2]")
        assert not broken["accepted"] and broken["rejection"]["code"] == "malformed"
        assert map_client.status().revision == revision
        ed269 = square_zone("ed1", -400, 1600, 100, upper={"value": 120.0})
        drop("zones-ed269.json", json.dumps(ed269_document([ed269])))
        page.wait_for_function("fleetConsole.replies.length > 3", timeout=10_000)
        imported = page.evaluate("fleetConsole.replies[3]")
        assert imported["accepted"] and imported["imported"]["format"] == "ed269", imported
        held = next(z for z in map_client.snapshot().zones if z.id == "ed1")
        assert held.geometry == ed269.geometry and held.upper.value == 120.0
        assert "1 zones, ed269" in page.inner_text("#reply")

        # --- a repaired path: its recomputed leg highlighted, then faded after 8 s -------
        legs = [wire.PathLeg(from_target=None, to_target="T1", length_m=100.0,
                             waypoints=[FRAME.to_wgs84(300, 20), FRAME.to_wgs84(300, 120)]),
                wire.PathLeg(from_target="T1", to_target=None, length_m=100.0,
                             waypoints=[FRAME.to_wgs84(300, 120), FRAME.to_wgs84(300, 220)])]
        repaired = wire.Path(
            fleet=fleet_name, uav_id="out1", mission_id="m", mission_revision=1,
            path_revision=2, map_revision=1, altitude_m=40.0, speed_m_s=5.0, legs=legs,
            targets=[wire.MissionTarget(id="T1", position=FRAME.to_wgs84(300, 120))],
            length_m=200.0, planned_at=datetime.now(UTC),
            repair=wire.RepairInfo(full_plan=False, kept=[0], recomputed=[1], compute_ms=2.0))
        session.put(keys.uav(fleet_name, "out1", "path"), wire.to_json_bytes(repaired))
        page.wait_for_function("document.querySelectorAll('path.leg-recomputed').length === 1",
                               timeout=5_000)
        assert page.locator("path.leg-kept").count() == 1
        page.wait_for_function("document.querySelectorAll('path.leg-recomputed').length === 0"
                               " && document.querySelectorAll('path.leg-kept').length === 0",
                               timeout=15_000)
        assert page.locator("path.leg").count() == 2  # the path stays, plain
        assert page.console_errors == []
