"""Bad input to real running processes: a planner agent, a sim vehicle and the coordinator.

One map service, planner agent, sim vehicle and coordinator (real processes, real router on
loopback) serve the whole module. Each case sends one malformed payload and asserts that the
process (1) is still alive and answers its status query, (2) kept its state, (3) counted the
rejection with a reason naming what was wrong; then it sends the case's VALID TWIN and asserts
it was accepted (so a process that rejects everything fails).

A twin that changes no visible state is followed by a *sentinel* (a payload known to be
rejected): the count must grow by exactly one, for the sentinel, so the twin was not rejected.
"""

from __future__ import annotations

import itertools
import json
import os
import subprocess
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import zenoh

from fleet.contract import keys
from fleet.contract import messages as wire
from fleet.services.allocation import SearchLimits
from fleet.services.coordinator_node import CoordinatorNode
from fleet.services.map_client import MapClient
from tests.conftest import (
    AREA_RADIUS_M,
    FRAME,
    MapServiceRunner,
    Processes,
    Router,
    fleet_argv,
    wait_until,
)
from tests.fleet_fixtures import UavBus, mission, start_planner, vehicle_argv, wait_ready_line

PLANNER_UAV = "p1"
VEHICLE_UAV = "v1"
COORD_UAV = "c1"
FAR_LON_LAT = (100.0, 48.0)  # 30+ degrees of longitude from the origin: not convertible
HUGE = (1e300, 48.0)  # finite, so the schema accepts it
OUTSIDE = FRAME.to_wgs84(AREA_RADIUS_M * 1.5, 0.0)  # convertible, outside the area
_REVISIONS = itertools.count(1)


@dataclass
class Fleet:
    name: str
    session: zenoh.Session
    procs: dict[str, subprocess.Popen[bytes]]
    logs: dict[str, Path]

    def put(self, key: str, payload: bytes) -> None:
        self.session.put(key, payload)

    def query(self, key: str, payload: bytes | None = None, timeout_s: float = 5.0) -> bytes:
        for reply in self.session.get(key, payload=payload, timeout=timeout_s):
            if reply.ok is not None:
                return bytes(reply.ok.payload.to_bytes())
        raise AssertionError(f"no answer on {key}")


@pytest.fixture(scope="module")
def fleet(router: Router, session: zenoh.Session, tmp_path_factory: pytest.TempPathFactory
          ) -> Iterator[Fleet]:
    tmp = tmp_path_factory.mktemp("bad_input_agents")
    name = f"bad-agents-{os.getpid()}"
    procs = Processes()
    client = MapClient(session, name, timeout_s=5.0)
    try:
        MapServiceRunner(router, name, tmp / "zones.db", procs, tmp).start(client)
        logs = {role: tmp / f"{role}.log" for role in ("planner", "vehicle", "coordinator")}
        planner = start_planner(procs, router, name, PLANNER_UAV, logs["planner"])
        vehicle = procs.start(vehicle_argv(router, name, VEHICLE_UAV, "--start",
                                           "{},{}".format(*FRAME.to_wgs84(0.0, 0.0))),
                              logs["vehicle"])
        coordinator = procs.start(fleet_argv("coordinator", "--search", "greedy",
                                             "--solve-time-s", "0.5",
                                             *router.bus_flags(name)), logs["coordinator"])
        for proc in (planner, vehicle, coordinator):
            wait_ready_line(proc, 30)
        # the vehicle flies only paths of its assigned mission (fleet.contract.path_trust):
        # assign it the mission the test paths belong to, as a coordinator would
        vehicle_bus = UavBus(session, name, VEHICLE_UAV)
        vehicle_bus.send_mission(mission(name, VEHICLE_UAV, [(0, 0), (250, 50), (500, 0)],
                                         mission_id="bad-input-path"))
        try:
            yield Fleet(name, session, {"planner": planner, "vehicle": vehicle,
                                        "coordinator": coordinator}, logs)
        finally:
            vehicle_bus.close()
    finally:
        procs.kill_all()


