"""The simulated vehicle as a real process, with a real planner agent, map service and router.

Each test plays the operator (zone edits) and the mission source; every process is killed by
PID at teardown; waits poll with deadlines.
"""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import pytest
from shapely.geometry import LineString, Point

from fleet.contract import messages as wire
from fleet.services.map_client import MapClient
from fleet.vehicle.agent import REPLAYED
from fleet.vehicle.rules import HOLD_BUFFER_M
from tests.conftest import MapServiceRunner, Processes, Router, square_zone, wait_until
from tests.fleet_fixtures import (
    UavBus,
    local,
    mission,
    never_enters,
    read_track,
    start_planner,
    start_vehicle_at,
    uav_bus_fixture,
    vehicle_argv,
    wait_ready_line,
    zone_polygon,
)

UAV = "v1"
SCALE = "25"
#: start, four targets, final (local metres)
STOPS = [(0.0, 0.0), (300.0, 200.0), (600.0, 0.0), (900.0, 200.0), (1200.0, 0.0), (1500, 0)]


uav_bus = uav_bus_fixture(UAV)


def start_vehicle(processes: Processes, router: Router, fleet: str, tmp_path: Path,
                  *extra: str, name: str = "vehicle"):  # type: ignore[no-untyped-def]
    return start_vehicle_at(processes, router, fleet, UAV, STOPS[0], tmp_path / f"{name}.log",
                            "--time-scale", SCALE, "--track-file", str(tmp_path / "track.jsonl"),
                            *extra)


def test_mission_with_four_targets_completes(
        uav_bus: UavBus, map_service: MapServiceRunner, processes: Processes, router: Router,
        tmp_path: Path) -> None:
    start_planner(processes, router, uav_bus.fleet, UAV, tmp_path / "planner.log")
    start_vehicle(processes, router, uav_bus.fleet, tmp_path)
    wait_until(lambda: uav_bus.last_telemetry() is not None, 10, "idle telemetry")
    first = uav_bus.last_telemetry()
    assert first is not None and first.state is wire.VehicleState.IDLE
    uav_bus.send_mission(mission(uav_bus.fleet, UAV, STOPS))
    wait_until(lambda: uav_bus.events("mission_complete"), 40, "mission_complete")
    last = uav_bus.last_telemetry()
    assert last is not None
    assert sorted(last.targets_done) == ["T1", "T2", "T3", "T4"]
    reached = [p.target_id for p in uav_bus.events("target_reached")]
    assert reached == ["T1", "T2", "T3", "T4"]
    wait_until(lambda: (t := uav_bus.last_telemetry()) is not None
               and t.state is wire.VehicleState.LANDED, 5, "landed telemetry")
    landed = uav_bus.last_telemetry()
    assert landed is not None and landed.alt_m == 0.0
    assert Point(local(landed.position)).distance(Point(STOPS[-1])) < 1e-3
    states = [s.message.state for s in uav_bus.snapshot("telemetry")]  # type: ignore[attr-defined]
    for expected in ("climbing", "en-route", "at-target", "landing", "landed"):
        assert wire.VehicleState(expected) in states
    status = uav_bus.status()
    assert status is not None and status.state is wire.VehicleState.LANDED
    # it flew exactly along the path: every track point lies on the published polylines
    paths = [s.message for s in uav_bus.snapshot("paths")]
    lines = [LineString([local(p) for leg in path.legs for p in leg.waypoints])  # type: ignore[attr-defined]
             for path in paths]
    track = read_track(tmp_path / "track.jsonl")
    for point in track:
        assert min(line.distance(Point(point["xy"])) for line in lines) < 1e-6


#: one long leg east, then north to the final point (local metres)
LINE = [(0.0, 0.0), (1300.0, 0.0), (1300.0, 150.0)]


def _after(track: list[dict[str, object]], t0: float) -> list[tuple[float, float]]:
    return [tuple(p["xy"]) for p in track if float(p["t"]) >= t0]  # type: ignore[arg-type,misc]


