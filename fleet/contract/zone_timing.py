"""Which known zones a UAV treats as active, by its own clock (pure: time is an argument).

The map service opens and closes validity windows (``--start +30s``) as map changes of their
own; a UAV cut off from the ground would not hear them. So a vehicle does not wait for them: a
zone it knows counts as active from ``margin_s`` before its window opens by the vehicle's own
clock (the margin covers the skew between the map service's clock and the UAV's: GNSS time on
the UAV, NTP on the ground), until the window closes, and whenever the map service says it is
active. Hence: **a zone the vehicle has heard of before its window opens is never entered once
it is active, partition or not**; with the map lease (``fleet.contract.lease``) that is any zone
published with a lead time of at least the lease plus the link latency (docs/links.md).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from datetime import datetime, timedelta

from fleet.contract.messages import Zone

#: How long before its window opens (by the UAV's clock) a known zone counts as active.
VALIDITY_MARGIN_S = 1.0


def active_by_own_clock(zones: Mapping[str, Zone], service_active: Iterable[str],
                        now: datetime, margin_s: float = VALIDITY_MARGIN_S) -> frozenset[str]:
    """The ids of the zones to treat as active at ``now``: the service's active set, plus
    every zone whose window is open at ``now`` or opens within ``margin_s``."""
    soon = now + timedelta(seconds=margin_s)
    own = {zone_id for zone_id, zone in zones.items()
           if zone.validity is not None and (zone.is_active(now) or zone.is_active(soon))}
    return frozenset(service_active) | own


def next_change(zones: Mapping[str, Zone], now: datetime,
                margin_s: float = VALIDITY_MARGIN_S) -> datetime | None:
    """The next moment :func:`active_by_own_clock` may change by itself (None: never)."""
    margin = timedelta(seconds=margin_s)
    moments: list[datetime] = []
    for zone in zones.values():
        if zone.validity is None:
            continue
        for at in (zone.validity.next_transition_after(now),
                   zone.validity.next_transition_after(now + margin)):
            if at is not None:
                moments.extend(m for m in (at, at - margin) if m > now)
    return min(moments, default=None)
