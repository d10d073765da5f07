"""The event-driven vehicle's pure parts: the exact kinematics and ``Flight.next_event_s``.

The loop of the simulated vehicle steps the flight only at its events (plus inputs and telemetry
ticks). These tests show that stepping only then flies the same track, with the same events, as
stepping every few milliseconds, and that between events nothing needs to run."""

from __future__ import annotations

import math
import random

import pytest
import shapely
from shapely.geometry import LineString, box

from fleet.contract import messages as wire
from fleet.contract.messages import VehicleState
from fleet.vehicle.rules import Zone, braking_distance, decide, zone_intervals
from sim_agents.vehicle.flight import Flight
from sim_agents.vehicle.kinematics import Limits, advance, time_to
from tests.test_sim_vehicle_unit import make_path, route_for

LIMITS = Limits(max_speed_m_s=15.0, max_accel_m_s2=4.0, climb_rate_m_s=3.0)


# --- exact kinematics ------------------------------------------------------------------------

# (v0, stop) pairs that can brake in time (v0² ≤ 2·a·stop); the others: the next test
@pytest.mark.parametrize(("v0", "stop_m"),
                         [(v0, stop) for v0 in (0.0, 3.0, 15.0, 20.0)
                          for stop in (5.0, 40.0, 500.0, math.inf) if v0 * v0 <= 2 * 4.0 * stop])
def test_one_long_step_equals_many_short_ones(v0: float, stop_m: float) -> None:
    v, s = v0, 0.0
    for _ in range(400):
        v, ds = advance(v, stop_m - s, 0.05, 15.0, 4.0)
        s = stop_m if ds >= stop_m - s else s + ds
        assert s <= stop_m and 0.0 <= v <= max(v0, 15.0)
    v1, s1 = advance(v0, stop_m, 20.0, 15.0, 4.0)
    assert v1 == pytest.approx(v, abs=1e-9) and s1 == pytest.approx(s, rel=1e-12, abs=1e-9)


def test_too_fast_to_brake_ends_on_the_stop_point() -> None:
    v, s = advance(15.0, 10.0, 5.0, 15.0, 4.0)
    assert (v, s) == (0.0, 10.0)
    # the valid twin: far enough to brake, it also ends there at rest
    assert advance(15.0, 100.0, 60.0, 15.0, 4.0) == (0.0, 100.0)


@pytest.mark.parametrize("seed", range(20))
def test_time_to_is_the_inverse_of_advance(seed: int) -> None:
    rng = random.Random(seed)
    v0 = rng.uniform(0, 15)
    stop_m = rng.choice([math.inf, rng.uniform(braking_distance(v0, 4.0), 800)])
    x = rng.uniform(0, min(stop_m, 800))
    t = time_to(v0, stop_m, x, 15.0, 4.0)
    assert math.isfinite(t) and t >= 0
    _, moved = advance(v0, stop_m, t, 15.0, 4.0)
    assert moved == pytest.approx(x, rel=1e-9, abs=1e-9)


def test_time_to_a_point_never_reached_is_infinite() -> None:
    assert time_to(0.0, 0.0, 1.0, 15.0, 4.0) == math.inf  # standing on its stop
    assert math.isfinite(time_to(0.0, 10.0, 10.0, 15.0, 4.0))  # the twin: it gets there


# --- stepping at events only -----------------------------------------------------------------

def _mission() -> wire.Path:
    return make_path([("A", [(0, 0), (300, 0), (300, 50)]), ("B", [(300, 50), (300, 200)]),
                      ("C", [(300, 200), (120, 260)]), (None, [(120, 260), (0, 200)])],
                     tasks={"A": wire.Task(type="hover", duration_s=5.0),
                            "B": wire.Task(type="pass"),
                            "C": wire.Task(type="hover", duration_s=0.0)})


def _fine(flight: Flight, hold_s: float | None = None) -> tuple[list[str], list[tuple]]:
    events: list[str] = []
    corners: list[tuple] = []
    for _ in range(200_000):
        before = flight.state
        events += [e.event + (f":{e.target_id}" if e.target_id else "")
                   for e in flight.step(0.002, hold_s, "h" if hold_s is not None else "")]
        if flight.state is not before:
            corners.append((before.value, flight.state.value))
        if flight.state is VehicleState.LANDED or (
                flight.state is VehicleState.HOLDING and hold_s is not None):
            break
    return events, corners


