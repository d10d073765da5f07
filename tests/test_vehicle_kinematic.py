"""The kinematic sim driver itself (``sim_agents.vehicle.driver.KinematicDriver``), in process,
no bus, stepped by hand in simulated time (deterministic): it flies a MAVLink mission with
the sim's own kinematics, exactly along the route, the same whatever the step length."""

from __future__ import annotations

import asyncio
import copy
import json
import math
from collections.abc import Coroutine
from pathlib import Path
from typing import Any

import pytest
from shapely.geometry import LineString, Point, box

from fleet.vehicle.driver import (
    CMD_NAV_LAND,
    CMD_NAV_TAKEOFF,
    CMD_NAV_WAYPOINT,
    RouteItem,
    UploadRejected,
    VehicleDriver,
)
from fleet.vehicle.fault_injection import CRASH_EXIT_CODE, CrashAfter, TelemetryFaults
from sim_agents.vehicle import driver as driver_module
from sim_agents.vehicle.driver import KinematicDriver
from sim_agents.vehicle.kinematics import Limits
from tests.test_architecture import defined_names, imported_modules
from tests.test_vehicle_fake import FRAME, HOME, ROUTE, item, until

LIMITS = Limits(max_speed_m_s=15.0, max_accel_m_s2=4.0, climb_rate_m_s=3.0)


def run(coro: Coroutine[Any, Any, Any]) -> Any:
    return asyncio.run(coro)


def flying(route: list[Any] = ROUTE) -> KinematicDriver:
    d = KinematicDriver(HOME, limits=LIMITS)
    run(d.upload_mission(route, 0))
    run(d.arm())
    run(d.start_mission())
    return d


def waypoints(d: KinematicDriver) -> list[tuple[float, float]]:
    return [d._item_xy(it) for it in d.items if it.command in (CMD_NAV_WAYPOINT, CMD_NAV_LAND)]


def test_it_is_a_vehicle_driver() -> None:
    driver: VehicleDriver = KinematicDriver(HOME)  # mypy checks the protocol here
    assert driver.state.connected is False


def test_it_flies_the_mission_exactly_along_the_route_and_lands() -> None:
    d = flying()
    line = LineString([(0.0, 0.0), *waypoints(d)])
    top, seen, t = 0.0, [d.current], 0.0
    while (d.armed or t == 0.0) and t < 120.0:
        d.step(0.05)
        t += 0.05
        assert line.distance(Point(d.xy)) < 1e-9  # never off the route (no corner cut)
        assert d.speed_m_s <= 15.0 + 1e-9  # DO_CHANGE_SPEED says 20: the sim's limit caps it
        top = max(top, d.alt_m)
        seen.append(d.current)
    assert not d.armed and d.alt_m == 0.0 and d.mode == "HOLD"
    assert math.dist(d.xy, waypoints(d)[-1]) < 1e-9
    assert top == pytest.approx(10.0) and seen == sorted(seen)
    assert 1 not in seen  # DO_CHANGE_SPEED (item 1) is never current


def test_a_step_of_any_length_flies_the_same_track() -> None:
    """Integrated between events: 0.05 s steps and 1.3 s steps meet at the same points."""
    fine, coarse = flying(), flying()
    for _ in range(30):
        for _ in range(26):
            fine.step(0.05)
        coarse.step(1.3)
        assert math.dist(fine.xy, coarse.xy) < 1e-6
        assert fine.alt_m == pytest.approx(coarse.alt_m, abs=1e-6)
        assert fine.current == coarse.current


def test_it_stands_still_on_a_hover_waypoint_for_its_hover_time() -> None:
    route = [*ROUTE[:2], item(CMD_NAV_WAYPOINT, (40.0, 0.0), param1=4.0), *ROUTE[3:]]
    d = flying(route)
    t, at_wp = 0.0, []
    while d.armed and t < 120.0:
        d.step(0.1)
        t += 0.1
        if math.dist(d.xy, waypoints(d)[0]) < 1e-9 and d.current == 2:
            at_wp.append(t)
            assert d.speed_m_s == 0.0
    assert at_wp and at_wp[-1] - at_wp[0] == pytest.approx(4.0, abs=0.2)


