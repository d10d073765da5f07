"""The console draws every UAV's 4-D intent and its conflict/resolution status.

Without a browser (as tests/test_console_state.py): the model keeps the newest intent per UAV,
its hovers, raises a ``separation`` alert for conflicts left (error) or a ``hold`` (warning),
none for a clear or resolved one; the replay places a recorded intent at its path's time.
In a real Chromium (as tests/test_console_alerts.py: a real router, map service and
``fleet console``, the test publishing on the bus what planners publish): one dashed line per
UAV through exactly the intent's vertices, coloured by status, the hover rings, and the panel's
separation line.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import pytest
import zenoh

from fleet.console.replay import ReplaySource, load_run
from fleet.console.state import ConsoleState
from fleet.contract import keys
from fleet.contract import messages as wire
from fleet.services.map_client import MapClient
from tests.conftest import FRAME, MapServiceRunner, Processes, Router
from tests.test_console_state import T0, path, telemetry, write_run
from tests.test_console_support import BusPublisher, browser_page, require_chromium, start_console


def intent(uav: str, rev: int, fleet: str = "f", method: str = "none",
           against: tuple[str, ...] = (), remaining: tuple[str, ...] = (),
           y: float = 0.0, hover_s: float = 0.0, t0: datetime = T0) -> wire.Intent:
    """East along ``y`` from x = 0 to 400 at 50 m (climb 10 s, 40 s cruise), hovering
    ``hover_s`` at the start first."""
    verts = [(0.0, y, 0.0, 0.0), (0.0, y, 50.0, 10.0)]
    if hover_s:
        verts.append((0.0, y, 50.0, 10.0 + hover_s))
    verts += [(400.0, y, 50.0, verts[-1][3] + 40.0), (400.0, y, 0.0, verts[-1][3] + 50.0)]
    return wire.Intent(
        fleet=fleet, uav_id=uav, mission_id=f"m-{uav}", path_revision=rev, map_revision=1,
        priority=0, t0=t0,
        vertices=[(*FRAME.to_wgs84(x, yy), z, t) for x, yy, z, t in verts],
        minima=wire.SeparationMinima(),
        resolution=wire.IntentResolution(method=method, against=list(against),  # type: ignore[arg-type]
                                         remaining=list(remaining),
                                         delay_s=hover_s))


def test_the_newest_intent_is_kept_with_its_hovers_and_status() -> None:
    state = ConsoleState(clock=lambda: 100.0)
    state.on_intent(intent("u2", 5, method="hold", against=("u1",), hover_s=120.0))
    state.on_intent(intent("u2", 4))  # older: ignored
    got = state.full()["uavs"]["u2"]["intent"]
    assert got["path_revision"] == 5
    assert got["resolution"] == {"method": "hold", "against": ["u1"], "remaining": [],
                                 "delay_s": 120.0, "extra_s": 0.0}
    lon, lat = FRAME.to_wgs84(0.0, 0.0)
    assert got["holds"] == [[lon, lat, 120.0]]  # the climb is no hover
    assert [v[3] for v in got["vertices"]] == [0.0, 10.0, 130.0, 170.0, 180.0]
    assert [(a["kind"], a["level"]) for a in state.full()["alerts"]] == [("separation",
                                                                          "warning")]


def test_conflicts_left_raise_a_separation_error_and_a_clear_intent_none() -> None:
    state = ConsoleState(clock=lambda: 100.0)
    state.on_intent(intent("u1", 1))  # clear
    state.on_intent(intent("u3", 1, method="level", against=("u1",)))  # resolved: no alert
    assert state.full()["alerts"] == []
    state.on_intent(intent("u2", 2, method="unresolved", against=("u1",), remaining=("u1",)))
    (alert,) = state.full()["alerts"]
    assert alert["kind"] == "separation" and alert["level"] == "error"
    assert alert["uav"] == "u2" and "u1" in alert["text"] and "unresolved" in alert["text"]
    update = state.take_update()
    assert update is not None and sorted(update["uavs"]) == ["u1", "u2", "u3"]


def test_telemetry_says_when_a_uav_waits_for_separation() -> None:
    state = ConsoleState(clock=lambda: 100.0)
    waiting = telemetry("u1", 1, T0, (0, 0), wire.VehicleState.HOLDING).model_copy(
        update={"waiting_for_separation": True})
    state.on_telemetry(waiting)
    assert state.full()["uavs"]["u1"]["telemetry"]["waiting_for_separation"] is True
    state.on_telemetry(telemetry("u1", 2, T0 + timedelta(seconds=1), (0, 0)))
    assert state.full()["uavs"]["u1"]["telemetry"]["waiting_for_separation"] is False


def test_replay_shows_a_recorded_intent_from_its_paths_time(tmp_path: Path) -> None:
    write_run(tmp_path / "run")
    planned = T0 + timedelta(seconds=5)
    # held on the ground for 60 s: the intent's t0 is later than the path it goes with
    held = intent("u1", 3, method="ground_wait", against=("u0",), t0=T0 + timedelta(seconds=65))
    (tmp_path / "run" / "paths.jsonl").write_text(json.dumps(
        {"t": 5, "msg": path("u1", 3, planned, []).model_dump(mode="json")}) + "\n")
    (tmp_path / "run" / "intents.jsonl").write_text(json.dumps(
        {"t": 5, "msg": held.model_dump(mode="json")}) + "\n")
    source = ReplaySource(load_run(tmp_path / "run"))
    before = source.handle({"type": "seek", "t": (planned - timedelta(seconds=1)).timestamp()})
    assert before is not None and before["uavs"]["u1"]["intent"] is None
    after = source.handle({"type": "seek", "t": (planned + timedelta(seconds=1)).timestamp()})
    assert after is not None
    assert after["uavs"]["u1"]["intent"]["resolution"]["method"] == "ground_wait"


# --- in the browser ------------------------------------------------------------------------

class Planners(BusPublisher):
    """Publishes the intents of three planners (as ``uav/<id>/intent``) until closed."""

    def __init__(self, session: zenoh.Session, fleet: str) -> None:
        super().__init__()
        self.session, self.fleet = session, fleet
        now = datetime.now(UTC)
        self.intents = {
            "uav1": intent("uav1", 1, fleet, t0=now),
            "uav2": intent("uav2", 2, fleet, "hold", ("uav1",), y=10.0, hover_s=60.0, t0=now),
            "uav3": intent("uav3", 3, fleet, "unresolved", ("uav1",), ("uav1",), y=-10.0,
                           t0=now),
            "other": intent("other", 1, "elsewhere", t0=now),  # another fleet's: not drawn
        }

    def publish(self) -> None:
        for uav, i in self.intents.items():
            self.session.put(keys.intent(self.fleet, uav), wire.to_json_bytes(i))


@pytest.fixture
def console_url(router: Router, fleet_name: str, map_service: MapServiceRunner,
                map_client: MapClient, processes: Processes, tmp_path: Path) -> str:
    require_chromium()
    return start_console(processes, router, fleet_name, tmp_path / "console.log")


@pytest.fixture
def planners(session: zenoh.Session, fleet_name: str) -> Iterator[Planners]:
    with Planners(session, fleet_name) as p:
        yield p


def drawn(page: Any, uav: str) -> dict[str, Any]:
    out: dict[str, Any] = page.evaluate(
        "(u) => { const g = fleetConsole.intents[u]; if (!g) return null; const ls = "
        "g.group.getLayers(); return { status: g.status, line: ls[0].getLatLngs().map((p) => "
        "[p.lng, p.lat]), rings: ls.slice(1).map((c) => [c.getLatLng().lng, c.getLatLng()."
        "lat]) }; }", uav)
    return out


def test_intents_drawn_per_uav_with_their_resolution_in_the_browser(
        console_url: str, planners: Planners, tmp_path: Path) -> None:
    with browser_page(tmp_path / "chrome") as page:
        page.goto(console_url)
        page.wait_for_function("['uav1', 'uav2', 'uav3'].every((u) => fleetConsole.intents[u])"
                               " && document.querySelectorAll('path.intent').length === 3",
                               timeout=30_000)
        for uav in ("uav1", "uav2", "uav3"):
            got, sent = drawn(page, uav), planners.intents[uav]
            # the line goes through exactly the intent's vertices (lon, lat), in order
            assert got["line"] == [[v[0], v[1]] for v in sent.vertices]
        assert drawn(page, "uav1")["status"] == "clear" and drawn(page, "uav1")["rings"] == []
        assert drawn(page, "uav2")["status"] == "resolved"
        assert drawn(page, "uav2")["rings"] == [list(FRAME.to_wgs84(0.0, 10.0))]  # its hover
        assert drawn(page, "uav3")["status"] == "unresolved"
        assert page.locator("path.intent-unresolved").count() == 1
        assert page.locator("path.intent-resolved").count() == 1
        assert page.evaluate("'other' in fleetConsole.state.uavs") is False
        # the conflict/resolution status: the alert and the panel
        page.wait_for_selector("#alerts li[data-kind=separation]", timeout=10_000)
        page.click("#uavs tr[data-uav=uav3]")
        assert "conflict with uav1, unresolved with uav1" in page.inner_text(
            "#uav-panel .separation")
        page.click("#uavs tr[data-uav=uav2]")
        assert page.inner_text("#uav-panel .separation") == \
            "conflict with uav1, resolved by hold, waits 60 s"
        page.click("#uavs tr[data-uav=uav1]")
        assert page.inner_text("#uav-panel .separation") == "no conflict"
        assert page.console_errors == []


def test_an_alert_in_a_page_s_full_state_and_in_the_next_update_has_one_seq() -> None:
    """CI of lead10 (Dec 2026): a page opened while an alert was still to be broadcast got it
    twice, in its full state and again in the next update (two lease alerts for one UAV in
    test_alerts_labels_and_the_panel_in_the_browser). Alerts carry an increasing ``seq``, and
    console.js adds from an update only the alerts above the highest it has."""
    state = ConsoleState(clock=lambda: 100.0)
    state.on_intent(intent("u2", 2, method="unresolved", against=("u1",), remaining=("u1",)))
    full = state.full()  # a page opens now
    update = state.take_update()  # the broadcast that follows
    assert update is not None
    (in_full,), (in_update,) = full["alerts"], update["alerts"]
    assert in_update["seq"] == in_full["seq"]  # the page drops it
    # the valid twin: a later alert has a higher seq, so the page adds it
    state.on_intent(intent("u3", 3, method="unresolved", against=("u1",), remaining=("u1",)))
    later = state.take_update()
    assert later is not None
    (new_alert,) = later["alerts"]
    assert new_alert["seq"] > in_full["seq"]
