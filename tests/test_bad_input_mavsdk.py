"""Bad input to the MAVSDK vehicle agent flying the emulated autopilot (real processes).

One map service, emulated autopilot (``sim_agents.autopilot``) and MAVSDK vehicle agent
(``agents.mavsdk_vehicle``), on a real router on loopback, serve the whole module; the agent is
assigned one mission (as a coordinator would), and the paths of the cases belong to it. Each
case sends one bad path on the agent's own path key and asserts that the agent (1) is still
alive and answers its status query, (2) kept the path it flies, (3) counted the rejection with
a reason naming what was wrong and the key it came on; then it sends the case's VALID TWIN and
asserts the agent flies it (the twin's ``path_revision`` in the telemetry: uploaded to the
autopilot), so an agent that refuses everything fails.

The first twin takes the vehicle off; the later ones are repairs in flight (the paths end
with a long hover at T1, so the vehicle never lands during the module).
"""

from __future__ import annotations

import itertools
import json
import os
import subprocess
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import pytest
import zenoh

from fleet.contract import keys
from fleet.contract import messages as wire
from fleet.services.map_client import MapClient
from tests.conftest import FRAME, ORIGIN, MapServiceRunner, Processes, Router, wait_until
from tests.fleet_fixtures import UavBus, mission
from tests.test_mavsdk_vehicle_e2e import Events, free_udp_port, start_agent, start_autopilot

UAV = "mb1"
MISSION_ID = "bad-input-mavsdk"
FAR_LON_LAT = (100.0, 48.0)  # 89 degrees of longitude from the origin: not convertible
NEAR_POLE = (ORIGIN[0], 89.99)
HUGE = (1e300, 48.0)  # finite, so the schema accepts it
_REVISIONS = itertools.count(1)
FLOWN: set[int] = set()  # the path revisions of the twins flown so far (all cases)


@dataclass
class Agent:
    fleet: str
    session: zenoh.Session
    events: Events
    autopilot: subprocess.Popen[bytes]

    @property
    def proc(self) -> subprocess.Popen[bytes]:
        return self.events.proc

    def status(self) -> wire.Telemetry:
        key = keys.uav(self.fleet, UAV, "vehicle_status")
        for reply in self.session.get(key, timeout=5.0):
            if reply.ok is not None:
                return wire.Telemetry.model_validate_json(reply.ok.payload.to_bytes())
        raise AssertionError(f"no answer on {key}")

    def answers(self) -> bool:
        try:
            self.status()
        except AssertionError:
            return False
        return True


@pytest.fixture(scope="module")
def agent(router: Router, session: zenoh.Session, tmp_path_factory: pytest.TempPathFactory
          ) -> Iterator[Agent]:
    tmp = tmp_path_factory.mktemp("bad_input_mavsdk")
    name = f"bad-mavsdk-{os.getpid()}"
    procs = Processes()
    try:
        MapServiceRunner(router, name, tmp / "zones.db", procs, tmp).start(
            MapClient(session, name, timeout_s=5.0))
        port = free_udp_port()
        autopilot = start_autopilot(procs, port, tmp / "autopilot.log")
        events = start_agent(procs, router, name, UAV, port, tmp / "agent.log")
        events.wait("connected", 30)
        bus = UavBus(session, name, UAV)
        try:
            # the agent flies only paths of its assigned mission (fleet.contract.path_trust)
            bus.send_mission(mission(name, UAV, [(0, 0), (300, 0), (0, 0)],
                                     mission_id=MISSION_ID, altitude_m=30.0))
            found = Agent(name, session, events, autopilot)
            wait_until(found.answers, 30, "the agent's telemetry")
            yield found
        finally:
            bus.close()
    finally:
        procs.kill_all()


# --- payloads -----------------------------------------------------------------------------

def ll(east_m: float, north_m: float) -> tuple[float, float]:
    return FRAME.to_wgs84(east_m, north_m)


def a_path(fleet: str, *, waypoint: tuple[float, float] | None = None,
           target: tuple[float, float] | None = None, uav: str = UAV) -> wire.Path:
    """A path of the assigned mission: (0, 0) → T1 (a long hover) → (0, 0)."""
    t1 = target or ll(300, 0)
    mid = waypoint or ll(150, 10)
    return wire.Path(
        fleet=fleet, uav_id=uav, mission_id=MISSION_ID, mission_revision=0,
        path_revision=next(_REVISIONS) + 1_000_000, map_revision=0, altitude_m=30.0,
        speed_m_s=10.0,
        legs=[wire.PathLeg(from_target=None, to_target="T1", waypoints=[ll(0, 0), mid, t1],
                           length_m=300.0),
              wire.PathLeg(from_target="T1", to_target=None, waypoints=[t1, ll(0, 0)],
                           length_m=300.0)],
        targets=[wire.MissionTarget(id="T1", position=t1,
                                    task=wire.Task(type="hover", duration_s=3000))],
        length_m=600.0, repair=wire.RepairInfo(full_plan=True, compute_ms=1.0),
        planned_at=wire.utc_now())


