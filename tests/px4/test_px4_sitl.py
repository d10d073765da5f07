"""The MAVSDK vehicle agent flying real PX4 SITL (SIH quadrotor, ``PX4_SYS_AUTOSTART=10040``).

The fleet side is the same as in every end-to-end test (router, map service, planner agent per
UAV, all real processes on loopback); the autopilot is PX4 itself, started by the test in a
private network namespace (``tests/px4/sitl.py``). What is checked comes from PX4: the bus
telemetry the agent relays from PX4's position messages, and after the flight PX4's own log
(the SIH ground truth: where the simulated vehicle really flew), checked exactly against each
zone (a polyline of the logged positions must not meet the zone's interior).

Each test prints one ``{"px4_result": ...}`` JSON line (``-s``): the numbers in docs/px4.md.
Skipped, with the reason, without a build (``PX4_SITL_DIR``) or without root.
"""

from __future__ import annotations

import json
import math
import signal
import sys
import time
from pathlib import Path
from typing import Any

import pytest
import zenoh
from shapely.geometry import LineString, Point, Polygon

from fleet.contract import messages as wire
from fleet.services.map_client import MapClient
from tests.conftest import FRAME, MapServiceRunner, Processes, Router, square_zone, wait_until
from tests.fleet_fixtures import UavBus, local, mission, start_planner, zone_polygon
from tests.px4.sitl import Px4Instance, Px4Sitl
from tests.test_mavsdk_vehicle_e2e import Events

pytestmark = pytest.mark.timeout(900)

ALT_M = 20.0
SPEED_M_S = 8.0
#: start (PX4's home), two targets, the final point (local metres about the fleet origin)
STOPS = [(0.0, 0.0), (160.0, 70.0), (320.0, 0.0), (320.0, -60.0)]
#: params set on each instance: a faster climb and landing (shorter tests); no RC in SITL
PARAMS = {"MPC_TKO_SPEED": 2.5, "MPC_LAND_SPEED": 1.2, "MPC_LAND_ALT1": 6.0,
          "MPC_LAND_ALT2": 3.0, "COM_RC_IN_MODE": 4, "NAV_DLL_ACT": 0, "SDLOG_PROFILE": 1}
MARGIN_M = 6.0


def px4_mission(fleet: str, uav: str, stops: list[tuple[float, float]]) -> wire.Mission:
    return mission(fleet, uav, stops, hover_s=2.0, speed_m_s=SPEED_M_S,
                   altitude_m=ALT_M).model_copy(update={"margin_m": MARGIN_M})


def start_agent(processes: Processes, router: Router, fleet: str, uav: str, inst: Px4Instance,
                log: Path) -> Events:
    proc = processes.start([sys.executable, "-m", "agents.mavsdk_vehicle", "--uav", uav,
                            "--connect", inst.url, "--sysid", str(inst.sysid),
                            *router.bus_flags(fleet), "--log-level", "INFO"], log)
    events = Events(proc)
    events.wait("ready", 30)
    events.wait("connected", 60)
    return events


def event_time(events: Events, name: str, after: float = 0.0) -> float:
    return next(t for t, line in events.lines if line.get("event") == name and t >= after)


def flown(inst: Px4Instance) -> LineString:
    return LineString([FRAME.to_local(lon, lat) for lon, lat, _alt in inst.track()])


def check_clear(track: LineString, zones: list[wire.Zone]) -> dict[str, float]:
    """Exactly: the flown track meets no zone's interior. Returns the least distance (m)."""
    out = {}
    for zone in zones:
        poly: Polygon = zone_polygon(zone)
        inside = track.intersection(poly.buffer(-1e-6, join_style="mitre"))
        assert inside.is_empty, f"the flown track enters zone {zone.id}: {inside.length:.2f} m"
        out[zone.id] = round(track.distance(poly), 2)
    return out


def landed_at_final(bus: UavBus, final: tuple[float, float], inst: Px4Instance,
                    home_amsl_m: float) -> float:
    """Landed (the agent says so, and PX4's ground truth ends on the ground: the estimated
    altitude the agent relays may drift by a metre or so); returns the miss from ``final``."""
    wait_until(lambda: (t := bus.last_telemetry()) is not None
               and t.state is wire.VehicleState.LANDED, 60, "landed telemetry")
    last = bus.last_telemetry()
    assert last is not None
    lon, lat, alt = inst.track()[-1]
    assert abs(alt - home_amsl_m) < 1.0, f"ground truth ends {alt - home_amsl_m:.2f} m up"
    return float(Point(FRAME.to_local(lon, lat)).distance(Point(final)))


