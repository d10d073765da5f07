"""The path-trust rule in a real sim vehicle process, below the ACL (the open test router): a path
out of the blue (another mission) is refused with a logged reason, the vehicle keeps its last
valid path and a landed vehicle stays landed; its own planner's paths are flown (valid twin)."""

from __future__ import annotations

import time
from datetime import UTC, datetime
from pathlib import Path

import zenoh

from fleet.contract import keys
from fleet.contract import messages as wire
from tests.conftest import FRAME, MapServiceRunner, Processes, Router, wait_until
from tests.fleet_fixtures import (
    UavBus,
    mission,
    start_planner,
    uav_bus_fixture,
    vehicle_argv,
    wait_ready_line,
)

UAV = "v1"
STOPS = [(0.0, 0.0), (400.0, 0.0), (800.0, 0.0)]


uav_bus = uav_bus_fixture(UAV)


def _forged(fleet: str, mission_id: str) -> bytes:
    points = [FRAME.to_wgs84(0.0, 0.0), FRAME.to_wgs84(0.0, 3000.0)]  # off to the north
    return wire.to_json_bytes(wire.Path(
        fleet=fleet, uav_id=UAV, mission_id=mission_id, mission_revision=99,
        path_revision=2**62, map_revision=0, altitude_m=40, speed_m_s=15,
        legs=[wire.PathLeg(from_target=None, to_target=None, waypoints=points,
                           length_m=3000.0)],
        targets=[], length_m=3000.0, repair=wire.RepairInfo(full_plan=True, compute_ms=1.0),
        planned_at=datetime.now(UTC)))


def test_a_path_out_of_the_blue_is_refused_and_the_own_planners_path_flown(
        uav_bus: UavBus, map_service: MapServiceRunner, processes: Processes, router: Router,
        tmp_path: Path, session: zenoh.Session) -> None:
    fleet = uav_bus.fleet
    start = FRAME.to_wgs84(*STOPS[0])
    vehicle_log = tmp_path / "vehicle.log"
    vehicle = processes.start(vehicle_argv(router, fleet, UAV, "--time-scale", "25", "--start",
                                           f"{start[0]},{start[1]}"), vehicle_log)
    wait_ready_line(vehicle, 20)
    path_key = keys.uav(fleet, UAV, "path")
    # before any mission: nothing to fly, the vehicle stays idle
    session.put(path_key, _forged(fleet, "evil"))
    wait_until(lambda: "refusing path" in vehicle_log.read_text(), 10, "the refusal logged")
    assert "no mission assigned yet" in vehicle_log.read_text()
    uav_bus.send_mission(mission(fleet, UAV, STOPS, hover_s=4.0))
    start_planner(processes, router, fleet, UAV, tmp_path / "planner.log")

    def flying() -> bool:
        t = uav_bus.last_telemetry()
        return t is not None and t.state is not wire.VehicleState.IDLE and t.path_revision > 0

    wait_until(flying, 30, "the vehicle flying its planner's path")
    genuine = uav_bus.last_telemetry()
    assert genuine is not None and genuine.mission_id == "m1"
    session.put(path_key, _forged(fleet, "evil"))  # in flight: another mission
    wait_until(lambda: "assigned mission is 'm1'" in vehicle_log.read_text(), 10,
               "the refusal logged")
    now = uav_bus.last_telemetry()
    assert now is not None and now.mission_id == "m1" and now.path_revision < 2**62
    wait_until(lambda: uav_bus.events("mission_complete"), 60, "mission_complete (valid twin)")
    wait_until(lambda: (t := uav_bus.last_telemetry()) is not None
               and t.state is wire.VehicleState.LANDED, 10, "landed")
    session.put(path_key, _forged(fleet, "evil"))  # landed: it must not take off again
    time.sleep(1.5)
    last = uav_bus.last_telemetry()
    assert last is not None and last.state is wire.VehicleState.LANDED and last.alt_m == 0.0
    assert last.path_revision < 2**62
    assert vehicle_log.read_text().count("refusing path") >= 3
