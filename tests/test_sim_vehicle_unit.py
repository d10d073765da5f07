"""The simulated vehicle's pure parts: kinematics, safety, route joining, the flight machine."""

from __future__ import annotations

import itertools
import math
from datetime import UTC, datetime

import pytest
import shapely
from shapely.geometry import LineString, box

from fleet.contract import messages as wire
from fleet.contract.messages import VehicleState
from fleet.vehicle.rules import (
    HOLD_BUFFER_M,
    Polyline,
    Zone,
    braking_distance,
    choose_join,
    decide,
    first_entry,
    flatten,
    hold_distance,
    passed_targets,
    segment_clear,
    zone_intervals,
)
from sim_agents.vehicle.flight import Flight
from sim_agents.vehicle.kinematics import Limits, advance
from sim_agents.vehicle.route import Route, join

LIMITS = Limits(max_speed_m_s=15.0, max_accel_m_s2=4.0, climb_rate_m_s=3.0)


def ident(lon: float, lat: float) -> tuple[float, float]:
    """A 'frame' for pure tests: (lon, lat) are taken as local metres."""
    return (lon, lat)


def make_path(legs: list[tuple[str | None, list[tuple[float, float]]]],
              tasks: dict[str, wire.Task] | None = None, revision: int = 1,
              map_revision: int = 0, mission_id: str = "m", escape: list | None = None,
              speed: float = 15.0, altitude: float = 30.0) -> wire.Path:
    tasks = tasks or {}
    targets = [wire.MissionTarget(id=t, position=pts[-1], task=tasks.get(t, wire.Task()))
               for t, pts in legs if t is not None]
    return wire.Path(
        fleet="f", uav_id="u", mission_id=mission_id, mission_revision=0,
        path_revision=revision, map_revision=map_revision, altitude_m=altitude,
        speed_m_s=speed, legs=[wire.PathLeg(from_target=None, to_target=t, waypoints=pts,
                                            length_m=LineString(pts).length)
                               for t, pts in legs],
        targets=targets, escape=escape, length_m=1.0,
        repair=wire.RepairInfo(full_plan=True, compute_ms=0.0),
        planned_at=datetime.now(UTC))


def fly(flight: Flight, seconds: float, dt: float = 0.1, hold=None) -> list[str]:
    events: list[str] = []
    t = 0.0
    while t < seconds:
        hs = hold(flight) if hold else None
        events += [e.event + (f":{e.target_id}" if e.target_id else "")
                   for e in flight.step(dt, hs, "test hold" if hs is not None else "")]
        t += dt
    return events


# --- kinematics ------------------------------------------------------------------------------

def test_accelerates_to_max_speed_and_never_exceeds_it() -> None:
    v, moved = advance(0.0, math.inf, 2.0, 15.0, 4.0)
    assert v == pytest.approx(8.0) and moved == pytest.approx(8.0)  # 1/2 a t^2
    v, _ = advance(v, math.inf, 10.0, 15.0, 4.0)
    assert v == pytest.approx(15.0)


def test_brakes_to_stop_exactly_at_the_stop_point() -> None:
    v, s, stop = 15.0, 0.0, 100.0
    speeds = []
    while not (v == 0.0 and s == stop):
        v, ds = advance(v, stop - s, 0.05, 15.0, 4.0)
        s = stop if ds >= stop - s else s + ds
        speeds.append(v)
        assert s <= stop
    # it braked at about a = 4: the speed drops by at most a*dt (+ the final snap) per step
    drops = [a - b for a, b in itertools.pairwise(speeds)]
    assert max(drops[:-1]) <= 4.0 * 0.05 + 1e-9
    assert braking_distance(15.0, 4.0) == pytest.approx(28.125)


def test_polyline_is_exact_at_vertices() -> None:
    line = Polyline([(0, 0), (0, 0), (3, 4), (3, 10)])
    assert line.points == [(0.0, 0.0), (3.0, 4.0), (3.0, 10.0)]
    assert line.length == pytest.approx(11.0)
    assert line.at(5.0) == (3.0, 4.0) and line.at(8.0) == pytest.approx((3.0, 7.0))
    assert line.direction(5.0) == pytest.approx((0.0, 1.0))


# --- flight ---------------------------------------------------------------------------------

def route_for(path: wire.Path, start: tuple[float, float]) -> Route:
    r = join(start, path, flatten(path, ident), (), set())
    assert r is not None
    return r