@pytest.mark.parametrize("accel", [4.0, 1.0])
def test_a_hold_brakes_along_its_heading_then_stands_on_the_point(accel: float) -> None:
    """Told to hold where it is at speed, it brakes at the deceleration it declares to the
    agent (``hold_decel_m_s2``: its ``max_accel_m_s2``; ``v² / 2a`` on) and flies back; the
    twin: a point ahead with room to brake is never passed."""
    limits = Limits(max_speed_m_s=15.0, max_accel_m_s2=accel, climb_rate_m_s=3.0)
    for ahead in (0.0, 12.0 * 12.0 / (2 * accel) + 5.0):
        d = KinematicDriver(HOME, limits=limits)
        assert d.hold_decel_m_s2 == accel
        run(d.upload_mission([*ROUTE[:2], item(CMD_NAV_WAYPOINT, (300.0, 0.0)), *ROUTE[3:]]))
        run(d.arm())
        run(d.start_mission())
        while d.speed_m_s < 12.0:
            d.step(0.05)
        x0, v = d.xy[0], d.speed_m_s
        lon, lat = FRAME.to_wgs84(x0 + ahead, 0.0)
        run(d.goto(lat, lon, d.alt_m))
        far = x0
        for _ in range(800):
            d.step(0.05)
            far = max(far, d.xy[0])
        assert d.mode == "HOLD" and d.speed_m_s == 0.0
        assert math.dist(d.xy, d.hold_xy or (math.inf, math.inf)) < 1e-9
        if ahead == 0.0:
            assert far - x0 == pytest.approx(v * v / (2 * accel), abs=1e-3)
        else:
            assert far <= x0 + ahead + 1e-9


def test_a_mission_longer_than_it_declares_is_rejected_with_its_twin() -> None:
    d = KinematicDriver(HOME, max_items=4)
    with pytest.raises(UploadRejected) as too_long:
        run(d.upload_mission(ROUTE))
    assert too_long.value.too_many and d.items == []
    run(d.upload_mission(ROUTE[:4]))  # the twin: short enough
    assert run(d.mission_matches(ROUTE[:4])) and not run(d.mission_matches(ROUTE))
    assert [name for name, _ in d.calls] == ["upload_mission"] * 2 + ["mission_matches"] * 2


def test_it_uses_the_sims_kinematics_not_a_copy() -> None:
    path = Path(driver_module.__file__)
    assert {"sim_agents.vehicle.kinematics.advance", "sim_agents.vehicle.kinematics.time_to",
            "sim_agents.vehicle.kinematics.vertical"} <= imported_modules(path)
    assert not defined_names(path) & {"advance", "time_to", "vertical", "Limits", "_phases"}


def test_the_agent_holds_by_the_drivers_braking_not_a_constant_of_its_own() -> None:
    """The agent's hold rule reads ``hold_decel_m_s2`` from its driver (the kinematic one: its
    ``--max-accel-m-s2``; MAVSDK's and the fake: 4 m/s²); no fixed deceleration is left."""
    import ast

    import fleet.vehicle.agent as agent_module
    from agents.mavsdk_vehicle.link import Link
    from fleet.vehicle.fake import FakeDriver

    tree = ast.parse(Path(agent_module.__file__).read_text())
    reads = [n for n in ast.walk(tree)
             if isinstance(n, ast.Attribute) and n.attr == "hold_decel_m_s2"]
    assert reads and "HOLD_DECEL_M_S2" not in defined_names(Path(agent_module.__file__))
    assert KinematicDriver(HOME, limits=Limits(max_accel_m_s2=1.5)).hold_decel_m_s2 == 1.5
    assert FakeDriver(HOME).hold_decel_m_s2 == Link("udpin://127.0.0.1:9").hold_decel_m_s2 == 4.0


# --- the state file (restart) ---------------------------------------------------------------
def _flying_with(state: Path, route: list[Any] = ROUTE) -> KinematicDriver:
    d = KinematicDriver(HOME, limits=LIMITS, state_file=state, owner="fleet/k1")
    run(d.upload_mission(route, 0))
    run(d.arm())
    run(d.start_mission())
    return d


