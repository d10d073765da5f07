"""The map lease with real processes on loopback: map service heartbeats, the sim vehicle holds
when they stop (here: the map service is frozen with SIGSTOP, the loopback twin of a cut link)
and resumes once it has the latest map again. The partition across network namespaces is in
test_links_partition.py."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import zenoh
from shapely.geometry import Point

from fleet.contract import keys
from fleet.contract import messages as wire
from fleet.services.map_client import MapClient
from tests.conftest import MapServiceRunner, Processes, Router, wait_until
from tests.fleet_fixtures import (
    UavBus,
    local,
    mission,
    read_track,
    start_planner,
    start_vehicle_at,
    uav_bus_fixture,
    vehicle_argv,
)

UAV = "v1"
LINE = [(0.0, 0.0), (1300.0, 0.0), (1300.0, 150.0)]
LEASE_S = 3.0


uav_bus = uav_bus_fixture(UAV)


def test_the_map_service_sends_heartbeats_of_its_revision(
        session: zenoh.Session, map_service: MapServiceRunner, map_client: MapClient,
        fleet_name: str) -> None:
    from tests.conftest import circle_zone

    beats: list[wire.MapHeartbeat] = []
    sub = session.declare_subscriber(
        keys.map_heartbeat(fleet_name),
        lambda s: beats.append(wire.MapHeartbeat.model_validate_json(s.payload.to_bytes())))
    try:
        wait_until(lambda: len(beats) >= 3, 5, "three heartbeats")
        assert beats[-1].lease_s == LEASE_S and beats[-1].period_s == 0.5
        reply = map_client.add(circle_zone("hb", 500.0, 500.0, 50.0))
        assert reply.accepted
        wait_until(lambda: beats[-1].revision == reply.revision, 5, "a heartbeat of the edit")
        assert beats[-1].digest == map_client.status().digest
        assert [b.seq for b in beats] == sorted(b.seq for b in beats)
    finally:
        sub.undeclare()  # type: ignore[no-untyped-call]


def test_vehicle_holds_within_the_lease_when_the_map_falls_silent_then_resumes(
        uav_bus: UavBus, map_service: MapServiceRunner, processes: Processes, router: Router,
        tmp_path: Path) -> None:
    start_planner(processes, router, uav_bus.fleet, UAV, tmp_path / "planner.log")
    start_vehicle_at(processes, router, uav_bus.fleet, UAV, LINE[0],
                     tmp_path / "vehicle.log", "--time-scale", "5", "--track-file",
                     str(tmp_path / "track.jsonl"))
    uav_bus.send_mission(mission(uav_bus.fleet, UAV, LINE, hover_s=1.0))
    wait_until(lambda: uav_bus.en_route_past(100.0), 30, "the vehicle en route")
    flying = uav_bus.last_telemetry()
    # the valid twin: with heartbeats it flies, lease fresh, no hold reason
    assert flying is not None and flying.map_lease == "fresh" and flying.hold_reason == ""
    assert map_service.proc is not None
    os.kill(map_service.proc.pid, signal.SIGSTOP)
    silent_at = time.monotonic()
    try:
        def held() -> bool:
            t = uav_bus.last_telemetry()
            return (t is not None and t.state is wire.VehicleState.HOLDING
                    and t.map_lease == "expired")

        wait_until(held, LEASE_S + 1.0 + 1.0, "the vehicle to hold for the map lease")
        hold = uav_bus.last_telemetry()
        assert hold is not None and "map lease expired" in hold.hold_reason
        assert hold.velocity_m_s[:2] == (0.0, 0.0)
        # it stopped on its path (the straight first leg), before its end
        x, y = local(hold.position)
        assert abs(y) < 1e-6 and 100.0 <= x < 1300.0
        # one holding event for the hold, not one per loop step
        assert len([e for e in uav_bus.events("holding") if "map lease" in e.detail]) == 1
        n = len(uav_bus.snapshot("telemetry"))
        wait_until(lambda: len(uav_bus.snapshot("telemetry")) >= n + 5, 5, "5 more samples")
        still = uav_bus.last_telemetry()
        assert still is not None and still.state is wire.VehicleState.HOLDING
        assert Point(local(still.position)).distance(Point(x, y)) < 1e-6
        first_hold = min(s.at for s in uav_bus.snapshot("telemetry")
                         if s.message.state is wire.VehicleState.HOLDING)  # type: ignore[attr-defined]
        assert first_hold - silent_at <= LEASE_S + 1.0
    finally:
        os.kill(map_service.proc.pid, signal.SIGCONT)
    wait_until(lambda: uav_bus.events("resumed"), 10, "resumed once the map is back")
    wait_until(lambda: uav_bus.events("mission_complete"), 60, "mission_complete")
    last = uav_bus.last_telemetry()
    assert last is not None and last.map_lease == "fresh"
    assert read_track(tmp_path / "track.jsonl")


def test_vehicle_lease_flag_refuses_a_bad_value_and_runs_with_a_good_one(
        uav_bus: UavBus, map_service: MapServiceRunner, processes: Processes, router: Router,
        tmp_path: Path) -> None:
    """--map-lease-s on the vehicle: a bad value is refused at start (nothing runs), a good one
    is used instead of the heartbeat's."""
    bad = processes.start(vehicle_argv(router, uav_bus.fleet, UAV, "--map-lease-s", "-1"),
                          tmp_path / "bad.log")
    assert bad.wait(timeout=30) == 2
    assert "--map-lease-s" in (tmp_path / "bad.log").read_text()
    start_vehicle_at(processes, router, uav_bus.fleet, UAV, LINE[0], tmp_path / "vehicle.log",
                     "--map-lease-s", "1.5")
    wait_until(lambda: (t := uav_bus.last_telemetry()) is not None and t.map_lease == "fresh",
               10, "a fresh lease")