# --- status of each process ---------------------------------------------------------------

def planner_status(f: Fleet) -> wire.PlannerStatus:
    raw = f.query(keys.uav(f.name, PLANNER_UAV, "planner_status"))
    return wire.PlannerStatus.model_validate_json(raw)


def vehicle_status(f: Fleet) -> wire.Telemetry:
    raw = f.query(keys.uav(f.name, VEHICLE_UAV, "vehicle_status"))
    return wire.Telemetry.model_validate_json(raw)


def coordinator_status(f: Fleet) -> wire.CoordinatorStatus:
    raw = f.query(keys.coordinator_status(f.name))
    return wire.CoordinatorStatus.model_validate_json(raw)


# --- payload builders ---------------------------------------------------------------------

def ll(east_m: float, north_m: float) -> tuple[float, float]:
    return FRAME.to_wgs84(east_m, north_m)


def a_mission(fleet: str, *, target: tuple[float, float] | None = None,
              start: tuple[float, float] | None = None, uav: str = PLANNER_UAV,
              revision: int | None = None) -> wire.Mission:
    return wire.Mission(
        fleet=fleet, uav_id=uav, mission_id="bad-input", revision=revision or next(_REVISIONS),
        start=start or ll(0, 0), final=ll(0, 0),
        targets=[wire.MissionTarget(id="T1", position=target or ll(500, 300))],
        issued_at=wire.utc_now())


def a_telemetry(fleet: str, uav: str, position: tuple[float, float]) -> wire.Telemetry:
    return wire.Telemetry(fleet=fleet, uav_id=uav, seq=next(_REVISIONS), time=wire.utc_now(),
                          position=position, alt_m=0.0, velocity_m_s=(0.0, 0.0, 0.0),
                          state=wire.VehicleState.IDLE)


def a_path(fleet: str, *, waypoint: tuple[float, float] | None = None,
           escape: list[tuple[float, float]] | None = None,
           target: tuple[float, float] | None = None) -> wire.Path:
    t1 = target or ll(300, 0)
    mid = waypoint or ll(150, 10)
    return wire.Path(
        fleet=fleet, uav_id=VEHICLE_UAV, mission_id="bad-input-path", mission_revision=1,
        path_revision=next(_REVISIONS) + 1_000_000, map_revision=0, altitude_m=30.0,
        speed_m_s=10.0,
        legs=[wire.PathLeg(from_target=None, to_target="T1", waypoints=[ll(0, 0), mid, t1],
                           length_m=300.0),
              wire.PathLeg(from_target="T1", to_target=None, waypoints=[t1, ll(0, 0)],
                           length_m=300.0)],
        targets=[wire.MissionTarget(id="T1", position=t1,
                                    task=wire.Task(type="hover", duration_s=1000))],
        escape=escape, length_m=600.0,
        repair=wire.RepairInfo(full_plan=True, compute_ms=1.0), planned_at=wire.utc_now())


def a_fleet_mission(fleet: str, *, target: tuple[float, float] | None = None,
                    home: tuple[float, float] | None = None) -> wire.FleetMission:
    return wire.FleetMission(
        fleet=fleet, mission_id="bad-input",
        uavs=[wire.FleetUav(id=COORD_UAV, start=home or ll(0, 0))],
        targets=[wire.FleetTarget(id="T1", position=target or ll(400, 400)),
                 wire.FleetTarget(id="T2", position=ll(-400, 200))],
        issued_at=wire.utc_now())


def as_json(model: wire.WireModel, **replace: Any) -> bytes:
    """The model's JSON with top-level fields replaced (to build what a model refuses)."""
    data = model.model_dump(mode="json")
    data.update(replace)
    return json.dumps(data).encode()


# --- the cases ----------------------------------------------------------------------------

