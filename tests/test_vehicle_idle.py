"""The shared vehicle agent's control loop is event-driven (issue 17: an idle-flying vehicle's
CPU): it wakes for an input, a driver state change a rule reads (mission progress, mode, armed,
in air, connected) and its deadlines, not every 0.1 s, and the map heartbeats (2 Hz) renew the
lease without waking it. In process, ``FakeDriver`` on a long straight path, a real router and
map service, no planner.

Counted, not timed: the loop's wake-ups against the telemetry samples it published meanwhile
(5 Hz: the clock of the count). While it flies with nothing ahead it wakes less often than it
publishes (the old loop woke at 10 Hz plus every heartbeat: twice as often as it published).
The valid twin: an input still acts at once (a zone added across the route ahead is held
before, and the vehicle never enters it).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import zenoh
from shapely.geometry import Point

from fleet.contract import messages as wire
from fleet.services.map_client import MapClient
from fleet.vehicle import rules
from fleet.vehicle.fake import FakeDriver
from tests.conftest import FRAME, MapServiceRunner, Router, square_zone, wait_until
from tests.fleet_fixtures import (
    UavBus,
    mission,
    never_enters,
    read_track,
    uav_bus_fixture,
    zone_polygon,
)
from tests.test_mavsdk_plan import path_through
from tests.test_vehicle_driver import UAV, InProcessAgent
from tests.test_vehicle_separation import publish

STOPS = [(0.0, 0.0), (1500.0, 0.0)]

uav_bus = uav_bus_fixture(UAV)


def flying_straight(session: zenoh.Session, uav_bus: UavBus, router: Router, tmp_path: Path,
                    monkeypatch: pytest.MonkeyPatch) -> tuple[FakeDriver, InProcessAgent]:
    """The shared agent in process on a ``FakeDriver``, flying ``STOPS`` at 10 m (no landing),
    en route past x = 50 m; its track log in ``tmp_path / "track.jsonl"``. The caller stops
    the agent (stopped here if it never got going)."""
    driver = FakeDriver(FRAME.to_wgs84(*STOPS[0]))
    agent = InProcessAgent(router, uav_bus.fleet, driver, monkeypatch, tmp_path / "track.jsonl")
    try:
        agent.wait("connected", 10)
        uav_bus.send_mission(mission(uav_bus.fleet, UAV, [STOPS[0], STOPS[1], STOPS[1]],
                                     hover_s=0.0))
        path = path_through(STOPS, {}, lands=False).model_copy(update={
            "fleet": uav_bus.fleet, "uav_id": UAV, "mission_id": "m1", "altitude_m": 10.0})
        publish(session, uav_bus.fleet, path)
        agent.wait("started", 30)
        wait_until(lambda: driver.xy[0] > 50.0, 30, "en route")
    except BaseException:
        agent.stop()
        raise
    return driver, agent


def wakeups_over_25_samples(node: Any, uav_bus: UavBus) -> tuple[int, int]:
    """The agent's wake-ups while its vehicle publishes 25 more telemetry samples (waited
    for), and the samples counted."""
    woke, told = node.wakeups, len(uav_bus.snapshot("telemetry"))
    wait_until(lambda: len(uav_bus.snapshot("telemetry")) >= told + 25, 30,
               "25 telemetry samples")
    return node.wakeups - woke, len(uav_bus.snapshot("telemetry")) - told


def test_an_idle_flying_agent_wakes_for_events_not_on_a_timer(
        session: zenoh.Session, uav_bus: UavBus, map_service: MapServiceRunner,
        map_client: MapClient, router: Router, tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch) -> None:
    driver, agent = flying_straight(session, uav_bus, router, tmp_path, monkeypatch)
    try:
        node = agent.node
        wakeups, samples = wakeups_over_25_samples(node, uav_bus)
        assert wakeups < samples, f"{wakeups} wake-ups for {samples} samples"
        # the valid twin: an input acts at once
        x = driver.xy[0]
        zone = square_zone("Z1", east_m=x + 250.0, north_m=0.0, side_m=40.0)
        assert map_client.add(zone).accepted
        hold = agent.wait("hold", 10)
        assert "Z1" in hold["reason"]
        wait_until(lambda: driver.mode == "HOLD" and driver.velocity == (0.0, 0.0, 0.0), 30,
                   "holding")
        poly = zone_polygon(zone)
        assert not poly.contains(Point(driver.xy))
    finally:
        agent.stop()
    track = [(float(p["xy"][0]), float(p["xy"][1]))  # type: ignore[index]
             for p in read_track(tmp_path / "track.jsonl")]
    never_enters(track, poly)  # exact: the straight stretches between the logged points


def test_a_vehicle_standing_at_its_hold_point_wakes_for_events_not_at_10_hz(
        session: zenoh.Session, uav_bus: UavBus, map_service: MapServiceRunner,
        map_client: MapClient, router: Router, tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch) -> None:
    """Issue 17, session 10: a held vehicle re-decided its hold at every wake and every
    0.1 s (POLL_S) while it stood (2.4 % of a core in bench_vehicle_idle --state holding, the
    flying one 0.8 %; after the edits of a 50-UAV run most vehicles hold). Standing held, it
    now wakes for events and the 1 s recheck: fewer wake-ups than telemetry samples (5 Hz),
    where the 10 Hz poll gave twice as many. The valid twin: the zone removed, it flies on at
    once (the route is clear again)."""
    driver, agent = flying_straight(session, uav_bus, router, tmp_path, monkeypatch)
    try:
        node = agent.node
        zone = square_zone("Z1", east_m=driver.xy[0] + 250.0, north_m=0.0, side_m=40.0)
        assert map_client.add(zone).accepted
        agent.wait("hold", 10)
        wait_until(lambda: (t := uav_bus.last_telemetry()) is not None
                   and t.state is wire.VehicleState.HOLDING, 60, "standing held")
        held_x = driver.xy[0]
        wakeups, samples = wakeups_over_25_samples(node, uav_bus)
        assert wakeups < samples, f"{wakeups} wake-ups for {samples} samples, standing held"
        assert driver.xy[0] == pytest.approx(held_x)  # it stood all along
        # the valid twin: the zone removed, the route is clear: it flies on
        assert map_client.remove("Z1").accepted
        agent.wait("resumed", 10)
        wait_until(lambda: driver.xy[0] > held_x + 20.0, 30, "flying on")
    finally:
        agent.stop()
    track = [(float(p["xy"][0]), float(p["xy"][1]))  # type: ignore[index]
             for p in read_track(tmp_path / "track.jsonl")]
    assert max(x for x, _y in track) > held_x + 20.0


def test_a_map_change_converts_only_the_zones_it_changed(
        session: zenoh.Session, uav_bus: UavBus, map_service: MapServiceRunner,
        map_client: MapClient, router: Router, tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch) -> None:
    """Issue 17, session 10: the shared agent converted every zone of the map again on each
    map change (``zone_view`` without its ``ZoneCache``, which only the deleted sim node
    passed): 24 ms per change and vehicle at 184 zones, 50 vehicles per edit. Now a zone added
    is the one conversion; the valid twin: a zone replaced by another shape is converted again
    and the vehicle's view has the new shape exactly."""
    calls: list[str] = []
    real = rules.known_zone

    def counting(z: wire.Zone, *args: Any) -> rules.Zone | None:
        calls.append(z.id)
        return real(z, *args)
    monkeypatch.setattr(rules, "known_zone", counting)
    _driver, agent = flying_straight(session, uav_bus, router, tmp_path, monkeypatch)
    try:
        node = agent.node
        for k in range(5):  # aside, 500 m north of the route: nothing is held for them
            reply = map_client.add(square_zone(f"A{k}", east_m=200.0 * k, north_m=500.0,
                                               side_m=40.0))
            assert reply.accepted
        wait_until(lambda: node._map_revision >= reply.revision, 10, "the five zones heard")
        calls.clear()
        reply = map_client.add(square_zone("A5", east_m=1000.0, north_m=500.0, side_m=40.0))
        assert reply.accepted
        wait_until(lambda: node._map_revision >= reply.revision, 10, "A5 heard")
        assert calls == ["A5"]
        bigger = square_zone("A2", east_m=400.0, north_m=500.0, side_m=60.0)
        reply = map_client.replace(bigger)
        assert reply.accepted
        wait_until(lambda: node._map_revision >= reply.revision, 10, "A2 replaced")
        assert calls == ["A5", "A2"]
        seen = next(z for z in node._zones if z.id == "A2")
        assert seen.shape.equals_exact(zone_polygon(bigger), 1e-6)
        assert not seen.shape.equals_exact(zone_polygon(square_zone("A2", east_m=400.0,
                                                                    north_m=500.0,
                                                                    side_m=40.0)), 1e-6)
    finally:
        agent.stop()