def test_a_killed_vehicle_resumes_from_its_state_file_where_it_was(tmp_path: Path) -> None:
    """Killed mid-leg (the object dropped after a step: what the file holds is what a kill
    leaves), a new driver on the same file stands where the last write left it, armed, in
    MISSION, with the same items and current one, and flies on exactly along the route to
    the end; its agent's part comes back as saved. The twin: a fresh driver (no file) stands
    at home on the ground, disarmed, with no mission."""
    state = tmp_path / "k1.state.json"
    d = _flying_with(state)
    d.persist_agent_state({"holds": [{"until": "2026-12-18T10:00:00Z"}]})
    line = LineString([(0.0, 0.0), *waypoints(d)])
    for _ in range(int(8.0 / 0.05)):  # climbed, then on the first leg at speed
        d.step(0.05)
    assert d.alt_m == 10.0 and d.speed_m_s > 0.0 and d.current >= 2
    d.write_state(0.0)  # as the last tick of a kill leaves it (the loop writes every second)
    was = (d.xy, d.alt_m, d.speed_m_s, d.heading, d.current, d.mode, d.armed, d.items)
    back = KinematicDriver(HOME, limits=LIMITS, state_file=state, owner="fleet/k1")
    assert back.resumed
    assert (back.xy, back.alt_m, back.speed_m_s, back.heading, back.current, back.mode,
            back.armed, back.items) == was
    assert back.restored_agent_state == {"holds": [{"until": "2026-12-18T10:00:00Z"}]}
    back._publish()  # the state stream says where it is: the agent takes over
    assert back.state.in_air and back.state.armed and back.state.flight_mode == "MISSION"
    t = 0.0
    while back.armed and t < 120.0:
        back.step(0.05)
        t += 0.05
        assert line.distance(Point(back.xy)) < 1e-9
    assert not back.armed and math.dist(back.xy, waypoints(back)[-1]) < 1e-9
    fresh = KinematicDriver(HOME, limits=LIMITS, state_file=tmp_path / "none.json",
                            owner="fleet/k1")
    assert not fresh.resumed and fresh.xy == (0.0, 0.0) and fresh.alt_m == 0.0
    assert not fresh.armed and fresh.items == [] and fresh.restored_agent_state is None


def test_the_state_file_is_written_on_changes_and_every_second_while_moving(
        tmp_path: Path) -> None:
    state = tmp_path / "k1.state.json"
    d = _flying_with(state)
    d.fly(5.0)  # climbed, on the first leg
    assert d.speed_m_s > 0.0
    d.save_if_changed(100.0)
    first = state.read_text()
    d.fly(0.05)  # moving, within the second: not again
    d.save_if_changed(100.5)
    assert state.read_text() == first
    d.save_if_changed(101.0)  # a second on: again
    assert state.read_text() != first
    assert not list(tmp_path.glob(".*.tmp"))  # written atomically (tmp + os.replace)


def _spoil(data: dict[str, Any], case: str) -> str:
    """The state file ``data`` made unusable in one way (``case``)."""
    if case == "not-json":
        return "{not json"
    if case == "not-an-object":
        return "[1, 2]"
    spoilt = json.loads(json.dumps(data))
    if case == "version":
        spoilt["version"] = 99
    elif case == "key-missing":
        del spoilt["armed"]
    elif case == "list-for-a-number":
        spoilt["hover_left_s"] = [1]
    elif case == "text-for-a-number":
        spoilt["hold_alt_m"] = "x"
    elif case == "bad-item":
        spoilt["items"][2]["command"] = "x"
    elif case == "not-finite":
        spoilt["xy"][0] = math.inf
    elif case == "current-out-of-range":
        spoilt["current"] = len(spoilt["items"]) + 1
    return json.dumps(spoilt)


@pytest.mark.parametrize("case", [
    "not-json", "not-an-object", "version", "other-vehicle", "key-missing",
    "list-for-a-number", "text-for-a-number", "bad-item", "not-finite",
    "current-out-of-range"])
