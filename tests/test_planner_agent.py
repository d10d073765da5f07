"""The planner agent as a real process, on a real router, with a real map service: the thin
end-to-end layer (the core's decisions are tested in-process in ``test_planner_core``, among
them a zone that touches no leg).

The test plays the operator (zone edits), the mission source (an advanced publisher with a
cache, as a launcher or coordinator does) and the vehicle (telemetry).
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time
from collections.abc import Iterator
from datetime import UTC, datetime
from pathlib import Path

import pytest
import shapely
import zenoh
from shapely.geometry import LineString, Polygon
from zenoh import ext

from fleet.contract import keys
from fleet.contract import messages as wire
from fleet.services.map_client import MapClient
from tests.conftest import (
    FRAME,
    MapServiceRunner,
    Processes,
    Router,
    square_zone,
    wait_until,
)

UAV = "u1"
#: start, five targets, final (local metres): a six-leg zig-zag
STOPS = [(0, 0), (400, 300), (800, 0), (1200, 300), (1600, 0), (2000, 300), (2400, 0)]


def mission(fleet: str, revision: int = 1) -> wire.Mission:
    ll = [FRAME.to_wgs84(*p) for p in STOPS]
    return wire.Mission(
        fleet=fleet, uav_id=UAV, mission_id="m1", revision=revision, start=ll[0],
        final=ll[-1], ordered=True, altitude_m=60.0, speed_m_s=10.0,
        targets=[wire.MissionTarget(id=f"T{i}", position=p) for i, p in enumerate(ll[1:-1], 1)],
        issued_at=datetime.now(UTC))


class Bus:
    """The test's side of the bus: mission publisher, path collector, status queries."""

    def __init__(self, session: zenoh.Session, fleet: str) -> None:
        self.session, self.fleet = session, fleet
        self.paths: list[wire.Path] = []
        self._lock = threading.Lock()
        self.mission_pub = ext.declare_advanced_publisher(
            session, keys.uav(fleet, UAV, "mission"), cache=ext.CacheConfig(max_samples=1),
            sample_miss_detection=ext.MissDetectionConfig(heartbeat=0.5, sporadic_heartbeat=None),
            publisher_detection=True)
        self.path_sub = session.declare_subscriber(keys.uav(fleet, UAV, "path"), self._on_path)
        self.telemetry_pub = session.declare_publisher(keys.uav(fleet, UAV, "telemetry"))

    def _on_path(self, sample: zenoh.Sample) -> None:
        path = wire.Path.model_validate_json(sample.payload.to_bytes())
        with self._lock:
            self.paths.append(path)

    def n_paths(self) -> int:
        with self._lock:
            return len(self.paths)

    def last(self) -> wire.Path:
        with self._lock:
            return self.paths[-1]

    def status(self) -> wire.PlannerStatus | None:
        for reply in self.session.get(keys.uav(self.fleet, UAV, "planner_status"), timeout=2.0):
            if reply.ok is not None:
                return wire.PlannerStatus.model_validate_json(reply.ok.payload.to_bytes())
        return None

    def close(self) -> None:
        for declared in (self.path_sub, self.telemetry_pub, self.mission_pub):
            declared.undeclare()  # type: ignore[no-untyped-call]


@pytest.fixture
def bus(session: zenoh.Session, fleet_name: str) -> Iterator[Bus]:
    b = Bus(session, fleet_name)
    try:
        yield b
    finally:
        b.close()


def start_agent(processes: Processes, router: Router, fleet: str, log: Path,
                *extra: str) -> object:
    argv = [sys.executable, "-m", "agents.planner", "--uav", UAV, *router.bus_flags(fleet),
            "--log-level", "INFO", *extra]
    return processes.start(argv, log)


def local_legs(path: wire.Path) -> list[LineString]:
    return [LineString([FRAME.to_local(*p) for p in leg.waypoints]) for leg in path.legs]


def zone_polygon(zone: wire.Zone) -> Polygon:
    assert isinstance(zone.geometry, wire.PolygonGeometry)
    return Polygon(FRAME.ring_to_local([(p[0], p[1]) for p in zone.geometry.coordinates[0]]))


def enters(line: LineString, poly: Polygon) -> bool:
    return bool(shapely.relate_pattern(line, poly, "T********"))


def planned(bus: Bus, map_client: MapClient, processes: Processes, router: Router,
            tmp_path: Path) -> wire.Path:
    start_agent(processes, router, bus.fleet, tmp_path / "planner.log")
    bus.mission_pub.put(wire.to_json_bytes(mission(bus.fleet)))
    wait_until(lambda: bus.n_paths() >= 1, 30, "the first path")
    return bus.last()


