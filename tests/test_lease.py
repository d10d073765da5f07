"""The map lease (fleet.contract.lease): pure, times are arguments."""

from __future__ import annotations

import math

import pytest

from fleet.contract.lease import DEFAULT_LEASE_S, MapLease


def test_never_heard_is_not_fresh_and_has_no_deadline() -> None:
    lease = MapLease()
    lease.applied(5, "d5")
    assert not lease.fresh(0.0) and lease.expires_at() is None and lease.deadline(0.0) is None
    assert "no map heartbeat" in lease.reason(0.0)


def test_a_heartbeat_of_the_applied_revision_renews_for_the_lease() -> None:
    lease = MapLease(3.0)
    lease.applied(5, "d5")
    lease.heard(5, "d5", 10.0)
    assert lease.fresh(10.0) and lease.fresh(12.999)
    assert lease.expires_at() == 13.0 and lease.deadline(11.0) == 13.0
    assert not lease.fresh(13.0)  # expires by itself, no other input
    assert lease.deadline(13.0) is None
    assert lease.reason(13.0) == "map lease expired: no map heartbeat for 3 s"
    assert lease.reason(20.0) == lease.reason(13.0)  # one text per cause (it names a hold)
    lease.heard(5, "d5", 14.0)  # the valid twin: heard again -> fresh again
    assert lease.fresh(14.0) and lease.reason(14.0) == ""


def test_a_heartbeat_of_a_revision_not_applied_does_not_renew_until_applied() -> None:
    lease = MapLease(3.0)
    lease.applied(5, "d5")
    lease.heard(5, "d5", 0.0)
    lease.heard(6, "d6", 2.0)  # the map moved on; this holder is behind
    assert lease.expires_at() == 3.0
    assert not lease.fresh(3.5)
    assert "revision 6 announced, revision 5 applied" in lease.reason(3.5)
    lease.applied(6, "d6")  # caught up: the heartbeat of 2.0 s now counts
    assert lease.expires_at() == 5.0 and lease.fresh(3.5)


def test_behind_briefly_keeps_the_running_lease() -> None:
    """A change still in flight when its heartbeat arrives does not stop the vehicle."""
    lease = MapLease(3.0)
    lease.applied(1, "a")
    lease.heard(1, "a", 0.0)
    lease.heard(2, "b", 0.5)
    assert lease.fresh(0.51)
    lease.applied(2, "b")
    assert lease.expires_at() == 3.5


def test_old_heartbeats_never_bring_back_an_older_revision() -> None:
    lease = MapLease(3.0)
    lease.applied(4, "d4")
    lease.heard(7, "d7", 0.0)  # the latest map is 7
    lease.heard(4, "d4", 1.0)  # a late replay of an old heartbeat: not proof of freshness
    assert not lease.fresh(1.0) and lease.heard_revision == 7
    lease.applied(7, "d7")
    assert lease.fresh(1.0)


def test_same_revision_other_digest_does_not_renew() -> None:
    lease = MapLease(3.0)
    lease.applied(3, "ours")
    lease.heard(3, "theirs", 0.0)
    assert not lease.fresh(0.0) and "digest" in lease.reason(0.0)
    lease.heard(3, "ours", 0.5)  # the valid twin
    assert lease.fresh(0.5)


def test_pending_heartbeats_stay_bounded() -> None:
    lease = MapLease(3.0)
    lease.applied(0)
    for rev in range(1, 10_000):
        lease.heard(rev, "", float(rev))
    assert len(lease._pending) <= 64
    lease.applied(9_999)
    assert lease.expires_at() == 9_999 + 3.0


@pytest.mark.parametrize("bad", [0.0, -1.0, math.inf, math.nan])
def test_a_lease_must_be_a_positive_finite_duration(bad: float) -> None:
    with pytest.raises(ValueError, match="positive"):
        MapLease(bad)
    assert MapLease(DEFAULT_LEASE_S).duration_s == 3.0
