"""A target reached is on disk before it is published (review9 n1; what the sim node's
``_emit`` test showed, now for the one vehicle agent and the kinematic driver): the agent hands
its state to the driver (``VehicleAgent._keep``: ``KeepsAgentState.persist_agent_state``, written
at once) before it puts the ``target_reached`` progress, so a kill between the two never makes a
restarted vehicle fly to a target it already reported. A subscriber on the agent's own session
(called within the put) reads the state file when each event arrives: it already holds that
target. The twin: a state file that cannot be written (its directory is missing) loses no
event: every target is still published and the mission completed.

In process (``tests/test_vehicle_driver.InProcessAgent``), a real router, map service and
planner agent."""

from __future__ import annotations

import json
import threading
from pathlib import Path
from typing import Any

import pytest
import zenoh

from fleet.contract import keys
from fleet.contract import messages as wire
from sim_agents.vehicle.driver import KinematicDriver
from tests.conftest import FRAME, MapServiceRunner, Processes, Router, wait_until
from tests.fleet_fixtures import UavBus, mission, start_planner, uav_bus_fixture
from tests.test_vehicle_driver import STOPS, TIME_SCALE, UAV, InProcessAgent

uav_bus = uav_bus_fixture(UAV)
TARGETS = [f"T{i}" for i in range(1, len(STOPS) - 1)]


def _fly_with_state_file(uav_bus: UavBus, processes: Processes, router: Router,
                         monkeypatch: pytest.MonkeyPatch, tmp_path: Path, state: Path
                         ) -> list[tuple[str | None, Any]]:
    """Fly the mission with ``state`` as the driver's state file; every ``target_reached``
    heard on the agent's session, with the agent's ``targets_done`` read from the state file at
    that moment (None: no readable file)."""
    start_planner(processes, router, uav_bus.fleet, UAV, tmp_path / "planner.log")
    driver = KinematicDriver(FRAME.to_wgs84(*STOPS[0]), time_scale=TIME_SCALE, state_file=state,
                             owner=f"{uav_bus.fleet}/{UAV}")
    agent = InProcessAgent(router, uav_bus.fleet, driver, monkeypatch)
    heard: list[tuple[str | None, Any]] = []
    lock = threading.Lock()

    def on_progress(sample: zenoh.Sample) -> None:
        event = wire.parse_message(sample.payload.to_bytes())
        if not isinstance(event, wire.Progress) or event.event != "target_reached":
            return
        try:
            done = json.loads(state.read_text())["agent"]["targets_done"]
        except (OSError, ValueError, KeyError, TypeError):
            done = None
        with lock:
            heard.append((event.target_id, done))

    subscriber = agent.node.session.declare_subscriber(
        keys.progress(uav_bus.fleet, UAV), on_progress)
    try:
        agent.wait("connected", 10)
        uav_bus.send_mission(mission(uav_bus.fleet, UAV, STOPS, hover_s=0.0, altitude_m=10.0,
                                     speed_m_s=12.0))
        agent.wait("complete", 90)
        wait_until(lambda: len(heard) >= len(TARGETS), 10, "every target_reached heard")
    finally:
        subscriber.undeclare()
        agent.stop()
    with lock:
        return list(heard)


def test_a_target_reached_is_in_the_state_file_when_its_event_arrives(
        uav_bus: UavBus, map_service: MapServiceRunner, processes: Processes, router: Router,
        monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    heard = _fly_with_state_file(uav_bus, processes, router, monkeypatch, tmp_path,
                                 tmp_path / "f1.state.json")
    assert [target for target, _done in heard] == TARGETS
    for target, done in heard:
        assert done is not None and target in done, (target, done)


def test_a_state_file_that_cannot_be_written_still_publishes_every_target(
        uav_bus: UavBus, map_service: MapServiceRunner, processes: Processes, router: Router,
        monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    state = tmp_path / "gone" / "f1.state.json"  # its directory is missing: every write fails
    heard = _fly_with_state_file(uav_bus, processes, router, monkeypatch, tmp_path, state)
    assert [target for target, _done in heard] == TARGETS
    assert all(done is None for _target, done in heard) and not state.exists()
    last = uav_bus.last_telemetry()
    assert last is not None and sorted(last.targets_done) == TARGETS