def test_new_zone_across_one_leg_recomputes_exactly_that_leg(
        bus: Bus, map_service: MapServiceRunner, map_client: MapClient, processes: Processes,
        router: Router, tmp_path: Path) -> None:
    first = planned(bus, map_client, processes, router, tmp_path)
    assert len(first.legs) == 6 and all(len(leg.waypoints) == 2 for leg in first.legs)
    assert first.repair.full_plan
    # A square across the middle of leg 2 that meets no other leg.
    mid = local_legs(first)[2].interpolate(0.5, normalized=True)
    zone = square_zone("cut", mid.x, mid.y, side_m=60.0)
    poly = zone_polygon(zone)
    hits = [k for k, line in enumerate(local_legs(first)) if line.intersects(poly)]
    assert hits == [2]
    reply = map_client.add(zone)
    assert reply.accepted
    wait_until(lambda: bus.n_paths() >= 2, 15, "the repaired path")
    second = bus.last()
    assert second.map_revision == reply.revision
    assert second.path_revision > first.path_revision
    assert not second.repair.full_plan
    assert second.repair.recomputed == [2]
    assert second.repair.kept == [0, 1, 3, 4, 5]
    for k in (0, 1, 3, 4, 5):
        assert second.legs[k] == first.legs[k]  # the same floats: byte-identical JSON
        assert wire.to_json_bytes(second.legs[k]) == wire.to_json_bytes(first.legs[k])
    assert len(second.legs[2].waypoints) > 2
    for line in local_legs(second):
        assert not enters(line, poly)


def test_missed_changes_resynchronise_to_the_latest_revision(
        bus: Bus, map_service: MapServiceRunner, map_client: MapClient, processes: Processes,
        router: Router, tmp_path: Path) -> None:
    start = planned(bus, map_client, processes, router, tmp_path)
    agent = processes.started[-1]
    os.kill(agent.pid, signal.SIGSTOP)  # paused: it misses every change below
    try:
        zones = [square_zone(f"z{k}", *local_legs(start)[k].interpolate(
            0.5, normalized=True).coords[0], side_m=40.0) for k in (1, 3, 5)]
        revisions = [map_client.add(z).revision for z in zones]
        removed = map_client.remove("z3")
        assert removed.accepted
    finally:
        os.kill(agent.pid, signal.SIGCONT)

    def caught_up() -> bool:
        status = bus.status()
        return status is not None and status.map_revision == removed.revision

    wait_until(caught_up, 20, "the agent to catch up")
    # the status reply and the path sample travel separately: the path may arrive just after
    wait_until(lambda: bus.last().map_revision >= revisions[-1], 10, "the path for the latest map")
    last = bus.last()
    assert last.map_revision >= revisions[-1]
    for zone in (zones[0], zones[2]):  # the zones still there are avoided
        for line in local_legs(last):
            assert not enters(line, zone_polygon(zone))


def test_killed_and_restarted_agent_resumes_the_remaining_targets(
        bus: Bus, map_service: MapServiceRunner, map_client: MapClient, processes: Processes,
        router: Router, tmp_path: Path) -> None:
    first = planned(bus, map_client, processes, router, tmp_path)
    # The vehicle is on leg 2 (T2 -> T3) with T1 and T2 done.
    here = local_legs(first)[2].interpolate(0.3, normalized=True)
    stop = threading.Event()

    def fly() -> None:
        seq = 0
        while not stop.is_set():
            t = wire.Telemetry(
                fleet=bus.fleet, uav_id=UAV, seq=seq, time=datetime.now(UTC),
                position=FRAME.to_wgs84(here.x, here.y), alt_m=60.0,
                velocity_m_s=(8.0, -6.0, 0.0), state=wire.VehicleState.EN_ROUTE,
                mission_id="m1", path_revision=first.path_revision, leg_index=2,
                next_target="T3", targets_done=["T1", "T2"])
            bus.telemetry_pub.put(wire.to_json_bytes(t))
            seq += 1
            stop.wait(0.05)

    flyer = threading.Thread(target=fly, daemon=True)
    flyer.start()
    try:
        agent = processes.started[-1]
        agent.kill()  # SIGKILL, by PID
        agent.wait(timeout=10)
        before = bus.n_paths()
        start_agent(processes, router, bus.fleet, tmp_path / "planner-2.log")
        wait_until(lambda: bus.n_paths() > before, 30, "a path from the restarted agent")
        resumed = bus.last()
    finally:
        stop.set()
        flyer.join(timeout=5)
    assert resumed.path_revision > first.path_revision
    assert resumed.map_revision >= first.map_revision
    assert [t.id for t in resumed.targets] == ["T3", "T4", "T5"]
    assert sorted(resumed.done_targets) == ["T1", "T2"]
    start_ll = resumed.legs[0].waypoints[0]
    assert shapely.Point(FRAME.to_local(*start_ll)).distance(here) < 1e-6
    assert resumed.legs[-1].to_target is None


def test_bad_mission_is_ignored_and_the_agent_keeps_answering(
        bus: Bus, map_service: MapServiceRunner, map_client: MapClient, processes: Processes,
        router: Router, tmp_path: Path) -> None:
    planned(bus, map_client, processes, router, tmp_path)
    for junk in (b"\xff\x00garbage", b'{"kind": "mission"}', b'{"kind": "path"}'):
        bus.mission_pub.put(junk)
    time.sleep(0.2)
    status = bus.status()
    assert status is not None and status.state == "planned" and status.mission_id == "m1"
    assert bus.n_paths() == 1