def test_an_unusable_state_file_is_ignored_with_its_valid_twin(
        tmp_path: Path, case: str, caplog: pytest.LogCaptureFixture) -> None:
    """Not JSON, not an object, another version, another vehicle's file, a key missing, a
    value of the wrong type, a bad mission item, a value not finite, a current item out of
    range: logged, nothing of it applied, the vehicle at home on the ground (the process goes
    on); the twin: its own intact file resumes."""
    state = tmp_path / "k1.state.json"
    d = _flying_with(state)
    for _ in range(100):
        d.step(0.05)
    owner = "fleet/k2" if case == "other-vehicle" else "fleet/k1"
    d.write_state(0.0)
    if case != "other-vehicle":
        state.write_text(_spoil(d.state_data(), case))
    with caplog.at_level("ERROR", logger="sim_agents.vehicle.driver"):
        bad = KinematicDriver(HOME, limits=LIMITS, state_file=state, owner=owner)
    assert not bad.resumed and bad.xy == (0.0, 0.0) and not bad.armed and bad.items == []
    assert "ignoring unusable state file" in caplog.text
    d.write_state(0.0)
    twin = KinematicDriver(HOME, limits=LIMITS, state_file=state, owner="fleet/k1")
    assert twin.resumed and twin.xy == d.xy and twin.armed


def test_an_upload_is_on_disk_before_it_is_acknowledged(tmp_path: Path) -> None:
    """Review8 #1: a repair of the same length with the same current item (the key of the
    once-a-second writer would not see it) is in the state file when ``upload_mission``
    returns, and so is a reposition (``goto``); the twin: a mere check
    (``mission_matches``) writes nothing."""
    state = tmp_path / "k1.state.json"
    d = _flying_with(state)
    d.fly(5.0)
    d.save_if_changed(1000.0)
    repaired = [*d.items[:-1], item(CMD_NAV_LAND, (60.0, 40.0), z=0.0)]
    assert len(repaired) == len(d.items)
    run(d.upload_mission(repaired, d.current))
    on_disk = json.loads(state.read_text())
    assert [RouteItem(**it) for it in on_disk["items"]] == repaired
    before = state.read_text()
    assert run(d.mission_matches(repaired))
    assert state.read_text() == before
    lon, lat = FRAME.to_wgs84(*d.xy)
    run(d.goto(lat, lon, d.alt_m))
    assert json.loads(state.read_text())["mode"] == "HOLD"


