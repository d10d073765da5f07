"""End-to-end regressions: the real agent process flying the emulated autopilot, which does
what PX4 SITL was seen doing (see ``test_mavsdk_px4_behaviour.py``). Run against the agent of
commit 641e202 (docs/px4.md says how each failed there), all but the DO_ item one failed; all
pass now. They use only the bus and the agent's printed events, so they run against any agent
(the two fault tests at the end also read the agent's and the emulator's logs, to show the
fault fired and the agent saw it).
"""

from __future__ import annotations

from pathlib import Path

import pytest
import zenoh
from shapely.geometry import Point

from fleet.contract import messages as wire
from fleet.contract.messages import Zone
from fleet.contract.to_planner import planner_zone
from fleet.services.map_client import MapClient
from sim_agents.autopilot.model import QUIRKS
from tests.conftest import FRAME, MapServiceRunner, Processes, Router, square_zone, wait_until
from tests.fleet_fixtures import UavBus, local, mission
from tests.test_mavsdk_vehicle_e2e import ALT_M, STOPS, Events, fly, reached_target


def inside_samples(bus: UavBus, zone: wire.Zone) -> list[tuple[float, float]]:
    """The telemetry positions inside the zone's interior (the emulator's telemetry is a few
    samples a second; the PX4 tests check the dense flown track of PX4's log instead)."""
    core = planner_zone(zone, FRAME).shape.buffer(-1e-6)
    return [p for p in (local(s.message.position) for s in bus.snapshot("telemetry"))  # type: ignore[attr-defined]
            if core.contains(Point(p))]

def _mission_for(fleet: str, uav: str, margin_m: float = 5.0) -> wire.Mission:
    return mission(fleet, uav, STOPS, hover_s=0.0, altitude_m=ALT_M).model_copy(
        update={"margin_m": margin_m})


@pytest.fixture
def uav_bus(session: zenoh.Session, fleet_name: str):  # type: ignore[no-untyped-def]
    bus = UavBus(session, fleet_name, "m1")
    try:
        yield bus
    finally:
        bus.close()


@pytest.mark.parametrize(("home_amsl_m", "quirks"), [("500", "takeoff_amsl"),
                                                    ("0", "takeoff_race"), ("500", "all")])
def test_takeoff_at_any_home_altitude_flies_the_mission(
        home_amsl_m: str, quirks: str, uav_bus: UavBus, map_service: MapServiceRunner,
        processes: Processes, router: Router, tmp_path: Path) -> None:
    """Only ``takeoff_amsl``, home at 500 m AMSL: the takeoff command's param7 (read as AMSL)
    was below home and the takeoff refused; only ``takeoff_race``, home at 0 m: the mission
    start landed as the takeoff completed and ended the mission. Then every behaviour."""
    args = ("--home-amsl-m", home_amsl_m) + (() if quirks == "all" else
                                              ("--px4-quirks", quirks))
    if quirks == "takeoff_race":  # a slow climb: telemetry fine enough to meet the window
        args += ("--climb-rate-m-s", "0.3")
    events, _ap = fly(uav_bus, processes, router, tmp_path, autopilot_args=args)
    uav_bus.send_mission(_mission_for(uav_bus.fleet, "m1"))
    events.wait("started", 60)
    wait_until(lambda: (t := uav_bus.last_telemetry()) is not None and t.alt_m >= ALT_M - 1.5,
               20, "the mission altitude")
    wait_until(lambda: reached_target(uav_bus, "T1"), 40, "T1 reached")
    events.wait("complete", 120)
    assert [p.target_id for p in uav_bus.events("target_reached")] == ["T1", "T2", "T3"]
    phases = [(e["old"], e["new"]) for e in events.of("phase")]
    assert phases[:2] == [("idle", "taking_off"), ("taking_off", "flying")]
    assert phases[-1] == ("landing", "landed")


def test_a_repair_in_flight_is_flown_when_do_items_are_never_current(
        uav_bus: UavBus, map_service: MapServiceRunner, map_client: MapClient,
        processes: Processes, router: Router, tmp_path: Path) -> None:
    """Only ``do_never_current``: on PX4 the agent's set-current to item 0
    (``DO_CHANGE_SPEED``) was never confirmed, re-sent forever, the mission restarted each
    time. Here the old agent passes: MAVSDK's ``MissionRawServer`` confirms a set-current
    itself (PX4 does not, for a DO_ item); the bounded set-current is shown failing on a DO_
    item in ``test_mavsdk_link.py``, and this test checks the repair is flown with the
    behaviour on."""
    events, _ap = fly(uav_bus, processes, router, tmp_path,
                      autopilot_args=("--px4-quirks", "do_never_current"))
    uav_bus.send_mission(_mission_for(uav_bus.fleet, "m1"))
    wait_until(lambda: reached_target(uav_bus, "T1"), 60, "T1 reached")
    zone = square_zone("Z1", east_m=625.0, north_m=75.0, side_m=80.0)  # across T2 -> T3
    assert map_client.add(zone).accepted
    events.wait("repair", 30)
    events.wait("complete", 90)
    assert [p.target_id for p in uav_bus.events("target_reached")] == ["T1", "T2", "T3"]
    assert not inside_samples(uav_bus, zone)