def test_zone_across_the_leg_ahead_is_never_entered(
        uav_bus: UavBus, map_service: MapServiceRunner, map_client: MapClient,
        processes: Processes, router: Router, tmp_path: Path) -> None:
    start_planner(processes, router, uav_bus.fleet, UAV, tmp_path / "planner.log")
    start_vehicle(processes, router, uav_bus.fleet, tmp_path, "--time-scale", "20")
    uav_bus.send_mission(mission(uav_bus.fleet, UAV, LINE, hover_s=2.0))
    wait_until(lambda: uav_bus.en_route_past(150.0), 30, "the vehicle en route")
    here = local(uav_bus.last_telemetry().position)  # type: ignore[union-attr]
    zone = square_zone("ahead", here[0] + 650.0, 0.0, side_m=150.0)
    poly = zone_polygon(zone)
    reply = map_client.add(zone)
    accepted_at = time.monotonic()
    assert reply.accepted
    wait_until(lambda: uav_bus.events("mission_complete"), 60, "mission_complete")
    repaired = [s.message for s in uav_bus.snapshot("paths")
                if s.message.map_revision >= reply.revision]  # type: ignore[attr-defined]
    assert repaired, "the planner published a repaired path"
    flown = {s.message.path_revision for s in uav_bus.snapshot("telemetry")}  # type: ignore[attr-defined]
    assert repaired[0].path_revision in flown  # type: ignore[attr-defined]
    # Exact replay: the flown track (every vertex passed and the position at every step of the
    # event-driven loop: straight between samples) from the moment the zone was accepted, all
    # the way to the final point, never meets the zone's interior ...
    track = _after(read_track(tmp_path / "track.jsonl"), accepted_at)
    assert len(track) > 10 and Point(track[-1]).distance(Point(LINE[-1])) < 1e-3
    never_enters(track, poly)
    # ... nor does any telemetry position.
    for s in uav_bus.snapshot("telemetry"):
        if s.at >= accepted_at:
            where = Point(local(s.message.position))  # type: ignore[attr-defined]
            assert not poly.contains(where) or poly.exterior.distance(where) < 1e-6
    last = uav_bus.last_telemetry()
    assert last is not None and last.targets_done == ["T1"]


def test_holds_before_a_zone_while_the_planner_is_paused_then_resumes(
        uav_bus: UavBus, map_service: MapServiceRunner, map_client: MapClient,
        processes: Processes, router: Router, tmp_path: Path) -> None:
    planner = start_planner(processes, router, uav_bus.fleet, UAV, tmp_path / "planner.log")
    start_vehicle(processes, router, uav_bus.fleet, tmp_path, "--time-scale", "20")
    uav_bus.send_mission(mission(uav_bus.fleet, UAV, LINE, hover_s=2.0))
    wait_until(lambda: uav_bus.en_route_past(150.0), 30, "the vehicle en route")
    here = local(uav_bus.last_telemetry().position)  # type: ignore[union-attr]
    zone = square_zone("block", here[0] + 650.0, 0.0, side_m=150.0)
    poly = zone_polygon(zone)
    os.kill(planner.pid, signal.SIGSTOP)
    try:
        reply = map_client.add(zone)
        accepted_at = time.monotonic()
        assert reply.accepted

        def holding() -> bool:
            t = uav_bus.last_telemetry()
            return t is not None and t.state is wire.VehicleState.HOLDING

        wait_until(holding, 20, "the vehicle to hold")
        held = uav_bus.last_telemetry()
        assert held is not None and held.velocity_m_s[:2] == (0.0, 0.0)
        where = Point(local(held.position))
        assert not poly.contains(where)
        assert where.distance(poly) == pytest.approx(HOLD_BUFFER_M, abs=1e-3)
        assert uav_bus.events("holding")
        n = len(uav_bus.snapshot("telemetry"))  # it stays there while the planner is paused
        wait_until(lambda: len(uav_bus.snapshot("telemetry")) >= n + 3, 5, "3 more samples")
        still = uav_bus.last_telemetry()
        assert still is not None and still.state is wire.VehicleState.HOLDING
        assert Point(local(still.position)).distance(where) < 1e-6
    finally:
        os.kill(planner.pid, signal.SIGCONT)
    wait_until(lambda: uav_bus.events("resumed"), 20, "resumed")
    wait_until(lambda: uav_bus.events("mission_complete"), 60, "mission_complete")
    track = _after(read_track(tmp_path / "track.jsonl"), accepted_at)
    never_enters(track, poly)


