"""The simulated vehicle's exact kinematics (``sim_agents.vehicle.kinematics``): one long step
flies what many short ones fly, and ``time_to`` inverts ``advance``, so the kinematic driver
can be stepped at its events only (``tests/test_vehicle_kinematic.py``: a step of any length
flies the same track)."""

from __future__ import annotations

import math
import random

import pytest

from fleet.vehicle.rules import braking_distance
from sim_agents.vehicle.kinematics import advance, time_to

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
