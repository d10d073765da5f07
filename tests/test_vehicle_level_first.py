"""Level first (``VehicleAgent._level_first``): a path at another altitude than the vehicle's
is joined only once the vehicle has climbed to it where it is, as the planner's intent says
(its first two vertices share their position: climb, then go). Flown as a mission waypoint at
the new altitude, the kinematic sim (and PX4) climbs along the leg instead: in the restart run
of tests/test_fleet_up.py a deconfliction level change (60 -> 75 m) right after the takeoff
met the neighbour 25 m away at 13.7 m above it, below the vertical minimum of 15 m.

In process: ``KinematicDriver`` on a long straight path, a real router and map service, no
planner; the paths are published by the test. The valid twin: a new path at the same
altitude is joined at once, with no hold. Exact on the agent's track log.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import zenoh

from fleet.vehicle.agent import LEVEL_TOL_M
from sim_agents.vehicle.driver import KinematicDriver
from sim_agents.vehicle.kinematics import Limits
from tests.conftest import FRAME, MapServiceRunner, Router, wait_until
from tests.fleet_fixtures import UavBus, local, mission, read_track, uav_bus_fixture
from tests.test_mavsdk_plan import path_through
from tests.test_vehicle_driver import UAV, InProcessAgent
from tests.test_vehicle_separation import publish

STOPS = [(0.0, 0.0), (2000.0, 0.0)]
ACCEL_M_S2 = 2.0

uav_bus = uav_bus_fixture(UAV)


def test_a_path_at_another_altitude_is_joined_once_level_and_one_at_the_same_is_joined_at_once(
        session: zenoh.Session, uav_bus: UavBus, map_service: MapServiceRunner,
        router: Router, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    driver = KinematicDriver(FRAME.to_wgs84(*STOPS[0]), limits=Limits(max_accel_m_s2=ACCEL_M_S2))
    agent = InProcessAgent(router, uav_bus.fleet, driver, monkeypatch, tmp_path / "track.jsonl")
    try:
        agent.wait("connected", 10)
        uav_bus.send_mission(mission(uav_bus.fleet, UAV, STOPS, hover_s=0.0))
        first = path_through(STOPS, {}).model_copy(update={
            "fleet": uav_bus.fleet, "uav_id": UAV, "mission_id": "m1", "altitude_m": 10.0})
        publish(session, uav_bus.fleet, first)
        agent.wait("started", 40)
        wait_until(lambda: driver.xy[0] > 100.0 and driver.speed_m_s > 11.0, 40,
                   "flying at cruise")
        # the valid twin: the same altitude, joined at once, no hold
        same = first.model_copy(update={"path_revision": first.path_revision + 1})
        publish(session, uav_bus.fleet, same)
        wait_until(lambda: any(e["path_revision"] == same.path_revision
                               for e in agent.of("repair")), 20, "the same-altitude path joined")
        assert agent.of("hold") == []
        assert driver.speed_m_s > 11.0  # it flew on
        # 30 m higher: a hold where it is (braking onto the leg), the climb, then the join
        higher = first.model_copy(update={"path_revision": first.path_revision + 2,
                                          "altitude_m": 40.0})
        x_sent, v_sent = driver.xy[0], driver.speed_m_s
        publish(session, uav_bus.fleet, higher)
        hold = agent.wait("hold", 10)
        assert "level first" in hold["reason"] and hold["by"] == "reposition"
        held_x = local(hold["at"])[0]
        # on the leg, no further than its braking distance and the reaction time ahead
        assert x_sent <= held_x <= x_sent + v_sent ** 2 / (2 * ACCEL_M_S2) + v_sent * 1.0
        wait_until(lambda: any(e["path_revision"] == higher.path_revision
                               for e in agent.of("repair")), 60, "the higher path joined")
        wait_until(lambda: driver.xy[0] > held_x + 200.0, 60, "on its way again")
    finally:
        agent.stop()
    track = read_track(tmp_path / "track.jsonl")
    beyond = [float(p["alt_m"]) for p in track  # type: ignore[arg-type]
              if float(p["xy"][0]) > held_x + 0.01]  # type: ignore[index]
    assert len(beyond) > 10
    # it left the hold point at the new altitude (within the join tolerance), not climbing
    assert min(beyond) >= 40.0 - LEVEL_TOL_M - 1e-6, min(beyond)


@pytest.mark.parametrize(("first_m", "then_m"), [(60.0, 30.0), (30.0, 60.0), (60.0, 60.0)],
                         ids=["lower-during-takeoff", "higher-during-takeoff", "same-level"])
def test_a_path_that_comes_during_the_takeoff_sets_the_level_it_climbs_to(
        session: zenoh.Session, uav_bus: UavBus, map_service: MapServiceRunner,
        router: Router, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        first_m: float, then_m: float) -> None:
    """Deconfliction moves a UAV to another level just after its first path (tests/
    test_fleet_up.py's city run: 60 -> 45 m 28 ms later, while the takeoff to 60 m was under
    way; flown to 60 m first, it met its neighbour crossing at 60 m, 7 m above it; and
    tests/test_separation_fleet.py: 60 -> 75 m, where a stop at 60 m put the UAV 3.5 s
    behind its intent). The climb ends at the new level, lower or higher (``takeoff_level``),
    never above it and without a stop on the way; the valid twin: a newer path at the same
    level changes nothing in the takeoff. Either way it leaves its pad at its level."""
    driver = KinematicDriver(FRAME.to_wgs84(*STOPS[0]),
                             limits=Limits(max_accel_m_s2=ACCEL_M_S2, climb_rate_m_s=10.0))
    agent = InProcessAgent(router, uav_bus.fleet, driver, monkeypatch, tmp_path / "track.jsonl")
    try:
        agent.wait("connected", 10)
        uav_bus.send_mission(mission(uav_bus.fleet, UAV, STOPS, hover_s=0.0))
        first = path_through(STOPS, {}).model_copy(update={
            "fleet": uav_bus.fleet, "uav_id": UAV, "mission_id": "m1", "altitude_m": first_m})
        publish(session, uav_bus.fleet, first)
        agent.wait("takeoff", 20)
        moved = first.model_copy(update={"path_revision": first.path_revision + 1,
                                         "altitude_m": then_m})
        publish(session, uav_bus.fleet, moved)
        # flown from the takeoff on (started) or joined after it (repair)
        wait_until(lambda: any(e["path_revision"] == moved.path_revision
                               for e in agent.of("started") + agent.of("repair")), 60,
                   "the moved path flown")
        wait_until(lambda: driver.xy[0] > 300.0, 60, "on its way")
        levelled = agent.of("takeoff_level")
        holds = agent.of("hold")
    finally:
        agent.stop()
    track = read_track(tmp_path / "track.jsonl")
    alts = [float(p["alt_m"]) for p in track]  # type: ignore[arg-type]
    away = [float(p["alt_m"]) for p in track  # type: ignore[arg-type]
            if float(p["xy"][0]) > STOPS[0][0] + 1.0]  # type: ignore[index]
    assert len(away) > 10
    assert min(away) >= then_m - LEVEL_TOL_M - 1e-6, min(away)  # it left at its level
    assert max(alts) <= then_m + 1e-6, max(alts)  # never climbed through another level
    assert holds == []  # no stop on the way up: the climb went on to the level
    if then_m != first_m:
        assert [e["path_revision"] for e in levelled] == [moved.path_revision]
    else:
        assert levelled == []