def test_crash_fault_exits_70_and_a_restart_resumes_from_the_state_file(
        uav_bus: UavBus, map_service: MapServiceRunner, processes: Processes, router: Router,
        tmp_path: Path) -> None:
    state = tmp_path / "v1.state.json"
    start_planner(processes, router, uav_bus.fleet, UAV, tmp_path / "planner.log")
    crashing = start_vehicle(processes, router, uav_bus.fleet, tmp_path, "--state-file",
                             str(state), "--fault-crash-after-s", "3.0")
    uav_bus.send_mission(mission(uav_bus.fleet, UAV, STOPS))
    wait_until(lambda: crashing.poll() is not None, 30, "the injected crash")
    assert crashing.returncode == 70
    before = uav_bus.last_telemetry()
    assert before is not None and before.state is not wire.VehicleState.LANDED
    assert 1 <= len(before.targets_done) < 4, before.targets_done
    n_before = len(uav_bus.snapshot("telemetry"))
    start_vehicle(processes, router, uav_bus.fleet, tmp_path, "--state-file", str(state),
                  name="vehicle-2")
    wait_until(lambda: len(uav_bus.snapshot("telemetry")) > n_before, 10, "telemetry again")
    resumed = uav_bus.snapshot("telemetry")[n_before].message
    assert isinstance(resumed, wire.Telemetry)
    # in the air, where it was, with what it had done: not a fresh start on the ground
    assert resumed.state not in (wire.VehicleState.IDLE, wire.VehicleState.LANDED)
    assert resumed.alt_m > 0
    assert resumed.targets_done[:len(before.targets_done)] == before.targets_done
    assert Point(local(resumed.position)).distance(Point(local(before.position))) < 100.0
    wait_until(lambda: uav_bus.events("mission_complete"), 40, "mission_complete")
    last = uav_bus.last_telemetry()
    assert last is not None and sorted(last.targets_done) == ["T1", "T2", "T3", "T4"]
    events = uav_bus.events("target_reached")
    reached = [p.target_id for p in events if p.detail != REPLAYED]
    assert sorted(reached) == ["T1", "T2", "T3", "T4"]  # each target flown once, across the crash
    # at-least-once: the restart published again what its state file had done (a kill can lose
    # an event put just before it), and nothing it had not done
    replayed = {p.target_id for p in events if p.detail == REPLAYED}
    assert set(before.targets_done) <= replayed <= {"T1", "T2", "T3", "T4"}, replayed


def test_telemetry_drop_and_delay_faults(
        uav_bus: UavBus, map_service: MapServiceRunner, processes: Processes, router: Router,
        tmp_path: Path) -> None:
    start_vehicle(processes, router, uav_bus.fleet, tmp_path, "--rate-hz", "20",
                  "--fault-seed", "7", "--fault-drop-telemetry", "0.5",
                  "--fault-delay-s", "0.5")
    check_telemetry_faults(uav_bus, processes)


