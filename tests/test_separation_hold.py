"""Deconfliction holds as the vehicle agent reads them (``fleet.vehicle.separation_hold``),
pure: the vertex where the held leg starts, until the hold's wall-clock time. The agent flying
them (take-off delayed, a stop at the leg start, a restart) is tests/test_vehicle_separation.py."""

from __future__ import annotations

from datetime import UTC, datetime

from fleet.contract import messages as wire
from fleet.vehicle.rules import flatten
from fleet.vehicle.separation_hold import VertexHold, hold_vertex
from tests.test_sim_vehicle_unit import ident, make_path

T0 = 1_800_000_000.0


def _at(t: float) -> datetime:
    return datetime.fromtimestamp(t, UTC)


def _seg_legs() -> list[int | None]:
    path = make_path([("T1", [(0, 0), (150, 0)]), ("T2", [(150, 0), (150, 100), (300, 100)]),
                      (None, [(300, 100), (300, 300)])])
    return flatten(path, ident).seg_legs


def test_a_hold_on_leg_0_is_at_the_first_vertex_until_its_time_and_a_past_one_is_none() -> None:
    holds = [wire.PathHold(leg=0, wait_s=20, until=_at(T0 + 20))]
    assert hold_vertex(_seg_legs(), holds, 0, T0) == VertexHold(0, T0 + 20)
    assert hold_vertex(_seg_legs(), holds, 0, T0 + 20) is None  # the twin: its time is over
    assert hold_vertex(_seg_legs(), [], 0, T0) is None  # and a path without holds


def test_an_in_flight_hold_is_at_its_legs_start_and_behind_the_vehicle_it_is_none() -> None:
    seg_legs = _seg_legs()
    assert seg_legs == [0, 1, 1, 2]
    holds = [wire.PathHold(leg=2, wait_s=15, until=_at(T0 + 40))]
    assert hold_vertex(seg_legs, holds, 1, T0) == VertexHold(3, T0 + 40)
    assert hold_vertex(seg_legs, holds, 3, T0) == VertexHold(3, T0 + 40)  # standing on it
    assert hold_vertex(seg_legs, holds, 4, T0) is None  # passed: behind the vehicle
    assert hold_vertex(seg_legs, [wire.PathHold(leg=7, wait_s=1, until=_at(T0 + 5))], 0,
                       T0) is None  # a leg not on this path


def test_the_nearest_hold_wins_and_on_one_vertex_the_latest_time() -> None:
    seg_legs = _seg_legs()
    near = wire.PathHold(leg=1, wait_s=5, until=_at(T0 + 5))
    far = wire.PathHold(leg=2, wait_s=50, until=_at(T0 + 50))
    assert hold_vertex(seg_legs, [far, near], 0, T0) == VertexHold(1, T0 + 5)
    later = wire.PathHold(leg=1, wait_s=9, until=_at(T0 + 9))
    assert hold_vertex(seg_legs, [near, later], 0, T0) == VertexHold(1, T0 + 9)
    assert hold_vertex(seg_legs, [near, later], 0, T0 + 6) == VertexHold(1, T0 + 9)
