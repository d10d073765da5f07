"""A restarted sim vehicle keeps its separation hold (the holds are in its state file).

A real vehicle process flies a path whose leg 1 must wait (``Path.holds``) until a wall-clock
instant; while it waits it is killed (SIGKILL) and started again from its state file, with no
path re-sent: it must still wait there, then fly on once the hold is over (the valid twin) and
complete the mission.
"""

from __future__ import annotations

import math
from datetime import timedelta
from pathlib import Path

import zenoh
from shapely.geometry import Point

from fleet.contract import keys
from fleet.contract import messages as wire
from tests.conftest import FRAME, MapServiceRunner, Processes, Router, wait_until
from tests.fleet_fixtures import (
    UavBus,
    local,
    mission,
    uav_bus_fixture,
    vehicle_argv,
    wait_ready_line,
)
from tests.test_mavsdk_plan import path_through

UAV = "h1"
STOPS = [(0.0, 0.0), (200.0, 0.0), (400.0, 0.0)]  # start, T1, final
HOLD_S = 45.0

uav_bus = uav_bus_fixture(UAV)


def start_vehicle(processes: Processes, router: Router, fleet: str, tmp_path: Path,
                  name: str):  # type: ignore[no-untyped-def]
    lon, lat = FRAME.to_wgs84(*STOPS[0])
    proc = processes.start(vehicle_argv(router, fleet, UAV, "--time-scale", "20", "--start",
                                        f"{lon},{lat}", "--state-file",
                                        str(tmp_path / "vehicle.state")),
                           tmp_path / f"{name}.log")
    wait_ready_line(proc, 30)
    return proc


def waiting(bus: UavBus) -> bool:
    t = bus.last_telemetry()
    return (t is not None and t.waiting_for_separation
            and math.hypot(t.velocity_m_s[0], t.velocity_m_s[1]) == 0.0)


def test_a_restarted_vehicle_keeps_its_separation_hold(
        session: zenoh.Session, uav_bus: UavBus, map_service: MapServiceRunner,
        processes: Processes, router: Router, tmp_path: Path) -> None:
    fleet = uav_bus.fleet
    first = start_vehicle(processes, router, fleet, tmp_path, "vehicle-1")
    uav_bus.send_mission(mission(fleet, UAV, STOPS, hover_s=0.0))
    until = wire.utc_now() + timedelta(seconds=HOLD_S)
    path = path_through(STOPS, {1: wire.Task(type="pass")}).model_copy(update={
        "fleet": fleet, "uav_id": UAV, "mission_id": "m1",
        "holds": [wire.PathHold(leg=1, wait_s=HOLD_S, until=until)]})
    publisher = session.declare_publisher(keys.uav(fleet, UAV, "path"))
    try:
        publisher.put(wire.to_json_bytes(path))
        wait_until(lambda: waiting(uav_bus), 30, "waiting for separation at leg 1")
        held = uav_bus.last_telemetry()
        assert held is not None and held.targets_done == ["T1"]
        at = Point(local(held.position))
        assert at.distance(Point(STOPS[1])) < 1e-3  # at the start of leg 1
        first.kill()  # SIGKILL, by PID, while it waits
        first.wait(10)
        n = len(uav_bus.snapshot("telemetry"))
        start_vehicle(processes, router, fleet, tmp_path, "vehicle-2")  # no path re-sent
        wait_until(lambda: len(uav_bus.snapshot("telemetry")) >= n + 5, 30,
                   "5 samples of the restarted vehicle")
        assert wire.utc_now() < until, "too slow to tell: the hold ended during the restart"
        for sample in uav_bus.snapshot("telemetry")[n:]:
            t = sample.message
            assert isinstance(t, wire.Telemetry)
            assert t.waiting_for_separation, "the restart forgot the separation hold"
            assert Point(local(t.position)).distance(at) < 1e-6
        # the valid twin: once the hold is over, it flies on and completes the mission
        wait_until(lambda: uav_bus.events("mission_complete"), HOLD_S + 60, "mission complete")
        assert wire.utc_now() >= until
        end = uav_bus.last_telemetry()
        assert end is not None and Point(local(end.position)).distance(Point(STOPS[-1])) < 1.0
    finally:
        publisher.undeclare()  # type: ignore[no-untyped-call]