def test_climb_follow_hover_pass_land() -> None:
    path = make_path([("A", [(0, 0), (300, 0)]), ("B", [(300, 0), (300, 200)]),
                      (None, [(300, 200), (0, 200)])],
                     tasks={"A": wire.Task(type="hover", duration_s=5.0),
                            "B": wire.Task(type="pass")})
    f = Flight(LIMITS, (0.0, 0.0))
    f.set_route(route_for(path, (0.0, 0.0)))
    assert f.state is VehicleState.CLIMBING
    states = []
    events: list[str] = []
    for _ in range(3000):
        events += [e.event + (f":{e.target_id}" if e.target_id else "")
                   for e in f.step(0.1)]
        states.append(f.state)
        assert f.speed_m_s <= 15.0 + 1e-9
        if f.state is VehicleState.CLIMBING:
            assert f.position == (0.0, 0.0)
        if f.state is VehicleState.LANDED:
            break
    assert f.state is VehicleState.LANDED and f.alt_m == 0.0
    assert f.position == (0.0, 200.0)
    assert events == ["target_reached:A", "target_reached:B", "mission_complete"]
    assert f.targets_done == ["A", "B"]
    hover_steps = sum(1 for s in states if s is VehicleState.AT_TARGET)
    assert 49 <= hover_steps <= 51  # 5 s at 0.1 s
    order = [s for k, s in enumerate(states) if k == 0 or states[k - 1] is not s]
    assert order == [VehicleState.CLIMBING, VehicleState.EN_ROUTE, VehicleState.AT_TARGET,
                     VehicleState.EN_ROUTE, VehicleState.LANDING, VehicleState.LANDED]


def test_stops_at_a_hold_point_and_resumes() -> None:
    path = make_path([(None, [(0, 0), (1000, 0)])])
    f = Flight(LIMITS, (0.0, 0.0), alt_m=30.0, state=VehicleState.EN_ROUTE)
    f.set_route(route_for(path, (0.0, 0.0)))
    events = fly(f, 60.0, hold=lambda fl: 400.0)
    assert f.state is VehicleState.HOLDING and f.position == (400.0, 0.0)
    assert events == ["holding"]
    events = fly(f, 120.0)
    assert events[0] == "resumed" and events[-1] == "mission_complete"


def test_state_round_trips() -> None:
    path = make_path([("A", [(0, 0), (300, 0)]), (None, [(300, 0), (300, 300)])])
    f = Flight(LIMITS, (0.0, 0.0))
    f.set_route(route_for(path, (0.0, 0.0)))
    fly(f, 30.0)
    g = Flight.from_dict(LIMITS, f.to_dict())
    assert g.to_dict() == f.to_dict()
    fly(f, 50.0)
    fly(g, 50.0)
    assert g.to_dict() == f.to_dict()



def test_the_state_files_text_is_json_dumps_of_its_data_with_the_route_kept() -> None:
    """The state file's text (the route serialised once per route) is ``json.dumps`` of the
    state, byte for byte: with a route, along it, after a new route, and with none."""
    import json

    from sim_agents.vehicle.node import Options, VehicleNode

    node = VehicleNode(None, "f", "u", Options())  # type: ignore[arg-type]
    node.flight = f = Flight(LIMITS, (0.0, 0.0))
    assert node._state_text() == json.dumps(node._state_data())  # no route
    path = make_path([("A", [(0, 0), (300, 0)]), (None, [(300, 0), (300, 300)])])
    f.set_route(route_for(path, (0.0, 0.0)))
    for _ in range(3):
        fly(f, 7.0)
        assert node._state_text() == json.dumps(node._state_data())
    kept = node._route_json
    f.set_route(route_for(make_path([("B", [(f.position[0], f.position[1]), (0, 50)])],
                                    revision=2), f.position))
    assert node._state_text() == json.dumps(node._state_data())
    assert node._route_json is not kept  # a new route: serialised again
    f.hold_without_route("test")
    assert node._state_text() == json.dumps(node._state_data())
    assert json.loads(node._state_text())["flight"] == f.to_dict()



