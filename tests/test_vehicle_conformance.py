"""One conformance suite for every vehicle driver: the same scenario, the same assertions.

Drivers: the sim (``sim_agents.vehicle``: the shared vehicle agent flying the sim's
kinematics, ``KinematicDriver``, since the sim node is gone) and MAVSDK flying the emulated
autopilot (``agents.mavsdk_vehicle`` + ``sim_agents.autopilot``); the restart tests below run
the sim entry with ``--driver kinematic`` spelled out (the one value it takes). All are real
processes with a real planner agent, map service and router on loopback; every
process is killed by PID at teardown. All write the exact track log
(``fleet.vehicle.shell.TrackLog``), so "never entered the zone" is checked exactly (shapely) on
what each one flew, not on 5 Hz telemetry.

The driver-level faults (upload rejected, timeout, windows, link loss and resync, stream
failure) are in tests/test_vehicle_driver.py: the shared agent's control logic in process
behind ``fleet.vehicle.driver.VehicleDriver`` with the fake and kinematic drivers, and the
same assertions on MAVSDK + emulator in tests/test_mavsdk_vehicle_e2e.py (see docs/vehicles.md).
"""

from __future__ import annotations

import math
import signal
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest
from shapely.geometry import LineString, Point

from fleet.contract import messages as wire
from fleet.contract.errors import ExitCode
from fleet.services.map_client import MapClient
from fleet.vehicle.rules import flatten
from tests.conftest import FRAME, MapServiceRunner, Processes, Router, square_zone, wait_until
from tests.fleet_fixtures import (
    UavBus,
    local,
    mission,
    never_enters,
    read_track,
    start_planner,
    uav_bus_fixture,
    vehicle_argv,
    wait_ready_line,
    zone_polygon,
)
from tests.test_mavsdk_vehicle_e2e import Events, free_udp_port, start_autopilot
from tests.test_sim_vehicle_e2e import check_telemetry_faults

UAV = "c1"
SCALE = "10"
#: start, three targets, final (local metres)
STOPS = [(0.0, 0.0), (250.0, 150.0), (500.0, 0.0), (750.0, 150.0), (1000.0, 0.0)]
DRIVERS = ["sim", "mavsdk"]  # "kinematic" was the sim entry's opt-in: now the sim itself

uav_bus = uav_bus_fixture(UAV)


@dataclass
class Driven:
    """A vehicle agent under test, whatever its driver."""

    driver: str
    proc: subprocess.Popen[bytes]
    track_file: Path


def start_vehicle(driver: str, processes: Processes, router: Router, fleet: str,
                  tmp_path: Path, *extra: str, name: str = "vehicle",
                  start: bool = True) -> Driven:
    track = tmp_path / "track.jsonl"
    if driver == "sim":
        lon, lat = FRAME.to_wgs84(*STOPS[0])
        proc = processes.start(vehicle_argv(router, fleet, UAV, "--time-scale", SCALE,
                                            "--start", f"{lon},{lat}", "--track-file",
                                            str(track)), tmp_path / "vehicle.log")
        wait_ready_line(proc, 20)
        return Driven(driver, proc, track)
    if driver == "kinematic":  # the shared agent, its events read (it prints many)
        lon, lat = FRAME.to_wgs84(*STOPS[0])
        at = ["--start", f"{lon},{lat}"] if start else []
        proc = processes.start(vehicle_argv(router, fleet, UAV, "--driver", "kinematic",
                                            "--time-scale", SCALE, *at,
                                            "--track-file", str(track), *extra),
                               tmp_path / f"{name}.log")
        Events(proc).wait("ready", 30)
        return Driven(driver, proc, track)
    port = free_udp_port()
    start_autopilot(processes, port, tmp_path / "autopilot.log")
    proc = processes.start([sys.executable, "-m", "agents.mavsdk_vehicle", "--uav", UAV,
                            "--connect", f"udpin://127.0.0.1:{port}", *router.bus_flags(fleet),
                            "--log-level", "INFO", "--track-file", str(track)],
                           tmp_path / "vehicle.log")
    events = Events(proc)
    events.wait("ready", 30)
    events.wait("connected", 30)
    return Driven(driver, proc, track)