def as_json(model: wire.WireModel, **replace: Any) -> bytes:
    """The model's JSON with top-level fields replaced (to build what the schema refuses)."""
    data = model.model_dump(mode="json")
    data.update(replace)
    return json.dumps(data).encode()


def with_first_leg(fleet: str, edit: Callable[[list[Any]], None]) -> bytes:
    """A valid path's JSON with its first leg's waypoints edited in place."""
    data = json.loads(as_json(a_path(fleet)))
    edit(data["legs"][0]["waypoints"])
    return json.dumps(data).encode()


def nan_waypoint(fleet: str) -> bytes:
    def edit(points: list[Any]) -> None:
        points[1] = ["NaN", 48.0]
    return with_first_leg(fleet, edit)


def many_waypoints(count: int) -> Callable[[str], bytes]:
    """``count`` waypoints on the first leg, 300 m / count apart on the way to T1."""
    def build(fleet: str) -> bytes:
        def edit(points: list[Any]) -> None:
            points[:] = [list(ll(300.0 * i / (count - 1), 0.0)) for i in range(count)]
        return with_first_leg(fleet, edit)
    return build


@dataclass(frozen=True)
class Case:
    name: str
    bad: Callable[[str], bytes]
    reason: str  # a fragment the counted reason must contain
    twin: Callable[[str], bytes]


def good(fleet: str) -> bytes:
    return as_json(a_path(fleet))


CASES = [
    Case("waypoint-far-lon", lambda f: as_json(a_path(f, waypoint=FAR_LON_LAT)),
         "legs[0].waypoints[1]", good),
    Case("waypoint-near-pole", lambda f: as_json(a_path(f, waypoint=NEAR_POLE)),
         "legs[0].waypoints[1]", lambda f: as_json(a_path(f, waypoint=ll(150, -10)))),
    Case("target-1e300", lambda f: as_json(a_path(f, target=HUGE)), "targets[0].position",
         lambda f: as_json(a_path(f, target=ll(320, 20)))),
    Case("waypoint-nan", nan_waypoint, "legs.0.waypoints.1", good),
    Case("altitude-nan", lambda f: as_json(a_path(f), altitude_m="NaN"), "altitude_m",
         lambda f: as_json(a_path(f), altitude_m=35.0)),
    # finite, so only a bound stops it (else an infinite float32 altitude in the mission,
    # which no upload round-trips: retried for ever)
    Case("altitude-1e300", lambda f: as_json(a_path(f), altitude_m=1e300), "altitude_m",
         lambda f: as_json(a_path(f), altitude_m=40.0)),
    Case("speed-1e300", lambda f: as_json(a_path(f), speed_m_s=1e300), "speed_m_s",
         lambda f: as_json(a_path(f), speed_m_s=8.0)),
    Case("not-json", lambda f: b"\x00\xffnot json", "invalid json", good),
    Case("no-legs-field", lambda f: b'{"kind": "path"}', "fleet", good),
    # one leg over the schema's limit of waypoints (a ~0.5 MB payload); its twin has 31
    Case("oversized-leg", many_waypoints(wire.MAX_WAYPOINTS_PER_LEG + 1), "legs.0.waypoints",
         many_waypoints(31)),
    Case("other-uav", lambda f: as_json(a_path(f, uav="someone-else")), "not this UAV", good),
    Case("other-fleet", lambda f: as_json(a_path(f), fleet="another-fleet"), "not this UAV",
         good),
]


@pytest.mark.parametrize("case", CASES, ids=lambda c: c.name)
def test_mavsdk_vehicle_rejects_a_bad_path_and_flies_its_twin(agent: Agent,
                                                              case: Case) -> None:
    key = keys.uav(agent.fleet, UAV, "path")
    before = agent.status()
    agent.session.put(key, case.bad(agent.fleet))
    wait_until(lambda: agent.status().rejected_inputs == before.rejected_inputs + 1, 15,
               "the agent to count the rejection")
    after = agent.status()
    assert agent.proc.poll() is None and agent.autopilot.poll() is None
    assert case.reason.lower() in after.last_rejection.lower(), after.last_rejection
    assert key in after.last_rejection  # the sender's key
    assert "https://" not in after.last_rejection
    assert (after.path_revision, after.mission_id) == (before.path_revision, before.mission_id)
    twin = case.twin(agent.fleet)
    revision = wire.Path.model_validate_json(twin).path_revision
    agent.session.put(key, twin)
    # flown: its revision in the telemetry, taking off or in the air (the revision is there
    # as the upload is done, a moment before the first twin's takeoff starts)
    wait_until(lambda: (t := agent.status()).path_revision == revision
               and t.state is not wire.VehicleState.IDLE, 60, "the agent to fly the valid twin")
    status = agent.status()
    assert status.rejected_inputs == after.rejected_inputs, status.last_rejection
    assert status.mission_id == MISSION_ID
    # uploaded to the autopilot: the first twin is the takeoff mission, the others repairs
    FLOWN.add(revision)
    uploaded = {e["path_revision"] for e in agent.events.of("upload")}
    assert revision in uploaded, "the twin never reached the autopilot"
    assert uploaded <= FLOWN, "a rejected path reached the autopilot"
