"""The coordinator's state is durable, and an unreachable route is a status, never ``inf``.

- unit: a zone over a UAV's start gives ``route_status == "unreachable"`` and a status message
  that builds (it used to carry ``planned_length_m=inf`` and kill the coordinator);
- unit: ``to_state`` → JSON → ``restore`` gives back the same allocation, and nothing is
  re-shared by the restore itself;
- end to end (real router, map service, coordinator, and per UAV a planner agent and a sim
  vehicle, all processes): the coordinator is killed with SIGKILL mid-mission and restarted on
  the same ``--state-db``; it continues the same mission (an update after the restart is an
  update, not a new mission) and every target is visited exactly once.
"""

from __future__ import annotations

import json
import subprocess
import threading
from collections import Counter
from datetime import UTC, datetime
from pathlib import Path
from types import MappingProxyType

import zenoh

from fleet.contract import keys
from fleet.contract import messages as wire
from fleet.contract.geodesy import LocalFrame
from fleet.services.allocation import SearchLimits
from fleet.services.coordinator import CoordinatorCore
from fleet.services.map_client import MapState
from tests.conftest import (
    FRAME,
    MapServiceRunner,
    Processes,
    Router,
    fleet_argv,
    square_zone,
    wait_until,
)
from tests.fleet_fixtures import start_planner, vehicle_argv, wait_ready_line

DET = SearchLimits(time_limit_s=0.2, metaheuristic="greedy_descent")
T0 = datetime(2026, 1, 1, tzinfo=UTC)


def _fleet_mission(frame: LocalFrame, fleet: str, uavs: dict[str, tuple[float, float]],
                   targets: dict[str, tuple[float, float]], mission_id: str = "m"
                   ) -> wire.FleetMission:
    return wire.FleetMission(
        fleet=fleet, mission_id=mission_id,
        uavs=[wire.FleetUav(id=u, start=frame.to_wgs84(*xy)) for u, xy in uavs.items()],
        targets=[wire.FleetTarget(id=t, position=frame.to_wgs84(*xy))
                 for t, xy in targets.items()],
        issued_at=T0)


def test_a_zone_over_a_uav_start_is_an_unreachable_status_not_inf() -> None:
    frame = LocalFrame.at((11.0, 48.0))
    core = CoordinatorCore("f", frame, limits=DET)
    zone = square_zone("z", 0.0, 0.0, 50.0)
    core.on_map(MapState(1, MappingProxyType({"z": zone}), frozenset({"z"})))
    fm = _fleet_mission(frame, "f", {"a": (0.0, 0.0), "b": (900.0, 0.0)},
                        {"A1": (0.0, 100.0), "A2": (0.0, 200.0), "B1": (900.0, 100.0)})
    assert core.submit(fm).accepted
    core.reallocate()
    status = core.status()  # used to raise: planned_length_m=inf
    by_id = {u.uav_id: u for u in status.uavs}
    assert by_id["a"].route_status == "unreachable"
    assert by_id["a"].planned_length_m == 0.0
    assert by_id["b"].route_status == "planned" and by_id["b"].planned_length_m > 0
    assert "Infinity" not in status.model_dump_json()
    # the valid twin: without the zone both routes are planned with finite lengths
    twin = CoordinatorCore("f", frame, limits=DET)
    assert twin.submit(fm).accepted
    twin.reallocate()
    assert {u.route_status for u in twin.status().uavs} == {"planned"}


def test_state_round_trip_gives_the_same_allocation_and_reshares_nothing() -> None:
    frame = LocalFrame.at((11.0, 48.0))
    core = CoordinatorCore("f", frame, limits=DET, wall=lambda: T0)
    fm = _fleet_mission(frame, "f", {"a": (0.0, 0.0), "b": (900.0, 0.0)},
                        {"A1": (0.0, 100.0), "A2": (0.0, 200.0), "B1": (900.0, 100.0)})
    core.submit(fm)
    core.reallocate()
    core.on_progress(wire.Progress(fleet="f", uav_id="a", time=T0, mission_id="m-a",
                                   event="target_reached", target_id="A1"))
    saved = json.loads(json.dumps(core.to_state()))
    again = CoordinatorCore("f", frame, limits=DET, wall=lambda: T0)
    again.restore(saved, now=100.0)
    assert again.status() == core.status()
    assert again.reallocate() == []  # a restore alone re-shares nothing
    assert again.last_missions == core.last_missions
    assert again.done == {"A1": "a"}
    # every restored UAV counts as gone until its liveliness is seen again
    again.check_lost(100.0 + 5.0, 5.0)
    assert {u.state for u in again.status().uavs} == {"lost"}
    back = CoordinatorCore("f", frame, limits=DET, wall=lambda: T0)
    back.restore(saved, now=100.0)
    for uav in ("a", "b"):
        back.on_alive(uav, True, 101.0)
    back.check_lost(200.0, 5.0)
    assert "lost" not in {u.state for u in back.status().uavs}


# --- end to end: kill -9 the coordinator mid-mission ----------------------------------------

UAVS = {"d1": (0.0, 0.0), "d2": (600.0, 0.0), "d3": (-600.0, 0.0)}
TARGETS = {f"T{k}": (east, north) for k, (east, north) in enumerate(
    [(-700, 300), (-500, 600), (-700, 900), (-100, 300), (100, 600), (0, 900),
     (500, 300), (700, 600), (500, 900)], 1)}


