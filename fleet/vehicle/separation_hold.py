"""Deconfliction holds as every vehicle flies them (pure: the time is an argument).

A path's ``holds`` (``messages.PathHold``) say: wait at the start of leg ``leg`` until
``until`` (wall clock, shared by the fleet: never the vehicle's simulated time, so a sim
running at ``--time-scale`` != 1 waits the same wall seconds). A hold on the route's first point
while the vehicle is still on the ground is a later take-off.

:func:`hold_vertex`: the polyline vertex (``fleet.vehicle.rules.Flat.seg_legs``) where the
vehicle must stop now, or None (the one vehicle agent ends its mission there and goes on after
``until``; every driver, the sim's included).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from fleet.contract import messages as wire

REASON = "waiting for separation"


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


def _due(holds: Sequence[wire.PathHold], now_unix: float) -> list[tuple[wire.PathHold, float]]:
    """The holds not over yet, by leg."""
    return [(h, h.until.timestamp()) for h in sorted(holds, key=lambda h: h.leg)
            if h.until.timestamp() > now_unix]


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

