"""The MAVSDK vehicle agent end to end: a real MAVSDK client (the agent) flying the emulated
autopilot (``sim_agents.autopilot``, MAVSDK's server plugins), with a real planner agent, map
service and router. Every process is started on ephemeral loopback ports, killed by PID at
teardown; waits poll with deadlines.

The agent prints one JSON line per step on stdout; :class:`Events` collects them (with the
arrival time) so the tests can check what happened and measure it.
"""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from datetime import timedelta
from pathlib import Path
from typing import Any

import pytest
import zenoh
from shapely.geometry import Point

from fleet.contract import keys
from fleet.contract import messages as wire
from fleet.services.map_client import MapClient
from tests.conftest import FRAME, MapServiceRunner, Processes, Router, square_zone, wait_until
from tests.fleet_fixtures import UavBus, local, mission, start_planner, zone_polygon
from tests.test_vehicle_driver import check_flown_in_order, check_resync, check_windows, resync_view

SCALE = "10"
ALT_M = 30.0
#: start, three targets, final (local metres)
STOPS = [(0.0, 0.0), (250.0, 150.0), (500.0, 0.0), (750.0, 150.0), (1000.0, 0.0)]


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
        return port


class Events:
    """The JSON lines a process prints on stdout, collected by a thread."""

    def __init__(self, proc: subprocess.Popen[bytes]) -> None:
        self.proc = proc
        self._lock = threading.Lock()
        self.lines: list[tuple[float, dict[str, Any]]] = []
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for raw in iter(self.proc.stdout.readline, b""):
            try:
                line = json.loads(raw)
            except ValueError:
                continue
            with self._lock:
                self.lines.append((time.monotonic(), line))

    def of(self, event: str) -> list[dict[str, Any]]:
        with self._lock:
            return [line for _t, line in self.lines if line.get("event") == event]

    def wait(self, event: str, timeout_s: float, count: int = 1) -> dict[str, Any]:
        def enough() -> bool:
            assert self.proc.poll() is None or self.of(event), \
                f"process exited ({self.proc.poll()}) before {event!r}"
            return len(self.of(event)) >= count
        wait_until(enough, timeout_s, f"{count} {event!r} event(s)")
        return self.of(event)[count - 1]


@pytest.fixture
def uav_bus(session: zenoh.Session, fleet_name: str) -> Iterator[UavBus]:
    bus = UavBus(session, fleet_name, "m1")
    try:
        yield bus
    finally:
        bus.close()


def start_autopilot(processes: Processes, port: int, log: Path, *extra: str,
                    start: tuple[float, float] = STOPS[0]) -> subprocess.Popen[bytes]:
    lon, lat = FRAME.to_wgs84(*start)
    proc = processes.start([sys.executable, "-m", "sim_agents.autopilot", "--uav", "ap",
                            "--connect", f"udpout://127.0.0.1:{port}", "--home", f"{lon},{lat}",
                            "--time-scale", SCALE, "--log-level", "INFO", *extra], log)
    return proc


def start_agent(processes: Processes, router: Router, fleet: str, uav: str, port: int,
                log: Path, *extra: str, wait_ready: bool = True) -> Events:
    proc = processes.start([sys.executable, "-m", "agents.mavsdk_vehicle", "--uav", uav,
                            "--connect", f"udpin://127.0.0.1:{port}", *router.bus_flags(fleet),
                            "--log-level", "INFO", *extra], log)
    events = Events(proc)
    if wait_ready:
        events.wait("ready", 30)
    return events


def fly(uav_bus: UavBus, processes: Processes, router: Router, tmp_path: Path,
        uav: str = "m1", *, planner: bool = True,
        autopilot_args: tuple[str, ...] = ()) -> tuple[Events, subprocess.Popen[bytes]]:
    port = free_udp_port()
    if planner:
        start_planner(processes, router, uav_bus.fleet, uav, tmp_path / f"planner-{uav}.log")
    autopilot = start_autopilot(processes, port, tmp_path / f"autopilot-{uav}.log",
                                *autopilot_args)
    events = start_agent(processes, router, uav_bus.fleet, uav, port,
                         tmp_path / f"agent-{uav}.log")
    events.wait("connected", 30)
    return events, autopilot


