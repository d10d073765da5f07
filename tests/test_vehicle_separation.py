"""The shared vehicle agent (``fleet.vehicle.agent.VehicleAgent``) flies deconfliction holds
as the sim node does (``fleet.vehicle.separation_hold``): it waits at the start of the held
leg until the hold's wall-clock ``until``, never the autopilot's simulated hover time (the
driver here runs at ``TIME_SCALE`` simulated seconds per wall second: a hover of ``wait_s``
would leave early); a hold on leg 0 keeps it on the ground; the hold survives a restart of the
agent (the driver keeps the agent's state: ``driver.KeepsAgentState``).

In process, a real router and map service, no planner: the test publishes the path itself.
Every check is on the agent's exact track log (``t`` is ``time.monotonic()``), against the
hold's ``until`` on the same clock. The valid twins: a hold whose time has passed is no hold.
"""

from __future__ import annotations

import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import pytest
import zenoh

from fleet.contract import keys
from fleet.contract import messages as wire
from fleet.vehicle.agent import Options, VehicleAgent
from fleet.vehicle.fake import FakeDriver
from tests.conftest import FRAME, MapServiceRunner, Router, wait_until
from tests.fleet_fixtures import UavBus, mission, read_track, uav_bus_fixture
from tests.test_mavsdk_plan import path_through
from tests.test_vehicle_driver import UAV, InProcessAgent

STOPS = [(0.0, 0.0), (150.0, 0.0), (300.0, 0.0)]  # start, T1, final
TIME_SCALE = 4.0

uav_bus = uav_bus_fixture(UAV)


def held_path(fleet: str, leg: int, until_unix: float, wait_s: float) -> wire.Path:
    return path_through(STOPS, {1: wire.Task(type="pass")}).model_copy(update={
        "fleet": fleet, "uav_id": UAV, "mission_id": "m1",
        "holds": [wire.PathHold(leg=leg, wait_s=wait_s,
                                until=datetime.fromtimestamp(until_unix, UTC))]})


def track(tmp_path: Path, name: str = "track.jsonl") -> list[dict[str, Any]]:
    return read_track(tmp_path / name)  # type: ignore[return-value]


def publish(session: zenoh.Session, fleet: str, path: wire.Path) -> None:
    publisher = session.declare_publisher(keys.uav(fleet, UAV, "path"))
    try:
        publisher.put(wire.to_json_bytes(path))
    finally:
        publisher.undeclare()  # type: ignore[no-untyped-call]


def start(router: Router, bus: UavBus, monkeypatch: pytest.MonkeyPatch, driver: FakeDriver,
          track_file: Path) -> InProcessAgent:
    agent = InProcessAgent(router, bus.fleet, driver, monkeypatch, track_file)
    agent.wait("connected", 10)
    return agent


def waiting(bus: UavBus) -> bool:
    t = bus.last_telemetry()
    return t is not None and t.waiting_for_separation


@pytest.mark.parametrize("due", [True, False], ids=["due", "past"])
def test_an_in_flight_hold_waits_until_its_wall_clock_time_not_its_hover_time(
        session: zenoh.Session, uav_bus: UavBus, map_service: MapServiceRunner,
        router: Router, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, due: bool) -> None:
    """Leg 1 waits at T1 until ``until``; its ``wait_s`` flown as hover time at 4x would leave
    after wait_s / 4 wall seconds. Past: the same path, its hold over: it flies through."""
    driver = FakeDriver(FRAME.to_wgs84(*STOPS[0]), time_scale=TIME_SCALE)
    agent = start(router, uav_bus, monkeypatch, driver, tmp_path / "track.jsonl")
    try:
        uav_bus.send_mission(mission(uav_bus.fleet, UAV, STOPS, hover_s=0.0))
        wall, mono = time.time(), time.monotonic()
        hold_s = 14.0 if due else -5.0
        publish(session, uav_bus.fleet, held_path(uav_bus.fleet, 1, wall + hold_s, 12.0))
        until_mono = mono + hold_s
        if due:
            # a machine too slow to arrive before the hold's end cannot see it wait (then the
            # track check below is all there is): no timing assert
            wait_until(lambda: waiting(uav_bus) or time.monotonic() >= until_mono, 60,
                       "waiting for separation at T1")
            t = uav_bus.last_telemetry()
            if time.monotonic() < until_mono - 1.0:
                assert t is not None and t.hold_reason == "waiting for separation"
        agent.wait("complete", 60)
        points = track(tmp_path)
        beyond = [p for p in points if p["xy"][0] > STOPS[1][0] + 1e-6]
        assert beyond, "it never flew on past T1"
        if due:
            assert min(p["t"] for p in beyond) >= until_mono  # not before the hold's time
            assert [s["vertex"] for s in agent.of("separation")] == [1]
        else:
            assert agent.of("separation") == []
            assert not any(t.message.waiting_for_separation
                           for t in uav_bus.snapshot("telemetry"))
        assert [p.target_id for p in uav_bus.events("target_reached")] == ["T1"]
    finally:
        agent.stop()


