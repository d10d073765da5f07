"""Deconfliction holds as the simulated vehicle flies them (pure: the time is an argument).

A path's ``holds`` (``messages.PathHold``) say: wait at the start of leg ``leg`` until
``until`` (wall clock, shared by the fleet). :func:`hold_point` turns them into the arc length
along the vehicle's route where it must stop now, or None. A hold on the route's first point
while the vehicle is still on the ground is a later take-off (``on_ground``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from fleet.contract import messages as wire
from sim_agents.vehicle.route import Route

REASON = "waiting for separation"
_EPS_M = 1e-6


@dataclass(frozen=True)
class SeparationHold:
    s: float  # arc length of the hold point along the route
    until_unix: float
    on_ground: bool


def leg_start_s(route: Route, leg: int) -> float | None:
    """Arc length where leg ``leg`` starts on ``route`` (None: not on this route)."""
    for j, k in enumerate(route.seg_legs):
        if k == leg:
            return float(route.line.cum[j])
    return None


def hold_point(route: Route, holds: Sequence[wire.PathHold], s: float, now_unix: float,
               alt_m: float) -> SeparationHold | None:
    """The first hold still due at or ahead of arc length ``s`` (None: fly on)."""
    for hold in sorted(holds, key=lambda h: h.leg):
        until = hold.until.timestamp()
        if until <= now_unix:
            continue
        at = leg_start_s(route, hold.leg)
        if at is None or at < s - _EPS_M:
            continue  # not on this route, or behind the vehicle
        return SeparationHold(at, until, on_ground=alt_m <= 0.0 and at <= _EPS_M)
    return None