def mission_for(fleet: str, uav: str, stops: list[tuple[float, float]],
                hover_s: float) -> wire.Mission:
    """A mission with a margin: PX4 (and the emulator) fly through a waypoint once within its
    acceptance radius, cutting the corner, so paths must keep that far from the zones."""
    return mission(fleet, uav, stops, hover_s=hover_s, altitude_m=ALT_M).model_copy(
        update={"margin_m": 5.0})


def reached_target(uav_bus: UavBus, target: str) -> bool:
    t = uav_bus.last_telemetry()
    return t is not None and target in t.targets_done


def positions(uav_bus: UavBus) -> list[tuple[float, float]]:
    return [local(s.message.position) for s in uav_bus.snapshot("telemetry")  # type: ignore[attr-defined]
            ]


def test_mission_flown_repaired_in_flight_and_completed(
        uav_bus: UavBus, map_service: MapServiceRunner, map_client: MapClient,
        processes: Processes, router: Router, tmp_path: Path) -> None:
    events, _ap = fly(uav_bus, processes, router, tmp_path)
    uav_bus.send_mission(mission_for(uav_bus.fleet, "m1", STOPS, 2.0))
    up = events.wait("upload", 30)
    started = events.wait("started", 30)
    assert up["first_vertex"] == 0
    # on the way to T2: a zone across the leg T2 -> T3
    wait_until(lambda: reached_target(uav_bus, "T1"), 40, "T1 reached")
    zone = square_zone("Z1", east_m=625.0, north_m=75.0, side_m=80.0)
    t_edit = time.monotonic()
    reply = map_client.add(zone)
    assert reply.accepted
    repair = events.wait("repair", 30)
    t_repair = next(t for t, line in events.lines if line.get("event") == "repair")
    assert repair["map_revision"] >= reply.revision
    fence = events.wait("fence", 30)
    wait_until(lambda: any("Z1" in f["zones"] for f in events.of("fence")), 15,
               "the zone in the geofence")
    events.wait("complete", 90)
    wait_until(lambda: uav_bus.events("mission_complete"), 10, "mission_complete progress")
    reached = [p.target_id for p in uav_bus.events("target_reached")]
    assert reached == ["T1", "T2", "T3"]
    wait_until(lambda: (t := uav_bus.last_telemetry()) is not None
               and t.state is wire.VehicleState.LANDED, 5, "landed telemetry")
    last = uav_bus.last_telemetry()
    assert last is not None and last.alt_m < 0.1
    assert Point(local(last.position)).distance(Point(STOPS[-1])) < 3.0
    states = {s.message.state for s in uav_bus.snapshot("telemetry")}  # type: ignore[attr-defined]
    assert {wire.VehicleState.CLIMBING, wire.VehicleState.EN_ROUTE,
            wire.VehicleState.AT_TARGET, wire.VehicleState.LANDED} <= states
    poly = zone_polygon(zone)
    inside = [p for p in positions(uav_bus) if poly.contains(Point(p))]
    assert not inside, f"telemetry inside the zone: {inside[:3]}"
    print(json.dumps({"upload": up, "started": started, "repair": repair, "fence": fence,
                      "zone_edit_to_continue_ms": round((t_repair - t_edit) * 1e3, 1)}))


def test_holds_before_a_zone_when_no_repair_arrives(
        uav_bus: UavBus, map_service: MapServiceRunner, map_client: MapClient,
        processes: Processes, router: Router, tmp_path: Path) -> None:
    planner = start_planner(processes, router, uav_bus.fleet, "m1", tmp_path / "planner.log")
    events, _ap = fly(uav_bus, processes, router, tmp_path, planner=False)
    uav_bus.send_mission(mission_for(uav_bus.fleet, "m1", STOPS, 0.0))
    events.wait("started", 30)
    wait_until(lambda: reached_target(uav_bus, "T1"), 40, "T1 reached")
    planner.send_signal(signal.SIGKILL)  # no repair will come
    planner.wait(10)
    zone = square_zone("Z1", east_m=625.0, north_m=75.0, side_m=80.0)
    assert map_client.add(zone).accepted
    hold = events.wait("hold", 30)
    assert "Z1" in hold["reason"]
    print(json.dumps({"hold": hold}))
    wait_until(lambda: (t := uav_bus.last_telemetry()) is not None
               and t.state is wire.VehicleState.HOLDING and math_speed(t) < 0.5, 20,
               "holding, stopped")
    held = uav_bus.last_telemetry()
    assert held is not None
    poly = zone_polygon(zone)
    assert not poly.contains(Point(local(held.position)))
    assert poly.exterior.distance(Point(local(held.position))) < 40.0
    assert uav_bus.events("holding")
    # a planner again: it re-plans from where the UAV is, the vehicle resumes and completes
    start_planner(processes, router, uav_bus.fleet, "m1", tmp_path / "planner-2.log")
    resumed = events.wait("resumed", 30)
    print(json.dumps({"resumed": resumed, "repairs": events.of("repair")}))
    events.wait("complete", 90)
    reached = [p.target_id for p in uav_bus.events("target_reached")]
    assert reached == ["T1", "T2", "T3"]
    inside = [p for p in positions(uav_bus) if poly.contains(Point(p))]
    assert not inside