def test_a_state_file_that_cannot_be_written_is_logged_and_retried(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    """Its directory gone: logged, the flight goes on, the write retried a second later (and
    succeeds once the directory is back: the twin)."""
    state = tmp_path / "gone" / "k1.state.json"
    with caplog.at_level("ERROR", logger="sim_agents.vehicle.driver"):
        d = _flying_with(state)  # the commands write at once: they fail
    assert "cannot write the state file" in caplog.text and not state.exists()
    failed = d._write_failed_at
    assert failed is not None
    state.parent.mkdir()
    d.save_if_changed(failed + 0.5)  # rate-limited
    assert not state.exists()
    d.save_if_changed(failed + 1.0)
    assert state.exists()


# --- the fault switches of the process (fleet.vehicle.fault_injection) ----------------------
def test_the_injected_crash_exits_70_in_the_air_after_saving_with_its_ground_twin(
        tmp_path: Path) -> None:
    """``--fault-crash-after-s 0``: the first step in the air writes the state file, runs
    ``before_crash`` (the agent's track flush) and exits with 70; the twin: armed on the
    ground, no step in the air, no exit."""
    exits: list[int] = []
    flushed: list[str] = []
    state = tmp_path / "k1.state.json"
    d = KinematicDriver(HOME, limits=LIMITS, state_file=state, owner="fleet/k1",
                        crash=CrashAfter(0.0, exit_now=exits.append))
    d.before_crash = lambda: flushed.append("track")
    run(d.upload_mission(ROUTE, 0))
    run(d.arm())
    d.step(0.05)  # armed, on the ground (no mission started): no crash
    assert exits == [] and d.alt_m == 0.0
    run(d.start_mission())
    d.step(0.05)  # climbing: in the air
    assert exits == [CRASH_EXIT_CODE] == [70] and flushed == ["track"]
    saved = KinematicDriver(HOME, limits=LIMITS, state_file=state, owner="fleet/k1")
    assert saved.resumed and saved.alt_m == d.alt_m > 0.0


def test_telemetry_faults_drop_a_fraction_and_delay_the_rest_with_their_twin() -> None:
    sent: list[bytes] = []
    faults = TelemetryFaults(seed=7, drop=0.5, delay_s=0.5)
    for i in range(200):
        assert not faults.send(str(i).encode(), i * 0.05, sent.append)
    due = faults.next_due()
    assert sent == [] and due is not None and 0.5 <= due < 1.0
    assert faults.release(due - 1e-9, sent.append) == 0  # not before it is due
    assert faults.release(100.0, sent.append) == len(sent) > 0
    assert 0.35 < len(sent) / 200 < 0.65 and sent == sorted(sent, key=int)
    twin = TelemetryFaults(seed=7)  # the defaults: every sample at once
    assert all(twin.send(b"x", 0.0, sent.append) for _ in range(10))
    assert twin.next_due() is None


# --- the exact track: turn points ------------------------------------------------------------
def _braking_back_in_one_tick(tick_s: float
                              ) -> tuple[KinematicDriver, list[Any], tuple[float, float]]:
    """At 12 m/s on a straight leg, told to hold where it is; then one ``tick_s`` step: it
    brakes v²/2a = 18 m on and flies back. Returns (driver, the positions at 0.01 s inside
    that tick, flown by a twin driver, and the overshoot's point)."""
    def at_speed() -> KinematicDriver:
        d = KinematicDriver(HOME, limits=LIMITS)
        d.on_position = lambda: None  # a track log takes the turn points
        run(d.upload_mission([*ROUTE[:2], item(CMD_NAV_WAYPOINT, (300.0, 0.0)), *ROUTE[3:]]))
        run(d.arm())
        run(d.start_mission())
        while d.speed_m_s < 12.0:
            d.step(0.05)
        d.take_turn_points()
        lon, lat = FRAME.to_wgs84(*d.xy)
        run(d.goto(lat, lon, d.alt_m))
        return d
    d, fine = at_speed(), at_speed()
    (x0, y0), (hx, hy), v = d.xy, d.heading, d.speed_m_s
    ahead = v * v / (2 * LIMITS.max_accel_m_s2)
    d.step(tick_s)
    flown = [fine.xy]
    for _ in range(round(tick_s / 0.01)):
        fine.step(0.01)
        flown.append(fine.xy)
    assert math.dist(fine.xy, d.xy) < 1e-6
    return d, flown, (x0 + hx * ahead, y0 + hy * ahead)


def test_a_brake_and_fly_back_inside_one_tick_is_a_turn_point() -> None:
    """The stop of the braking is reported (exactly v²/2a on), so the polyline start -> turn
    points -> end covers every position flown inside the tick (shapely, 1e-9 m); the twin:
    the two samples alone (start -> end) miss the overshoot by metres."""
    d, flown, far = _braking_back_in_one_tick(6.0)
    start = flown[0]
    turns = d.take_turn_points()
    stops = [FRAME.to_local(lon, lat) for lon, lat, _alt in turns]
    assert any(math.dist(p, far) < 1e-6 for p in stops)
    logged = LineString([start, *stops, d.xy])
    assert max(logged.distance(Point(p)) for p in flown) < 1e-6
    samples_only = LineString([start, d.xy])
    assert max(samples_only.distance(Point(p)) for p in flown) > 5.0
    assert d.take_turn_points() == []  # taken once


def test_the_agents_track_log_has_the_turn_points_so_the_incursion_check_is_exact(
        tmp_path: Path) -> None:
    """The agent's track log (``VehicleAgent._track_sample``, what the run report checks)
    with the kinematic driver: the overshoot of a brake-and-fly-back inside one tick is in
    it, so a zone the overshoot entered is found entered (``never_enters`` fails); the twin:
    a zone beside the track is not."""
    from fleet.vehicle.agent import Options as AgentOptions
    from fleet.vehicle.agent import VehicleAgent
    from tests.fleet_fixtures import never_enters, read_track

    d, _flown, (far_x, far_y) = _braking_back_in_one_tick(6.0)
    track = tmp_path / "track.jsonl"
    agent = VehicleAgent(None, "fleet", "k1", AgentOptions(track_file=track),  # type: ignore[arg-type]
                         d)
    agent.frame = FRAME
    with agent.track:
        d.on_position = agent._track_sample
        d._publish()  # the sample after the tick: the turn points, then the position
    logged = [(float(p["xy"][0]), float(p["xy"][1]))  # type: ignore[index]
              for p in read_track(track)]
    assert any(math.dist(p, (far_x, far_y)) < 1e-6 for p in logged)
    overshoot = box(far_x - 2.0, -1.0, far_x + 1.0, 1.0)  # entered by the braking only
    with pytest.raises(AssertionError, match="enters the zone"):
        never_enters(logged, overshoot)
    never_enters(logged, box(far_x - 2.0, 3.0, far_x + 1.0, 5.0))  # the twin: beside it


def test_a_driver_without_home_says_no_position_until_placed_with_its_twin() -> None:
    """No ``--start``: no position sample flows (the agent waits), until :meth:`place`
    (the first path's first point); placed once only. The twin: a driver with a home says
    where it is at once."""
    d = KinematicDriver(None, limits=LIMITS)
    d._publish()
    assert not d.placed and not d.state.position_seen
    d.place(HOME)
    d._publish()
    assert d.state.position_seen and (d.state.lon_deg, d.state.lat_deg) == pytest.approx(HOME)
    d.place((12.0, 49.0))  # not again
    assert d.home == HOME
    twin = KinematicDriver(HOME, limits=LIMITS)
    twin._publish()
    assert twin.placed and twin.state.position_seen


def test_items_of_a_known_path_are_flown_to_its_exact_points_with_the_rounded_twin(
        tmp_path: Path) -> None:
    """A path along a zone's edge (y = 50 m exactly): its 1e-7-degree items are up to ~0.6 cm
    off; told the path's exact points (``know_exact``), the driver flies them exactly (as the
    sim node does), also after a restart from its state file; the twin: not told, it flies
    the rounded item (where a zone edge at 50 m would be entered)."""
    edge = [(0.0, 50.0), (40.0, 50.0)]
    exact = [FRAME.to_wgs84(*p) for p in edge]
    route = [item(CMD_NAV_TAKEOFF, (0.0, 0.0)), item(CMD_NAV_WAYPOINT, edge[0]),
             item(CMD_NAV_WAYPOINT, edge[1]), item(CMD_NAV_LAND, edge[1], z=0.0)]
    ends = []
    for told in (True, False):
        d = KinematicDriver(HOME, limits=LIMITS, state_file=tmp_path / f"{told}.json")
        if told:
            d.know_exact(exact)
        run(d.upload_mission(route, 0))
        run(d.arm())
        run(d.start_mission())
        d.fly(12.0)  # on the edge leg
        assert d.current == 2
        if told:  # a restart keeps what it was told of its items
            d.write_state(0.0)
            d = KinematicDriver(HOME, limits=LIMITS, state_file=tmp_path / f"{told}.json")
            assert d.resumed
        d.fly(60.0)
        ends.append(d.xy)
    assert math.dist(ends[0], edge[1]) < 1e-9
    assert math.dist(ends[1], edge[1]) > 1e-4  # the rounding: where a zone edge is entered


def test_it_reports_landing_while_it_descends_for_the_missions_land_with_its_twin() -> None:
    """Over the NAV_LAND point, descending: LANDING (as PX4 says; the agent's telemetry says
    ``landing``); the twin: on the legs before, IN_AIR."""
    d = flying()
    seen: list[str] = []
    while d.armed:
        d.step(0.05)
        d._publish()
        seen.append(d.state.landed_state)
    assert "IN_AIR" in seen and "LANDING" in seen
    assert seen.index("LANDING") > seen.index("IN_AIR")
    assert seen[-1] == "ON_GROUND"


def _flight_key(d: KinematicDriver) -> tuple[Any, ...]:
    """What the agent reads of the flight besides the position: mission item, mode, arming,
    a hover in progress, braking (and coming to a stop: ``moving`` in the test)."""
    return (d.current, d.mode, d.armed, d._hover_left is None, d._braking)


def test_the_next_event_is_exactly_when_the_flight_changes() -> None:
    """``next_event_s`` (what the flight loop sleeps until, issue 11): nothing the agent reads
    changes before it, and something does at it (the climb done, a hover begun and over, a
    waypoint passed, a stop, the landing; a hold's braking and its point) — stepping from
    event to event flies the whole mission."""
    route = [*ROUTE[:2], item(CMD_NAV_WAYPOINT, (40.0, 0.0), param1=2.0),
             item(CMD_NAV_WAYPOINT, (400.0, 0.0)), *ROUTE[3:]]
    d = flying(route)
    changes, held = 0, False
    for _ in range(200):
        if not held and d.current == 3 and d._hover_left is None:  # on the long leg:
            d.step(8.0)  # at cruise speed, then a hold behind it: it brakes, flies back
            assert d.speed_m_s == 15.0
            lon, lat = FRAME.to_wgs84(d.xy[0] - 30.0, 0.0)
            run(d.goto(lat, lon, d.alt_m))
            held = True
        due = d.next_event_s()
        if due is None:
            if held and d.armed and d.mode == "HOLD":
                assert math.dist(d.xy, d.hold_xy or (math.inf, 0.0)) < 1e-9
                run(d.start_mission())  # on with the mission from the hold point
                continue
            break
        before, moving = _flight_key(d), d.speed_m_s > 0.0
        if due > 1e-3:
            probe = copy.deepcopy(d)
            probe.step(due - 1e-3)
            assert _flight_key(probe) == before, due  # not before it
            assert probe.speed_m_s > 0.0 or not moving, due  # not stopped before it either
        d.step(due + 1e-9)
        if due > 1e-3:
            assert _flight_key(d) != before or (moving and d.speed_m_s == 0.0), due  # at it
            changes += 1
    assert held and not d.armed and d.alt_m == 0.0 and d.next_event_s() is None
    assert changes >= 8  # climb, hover start/end, brake, hold point, waypoints, landing
    assert math.dist(d.xy, waypoints(d)[-1]) < 1e-9


def test_the_flight_loop_sleeps_until_its_next_event_and_a_read_brings_it_up_to_now(
        ) -> None:
    """Cruising on a long leg the loop steps about once a second, not at a fixed 20 Hz (the
    idle CPU); ``refresh`` (the agent's telemetry and control loop call it before reading)
    flies it up to now; the twin: a waypoint passed wakes the loop at once."""
    async def main() -> None:
        d = KinematicDriver(HOME, limits=LIMITS, time_scale=10.0)
        steps: list[float] = []
        flown = d.step
        d.step = lambda dt: (steps.append(dt), flown(dt))[-1]  # type: ignore[method-assign]
        await d.open(1.0)
        await d.upload_mission([*ROUTE[:2], item(CMD_NAV_WAYPOINT, (30.0, 0.0)),
                                item(CMD_NAV_WAYPOINT, (3000.0, 0.0)), *ROUTE[3:]], 0)
        await d.arm()
        await d.start_mission()
        await until(lambda: d.current == 3, 10.0)  # the climb and the first waypoint: events
        assert d.state.mission_current == 3  # published at the event, nobody read it
        await asyncio.sleep(0.3)
        n, x = len(steps), d.xy[0]
        await asyncio.sleep(2.0)
        assert len(steps) - n <= 3, steps[n:]  # about once a second (at 20 Hz: 40)
        x_read = d.xy[0]
        d.refresh()
        assert d.xy[0] > x_read > x  # up to now on a read
        lon0 = d.state.lon_deg
        await asyncio.sleep(0.05)
        d.refresh()
        assert d.state.lon_deg > lon0  # the state stream too
        await d.close()
    run(main())