@dataclass(frozen=True)
class Case:
    name: str
    bad: Callable[[str], bytes]
    reason: str  # a fragment the counted reason must contain
    twin: Callable[[str], bytes]


PLANNER_MISSION_CASES = [
    Case("target-far-lon", lambda f: as_json(a_mission(f, target=FAR_LON_LAT)),
         "targets[0].position", lambda f: as_json(a_mission(f))),
    Case("target-1e300", lambda f: as_json(a_mission(f, target=HUGE)),
         "targets[0].position", lambda f: as_json(a_mission(f, target=ll(-800, 100)))),
    Case("start-outside-area", lambda f: as_json(a_mission(f, start=OUTSIDE)),
         "start: ", lambda f: as_json(a_mission(f, start=ll(100, -100)))),
    Case("not-json", lambda f: b"\x00\xffnot json", "invalid json",
         lambda f: as_json(a_mission(f))),
    Case("other-uav", lambda f: as_json(a_mission(f, uav="someone-else")), "not this UAV",
         lambda f: as_json(a_mission(f))),
    Case("nan-altitude", lambda f: as_json(a_mission(f), altitude_m="NaN"), "altitude_m",
         lambda f: as_json(a_mission(f), altitude_m=60.0)),
]


@pytest.mark.parametrize("case", PLANNER_MISSION_CASES, ids=lambda c: c.name)
def test_planner_agent_rejects_a_bad_mission_and_accepts_its_twin(fleet: Fleet,
                                                                  case: Case) -> None:
    key = keys.uav(fleet.name, PLANNER_UAV, "mission")
    before = planner_status(fleet)
    fleet.put(key, case.bad(fleet.name))
    wait_until(lambda: planner_status(fleet).rejected_inputs == before.rejected_inputs + 1,
               15, "the planner to count the rejection")
    after = planner_status(fleet)
    assert fleet.procs["planner"].poll() is None
    assert case.reason.lower() in after.last_rejection.lower(), after.last_rejection
    assert key in after.last_rejection  # the sender's key
    assert (after.mission_id, after.mission_revision, after.path_revision) == (
        before.mission_id, before.mission_revision, before.path_revision)
    twin = case.twin(fleet.name)
    revision = wire.Mission.model_validate_json(twin).revision
    fleet.put(key, twin)
    wait_until(lambda: planner_status(fleet).mission_revision == revision, 15,
               "the planner to take the valid twin")
    status = planner_status(fleet)
    assert status.rejected_inputs == after.rejected_inputs
    wait_until(lambda: planner_status(fleet).state == "planned", 15, "a plan of the twin")


def _sentinel(fleet: str) -> bytes:
    """Rejected for sure (not JSON): sent after a twin, it proves the twin was handled."""
    return b"sentinel: not a message"


PLANNER_TELEMETRY_CASES = [
    Case("position-far-lon",
         lambda f: as_json(a_telemetry(f, PLANNER_UAV, FAR_LON_LAT)), "position",
         lambda f: as_json(a_telemetry(f, PLANNER_UAV, ll(10, 10)))),
    Case("position-1e300", lambda f: as_json(a_telemetry(f, PLANNER_UAV, HUGE)), "position",
         lambda f: as_json(a_telemetry(f, PLANNER_UAV, ll(-10, 10)))),
    Case("position-beyond-reach",
         lambda f: as_json(a_telemetry(f, PLANNER_UAV, ll(AREA_RADIUS_M * 2.5, 0))),
         "flight reach",
         lambda f: as_json(a_telemetry(f, PLANNER_UAV, ll(AREA_RADIUS_M * 1.5, 0)))),
]