def math_speed(t: wire.Telemetry) -> float:
    e, n, _u = t.velocity_m_s
    return float((e * e + n * n) ** 0.5)


def test_link_loss_keeps_state_and_resyncs(
        uav_bus: UavBus, map_service: MapServiceRunner, processes: Processes, router: Router,
        tmp_path: Path) -> None:
    events, autopilot = fly(uav_bus, processes, router, tmp_path,
                            autopilot_args=("--link-outage-s", "4"))
    uav_bus.send_mission(mission_for(uav_bus.fleet, "m1", STOPS, 2.0))
    events.wait("started", 30)
    os.kill(autopilot.pid, signal.SIGUSR1)  # the radio link drops for 4 s
    wait_until(lambda: any(not e["connected"] for e in events.of("link")), 20, "link lost")
    lost = uav_bus.last_telemetry()
    assert lost is not None and lost.mission_id == "m1"
    wait_until(lambda: any(e["connected"] for e in events.of("link")), 20, "link back")
    events.wait("resync", 20)
    events.wait("complete", 90)
    # the driver conformance assertions (tests/test_vehicle_driver.py), on MAVSDK + emulator
    wait_until(lambda: uav_bus.events("mission_complete"), 10, "mission_complete progress")
    check_flown_in_order(uav_bus, ["T1", "T2", "T3"])
    check_resync(resync_view(lambda: [line for _t, line in list(events.lines)]), intact=True)


def test_a_restarted_agent_takes_over_in_flight(
        uav_bus: UavBus, map_service: MapServiceRunner, processes: Processes, router: Router,
        tmp_path: Path) -> None:
    port = free_udp_port()
    start_planner(processes, router, uav_bus.fleet, "m1", tmp_path / "planner.log")
    start_autopilot(processes, port, tmp_path / "autopilot.log")
    first = start_agent(processes, router, uav_bus.fleet, "m1", port, tmp_path / "agent-1.log")
    uav_bus.send_mission(mission_for(uav_bus.fleet, "m1", STOPS, 2.0))
    first.wait("started", 30)
    wait_until(lambda: reached_target(uav_bus, "T1"), 40, "T1 reached")
    first.proc.kill()  # SIGKILL, by PID: the autopilot flies on alone
    first.proc.wait(10)
    second = start_agent(processes, router, uav_bus.fleet, "m1", port,
                         tmp_path / "agent-2.log")
    second.wait("connected", 30)
    # the planner re-plans only on changes: the new agent gets the cached path and joins it
    second.wait("repair", 30)
    second.wait("complete", 90)
    last = uav_bus.last_telemetry()
    assert last is not None and last.mission_id == "m1"
    assert sorted(last.targets_done) == ["T1", "T2", "T3"]
    reached = [p.target_id for p in uav_bus.events("target_reached")]
    # T1 once: the new agent did not start over. T2 is reached by the new agent, unless the
    # vehicle passed it before the new agent took over (under load: it takes ~2 s, 20 s of
    # flight at this time scale): then it is taken as visited, without an event
    assert reached in (["T1", "T2", "T3"], ["T1", "T3"])
    assert Point(local(last.position)).distance(Point(STOPS[-1])) < 3.0