def test_a_failed_state_write_is_retried_and_a_written_one_is_not_repeated(tmp_path) -> None:
    """A state write that fails (the path is a directory) leaves the state unsaved: the loop's
    ``_save_if_changed`` tries again ``STATE_EVERY_S`` later, even while the vehicle stands
    still. The twin: a write that succeeds is not repeated while nothing changes."""
    import json

    from sim_agents.vehicle.node import STATE_EVERY_S, Options, VehicleNode

    path = tmp_path / "state.json"
    path.mkdir()  # os.replace onto a directory fails
    node = VehicleNode(None, "f", "u", Options(state_file=path))  # type: ignore[arg-type]
    node.flight = Flight(LIMITS, (0.0, 0.0))  # landed: not moving
    node._save_if_changed(10.0)
    assert path.is_dir() and node._saved_key is None
    assert list(tmp_path.iterdir()) == [path]  # no temporary file left behind
    path.rmdir()  # the disk is fine again
    node._save_if_changed(10.0 + STATE_EVERY_S / 2)  # not before STATE_EVERY_S: no log storm
    assert not path.exists()
    node._save_if_changed(10.0 + STATE_EVERY_S)  # retried, though nothing changed
    assert json.loads(path.read_text()) == node._state_data()
    assert node._saved_key == node._state_key()

    good = tmp_path / "good.json"  # the twin: written once, not again while unchanged
    twin = VehicleNode(None, "f", "u", Options(state_file=good))  # type: ignore[arg-type]
    twin.flight = Flight(LIMITS, (0.0, 0.0))
    twin._save_if_changed(10.0)
    assert json.loads(good.read_text()) == twin._state_data()
    good.unlink()
    twin._save_if_changed(10.0 + 5 * STATE_EVERY_S)
    assert not good.exists()


def test_an_event_is_on_disk_before_it_is_published(session, fleet_name, tmp_path) -> None:
    """``_emit`` writes the state file first, then publishes the progress: a kill between the
    two repeats nothing already published. A subscriber of the same session (called within the
    put) reads the file when the event arrives: it already holds the target. The twin: an event
    whose write fails (the path a directory) is still published."""
    import json
    import threading

    from sim_agents.vehicle.flight import Event
    from sim_agents.vehicle.node import Options, VehicleNode
    from tests.conftest import wait_until

    path = tmp_path / "state.json"
    node = VehicleNode(None, fleet_name, "u1", Options(state_file=path))  # type: ignore[arg-type]
    node.flight = f = Flight(LIMITS, (0.0, 0.0))
    seen: list[object] = []
    lock = threading.Lock()

    def heard(_sample: object) -> None:
        on_disk = json.loads(path.read_text())["flight"]["targets_done"] \
            if path.is_file() else None
        with lock:
            seen.append(on_disk)

    key = node._key("progress")
    subscriber = session.declare_subscriber(key, heard)
    publisher = session.declare_publisher(key)
    try:
        f.targets_done.append("A")  # what the step did before its event
        node._emit(publisher, [Event("target_reached", "A")])
        wait_until(lambda: len(seen) == 1, 10, "the progress event")
        assert seen == [["A"]]
        path.unlink()
        path.mkdir()  # the twin: the write fails, the event still goes out
        f.targets_done.append("B")
        node._emit(publisher, [Event("target_reached", "B")])
        wait_until(lambda: len(seen) == 2, 10, "the second progress event")
        assert seen[1] is None and node._saved_key is None
    finally:
        publisher.undeclare()
        subscriber.undeclare()


def test_a_heartbeat_renews_the_lease_off_the_loop_and_wakes_it_only_when_it_comes_back() -> None:
    """The map heartbeat is heard on the bus thread (``_hear_heartbeat``): it renews the lease
    at once; it wakes the loop only when the lease was not fresh and now is. A malformed one or
    another fleet's is a counted rejection that changes nothing and wakes nothing. Explicit
    instants (``heard_at``, ``now``), not the real clock against the 3 s lease."""
    from sim_agents.vehicle.node import Options, VehicleNode

    node = VehicleNode(None, "f", "u", Options())  # type: ignore[arg-type]
    node.lease.applied(3)

    def beat(revision: int = 3, fleet: str = "f") -> bytes:
        return wire.to_json_bytes(wire.MapHeartbeat(
            fleet=fleet, revision=revision, time=datetime.now(UTC), seq=1, period_s=0.5,
            lease_s=3.0))

    def wakes() -> int:
        return node._inbox._queue.qsize()

    def hear(at: float, raw: bytes) -> None:
        node._hear_heartbeat(at, raw, now=at)

    t0 = 1000.0
    hear(t0, b"{not json")  # rejected: nothing changes
    hear(t0, beat(fleet="other"))
    assert node.rejections.count == 2 and not node.lease.fresh(t0) and wakes() == 0
    hear(t0, beat())  # the twin: renews, the loop is woken
    assert node.lease.fresh(t0) and node.lease.expires_at() == t0 + 3.0 and wakes() == 1
    hear(t0 + 0.5, beat())  # a fresh lease renewed: later, and no wake-up
    assert wakes() == 1 and node.lease.expires_at() == t0 + 3.5
    hear(t0 + 1.0, beat(revision=4))  # not applied yet: no renewal
    assert node.lease.expires_at() == t0 + 3.5 and wakes() == 1
    assert node.rejections.count == 2
    assert node.lease.fresh(t0 + 3.4) and not node.lease.fresh(t0 + 3.5)  # it runs out
    node.lease.applied(4)  # revision 4 applied at last: the lease renews from its heartbeat
    assert node.lease.expires_at() == t0 + 4.0
    hear(t0 + 10.0, beat(revision=4))  # expired, then heard again: it comes back, a wake-up
    assert node.lease.fresh(t0 + 10.0) and wakes() == 2