def result(case: str, **fields: Any) -> None:
    print(json.dumps({"px4_result": {"case": case, **fields}}), flush=True)


@pytest.fixture
def uav_bus(session: zenoh.Session, fleet_name: str):  # type: ignore[no-untyped-def]
    bus = UavBus(session, fleet_name, "p1")
    try:
        yield bus
    finally:
        bus.close()


@pytest.mark.parametrize("home_amsl_m", [500.0, 0.0])
def test_one_uav_flies_its_mission_around_a_zone_and_lands(
        home_amsl_m: float, px4: Px4Sitl, uav_bus: UavBus, map_service: MapServiceRunner,
        map_client: MapClient, processes: Processes, router: Router, tmp_path: Path) -> None:
    zone = square_zone("Z0", east_m=80.0, north_m=35.0, side_m=40.0)  # across the first leg
    assert map_client.add(zone).accepted
    inst = px4.start(FRAME.to_wgs84(*STOPS[0]), home_amsl_m, PARAMS)
    start_planner(processes, router, uav_bus.fleet, "p1", tmp_path / "planner.log")
    events = start_agent(processes, router, uav_bus.fleet, "p1", inst, tmp_path / "agent.log")
    t0 = time.monotonic()
    uav_bus.send_mission(px4_mission(uav_bus.fleet, "p1", STOPS))
    started = events.wait("started", 90)
    assert started["alt_m"] >= ALT_M - 1.5
    events.wait("complete", 400)
    assert [p.target_id for p in uav_bus.events("target_reached")] == ["T1", "T2"]
    miss = landed_at_final(uav_bus, STOPS[-1], inst, home_amsl_m)
    assert miss < 3.0
    distances = check_clear(flown(inst), [zone])
    assert not [e for e in events.of("error")]
    result("one UAV", home_amsl_m=home_amsl_m, flight_s=round(time.monotonic() - t0, 1),
           takeoff_ms=started["ms"], landed_from_final_m=round(miss, 2),
           min_distance_to_zone_m=distances, fence_uploads=len(events.of("fence")),
           margin_events=len(events.of("margin")))


def test_a_zone_added_in_flight_across_the_leg_ahead_is_flown_around(
        px4: Px4Sitl, uav_bus: UavBus, map_service: MapServiceRunner, map_client: MapClient,
        processes: Processes, router: Router, tmp_path: Path) -> None:
    inst = px4.start(FRAME.to_wgs84(*STOPS[0]), 500.0, PARAMS)
    start_planner(processes, router, uav_bus.fleet, "p1", tmp_path / "planner.log")
    events = start_agent(processes, router, uav_bus.fleet, "p1", inst, tmp_path / "agent.log")
    uav_bus.send_mission(px4_mission(uav_bus.fleet, "p1", STOPS))
    events.wait("started", 90)
    wait_until(lambda: (t := uav_bus.last_telemetry()) is not None and "T1" in t.targets_done,
               120, "T1 reached")
    # across the leg T1 (160, 70) -> T2 (320, 0), ahead of the UAV
    zone = square_zone("Z1", east_m=250.0, north_m=31.0, side_m=40.0)
    t_edit = time.monotonic()
    reply = map_client.add(zone)
    assert reply.accepted
    repair = events.wait("repair", 30)
    t_repair = event_time(events, "repair", t_edit)
    events.wait("complete", 400)
    assert [p.target_id for p in uav_bus.events("target_reached")] == ["T1", "T2"]
    miss = landed_at_final(uav_bus, STOPS[-1], inst, 500.0)
    assert miss < 3.0
    distances = check_clear(flown(inst), [zone])
    holds = events.of("hold")
    result("zone added in flight", repair_upload_ms=repair["upload_ms"],
           repair_continue_ms=repair["continue_ms"],
           zone_edit_to_continue_ms=round((t_repair - t_edit) * 1e3, 1),
           held_first=[h["reason"] for h in holds], landed_from_final_m=round(miss, 2),
           min_distance_to_zone_m=distances, fence_uploads=len(events.of("fence")))


