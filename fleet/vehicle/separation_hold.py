"""Deconfliction holds as every vehicle flies them (pure: the time is an argument).

A path's ``holds`` (``messages.PathHold``) say: wait at the start of leg ``leg`` until
``until`` (wall clock, shared by the fleet: never the vehicle's simulated time, so a sim
running at ``--time-scale`` != 1 waits the same wall seconds). A hold on the route's first point
while the vehicle is still on the ground is a later take-off (``on_ground``).

Two views of the same rule, one per way a vehicle knows its route:

- :func:`hold_point`: the arc length along a route (the sim node's ``Route``: ``seg_legs``
  and ``line.cum``) where it must stop now, or None;
- :func:`hold_vertex`: the polyline vertex (``fleet.vehicle.rules.Flat.seg_legs``) where it
  must stop now, or None (the shared agent ends its mission there and goes on after ``until``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

from fleet.contract import messages as wire

REASON = "waiting for separation"
_EPS_M = 1e-6


class _Line(Protocol):
    @property
    def cum(self) -> Sequence[float]: ...


class LegRoute(Protocol):
    """What :func:`hold_point` reads of a route: each segment's leg and the arc length at
    each vertex (``line.cum``)."""

    @property
    def seg_legs(self) -> Sequence[int | None]: ...

    @property
    def line(self) -> _Line: ...


@dataclass(frozen=True)
class SeparationHold:
    s: float  # arc length of the hold point along the route
    until_unix: float
    on_ground: bool


@dataclass(frozen=True)
class VertexHold:
    vertex: int  # the polyline vertex where the leg starts (the vehicle waits there)
    until_unix: float


def leg_start_index(seg_legs: Sequence[int | None], leg: int) -> int | None:
    """The vertex where leg ``leg`` starts (the first segment of that leg; None: not here)."""
    for j, k in enumerate(seg_legs):
        if k == leg:
            return j
    return None


def leg_start_s(route: LegRoute, leg: int) -> float | None:
    """Arc length where leg ``leg`` starts on ``route`` (None: not on this route)."""
    j = leg_start_index(route.seg_legs, leg)
    return None if j is None else float(route.line.cum[j])


def _due(holds: Sequence[wire.PathHold], now_unix: float) -> list[tuple[wire.PathHold, float]]:
    """The holds not over yet, by leg."""
    return [(h, h.until.timestamp()) for h in sorted(holds, key=lambda h: h.leg)
            if h.until.timestamp() > now_unix]


def hold_point(route: LegRoute, holds: Sequence[wire.PathHold], s: float, now_unix: float,
               alt_m: float) -> SeparationHold | None:
    """The first hold still due at or ahead of arc length ``s`` (None: fly on)."""
    for hold, until in _due(holds, now_unix):
        at = leg_start_s(route, hold.leg)
        if at is None or at < s - _EPS_M:
            continue  # not on this route, or behind the vehicle
        return SeparationHold(at, until, on_ground=alt_m <= 0.0 and at <= _EPS_M)
    return None


def hold_vertex(seg_legs: Sequence[int | None], holds: Sequence[wire.PathHold],
                from_vertex: int, now_unix: float) -> VertexHold | None:
    """The first hold still due at or ahead of polyline vertex ``from_vertex`` (None: fly on).
    Several holds on one vertex: the latest ``until``."""
    found: VertexHold | None = None
    for hold, until in _due(holds, now_unix):
        at = leg_start_index(seg_legs, hold.leg)
        if at is None or at < from_vertex:
            continue
        if found is None or at < found.vertex or (at == found.vertex and until > found.until_unix):
            found = VertexHold(at, until)
    return found


def next_end(holds: Sequence[wire.PathHold], now_unix: float) -> float | None:
    """The wall-clock instant (unix s) the next hold still due ends (None: none)."""
    due = [until for _h, until in _due(holds, now_unix)]
    return min(due) if due else None