def planner_rejects_then_takes_the_twin(fleet: Fleet, key: str, case: Case) -> None:
    """The bad payload on ``key`` is counted with its reason, the planner lives on with its
    mission and path unchanged; then the twin is taken (only the sentinel after it is counted)."""
    before = planner_status(fleet)
    fleet.put(key, case.bad(fleet.name))
    wait_until(lambda: planner_status(fleet).rejected_inputs == before.rejected_inputs + 1,
               15, "the planner to count the rejection")
    after = planner_status(fleet)
    assert fleet.procs["planner"].poll() is None
    assert case.reason in after.last_rejection, after.last_rejection
    assert key in after.last_rejection and "internal error" not in after.last_rejection
    assert (after.mission_revision, after.path_revision) == (before.mission_revision,
                                                             before.path_revision)
    fleet.put(key, case.twin(fleet.name))
    fleet.put(key, _sentinel(fleet.name))
    wait_until(lambda: planner_status(fleet).rejected_inputs > after.rejected_inputs, 15,
               "the sentinel")
    assert planner_status(fleet).rejected_inputs == after.rejected_inputs + 1, \
        "the valid twin was rejected"


@pytest.mark.parametrize("case", PLANNER_TELEMETRY_CASES, ids=lambda c: c.name)
def test_planner_agent_rejects_bad_telemetry_and_accepts_its_twin(fleet: Fleet,
                                                                 case: Case) -> None:
    planner_rejects_then_takes_the_twin(fleet, keys.uav(fleet.name, PLANNER_UAV, "telemetry"),
                                        case)


INTENT_UAV = "i1"  # another UAV of the fleet, whose intents the planner deconflicts against


def an_intent(fleet: str, *, vertex: tuple[float, float] | None = None) -> wire.Intent:
    far_end = vertex or ll(-900, -900)
    return wire.Intent(fleet=fleet, uav_id=INTENT_UAV, mission_id="other",
                       path_revision=next(_REVISIONS), map_revision=0, t0=wire.utc_now(),
                       vertices=[(*ll(-800, -800), 30.0, 0.0), (*far_end, 30.0, 20.0)])


PLANNER_INTENT_CASES = [
    Case("vertex-far-lon", lambda f: as_json(an_intent(f, vertex=FAR_LON_LAT)), "vertices[1]",
         lambda f: as_json(an_intent(f))),
    Case("vertex-near-pole", lambda f: as_json(an_intent(f, vertex=(11.0, 89.99))),
         "vertices[1]", lambda f: as_json(an_intent(f, vertex=ll(-700, -900)))),
    Case("vertex-beyond-reach",
         lambda f: as_json(an_intent(f, vertex=ll(AREA_RADIUS_M * 2.5, 0))), "flight reach",
         lambda f: as_json(an_intent(f, vertex=ll(AREA_RADIUS_M * 1.5, 0)))),
]


@pytest.mark.parametrize("case", PLANNER_INTENT_CASES, ids=lambda c: c.name)
def test_planner_agent_rejects_a_bad_intent_and_accepts_its_twin(fleet: Fleet,
                                                                case: Case) -> None:
    """Another UAV's intent is held to the operating area before a vertex is converted: a
    reasoned rejection (not the generic guard's internal error); its twin is taken."""
    planner_rejects_then_takes_the_twin(fleet, keys.intent(fleet.name, INTENT_UAV), case)


VEHICLE_PATH_CASES = [
    Case("waypoint-far-lon", lambda f: as_json(a_path(f, waypoint=FAR_LON_LAT)),
         "legs[0].waypoints[1]", lambda f: as_json(a_path(f))),
    Case("escape-near-pole", lambda f: as_json(a_path(f, escape=[ll(0, 0), (11.0, 89.99)])),
         "escape[1]", lambda f: as_json(a_path(f, escape=[ll(0, 0), ll(5, 5)]))),
    Case("target-1e300", lambda f: as_json(a_path(f, target=HUGE)), "targets[0].position",
         lambda f: as_json(a_path(f, target=ll(250, 50)))),
    Case("no-legs-field", lambda f: b'{"kind": "path"}', "fleet", lambda f: as_json(a_path(f))),
]