def test_two_vehicles_on_distinct_ports(
        session: zenoh.Session, fleet_name: str, map_service: MapServiceRunner,
        processes: Processes, router: Router, tmp_path: Path) -> None:
    buses = {uav: UavBus(session, fleet_name, uav) for uav in ("a", "b")}
    try:
        runs: dict[str, Events] = {}
        for k, uav in enumerate(("a", "b")):
            port = free_udp_port()
            start_planner(processes, router, fleet_name, uav, tmp_path / f"planner-{uav}.log")
            stops = [(x, y + 400.0 * k) for x, y in STOPS]
            start_autopilot(processes, port, tmp_path / f"autopilot-{uav}.log",
                            "--sysid", str(k + 1), start=stops[0])
            # b gets its mission in windows of two waypoints (as an autopilot with few slots)
            window = ("--max-mission-items", "2") if uav == "b" else ()
            runs[uav] = start_agent(processes, router, fleet_name, uav, port,
                                    tmp_path / f"agent-{uav}.log", "--sysid", str(k + 1),
                                    *window)
            runs[uav].wait("connected", 30)
            buses[uav].send_mission(mission_for(fleet_name, uav, stops, 0.0))
        for uav, events in runs.items():
            events.wait("complete", 90)
            reached = [p.target_id for p in buses[uav].events("target_reached")]
            assert reached == ["T1", "T2", "T3"], uav
        assert not runs["a"].of("window") and len(runs["b"].of("window")) >= 2
        check_windows(runs["b"].of, 4)  # 2 waypoints + speed + takeoff or land
        # each agent flew its own autopilot: its own start and final point
        for k, uav in enumerate(("a", "b")):
            last = buses[uav].last_telemetry()
            assert last is not None
            final = (STOPS[-1][0], STOPS[-1][1] + 400.0 * k)
            assert Point(local(last.position)).distance(Point(final)) < 3.0
    finally:
        for bus in buses.values():
            bus.close()


def test_no_autopilot_in_time_is_a_clear_error(
        uav_bus: UavBus, map_service: MapServiceRunner, processes: Processes, router: Router,
        tmp_path: Path) -> None:
    port = free_udp_port()
    events = start_agent(processes, router, uav_bus.fleet, "m1", port, tmp_path / "agent.log",
                         "--autopilot-timeout-s", "1", "--sysid", "7", wait_ready=False)
    error = events.wait("error", 20)
    assert "no autopilot with system id 7" in error["reason"] and str(port) in error["reason"]
    assert events.proc.wait(20) == 5


def test_a_path_out_of_the_blue_is_refused_and_the_assigned_mission_is_flown(
        uav_bus: UavBus, map_service: MapServiceRunner, processes: Processes, router: Router,
        tmp_path: Path) -> None:
    """The MAVSDK driver applies the same path-trust rule as the sim vehicle: a path for a
    mission it was not assigned never reaches PX4; its valid twin (the planner's path for the
    assigned mission) is flown."""
    events, _autopilot = fly(uav_bus, processes, router, tmp_path, planner=False)
    forged = wire.Path(
        fleet=uav_bus.fleet, uav_id="m1", mission_id="not-assigned", mission_revision=1,
        path_revision=10**15, map_revision=0, altitude_m=ALT_M, speed_m_s=10.0,
        legs=[wire.PathLeg(from_target=None, to_target=None,
                           waypoints=[FRAME.to_wgs84(*STOPS[0]), FRAME.to_wgs84(*STOPS[-1])],
                           length_m=1.0)],
        targets=[], length_m=1.0, repair=wire.RepairInfo(full_plan=True, compute_ms=0.0),
        planned_at=wire.utc_now())
    uav_bus.session.put(keys.uav(uav_bus.fleet, "m1", "path"), wire.to_json_bytes(forged))
    refused = events.wait("path_refused", 30)
    assert refused["path_revision"] == forged.path_revision
    assert "no mission assigned" in refused["reason"]
    assert all(e.get("new") != "taking_off" for e in events.of("phase"))  # still on the ground
    start_planner(processes, router, uav_bus.fleet, "m1", tmp_path / "planner-m1.log")
    uav_bus.send_mission(mission_for(uav_bus.fleet, "m1", STOPS, 0.0))
    wait_until(lambda: reached_target(uav_bus, "T1"), 180, "the assigned mission flown to T1")