def zone_across_the_next_leg(uav_bus: UavBus, map_client: MapClient, events: Events) -> Zone:
    """Fly to T1, then add a zone across the leg T1 (250, 150) -> T2 (500, 0), ahead of the UAV."""
    uav_bus.send_mission(_mission_for(uav_bus.fleet, "m1"))
    events.wait("started", 40)
    wait_until(lambda: reached_target(uav_bus, "T1"), 40, "T1 reached")
    t = uav_bus.last_telemetry()
    assert t is not None
    x, _y = local(t.position)
    east = max(x + 90.0, 400.0)
    zone = square_zone("Z1", east_m=east, north_m=150.0 - 0.6 * (east - 250.0), side_m=40.0)
    assert map_client.add(zone).accepted
    return zone


def test_a_zone_across_the_leg_being_flown_holds_first_then_resumes(
        uav_bus: UavBus, map_service: MapServiceRunner, map_client: MapClient,
        processes: Processes, router: Router, tmp_path: Path) -> None:
    events, _ap = fly(uav_bus, processes, router, tmp_path)
    zone = zone_across_the_next_leg(uav_bus, map_client, events)
    events.wait("repair", 30)
    events.wait("complete", 90)
    assert [p.target_id for p in uav_bus.events("target_reached")] == ["T1", "T2", "T3"]
    assert not inside_samples(uav_bus, zone)
    # the repair was flown: the repaired mission was confirmed current, never re-sent forever
    assert not [e for e in events.of("error") if "confirm" in e["reason"]]
    assert Point(local(uav_bus.last_telemetry().position)).distance(  # type: ignore[union-attr]
        Point(STOPS[-1])) < 3.0


def test_a_set_current_never_confirmed_is_uploaded_again_and_the_mission_completes(
        uav_bus: UavBus, map_service: MapServiceRunner, map_client: MapClient,
        processes: Processes, router: Router, tmp_path: Path) -> None:
    """Every behaviour plus the fault ``set_current_lost_once``: the repaired mission (the
    first upload in the air) keeps the emulator's old index and every set-current is ignored,
    as PX4 does for a DO_ item. The agent gives up after its bounded set-current (an ``error``
    event), uploads the same path again, and that one is confirmed and flown to the end. The
    valid twin is the hold-first test above: same flight, no fault, no such error."""
    quirks = ",".join(sorted(QUIRKS | {"set_current_lost_once"}))
    events, _ap = fly(uav_bus, processes, router, tmp_path,
                      autopilot_args=("--px4-quirks", quirks))
    zone = zone_across_the_next_leg(uav_bus, map_client, events)  # the vehicle holds while
    # its repair is not confirmed
    events.wait("repair", 60)
    events.wait("complete", 90)
    assert [p.target_id for p in uav_bus.events("target_reached")] == ["T1", "T2", "T3"]
    assert not inside_samples(uav_bus, zone)
    lost = [e for e in events.of("error") if "did not confirm" in e["reason"]]
    assert len(lost) == 1 and "uploading again" in lost[0]["reason"], events.of("error")
    # the fault fired in the emulator, and the repair flown is the upload after the error
    log = (tmp_path / "autopilot-m1.log").read_text()
    assert "set_current_lost_once: item [" in log and "set_current_lost_once: over" in log
    order = [line["event"] for _t, line in events.lines
             if line.get("event") in ("error", "upload", "repair")]
    gave_up = order.index("error")
    assert "upload" in order[gave_up:] and "repair" in order[gave_up:]
    assert "repair" not in order[:gave_up]
    assert Point(local(uav_bus.last_telemetry().position)).distance(  # type: ignore[union-attr]
        Point(STOPS[-1])) < 3.0


@pytest.mark.parametrize("fault", ["fence_busy_once", "none"])
def test_a_geofence_upload_refused_busy_is_retried(
        fault: str, uav_bus: UavBus, map_service: MapServiceRunner, map_client: MapClient,
        processes: Processes, router: Router, tmp_path: Path) -> None:
    """Every behaviour plus the fault ``fence_busy_once``: the first geofence upload is
    answered as PX4 answers one while it re-checks its mission (``MISSION_ACK``
    ``MAV_MISSION_ERROR``). The agent says so, retries 2 s later, the fence is uploaded and the
    mission flown to the end. Its twin (no fault): the first upload is the one."""
    zone = square_zone("Z1", east_m=625.0, north_m=75.0, side_m=80.0)  # across T2 -> T3
    assert map_client.add(zone).accepted
    quirks = ",".join(sorted(QUIRKS | ({fault} if fault != "none" else set())))
    events, _ap = fly(uav_bus, processes, router, tmp_path,
                      autopilot_args=("--px4-quirks", quirks))
    uav_bus.send_mission(_mission_for(uav_bus.fleet, "m1"))
    fence = events.wait("fence", 60)
    assert fence["zones"] == ["Z1"]
    events.wait("complete", 120)
    assert [p.target_id for p in uav_bus.events("target_reached")] == ["T1", "T2", "T3"]
    assert not inside_samples(uav_bus, zone)
    assert len(events.of("fence")) == 1  # uploaded once: its set of zones did not change
    refused = [line for line in (tmp_path / "agent-m1.log").read_text().splitlines()
               if "geofence not uploaded" in line]
    emulator = (tmp_path / "autopilot-m1.log").read_text()
    if fault == "none":
        assert not refused and "fence_busy_once" not in emulator
    else:
        assert len(refused) == 1 and "MISSION_ERROR" not in refused[0] \
            and "PROTOCOL_ERROR" in refused[0], refused
        assert "fault fence_busy_once: geofence upload of" in emulator
