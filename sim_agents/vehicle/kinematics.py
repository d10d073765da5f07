"""Pure point-mass kinematics along a polyline: no clock, no bus (time is an argument).

The vehicle is a point that moves *exactly* along a polyline (it turns at each vertex, it never
cuts a corner; lateral acceleration is not modelled). Along the line its speed obeys

- ``0 <= v <= v_max`` and ``|dv/dt| <= a`` (integrated in sub-steps of ``SUBSTEP_S``),
- ``v <= sqrt(2 a d)`` for the distance ``d`` to the next required stop, so it can always brake.

A required stop is never passed: the step that would pass it ends exactly on it with ``v = 0``
(that last sub-step may brake harder than ``a``, by at most ``O(a * SUBSTEP_S)`` in speed).
Callers that learn of a stop too late to brake for it (inside the braking distance) must move it
out to the braking distance themselves (see ``safety.hold_distance``).

Vertically it climbs and descends at a fixed rate (no vertical acceleration model).
"""

from __future__ import annotations

import bisect
import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

XY = tuple[float, float]
#: Simulated seconds per integration sub-step of the along-path speed.
SUBSTEP_S = 0.02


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


def braking_distance(speed_m_s: float, accel_m_s2: float) -> float:
    """Distance to stop from ``speed_m_s`` at constant deceleration ``accel_m_s2``."""
    return speed_m_s * speed_m_s / (2.0 * accel_m_s2)


def advance(speed_m_s: float, stop_m: float, dt_s: float, v_max: float,
            accel: float) -> tuple[float, float]:
    """Integrate the along-path motion for ``dt_s``: returns ``(new speed, distance moved)``.

    ``stop_m`` is the distance to the next required stop (``math.inf`` if none). The distance
    moved never exceeds ``stop_m``; reaching it returns speed 0 (the rest of the step is spent
    standing still).
    """
    if dt_s <= 0:
        return speed_m_s, 0.0
    v = speed_m_s
    moved = 0.0
    left_t = dt_s
    while left_t > 1e-12:
        h = min(SUBSTEP_S, left_t)
        left_t -= h
        left_d = stop_m - moved
        limit = min(v_max, math.sqrt(2.0 * accel * max(left_d, 0.0)))
        v1 = min(v + accel * h, limit) if v <= limit else max(v - accel * h, limit)
        ds = 0.5 * (v + v1) * h
        if ds >= left_d:
            return 0.0, stop_m
        moved += ds
        v = v1
    return v, moved


def vertical(alt_m: float, target_m: float, rate_m_s: float, dt_s: float) -> tuple[float, float]:
    """Move altitude toward ``target_m`` at ``rate_m_s``: returns ``(new alt, vertical speed)``."""
    if dt_s <= 0 or alt_m == target_m:
        return alt_m, 0.0
    step = rate_m_s * dt_s
    if abs(target_m - alt_m) <= step:
        return target_m, (target_m - alt_m) / dt_s
    sign = 1.0 if target_m > alt_m else -1.0
    return alt_m + sign * step, sign * rate_m_s


class Polyline:
    """A polyline in local metres with its cumulative arc lengths (consecutive duplicates
    dropped). ``at(s)`` is exact at vertices: ``at(cum[i]) == points[i]``."""

    def __init__(self, points: Sequence[XY]) -> None:
        pts: list[XY] = []
        for p in points:
            q = (float(p[0]), float(p[1]))
            if not pts or pts[-1] != q:
                pts.append(q)
        if not pts:
            raise ValueError("a polyline needs at least one point")
        self.points: list[XY] = pts
        cum = [0.0]
        for a, b in itertools.pairwise(pts):
            cum.append(cum[-1] + math.dist(a, b))
        self.cum: list[float] = cum

    @property
    def length(self) -> float:
        return self.cum[-1]

    def segment(self, s: float) -> int:
        """The segment ``[points[j], points[j+1]]`` that ``s`` lies on (outgoing at vertices)."""
        if len(self.points) < 2:
            return 0
        j = bisect.bisect_right(self.cum, s) - 1
        return min(max(j, 0), len(self.points) - 2)

    def at(self, s: float) -> XY:
        if len(self.points) == 1 or s <= 0:
            return self.points[0]
        if s >= self.cum[-1]:
            return self.points[-1]
        j = self.segment(s)
        a, b = self.points[j], self.points[j + 1]
        if s == self.cum[j]:
            return a
        t = (s - self.cum[j]) / (self.cum[j + 1] - self.cum[j])
        return (a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]))

    def direction(self, s: float) -> XY:
        """Unit direction of travel at ``s`` ((0, 0) for a single point)."""
        if len(self.points) < 2:
            return (0.0, 0.0)
        j = self.segment(s)
        a, b = self.points[j], self.points[j + 1]
        d = math.dist(a, b)
        return ((b[0] - a[0]) / d, (b[1] - a[1]) / d)
