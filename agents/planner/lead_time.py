"""Zones with lead time for the planner (4-D, conservatively): pure, time is an argument.

A zone the map knows but that is not active yet (its validity window opens later: ``fleet
zones add --start +30s``) is an obstacle to the plan if it opens, less
``zone_timing.VALIDITY_MARGIN_S``, before the UAV would have flown the plan to its end: the
plan's time window — now to now + its remaining flight time at the mission's cruise speed
plus its remaining task times — overlaps the zone's window. The overlap is taken for the
whole remaining plan, not leg by leg: a zone that opens while the UAV flies its last leg is
avoided on the first leg too (conservative: never shorter, sometimes longer). Detours lengthen
the plan, so the planner repeats the test on the new plan until no further zone falls due
(each round adds zones; it stops after at most one round per pending zone).

A zone that opens after the plan's end is left out; should the UAV be delayed past it (a
hold), the vehicle's own-clock rule (``fleet.contract.zone_timing``) still holds it before the
zone, and the map change that activates the zone makes the planner repair around it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping
from datetime import datetime, timedelta

import planner_core as pc
from fleet.contract import messages as wire
from fleet.contract.zone_timing import VALIDITY_MARGIN_S

#: A pending zone: when it opens, and its planner zone.
Pending = tuple[datetime, pc.Zone]


def opens_at(zone: wire.Zone, now: datetime) -> datetime | None:
    """When ``zone``, inactive at ``now``, next opens (None: it never does)."""
    validity = zone.validity
    if validity is None or zone.is_active(now):
        return None
    at = validity.next_transition_after(now)
    return at if at is not None and zone.is_active(at) else None


def pending_zones(zones: Mapping[str, wire.Zone], active_ids: Iterable[str], now: datetime,
                  convert: Callable[[wire.Zone], pc.Zone | None]) -> tuple[Pending, ...]:
    """The known, restrictive zones not active at ``now`` that open later, with that time."""
    active = set(active_ids)
    out = []
    for zone_id in sorted(zones):
        zone = zones[zone_id]
        if zone_id in active or zone.restriction is wire.Restriction.NO_RESTRICTION:
            continue
        at = opens_at(zone, now)
        planner_zone = convert(zone) if at is not None else None
        if at is not None and planner_zone is not None:
            out.append((at, planner_zone))
    return tuple(out)


def remaining_time_s(plan: pc.Plan, mission: wire.Mission) -> float:
    """Flight time of ``plan`` at the mission's cruise speed plus the tasks left (an
    unreachable leg counts as its straight length: the horizon stays finite)."""
    length_m = 0.0
    for leg in plan.legs:
        length_m += leg.length if math.isfinite(leg.length) else math.dist(
            leg.waypoints[0], leg.waypoints[-1])
    tasks_s = sum(mission.targets[i].task.duration_s for i in plan.order)
    return length_m / mission.speed_m_s + tasks_s


def due(pending: Iterable[Pending], now: datetime, horizon_s: float,
        margin_s: float = VALIDITY_MARGIN_S) -> tuple[pc.Zone, ...]:
    """The pending zones that open (less ``margin_s``) within ``horizon_s`` of ``now``."""
    until = now + timedelta(seconds=horizon_s + margin_s)
    return tuple(zone for at, zone in pending if at <= until)