def conformance_mission(fleet: str) -> wire.Mission:
    """With a margin: PX4 (and its emulator) cut corners within the acceptance radius."""
    return mission(fleet, UAV, STOPS, hover_s=0.0, altitude_m=30.0).model_copy(
        update={"margin_m": 5.0})


def reached(bus: UavBus, target: str) -> bool:
    t = bus.last_telemetry()
    return t is not None and target in t.targets_done


def stopped_holding(bus: UavBus) -> bool:
    t = bus.last_telemetry()
    return (t is not None and t.state is wire.VehicleState.HOLDING
            and math.hypot(t.velocity_m_s[0], t.velocity_m_s[1]) < 0.5)


@pytest.mark.parametrize("driver", DRIVERS)
def test_holds_before_a_zone_the_path_enters_then_joins_the_repaired_path(
        driver: str, uav_bus: UavBus, map_service: MapServiceRunner, map_client: MapClient,
        processes: Processes, router: Router, tmp_path: Path) -> None:
    planner = start_planner(processes, router, uav_bus.fleet, UAV, tmp_path / "planner.log")
    vehicle = start_vehicle(driver, processes, router, uav_bus.fleet, tmp_path)
    uav_bus.send_mission(conformance_mission(uav_bus.fleet))
    wait_until(lambda: reached(uav_bus, "T1"), 60, "T1 reached")
    planner.send_signal(signal.SIGKILL)  # no repair comes: the vehicle's own rule must hold
    planner.wait(10)
    zone = square_zone("Z1", east_m=625.0, north_m=75.0, side_m=80.0)  # across leg T2 -> T3
    poly = zone_polygon(zone)
    assert map_client.add(zone).accepted
    wait_until(lambda: stopped_holding(uav_bus), 60, "holding, stopped")
    held = uav_bus.last_telemetry()
    assert held is not None and "Z1" in held.hold_reason
    assert not poly.contains(Point(local(held.position)))
    assert uav_bus.events("holding")
    assert vehicle.proc.poll() is None
    # the valid twin: with a planner again, the repaired path is joined and flown to the end
    start_planner(processes, router, uav_bus.fleet, UAV, tmp_path / "planner-2.log")
    wait_until(lambda: uav_bus.events("resumed"), 60, "resumed on the repaired path")
    wait_until(lambda: uav_bus.events("mission_complete"), 120, "mission complete")
    assert [p.target_id for p in uav_bus.events("target_reached")] == ["T1", "T2", "T3"]
    # the exact track log, the same for every driver: never inside the zone
    track = [(float(p["xy"][0]), float(p["xy"][1]))  # type: ignore[index]
             for p in read_track(vehicle.track_file)]
    assert len(track) > 10
    never_enters(track, poly)
    end = uav_bus.last_telemetry()
    assert end is not None and Point(local(end.position)).distance(Point(STOPS[-1])) < 3.0