# --- safety ---------------------------------------------------------------------------------

ZONE = Zone("z", box(400, -50, 500, 50))


def test_entry_point_and_stop_point() -> None:
    line = Polyline([(0, 0), (1000, 0)])
    ivs = zone_intervals(line, [ZONE])
    assert len(ivs) == 1 and ivs[0].s_in == pytest.approx(400.0) \
        and ivs[0].s_out == pytest.approx(500.0)
    assert first_entry(ivs, 100.0) == ivs[0]
    assert first_entry(ivs, 600.0) is None
    d = decide(ivs, [ZONE], (100.0, 0.0), 100.0, 15.0, 4.0, path_valid=False)
    assert d.hold_s == pytest.approx(400.0 - HOLD_BUFFER_M) and d.entry_zone == "z"
    # learned too late to stop before: stop at the braking distance
    assert hold_distance(400.0, 390.0, 15.0, 4.0) == pytest.approx(390.0 + 28.125)


def test_boundary_is_allowed_interior_is_not() -> None:
    along = Polyline([(0, 50), (1000, 50)])  # along the top edge
    assert zone_intervals(along, [ZONE]) == []
    corner = Polyline([(0, 0), (400, 50), (1000, 100)])  # touches a corner only
    assert zone_intervals(corner, [ZONE]) == []
    assert segment_clear((0, 0), (400, 50), [ZONE])
    assert not segment_clear((0, 0), (450, 0), [ZONE])
    # from inside, the way out is allowed (it crosses the zone it is in)
    assert segment_clear((450, 0), (450, 50), [ZONE])


def test_inside_a_zone_waits_for_a_valid_path_then_leaves() -> None:
    line = Polyline([(450, 0), (450, 50), (450, 200)])
    ivs = zone_intervals(line, [ZONE])
    waiting = decide(ivs, [ZONE], (450.0, 0.0), 0.0, 0.0, 4.0, path_valid=False)
    assert waiting.hold_s == 0.0 and waiting.inside == {"z"}
    leaving = decide(ivs, [ZONE], (450.0, 0.0), 0.0, 0.0, 4.0, path_valid=True)
    assert leaving.hold_s is None


def test_flight_with_safety_never_enters_a_zone_learned_midway() -> None:
    path = make_path([(None, [(0, 0), (1000, 0)])])
    f = Flight(LIMITS, (0.0, 0.0), alt_m=30.0, state=VehicleState.EN_ROUTE)
    f.set_route(route_for(path, (0.0, 0.0)))
    fly(f, 10.0)  # learns of the zone at ~x = 110 m, at full speed
    assert f.route is not None
    ivs = zone_intervals(f.route.line, [ZONE])
    track = [f.position]

    prev: float | None = None
    for _ in range(600):
        prev = decide(ivs, [ZONE], f.position, f.s, f.speed_m_s, 4.0, False, prev).hold_s
        f.step(0.1, prev, "zone")
        track.append(f.position)
    assert f.state is VehicleState.HOLDING
    assert f.position[0] == pytest.approx(400.0 - HOLD_BUFFER_M)
    assert max(x for x, _ in track) == f.position[0]  # never beyond the hold point
    assert not shapely.relate_pattern(LineString(track), ZONE.shape, "T********")


def test_join_prefers_the_second_point_and_avoids_zones() -> None:
    pts = [(90.0, 0.0), (300.0, 100.0), (600.0, 100.0)]
    assert choose_join((100.0, 0.0), pts, [ZONE]) == 1
    blocker = Zone("b", box(150, 20, 250, 80))
    assert choose_join((100.0, 0.0), pts, [blocker]) == 0
    assert choose_join((100.0, 0.0), pts, [blocker, Zone("c", box(92, -5, 98, 5))]) is None


