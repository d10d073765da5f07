"""The sim vehicle flies deconfliction holds (fleet.vehicle.separation_hold), pure."""

from __future__ import annotations

from datetime import UTC, datetime

from fleet.contract import messages as wire
from fleet.contract.messages import VehicleState
from fleet.vehicle.rules import flatten
from fleet.vehicle.separation_hold import REASON, hold_point
from sim_agents.vehicle.flight import Flight
from sim_agents.vehicle.route import join
from tests.test_sim_vehicle_unit import LIMITS, ident, make_path

T0 = 1_800_000_000.0


def _at(t: float) -> datetime:
    return datetime.fromtimestamp(t, UTC)


def _fly(flight: Flight, holds: list[wire.PathHold], seconds: float, dt: float = 0.1
         ) -> list[tuple[float, float, VehicleState, float]]:
    """Step the flight as the node does: the hold (if due) stops it; on the ground it waits."""
    out = []
    now = T0
    while now < T0 + seconds:
        route = flight.route
        assert route is not None
        sep = hold_point(route, holds, flight.s, now, flight.alt_m)
        step = dt
        hold_s = None
        if sep is not None and sep.on_ground and flight.state is VehicleState.CLIMBING:
            step = 0.0
        elif sep is not None:
            hold_s = sep.s
        flight.step(step, hold_s, REASON)
        now += dt
        out.append((now, flight.s, flight.state, flight.alt_m))
    return out


def test_a_ground_hold_delays_take_off_until_its_time_and_a_path_without_holds_does_not():
    path = make_path([(None, [(0, 0), (300, 0)])]).model_copy(update={
        "holds": [wire.PathHold(leg=0, wait_s=20, until=_at(T0 + 20))]})
    for holds, take_off_after in ((path.holds, 20.0), ([], 0.0)):
        flight = Flight(LIMITS, (0.0, 0.0))
        flight.set_route(join((0.0, 0.0), path, flatten(path, ident), [], set()))
        trace = _fly(flight, holds, 40.0)
        first_up = next(t for t, _s, _st, alt in trace if alt > 0)
        assert take_off_after <= first_up - T0 <= take_off_after + 0.2


def test_an_in_flight_hold_stops_at_the_leg_start_until_its_time_then_flies_on():
    path = make_path([("T1", [(0, 0), (150, 0)]), (None, [(150, 0), (300, 0)])],
                     tasks={"T1": wire.Task(type="pass")})
    path = path.model_copy(update={
        "holds": [wire.PathHold(leg=1, wait_s=15, until=_at(T0 + 40))]})
    flight = Flight(LIMITS, (0.0, 0.0), alt_m=30.0, state=VehicleState.EN_ROUTE)
    route = join((0.0, 0.0), path, flatten(path, ident), [], set())
    assert route is not None
    flight.set_route(route)
    trace = _fly(flight, path.holds, 60.0)
    at_hold = [(t, s) for t, s, st, _w in trace if st is VehicleState.HOLDING]
    assert at_hold, "it never held"
    assert all(abs(s - 150.0) < 1e-6 for _t, s in at_hold)  # exactly at the leg start
    assert max(t for t, _s in at_hold) >= T0 + 40 - 0.2  # until the hold's time
    assert trace[-1][1] > 150.0  # then on
    assert flight.hold_reason in ("", REASON)
    # the valid twin: the hold's time has passed -> no hold at all
    late = Flight(LIMITS, (0.0, 0.0), alt_m=30.0, state=VehicleState.EN_ROUTE)
    late.set_route(join((0.0, 0.0), path, flatten(path, ident), [], set()))
    past = [wire.PathHold(leg=1, wait_s=15, until=_at(T0 - 1))]
    assert all(st is not VehicleState.HOLDING for _t, _s, st, _w in _fly(late, past, 30.0))