def test_a_zone_published_with_lead_time_is_never_entered_though_its_opening_is_not_heard(
        uav_bus: UavBus, map_service: MapServiceRunner, map_client: MapClient,
        processes: Processes, router: Router, tmp_path: Path) -> None:
    """The map service is frozen right after it accepted a zone that opens 4 s later, so the
    opening (a map change) is never heard; a long vehicle lease (60 s) keeps the lease rule
    out of it: the vehicle opens the zone by its own clock and holds before it. The planner
    is frozen too before the zone is added: it would route around the zone before it opens
    (4-D, tests/test_links_lead_time.py), and this is the vehicle's rule on its own."""
    from datetime import timedelta

    from tests.conftest import square_zone
    from tests.fleet_fixtures import never_enters, zone_polygon

    planner = start_planner(processes, router, uav_bus.fleet, UAV, tmp_path / "planner.log")
    start_vehicle_at(processes, router, uav_bus.fleet, UAV, LINE[0],
                     tmp_path / "vehicle.log", "--time-scale", "5", "--map-lease-s",
                     "60", "--track-file", str(tmp_path / "track.jsonl"))
    uav_bus.send_mission(mission(uav_bus.fleet, UAV, LINE, hover_s=1.0))
    wait_until(lambda: uav_bus.en_route_past(100.0), 30, "the vehicle en route")
    here = local(uav_bus.last_telemetry().position)  # type: ignore[union-attr]
    opens = wire.utc_now() + timedelta(seconds=4)
    zone = square_zone("lead", here[0] + 700.0, 0.0, side_m=100.0,
                       validity={"start": opens.isoformat()})
    poly = zone_polygon(zone)
    os.kill(planner.pid, signal.SIGSTOP)
    reply = map_client.add(zone)
    assert reply.accepted
    assert map_service.proc is not None
    os.kill(map_service.proc.pid, signal.SIGSTOP)
    try:
        def held() -> bool:
            t = uav_bus.last_telemetry()
            return t is not None and t.state is wire.VehicleState.HOLDING

        wait_until(held, 20, "the vehicle to hold before the zone")
        hold = uav_bus.last_telemetry()
        assert hold is not None and "lead" in hold.hold_reason
        assert hold.map_lease == "fresh"  # the lease did not do it
        assert wire.utc_now() >= opens - timedelta(seconds=1)  # not before its time
        where = Point(local(hold.position))
        assert not poly.contains(where) and where.distance(poly) < 30.0
    finally:
        os.kill(map_service.proc.pid, signal.SIGCONT)
        os.kill(planner.pid, signal.SIGCONT)
    wait_until(lambda: uav_bus.events("mission_complete"), 60, "mission_complete")
    never_enters([tuple(p["xy"]) for p in read_track(tmp_path / "track.jsonl")],  # type: ignore[misc]
                 poly)