def _by_events(flight: Flight, hold_s: float | None = None
               ) -> tuple[list[str], list[tuple], list[tuple[float, float]], int]:
    events: list[str] = []
    corners: list[tuple] = []
    track = [flight.position]
    steps = 0
    reason = "h" if hold_s is not None else ""
    while True:
        dt = flight.next_event_s(hold_s, reason)
        if dt is None:
            break
        steps += 1
        assert steps < 1000
        before = flight.state
        events += [e.event + (f":{e.target_id}" if e.target_id else "")
                   for e in flight.step(max(dt, 1e-9), hold_s, reason)]
        if flight.state is not before:
            corners.append((before.value, flight.state.value))
        track.append(flight.position)
    return events, corners, track, steps


def test_stepping_at_events_only_flies_the_same_mission() -> None:
    path = _mission()
    fine = Flight(LIMITS, (0.0, 0.0))
    fine.set_route(route_for(path, (0.0, 0.0)))
    coarse = Flight(LIMITS, (0.0, 0.0))
    coarse.set_route(route_for(path, (0.0, 0.0)))
    fine_events, fine_corners = _fine(fine)
    events, corners, track, steps = _by_events(coarse)
    assert events == fine_events == ["target_reached:A", "target_reached:B",
                                     "target_reached:C", "mission_complete"]
    assert corners == fine_corners
    assert coarse.state is VehicleState.LANDED and coarse.position == fine.position
    assert steps < 40  # a handful of events, not one step per few milliseconds
    # the track: every path vertex is a sample, so straight segments between samples are exact
    assert route_for(path, (0.0, 0.0)).line.points == [p for k, p in enumerate(track)
                                                       if k == 0 or track[k - 1] != p]


def test_idle_landed_or_holding_has_no_next_event() -> None:
    path = make_path([(None, [(0, 0), (1000, 0)])])
    idle = Flight(LIMITS, (0.0, 0.0))
    assert idle.next_event_s() is None
    f = Flight(LIMITS, (0.0, 0.0), alt_m=30.0, state=VehicleState.EN_ROUTE)
    f.set_route(route_for(path, (0.0, 0.0)))
    assert f.next_event_s(400.0, "h") is not None  # the twin: flying to the hold point
    events, _, _, _ = _by_events(f, 400.0)
    assert events == ["holding"] and f.state is VehicleState.HOLDING
    assert f.position == (400.0, 0.0) and f.next_event_s(400.0, "h") is None
    assert f.next_event_s(400.0, "another reason") == 0.0  # a new hold reason is announced
    assert f.next_event_s(None) is not None  # released: it moves on


def test_a_zone_learned_midway_with_one_decision_is_never_entered() -> None:
    """Safety decided once per (route, map): flying at events only never enters the zone."""
    zone = Zone("z", box(400, -50, 500, 50))
    path = make_path([(None, [(0, 0), (1000, 0)])])
    f = Flight(LIMITS, (0.0, 0.0), alt_m=30.0, state=VehicleState.EN_ROUTE)
    f.set_route(route_for(path, (0.0, 0.0)))
    f.step(7.3)  # learns of the zone here, at speed
    assert f.route is not None and f.speed_m_s > 0
    d = decide(zone_intervals(f.route.line, [zone]), [zone], f.position, f.s, f.speed_m_s,
               4.0, False)
    assert d.hold_s is not None
    start = f.position
    _, _, track, _ = _by_events(f, d.hold_s)
    assert f.state is VehicleState.HOLDING
    assert not shapely.relate_pattern(LineString([start, *track]), zone.core, "T********")
    # the twin: without the decision it flies through the zone
    g = Flight(LIMITS, (0.0, 0.0), alt_m=30.0, state=VehicleState.EN_ROUTE)
    g.set_route(route_for(path, (0.0, 0.0)))
    _, _, track, _ = _by_events(g)
    assert shapely.relate_pattern(LineString(track), zone.core, "T********")