def test_join_keeps_visited_targets_and_never_restarts() -> None:
    path = make_path([("A", [(0, 0), (100, 0)]), ("B", [(100, 0), (200, 0)]),
                      (None, [(200, 0), (300, 0)])], revision=2)
    flat = flatten(path, ident)
    r = join((40.0, 1.0), path, flat, (), {"A"})
    assert r is not None and r.line.points[0] == (40.0, 1.0)
    assert [s.target_id for s in r.stops] == ["B"]
    assert r.joined_at == 1
    assert r.line.points[1] == (100.0, 0.0)


def test_join_far_from_the_path_start_joins_ahead() -> None:
    """The shared join rule's far branch (``JOIN_FAR_M``): the sim joins ahead too."""
    path = make_path([("A", [(0, 0), (100, 0)]), ("B", [(100, 0), (200, 0)]),
                      (None, [(200, 0), (300, 0)])], revision=2)
    flat = flatten(path, ident)
    r = join((150.0, 1.0), path, flat, (), set())
    assert r is not None and r.joined_at == 2
    assert r.line.points == [(150.0, 1.0), (200.0, 0.0), (300.0, 0.0)]
    assert [(s.vertex, s.target_id) for s in r.stops] == [(1, "B")]
    assert r.seg_legs == [1, 2]
    assert passed_targets(flat, 2, set()) == ["A"]
    assert passed_targets(flat, 2, {"A"}) == []


def test_learned_within_braking_distance_stops_at_the_braking_distance() -> None:
    path = make_path([(None, [(0, 0), (1000, 0)])])
    f = Flight(LIMITS, (0.0, 0.0), alt_m=30.0, state=VehicleState.EN_ROUTE)
    f.set_route(route_for(path, (0.0, 0.0)))
    prev: float | None = None
    while f.position[0] < 390.0:
        f.step(0.1)
    assert f.route is not None and f.speed_m_s == pytest.approx(15.0)
    x0 = f.position[0]
    ivs = zone_intervals(f.route.line, [ZONE])
    for _ in range(200):
        prev = decide(ivs, [ZONE], f.position, f.s, f.speed_m_s, 4.0, False, prev).hold_s
        f.step(0.1, prev, "zone")
    assert f.state is VehicleState.HOLDING
    assert f.position[0] == pytest.approx(x0 + braking_distance(15.0, 4.0), abs=0.01)


@pytest.mark.parametrize("seed", range(12))
def test_random_routes_never_enter_a_zone_learned_beyond_braking_distance(seed: int) -> None:
    import random

    rng = random.Random(seed)
    pts = [(0.0, 0.0)]
    for _ in range(6):
        pts.append((pts[-1][0] + rng.uniform(50, 400), pts[-1][1] + rng.uniform(-300, 300)))
    path = make_path([(None, pts)])
    f = Flight(LIMITS, (0.0, 0.0), alt_m=30.0, state=VehicleState.EN_ROUTE)
    f.set_route(route_for(path, (0.0, 0.0)))
    dt = rng.choice([0.05, 0.4, 1.0])
    fly(f, rng.uniform(0, 30), dt=dt)
    assert f.route is not None
    line = LineString(f.route.line.points)
    zones = []
    for k in range(3):  # zones across the route ahead, some possibly within braking distance
        c = line.interpolate(f.s + rng.uniform(5, 1200))
        zones.append(Zone(f"z{k}", box(c.x - 40, c.y - 40, c.x + 40, c.y + 40)))
    ivs = zone_intervals(f.route.line, zones)
    s_learn, v_learn = f.s, f.speed_m_s
    track = [f.position]
    prev: float | None = None
    for _ in range(int(300 / dt)):
        prev = decide(ivs, zones, f.position, f.s, f.speed_m_s, 4.0, False, prev).hold_s
        f.step(dt, prev, "zone")
        track.append(f.position)
    allowance = braking_distance(v_learn, 4.0) + 1e-6
    first = first_entry(ivs, s_learn)
    if first is not None and first.s_in - s_learn > allowance:
        stopped_at = f.s
        assert stopped_at <= first.s_in - HOLD_BUFFER_M + 1e-6
        for z in zones:
            assert not shapely.relate_pattern(LineString(track), z.core, "T********")
    else:
        assert f.s <= s_learn + allowance + 1e-6  # it stopped within its braking distance