@pytest.mark.parametrize("kill", ["sigkill", "fault-crash"])
def test_a_killed_kinematic_vehicle_resumes_from_its_state_file_never_entering_the_zone(
        uav_bus: UavBus, map_service: MapServiceRunner, map_client: MapClient,
        processes: Processes, router: Router, tmp_path: Path, kill: str) -> None:
    """``--driver kinematic --state-file``: killed in the air (SIGKILL after T1, or the
    injected crash, ``--fault-crash-after-s``: exit 70, the sim node's meaning), restarted on
    the same file, it is in the air where it was (not on the ground at ``--start``), the
    agent takes over and flies the rest of the mission; the exact track log of both runs
    never enters the zone the path goes around. (The valid twin of a fresh start on the
    ground is every other kinematic case, and the unit twin in test_vehicle_kinematic.)"""
    zone = square_zone("Z1", east_m=625.0, north_m=75.0, side_m=80.0)  # across leg T2 -> T3
    poly = zone_polygon(zone)
    assert map_client.add(zone).accepted
    state = tmp_path / "c1.state.json"
    start_planner(processes, router, uav_bus.fleet, UAV, tmp_path / "planner.log")
    crash = ["--fault-crash-after-s", "2.5"] if kill == "fault-crash" else []
    first = start_vehicle("kinematic", processes, router, uav_bus.fleet, tmp_path,
                          "--state-file", str(state), *crash)
    uav_bus.send_mission(conformance_mission(uav_bus.fleet))
    if crash:
        wait_until(lambda: first.proc.poll() is not None, 60, "the injected crash")
        assert first.proc.returncode == ExitCode.CRASH_INJECTED == 70
    else:
        wait_until(lambda: reached(uav_bus, "T1"), 60, "T1 reached")
        first.proc.send_signal(signal.SIGKILL)
        first.proc.wait(10)
    before = uav_bus.last_telemetry()
    assert before is not None and before.alt_m > 1.0
    n_before = len(uav_bus.snapshot("telemetry"))
    second = start_vehicle("kinematic", processes, router, uav_bus.fleet, tmp_path,
                           "--state-file", str(state), name="vehicle-2")
    wait_until(lambda: len(uav_bus.snapshot("telemetry")) > n_before, 20, "telemetry again")
    resumed = uav_bus.snapshot("telemetry")[n_before].message
    assert isinstance(resumed, wire.Telemetry)
    assert resumed.alt_m > 1.0  # in the air, where it was: not on the ground at --start
    assert Point(local(resumed.position)).distance(Point(local(before.position))) < 100.0
    # ... and on the path it flew (exact, shapely; 5 cm: mission items are in 1e-7 degrees)
    flown = uav_bus.snapshot("paths")[-1].message
    assert isinstance(flown, wire.Path)
    route = LineString(flatten(flown, FRAME.to_local).points)
    assert route.distance(Point(local(resumed.position))) < 0.05
    wait_until(lambda: uav_bus.events("mission_complete"), 120, "mission complete")
    assert sorted({p.target_id for p in uav_bus.events("target_reached")}) == \
        ["T1", "T2", "T3"]
    track = [(float(p["xy"][0]), float(p["xy"][1]))  # type: ignore[index]
             for p in read_track(second.track_file)]
    assert len(track) > 10
    never_enters(track, poly)
    end = uav_bus.last_telemetry()
    assert end is not None and Point(local(end.position)).distance(Point(STOPS[-1])) < 3.0


def test_the_kinematic_entry_drops_and_delays_telemetry_as_the_node_does(
        uav_bus: UavBus, map_service: MapServiceRunner, processes: Processes, router: Router,
        tmp_path: Path) -> None:
    """``--fault-drop-telemetry 0.5 --fault-delay-s 0.5 --fault-seed 7`` with ``--driver
    kinematic`` (test_sim_vehicle_e2e's node case, the same assertions): about half the
    samples dropped, the rest half a second late, the status query not delayed. The valid
    twin: every other kinematic case (no fault flags) hears every sample at once."""
    start_vehicle("kinematic", processes, router, uav_bus.fleet, tmp_path, "--rate-hz", "20",
                  "--fault-seed", "7", "--fault-drop-telemetry", "0.5", "--fault-delay-s",
                  "0.5")
    check_telemetry_faults(uav_bus, processes)


def test_the_kinematic_entry_without_start_stands_at_its_first_paths_first_point(
        uav_bus: UavBus, map_service: MapServiceRunner, processes: Processes, router: Router,
        tmp_path: Path) -> None:
    """No ``--start`` (the sim node's default): no telemetry before a path (its position is
    not known), then on the ground at the first path's first point, and it flies the mission
    from there. The twin: with ``--start`` it stands there at once (every other case)."""
    start_planner(processes, router, uav_bus.fleet, UAV, tmp_path / "planner.log")
    start_vehicle("kinematic", processes, router, uav_bus.fleet, tmp_path, start=False)
    assert uav_bus.status() is None  # nowhere yet: nothing said
    assert uav_bus.snapshot("telemetry") == []
    uav_bus.send_mission(conformance_mission(uav_bus.fleet))
    wait_until(lambda: uav_bus.snapshot("telemetry"), 20, "telemetry once placed")
    first = uav_bus.snapshot("telemetry")[0].message
    assert isinstance(first, wire.Telemetry)
    assert Point(local(first.position)).distance(Point(STOPS[0])) < 0.05
    wait_until(lambda: reached(uav_bus, "T1"), 60, "T1 reached")
