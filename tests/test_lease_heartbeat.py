"""``fleet.contract.lease.hear_heartbeat``, what every vehicle agent calls on a ``map/heartbeat``
payload (the sim node's ``_hear_heartbeat`` test, now for the one function the agent uses): a
malformed heartbeat or another fleet's is a counted rejection that changes nothing; the valid
twin renews the lease (and brings the fleet's lease duration unless the vehicle fixed its own).
Pure: explicit instants, no bus."""

from __future__ import annotations

import logging
from datetime import UTC, datetime

from fleet.contract import messages as wire
from fleet.contract.lease import MapLease, hear_heartbeat
from fleet.contract.rejections import Rejections


def _beat(revision: int = 3, fleet: str = "f", lease_s: float = 3.0) -> bytes:
    return wire.to_json_bytes(wire.MapHeartbeat(
        fleet=fleet, revision=revision, time=datetime.now(UTC), seq=1, period_s=0.5,
        lease_s=lease_s))


def test_a_malformed_or_foreign_heartbeat_changes_nothing_and_a_good_one_renews() -> None:
    lease, rejections = MapLease(10.0), Rejections(logging.getLogger("test"))
    lease.applied(3)
    t0 = 1000.0
    for bad in (b"{not json", _beat(fleet="other")):
        assert hear_heartbeat(lease, bad, t0, fleet="f", rejections=rejections,
                              lease_s_fixed=False) is None
    assert rejections.count == 2 and "other" in rejections.last
    assert not lease.fresh(t0) and lease.expires_at() is None and lease.duration_s == 10.0
    taken = hear_heartbeat(lease, _beat(), t0, fleet="f", rejections=rejections,
                           lease_s_fixed=False)  # the twin
    assert taken is not None and taken.revision == 3 and rejections.count == 2
    assert lease.duration_s == 3.0 and lease.fresh(t0) and lease.expires_at() == t0 + 3.0
    assert not lease.fresh(t0 + 3.0)  # it runs out by itself


def test_a_vehicle_that_fixed_its_lease_keeps_it() -> None:
    lease, rejections = MapLease(10.0), Rejections(logging.getLogger("test"))
    lease.applied(3)
    hear_heartbeat(lease, _beat(lease_s=3.0), 0.0, fleet="f", rejections=rejections,
                   lease_s_fixed=True)
    assert lease.duration_s == 10.0 and lease.expires_at() == 10.0
