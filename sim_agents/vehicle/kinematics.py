"""Pure point-mass kinematics along a polyline: no clock, no bus (time is an argument).

The vehicle is a point that moves *exactly* along a polyline (it turns at each vertex, it never
cuts a corner; lateral acceleration is not modelled). Along the line its speed obeys

- ``0 <= v <= v_max`` and ``|dv/dt| <= a``,
- ``v <= sqrt(2 a d)`` for the distance ``d`` to the next required stop, so it can always brake.

The motion is integrated exactly (a trapezoidal speed profile: accelerate, cruise, brake at
``a``), so a step of any length gives the same result as many short ones and the time to reach
any point ahead is known in advance (:func:`time_to`): the vehicle sleeps until its next event.
A required stop is never passed: the step that would pass it ends exactly on it with ``v = 0``
(only when the stop is inside the braking distance does that mean braking harder than ``a``).
Callers that learn of a stop too late to brake for it (inside the braking distance) must move it
out to the braking distance themselves (see ``fleet.vehicle.rules.hold_distance``). The
polyline it moves along is ``fleet.vehicle.rules.Polyline``.

Vertically it climbs and descends at a fixed rate (no vertical acceleration model).
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Limits:
    """The vehicle's performance limits."""

    max_speed_m_s: float = 15.0
    max_accel_m_s2: float = 4.0
    climb_rate_m_s: float = 3.0

    def __post_init__(self) -> None:
        for name in ("max_speed_m_s", "max_accel_m_s2", "climb_rate_m_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive finite number, got {value!r}")


def _phases(speed_m_s: float, stop_m: float, v_max: float,
            accel: float) -> list[tuple[float, float, float]]:
    """The exact speed profile to the stop: ``(duration, start speed, acceleration)`` phases.

    Accelerate at ``accel`` (or decelerate to ``v_max`` if above it), cruise at ``v_max``,
    brake at ``accel`` to stand still exactly at ``stop_m``. Too fast to brake in time: brake at
    ``accel`` and stop on the stop point (the profile then ends with a non-zero speed)."""
    v, d, a = speed_m_s, stop_m, accel
    if d <= 0:
        return []
    out: list[tuple[float, float, float]] = []
    if math.isfinite(d) and v * v > 2.0 * a * d:  # cannot brake in time
        v_end = math.sqrt(v * v - 2.0 * a * d)
        return [((v - v_end) / a, v, -a)]
    if v > v_max:  # slow down to v_max first (stays below the braking curve: parallel in v^2)
        out.append(((v - v_max) / a, v, -a))
        d -= (v * v - v_max * v_max) / (2.0 * a)
        v = v_max
    if not math.isfinite(d):
        if v < v_max:
            out.append(((v_max - v) / a, v, a))
        out.append((math.inf, v_max, 0.0))
        return out
    peak = math.sqrt((v * v + 2.0 * a * d) / 2.0)  # where acceleration meets the braking curve
    if peak <= v_max:
        out.append(((peak - v) / a, v, a))
        out.append((peak / a, peak, -a))
        return out
    d_up = (v_max * v_max - v * v) / (2.0 * a)
    d_down = v_max * v_max / (2.0 * a)
    if v < v_max:
        out.append(((v_max - v) / a, v, a))
    out.append(((d - d_up - d_down) / v_max, v_max, 0.0))
    out.append((v_max / a, v_max, -a))
    return out


def _distance(v: float, a: float, t: float) -> float:
    return v * t + 0.5 * a * t * t


def advance(speed_m_s: float, stop_m: float, dt_s: float, v_max: float,
            accel: float) -> tuple[float, float]:
    """Integrate the along-path motion for ``dt_s`` exactly: returns ``(new speed, distance
    moved)``.

    ``stop_m`` is the distance to the next required stop (``math.inf`` if none). The distance
    moved never exceeds ``stop_m``; reaching it returns speed 0 (the rest of the step is spent
    standing still).
    """
    if dt_s <= 0:
        return speed_m_s, 0.0
    moved, left_t = 0.0, dt_s
    for duration, v, a in _phases(speed_m_s, stop_m, v_max, accel):
        if left_t < duration:
            moved += _distance(v, a, left_t)
            return max(v + a * left_t, 0.0), min(moved, stop_m)
        moved += _distance(v, a, duration)
        left_t -= duration
    return 0.0, stop_m


def time_to(speed_m_s: float, stop_m: float, distance_m: float, v_max: float,
            accel: float) -> float:
    """Simulated seconds until the motion of :func:`advance` has covered ``distance_m``
    (``<= stop_m``); ``math.inf`` if it never does (it is standing still)."""
    if distance_m <= 0:
        return 0.0
    t, covered = 0.0, 0.0
    for duration, v, a in _phases(speed_m_s, stop_m, v_max, accel):
        d = _distance(v, a, duration) if math.isfinite(duration) else math.inf
        if covered + d >= distance_m:
            left = distance_m - covered
            root = math.sqrt(max(v * v + 2.0 * a * left, 0.0))
            return t + (2.0 * left / (v + root) if v + root > 0 else 0.0)
        covered += d
        t += duration
    return t if covered >= distance_m - 1e-9 else math.inf


def vertical(alt_m: float, target_m: float, rate_m_s: float, dt_s: float) -> tuple[float, float]:
    """Move altitude toward ``target_m`` at ``rate_m_s``: returns ``(new alt, vertical speed)``."""
    if dt_s <= 0 or alt_m == target_m:
        return alt_m, 0.0
    step = rate_m_s * dt_s
    if abs(target_m - alt_m) <= step:
        return target_m, (target_m - alt_m) / dt_s
    sign = 1.0 if target_m > alt_m else -1.0
    return alt_m + sign * step, sign * rate_m_s