def test_holds_when_the_map_lease_runs_out_and_resumes_when_the_map_is_back(
        uav_bus: UavBus, map_service: MapServiceRunner, processes: Processes, router: Router,
        tmp_path: Path) -> None:
    """The map service frozen (SIGSTOP): no heartbeat, the lease (3 s) runs out, the agent
    holds (a `lease` event, telemetry holding with the reason) and resumes once it is back."""
    events, _ap = fly(uav_bus, processes, router, tmp_path)
    uav_bus.send_mission(mission_for(uav_bus.fleet, "m1", STOPS, 2.0))
    events.wait("started", 30)
    wait_until(lambda: reached_target(uav_bus, "T1"), 40, "T1 reached")
    flying = uav_bus.last_telemetry()
    assert flying is not None and flying.map_lease == "fresh"  # the valid twin
    assert map_service.proc is not None
    os.kill(map_service.proc.pid, signal.SIGSTOP)
    silent_at = time.monotonic()
    try:
        out = events.wait("lease", 3.0 + 1.0 + 2.0)
        assert out["fresh"] is False and "map lease expired" in out["reason"]
        assert next(t for t, line in events.lines if line.get("event") == "lease") \
            - silent_at <= 3.0 + 1.0
        wait_until(lambda: (t := uav_bus.last_telemetry()) is not None
                   and t.state is wire.VehicleState.HOLDING and t.map_lease == "expired",
                   5, "holding telemetry")
        held = uav_bus.last_telemetry()
        assert held is not None and "map lease expired" in held.hold_reason
        assert not uav_bus.events("mission_complete")
    finally:
        os.kill(map_service.proc.pid, signal.SIGCONT)
    events.wait("lease", 15, count=2)  # fresh again
    events.wait("complete", 90)
    assert [p.target_id for p in uav_bus.events("target_reached")] == ["T1", "T2", "T3"]


def test_a_deconfliction_hold_is_flown_and_reported_as_waiting_for_separation(
        uav_bus: UavBus, map_service: MapServiceRunner, processes: Processes, router: Router,
        tmp_path: Path) -> None:
    """A path with a deconfliction hold at the start of leg 1 (``Path.holds``): the mission
    uploaded ends at that waypoint, PX4 (here the emulator, at x10) holds there until the
    hold's wall-clock ``until`` (not its ``wait_s`` as hover time), and the telemetry says
    ``waiting_for_separation`` there and only there; the twin: the legs before and after it
    report no wait, and the mission completes, after ``until``."""
    events, _autopilot = fly(uav_bus, processes, router, tmp_path, planner=False)
    stops = STOPS[:3]
    assigned = mission_for(uav_bus.fleet, "m1", stops, 0.0)
    uav_bus.send_mission(assigned)
    ll = [FRAME.to_wgs84(*p) for p in stops]
    until = wire.utc_now() + timedelta(seconds=15.0)
    legs = [wire.PathLeg(from_target=None, to_target="T1", waypoints=[ll[0], ll[1]],
                         length_m=math.dist(stops[0], stops[1])),
            wire.PathLeg(from_target="T1", to_target=None, waypoints=[ll[1], ll[2]],
                         length_m=math.dist(stops[1], stops[2]))]
    path = wire.Path(
        fleet=uav_bus.fleet, uav_id="m1", mission_id=assigned.mission_id,
        mission_revision=assigned.revision, path_revision=time.time_ns() // 1000,
        map_revision=0, altitude_m=ALT_M, speed_m_s=10.0, legs=legs, targets=assigned.targets,
        length_m=sum(leg.length_m for leg in legs),
        repair=wire.RepairInfo(full_plan=True, compute_ms=0.0), planned_at=wire.utc_now(),
        holds=[wire.PathHold(leg=1, wait_s=40.0, until=until)])
    time.sleep(1.0)  # the mission first (path trust: a path for the assigned mission)
    uav_bus.session.put(keys.uav(uav_bus.fleet, "m1", "path"), wire.to_json_bytes(path))
    wait_until(lambda: uav_bus.events("mission_complete"), 180, "the held mission completed")
    samples = [s.message for s in uav_bus.snapshot("telemetry")]
    waiting = [t for t in samples if isinstance(t, wire.Telemetry) and t.waiting_for_separation]
    assert wire.utc_now() >= until
    assert len(waiting) >= 3, "no wait reported at the hold"  # until, wall clock: 5 Hz
    for t in waiting:  # exactly at the hold point (the start of leg 1), nowhere else
        assert math.dist(local(t.position), stops[1]) <= 3.0, t.position
    flying = [t for t in samples if isinstance(t, wire.Telemetry)
              and math.dist(local(t.position), stops[1]) > 10.0 and t.alt_m > 5.0]
    assert flying and not any(t.waiting_for_separation for t in flying)
    assert not events.of("path_refused")