@pytest.mark.parametrize("due", [True, False], ids=["due", "past"])
def test_a_hold_on_leg_0_delays_the_take_off_until_its_time(
        session: zenoh.Session, uav_bus: UavBus, map_service: MapServiceRunner,
        router: Router, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, due: bool) -> None:
    driver = FakeDriver(FRAME.to_wgs84(*STOPS[0]), time_scale=TIME_SCALE)
    agent = start(router, uav_bus, monkeypatch, driver, tmp_path / "track.jsonl")
    try:
        uav_bus.send_mission(mission(uav_bus.fleet, UAV, STOPS, hover_s=0.0))
        wall, mono = time.time(), time.monotonic()
        hold_s = 6.0 if due else -5.0
        publish(session, uav_bus.fleet, held_path(uav_bus.fleet, 0, wall + hold_s, 6.0))
        if due:
            wait_until(lambda: waiting(uav_bus), 10, "waiting for separation on the ground")
            assert not driver.armed and driver.alt_m == 0.0
        agent.wait("complete", 60)
        up = [p for p in track(tmp_path) if p["alt_m"] > 0.0]
        assert up
        if due:
            assert min(p["t"] for p in up) >= mono + hold_s
            assert agent.of("separation")[0]["on_ground"] is True
        else:
            assert agent.of("separation") == []
    finally:
        agent.stop()