def test_holds_before_a_zone_when_no_repair_comes(
        px4: Px4Sitl, uav_bus: UavBus, map_service: MapServiceRunner, map_client: MapClient,
        processes: Processes, router: Router, tmp_path: Path) -> None:
    inst = px4.start(FRAME.to_wgs84(*STOPS[0]), 500.0, PARAMS)
    planner = start_planner(processes, router, uav_bus.fleet, "p1", tmp_path / "planner.log")
    events = start_agent(processes, router, uav_bus.fleet, "p1", inst, tmp_path / "agent.log")
    uav_bus.send_mission(px4_mission(uav_bus.fleet, "p1", STOPS))
    events.wait("started", 90)
    wait_until(lambda: (t := uav_bus.last_telemetry()) is not None and "T1" in t.targets_done,
               120, "T1 reached")
    planner.send_signal(signal.SIGKILL)  # no repair will come
    planner.wait(10)
    # across the last leg, T2 (320, 0) -> the final point (320, -60): the hold rule (not hold
    # first: the leg being flown is clear) stops the UAV before it
    zone = square_zone("Z1", east_m=320.0, north_m=-30.0, side_m=24.0)
    assert map_client.add(zone).accepted
    hold = events.wait("hold", 120)

    def stopped() -> bool:
        t = uav_bus.last_telemetry()
        return t is not None and t.state is wire.VehicleState.HOLDING and \
            math.hypot(t.velocity_m_s[0], t.velocity_m_s[1]) < 0.3
    wait_until(stopped, 60, "holding, stopped")
    time.sleep(5.0)  # it stays
    held = uav_bus.last_telemetry()
    assert held is not None and held.state is wire.VehicleState.HOLDING
    poly = zone_polygon(zone)
    held_gap = poly.exterior.distance(Point(local(held.position)))
    assert not poly.contains(Point(local(held.position)))
    # a planner again: it re-plans from where the UAV is, the vehicle resumes and lands
    start_planner(processes, router, uav_bus.fleet, "p1", tmp_path / "planner-2.log")
    events.wait("resumed", 60)
    events.wait("complete", 400)
    assert [p.target_id for p in uav_bus.events("target_reached")] == ["T1", "T2"]
    assert landed_at_final(uav_bus, STOPS[-1], inst, 500.0) < 3.0
    distances = check_clear(flown(inst), [zone])
    result("hold without repair", hold_by=hold["by"], hold_reason=hold["reason"],
           held_from_zone_m=round(held_gap, 2), min_distance_to_zone_m=distances)


def test_two_uavs_fly_their_missions(
        px4: Px4Sitl, session: zenoh.Session, fleet_name: str, map_service: MapServiceRunner,
        map_client: MapClient, processes: Processes, router: Router, tmp_path: Path) -> None:
    zone = square_zone("Z0", east_m=80.0, north_m=35.0, side_m=40.0)
    assert map_client.add(zone).accepted
    buses = {uav: UavBus(session, fleet_name, uav) for uav in ("a", "b")}
    try:
        runs: dict[str, tuple[Events, Px4Instance, list[tuple[float, float]]]] = {}
        for k, uav in enumerate(("a", "b")):
            stops = [(x, y - 150.0 * k) for x, y in STOPS]
            inst = px4.start(FRAME.to_wgs84(*stops[0]), 500.0, PARAMS)
            start_planner(processes, router, fleet_name, uav, tmp_path / f"planner-{uav}.log")
            runs[uav] = (start_agent(processes, router, fleet_name, uav, inst,
                                     tmp_path / f"agent-{uav}.log"), inst, stops)
        for uav, (_events, _inst, stops) in runs.items():
            buses[uav].send_mission(px4_mission(fleet_name, uav, stops))
        out = {}
        for uav, (events, inst, stops) in runs.items():
            events.wait("complete", 400)
            assert [p.target_id for p in buses[uav].events("target_reached")] == ["T1", "T2"]
            miss = landed_at_final(buses[uav], stops[-1], inst, 500.0)
            assert miss < 3.0
            out[uav] = {"sysid": inst.sysid, "landed_from_final_m": round(miss, 2),
                        "min_distance_to_zone_m": check_clear(flown(inst), [zone])}
        result("two UAVs", uavs=out)
    finally:
        for bus in buses.values():
            bus.close()