def check_telemetry_faults(uav_bus: UavBus, processes: Processes) -> None:
    """``--fault-drop-telemetry 0.5 --fault-delay-s 0.5`` at 20 Hz: about half the samples
    dropped, the rest half a second late, the status query not delayed; then a clean stop."""
    wait_until(lambda: len(uav_bus.snapshot("telemetry")) >= 30, 15, "30 samples")
    got = uav_bus.snapshot("telemetry")
    seqs = [s.message.seq for s in got]  # type: ignore[attr-defined]
    span = seqs[-1] - seqs[0] + 1
    assert seqs == sorted(seqs) and 0.3 < len(seqs) / span < 0.7  # about half dropped
    lags = sorted(s.wall - s.message.time.timestamp() for s in got)  # type: ignore[attr-defined]
    assert 0.45 < lags[len(lags) // 2] < 1.5  # published half a second late
    status = uav_bus.status()  # the status query is not delayed: the latest sample
    assert status is not None and status.seq >= seqs[-1]
    vehicle = processes.started[-1]
    vehicle.terminate()  # SIGTERM, by PID: a clean stop
    assert vehicle.wait(timeout=10) == 0


def test_vehicle_started_after_its_planner_gets_the_current_path(
        uav_bus: UavBus, map_service: MapServiceRunner, processes: Processes, router: Router,
        tmp_path: Path) -> None:
    start_planner(processes, router, uav_bus.fleet, UAV, tmp_path / "planner.log")
    uav_bus.send_mission(mission(uav_bus.fleet, UAV, STOPS[:3], hover_s=1.0))
    wait_until(lambda: uav_bus.snapshot("paths"), 20, "the first path")
    first = uav_bus.snapshot("paths")[-1].message
    assert isinstance(first, wire.Path)
    # no --start: it stands at the path's first point (the planner's cache delivers the path)
    proc = processes.start(vehicle_argv(router, uav_bus.fleet, UAV, "--time-scale", SCALE),
                           tmp_path / "vehicle.log")
    wait_ready_line(proc, 20)
    wait_until(lambda: uav_bus.last_telemetry() is not None, 10, "telemetry")
    t = uav_bus.last_telemetry()
    assert t is not None and t.mission_id == "m1" and t.path_revision >= first.path_revision
    assert Point(local(t.position)).distance(Point(STOPS[0])) < 1e-3
    wait_until(lambda: uav_bus.events("mission_complete"), 30, "mission_complete")


def test_zone_appearing_around_the_vehicle_is_left_by_the_planners_way_out(
        uav_bus: UavBus, map_service: MapServiceRunner, map_client: MapClient,
        processes: Processes, router: Router, tmp_path: Path) -> None:
    start_planner(processes, router, uav_bus.fleet, UAV, tmp_path / "planner.log")
    start_vehicle(processes, router, uav_bus.fleet, tmp_path, "--time-scale", "20")
    uav_bus.send_mission(mission(uav_bus.fleet, UAV, LINE, hover_s=2.0))
    wait_until(lambda: uav_bus.en_route_past(200.0), 30, "the vehicle en route")
    here = local(uav_bus.last_telemetry().position)  # type: ignore[union-attr]
    # a square around the vehicle and 200 m ahead of it (it cannot brake out of it)
    zone = square_zone("around", here[0] + 100.0, 0.0, side_m=400.0)
    poly = zone_polygon(zone)
    reply = map_client.add(zone)
    assert reply.accepted
    wait_until(lambda: uav_bus.events("escaping"), 20, "escaping")
    escapes = [s.message for s in uav_bus.snapshot("paths")
               if s.message.escape is not None]  # type: ignore[attr-defined]
    assert escapes and escapes[-1].map_revision >= reply.revision  # type: ignore[attr-defined]

    # The exit point is free (planner_core nudges it out of double-precision rounding), so the
    # path after the escape has legs to the targets and the final point: the mission completes.
    wait_until(lambda: bool(uav_bus.events("mission_complete")), 60,
               "mission_complete after the escape")
    # once out of the zone it never goes back in
    track = [tuple(p["xy"]) for p in read_track(tmp_path / "track.jsonl")]
    out_at = max(k for k, p in enumerate(track) if poly.contains(Point(p))
                 and poly.exterior.distance(Point(p)) > 1e-6) + 1
    never_enters(track[out_at:], poly)  # type: ignore[arg-type]
    last = uav_bus.last_telemetry()
    assert last is not None and last.targets_done == ["T1"]