@pytest.mark.parametrize("case", VEHICLE_PATH_CASES, ids=lambda c: c.name)
def test_sim_vehicle_rejects_a_bad_path_and_flies_its_twin(fleet: Fleet, case: Case) -> None:
    key = keys.uav(fleet.name, VEHICLE_UAV, "path")
    wait_until(lambda: _answers(lambda: vehicle_status(fleet)), 15, "vehicle telemetry")
    before = vehicle_status(fleet)
    fleet.put(key, case.bad(fleet.name))
    wait_until(lambda: vehicle_status(fleet).rejected_inputs == before.rejected_inputs + 1,
               15, "the vehicle to count the rejection")
    after = vehicle_status(fleet)
    assert fleet.procs["vehicle"].poll() is None
    assert case.reason in after.last_rejection, after.last_rejection
    assert (after.path_revision, after.mission_id) == (before.path_revision, before.mission_id)
    twin = case.twin(fleet.name)
    revision = wire.Path.model_validate_json(twin).path_revision
    fleet.put(key, twin)
    wait_until(lambda: vehicle_status(fleet).path_revision == revision, 15,
               "the vehicle to fly the valid twin")
    assert vehicle_status(fleet).rejected_inputs == after.rejected_inputs


def _answers(probe: Callable[[], object]) -> bool:
    try:
        probe()
    except AssertionError:
        return False
    return True


COORDINATOR_SUBMIT_CASES = [
    Case("target-far-lon", lambda f: as_json(a_fleet_mission(f, target=FAR_LON_LAT)),
         "targets[0].position", lambda f: as_json(a_fleet_mission(f))),
    Case("home-1e300", lambda f: as_json(a_fleet_mission(f, home=HUGE)), "uavs[0].start",
         lambda f: as_json(a_fleet_mission(f, home=ll(20, 20)))),
    Case("target-outside-area", lambda f: as_json(a_fleet_mission(f, target=OUTSIDE)),
         "inside the operating area", lambda f: as_json(a_fleet_mission(f))),
    Case("bad-json", lambda f: b"{", "json", lambda f: as_json(a_fleet_mission(f))),
]


@pytest.mark.parametrize("case", COORDINATOR_SUBMIT_CASES, ids=lambda c: c.name)
def test_coordinator_rejects_a_bad_submit_and_accepts_its_twin(fleet: Fleet,
                                                              case: Case) -> None:
    key = keys.coordinator_submit(fleet.name)
    before = coordinator_status(fleet)
    reply = wire.FleetMissionReply.model_validate_json(fleet.query(key, case.bad(fleet.name),
                                                                   timeout_s=15))
    assert not reply.accepted
    assert case.reason.lower() in reply.message.lower(), reply.message
    assert "https://" not in reply.message
    after = coordinator_status(fleet)
    assert fleet.procs["coordinator"].poll() is None
    assert after.rejected_inputs == before.rejected_inputs + 1
    assert case.reason.lower() in after.last_rejection.lower()
    assert (after.mission_id, after.revision, after.uavs) == (before.mission_id,
                                                             before.revision, before.uavs)
    reply = wire.FleetMissionReply.model_validate_json(
        fleet.query(key, case.twin(fleet.name), timeout_s=15))
    assert reply.accepted, reply.message
    status = coordinator_status(fleet)
    assert status.mission_id == "bad-input" and status.revision == reply.revision
    assert status.rejected_inputs == after.rejected_inputs


COORDINATOR_TELEMETRY_CASES = [
    Case("position-far-lon", lambda f: as_json(a_telemetry(f, COORD_UAV, FAR_LON_LAT)),
         "position", lambda f: as_json(a_telemetry(f, COORD_UAV, ll(30, 30)))),
    Case("position-1e300", lambda f: as_json(a_telemetry(f, COORD_UAV, HUGE)), "position",
         lambda f: as_json(a_telemetry(f, COORD_UAV, ll(-30, 30)))),
]