def test_a_restarted_agent_keeps_waiting_for_separation_then_flies_on(
        session: zenoh.Session, uav_bus: UavBus, map_service: MapServiceRunner,
        router: Router, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The agent is stopped while it waits at T1 and a new one started on the same driver
    (the autopilot flew on; it kept the agent's state), with no path re-sent: the new agent
    waits there until the hold's time (no move past T1 before it), then flies on and completes
    the mission (the valid twin)."""
    driver = FakeDriver(FRAME.to_wgs84(*STOPS[0]), time_scale=TIME_SCALE)
    first = start(router, uav_bus, monkeypatch, driver, tmp_path / "track-1.jsonl")
    uav_bus.send_mission(mission(uav_bus.fleet, UAV, STOPS, hover_s=0.0))
    wall, mono = time.time(), time.monotonic()
    hold_s = 30.0
    publish(session, uav_bus.fleet, held_path(uav_bus.fleet, 1, wall + hold_s, 10.0))
    try:
        wait_until(lambda: waiting(uav_bus), 30, "waiting for separation at T1")
    finally:
        first.stop()
    assert driver.restored_agent_state is not None
    assert driver.restored_agent_state["path"]["holds"]
    second = start(router, uav_bus, monkeypatch, driver, tmp_path / "track-2.jsonl")
    try:
        n = len(uav_bus.snapshot("telemetry"))
        wait_until(lambda: len(uav_bus.snapshot("telemetry")) >= n + 5, 20,
                   "5 samples of the restarted agent")
        if time.monotonic() < mono + hold_s - 1.0:  # else too slow to tell: the track says
            assert waiting(uav_bus), "the restart forgot the separation hold"
        second.wait("complete", hold_s + 60)
        points = track(tmp_path, "track-2.jsonl")
        beyond = [p for p in points if p["xy"][0] > STOPS[1][0] + 1e-6]
        assert beyond and min(p["t"] for p in beyond) >= mono + hold_s
        assert second.of("phase")[0]["on"] == "take_over"
    finally:
        second.stop()


def test_an_unusable_kept_state_is_ignored_and_a_usable_one_restores_the_path(
        uav_bus: UavBus) -> None:
    """No bus needed: ``_restore`` alone (a state of another vehicle is ignored, logged; the
    valid twin restores the path as pending)."""
    good = held_path(uav_bus.fleet, 1, time.time() + 60, 10.0)
    for path, restored in ((good.model_copy(update={"uav_id": "other"}), False),
                           (good, True)):
        driver = FakeDriver(FRAME.to_wgs84(*STOPS[0]))
        driver.persist_agent_state({"version": 1, "path": path.model_dump(mode="json"),
                                    "mission_id": "m1", "targets_done": ["T1"],
                                    "completed_mission": None})
        agent = VehicleAgent(uav_bus.session, uav_bus.fleet, UAV, Options(), link=driver)
        agent._restore()
        assert (agent._pending is not None) is restored
        assert agent.targets_done == (["T1"] if restored else [])


@pytest.mark.parametrize("due", [True, False], ids=["due", "past"])
def test_a_hold_on_the_joined_leg_out_of_reach_waits_where_it_is(
        session: zenoh.Session, uav_bus: UavBus, map_service: MapServiceRunner,
        router: Router, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, due: bool) -> None:
    """The vehicle waits at T1 (100, 0) (a first path's hold, far off); a second path starts
    80 m behind it (beyond ``JOIN_FAR_M``) and its leg 0 must wait: it waits where it is (as
    the sim node does), then joins. Past: the same path, its hold over: it joins at once."""
    stops = [(0.0, 0.0), (100.0, 0.0), (150.0, 0.0), (300.0, 0.0)]  # start, T1, T2, final
    driver = FakeDriver(FRAME.to_wgs84(*stops[0]), time_scale=TIME_SCALE)
    agent = start(router, uav_bus, monkeypatch, driver, tmp_path / "track.jsonl")
    try:
        uav_bus.send_mission(mission(uav_bus.fleet, UAV, stops, hover_s=0.0))
        first = path_through(stops, {1: wire.Task(type="pass"), 2: wire.Task(type="pass")}
                             ).model_copy(update={
            "fleet": uav_bus.fleet, "uav_id": UAV, "mission_id": "m1",
            "holds": [wire.PathHold(leg=1, wait_s=600.0,
                                    until=datetime.fromtimestamp(time.time() + 600, UTC))]})
        publish(session, uav_bus.fleet, first)
        wait_until(lambda: waiting(uav_bus), 40, "waiting at T1")
        hold_s = 8.0 if due else -5.0
        wall, mono = time.time(), time.monotonic()
        ll = [FRAME.to_wgs84(*p) for p in [(20.0, 0.0), stops[2], stops[3]]]
        second = first.model_copy(update={
            "path_revision": 2, "targets": first.targets[1:],
            "legs": [wire.PathLeg(from_target=None, to_target="T2", waypoints=[ll[0], ll[1]],
                                  length_m=130.0),
                     wire.PathLeg(from_target="T2", to_target=None, waypoints=[ll[1], ll[2]],
                                  length_m=150.0)],
            "holds": [wire.PathHold(leg=0, wait_s=8.0,
                                    until=datetime.fromtimestamp(wall + hold_s, UTC))]})
        publish(session, uav_bus.fleet, second)
        agent.wait("complete", 60)
        beyond = [p for p in track(tmp_path) if p["xy"][0] > 100.0 + 0.01]
        assert beyond
        if due:
            assert min(p["t"] for p in beyond) >= mono + hold_s
            assert [s["where_it_is"] for s in agent.of("separation")
                    if s["path_revision"] == 2] == [True]
        else:
            assert [s for s in agent.of("separation") if s["path_revision"] == 2] == []
        assert [r["path_revision"] for r in agent.of("repair")] == [2]
    finally:
        agent.stop()