class Reached:
    """Every ``target_reached`` progress event of the fleet, as (uav, target)."""

    def __init__(self, session: zenoh.Session, fleet: str) -> None:
        self._lock = threading.Lock()
        self.events: list[tuple[str, str]] = []
        self._sub = session.declare_subscriber(f"{keys.fleet_prefix(fleet)}/uav/*/progress",
                                               self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        p = wire.Progress.model_validate_json(sample.payload.to_bytes())
        if p.event == "target_reached" and p.target_id:
            with self._lock:
                self.events.append((p.uav_id, p.target_id))

    def targets(self) -> list[str]:
        with self._lock:
            return [t for _u, t in self.events]

    def close(self) -> None:
        self._sub.undeclare()  # type: ignore[no-untyped-call]


def _status(session: zenoh.Session, fleet: str) -> wire.CoordinatorStatus | None:
    for reply in session.get(keys.coordinator_status(fleet), timeout=3.0):
        if reply.ok is not None:
            return wire.CoordinatorStatus.model_validate_json(reply.ok.payload.to_bytes())
    return None


def _submit(session: zenoh.Session, fm: wire.FleetMission) -> wire.FleetMissionReply:
    for reply in session.get(keys.coordinator_submit(fm.fleet),
                             payload=wire.to_json_bytes(fm), timeout=20.0):
        if reply.ok is not None:
            return wire.FleetMissionReply.model_validate_json(reply.ok.payload.to_bytes())
    raise AssertionError("no coordinator answered the submit")


def test_a_killed_coordinator_resumes_and_every_target_is_visited_once(
        router: Router, session: zenoh.Session, fleet_name: str,
        map_service: MapServiceRunner, processes: Processes, tmp_path: Path) -> None:
    db = tmp_path / "coordinator.db"
    argv = fleet_argv("coordinator", "--state-db", str(db), "--search", "greedy",
                      "--solve-time-s", "0.5", *router.bus_flags(fleet_name))

    def start_coordinator(n: int) -> subprocess.Popen[bytes]:
        proc = processes.start(argv, tmp_path / f"coordinator-{n}.log")
        wait_ready_line(proc, 30)
        return proc

    for uav, xy in UAVS.items():
        start_planner(processes, router, fleet_name, uav, tmp_path / f"planner-{uav}.log")
        processes.start(vehicle_argv(router, fleet_name, uav, "--start",
                                     "{},{}".format(*FRAME.to_wgs84(*xy)),
                                     "--time-scale", "20"), tmp_path / f"vehicle-{uav}.log")
    reached = Reached(session, fleet_name)
    try:
        first = start_coordinator(1)
        fm = _fleet_mission(FRAME, fleet_name, UAVS, TARGETS, mission_id="durable")
        reply = _submit(session, fm)
        assert reply.accepted, reply.message
        wait_until(lambda: len(reached.targets()) >= 2, 90, "two targets visited")
        first.kill()  # SIGKILL, by PID: no chance to save anything more
        first.wait(timeout=10)
        visited_before = set(reached.targets())
        assert len(visited_before) < len(TARGETS), "the mission ended before the kill"

        start_coordinator(2)
        status = _status(session, fleet_name)
        assert status is not None and status.mission_id == "durable"
        assert status.revision >= reply.revision
        owners = Counter(t for u in status.uavs for t in (*u.targets, *u.done))
        assert set(owners) | {t.id for t in status.unassigned} == set(TARGETS)
        assert max(owners.values()) == 1, owners  # no target held by two UAVs

        # the same mission continues: an update adds a target, visited targets stay visited
        extra = {**TARGETS, "T10": (0.0, 1200.0)}
        update = _submit(session, _fleet_mission(FRAME, fleet_name, UAVS, extra,
                                                 mission_id="durable"))
        assert update.accepted and update.revision > status.revision
        wait_until(lambda: set(reached.targets()) >= set(extra), 120,
                   "every target visited")
        wait_until(lambda: (_status(session, fleet_name) or status).targets_done
                   == len(extra), 30, "the coordinator to count every visit")
        final = _status(session, fleet_name)
        assert final is not None and final.targets_total == len(extra)
        assert final.rejected_inputs == 0, final.last_rejection
    finally:
        reached.close()
    counts = Counter(reached.targets())
    assert set(counts) == set(extra)
    assert all(n == 1 for n in counts.values()), counts  # each exactly once


def test_a_state_file_of_another_fleet_is_refused(tmp_path: Path) -> None:
    from fleet.services.coordinator_store import CoordinatorStore, CoordinatorStoreError

    path = tmp_path / "coordinator.db"
    store = CoordinatorStore(path, "fleet-a")
    store.save({"revision": 3}, 3)
    store.close()
    try:
        CoordinatorStore(path, "fleet-b")
    except CoordinatorStoreError as error:
        assert "fleet-a" in str(error)
    else:
        raise AssertionError("a state file of another fleet was accepted")
    again = CoordinatorStore(path, "fleet-a")  # the valid twin: its own fleet reopens it
    assert again.load() == {"revision": 3}
    again.close()