@pytest.mark.parametrize("case", COORDINATOR_TELEMETRY_CASES, ids=lambda c: c.name)
def test_coordinator_rejects_bad_telemetry_and_accepts_its_twin(fleet: Fleet,
                                                               case: Case) -> None:
    submit = keys.coordinator_submit(fleet.name)
    reply = wire.FleetMissionReply.model_validate_json(
        fleet.query(submit, as_json(a_fleet_mission(fleet.name)), timeout_s=15))
    assert reply.accepted
    key = keys.uav(fleet.name, COORD_UAV, "telemetry")
    before = coordinator_status(fleet)
    fleet.put(key, case.bad(fleet.name))
    wait_until(lambda: coordinator_status(fleet).rejected_inputs == before.rejected_inputs + 1,
               15, "the coordinator to count the rejection")
    after = coordinator_status(fleet)
    assert fleet.procs["coordinator"].poll() is None
    assert case.reason in after.last_rejection and key in after.last_rejection
    assert (after.revision, after.uavs) == (before.revision, before.uavs)
    fleet.put(key, case.twin(fleet.name))
    fleet.put(key, _sentinel(fleet.name))
    wait_until(lambda: coordinator_status(fleet).rejected_inputs > after.rejected_inputs, 15,
               "the sentinel")
    assert coordinator_status(fleet).rejected_inputs == after.rejected_inputs + 1, \
        "the valid twin was rejected"


class _FaultySubmitCoordinator(CoordinatorNode):
    """The real coordinator with one seeded fault switch: handling a submit of the mission
    ``FAULT_MISSION`` raises, as a bug nobody foresaw would (every other input is real)."""

    def _handle(self, what: str, payload: Any,
                replies: list[tuple[zenoh.Query, bytes, str]]) -> None:
        if what == "submit" and payload.payload is not None \
                and FAULT_MISSION.encode() in payload.payload.to_bytes():
            raise RuntimeError("seeded fault: the submit handler failed")
        super()._handle(what, payload, replies)


FAULT_MISSION = "seeded-fault"


def test_a_submit_whose_handling_raises_gets_an_error_reply_and_its_twin_is_accepted(
        session: zenoh.Session, fleet_name: str, map_service: MapServiceRunner) -> None:
    """The guard answers: the submit is rejected with the error (no silent timeout), counted,
    nothing changed; the coordinator serves on and accepts the valid twin."""
    node = _FaultySubmitCoordinator(session, fleet_name, limits=SearchLimits(
        time_limit_s=0.5, metaheuristic="greedy_descent"))
    stop, ready = threading.Event(), threading.Event()
    worker = threading.Thread(target=node.serve, args=(stop, ready.set), daemon=True)
    worker.start()
    try:
        assert ready.wait(30), "the coordinator did not start"
        f = Fleet(fleet_name, session, {}, {})
        key = keys.coordinator_submit(fleet_name)
        bad = a_fleet_mission(fleet_name).model_copy(update={"mission_id": FAULT_MISSION})
        reply = wire.FleetMissionReply.model_validate_json(
            f.query(key, wire.to_json_bytes(bad), timeout_s=15))
        assert not reply.accepted and reply.revision == 0
        assert "internal error RuntimeError: seeded fault" in reply.message, reply.message
        status = wire.CoordinatorStatus.model_validate_json(
            f.query(keys.coordinator_status(fleet_name)))
        assert status.rejected_inputs == 1 and "seeded fault" in status.last_rejection
        assert status.mission_id is None or status.mission_id != FAULT_MISSION
        assert worker.is_alive()
        reply = wire.FleetMissionReply.model_validate_json(
            f.query(key, as_json(a_fleet_mission(fleet_name)), timeout_s=15))
        assert reply.accepted, reply.message
        status = wire.CoordinatorStatus.model_validate_json(
            f.query(keys.coordinator_status(fleet_name)))
        assert status.mission_id == "bad-input" and status.rejected_inputs == 1
    finally:
        stop.set()
        worker.join(10)
