"""The map's digest chain, below the ACL: forged changes from a process with map-service rights
(the test's own session on the open test router) are discarded and subscribers stay in sync."""

from __future__ import annotations

import time
from datetime import UTC, datetime

import zenoh

from fleet.contract import keys, map_digest
from fleet.contract.messages import AddOp, ChangeCause, MapChange, to_json_bytes
from fleet.services.map_client import MapClient, MapSubscriber
from fleet.services.zone_store import ZoneStore, replay
from tests.conftest import MapServiceRunner, circle_zone, wait_until


def _in_sync(subscriber: MapSubscriber, client: MapClient) -> bool:
    status, state = client.status(), subscriber.state
    return (state.revision, state.digest) == (status.revision, status.digest) and \
        sorted(state.zones) == sorted(z.id for z in client.snapshot().zones)


def _forged(fleet: str, revision: int, previous_digest: str | None, **fields: object) -> bytes:
    change = MapChange(fleet=fleet, revision=revision, previous_revision=revision - 1,
                       committed_at=datetime.now(UTC), cause=ChangeCause.EDIT,
                       digest="f" * 64, **fields)  # type: ignore[arg-type]
    if previous_digest is not None:  # a forger who follows the chain
        change = map_digest.stamp(previous_digest, change)
    return to_json_bytes(change)


def test_the_chain_is_stable_across_the_wire_and_replays_from_the_journal(
        map_service: MapServiceRunner, map_client: MapClient) -> None:
    for i in range(3):
        assert map_client.add(circle_zone(f"z{i}", east_m=500.0 * i)).accepted
    assert map_client.remove("z1").accepted
    with ZoneStore(map_service.db_path, map_service.fleet) as store:
        changes = list(store.journal())
    digest = map_digest.GENESIS
    for change in changes:  # each one as published, parsed back from JSON
        assert map_digest.chains(digest, change)
        digest = change.digest
    assert map_client.status().digest == digest == map_client.snapshot().digest
    assert replay(changes).digest == digest
    map_service.kill9()
    map_service.start(map_client)  # the chain continues after a restart
    assert map_client.status().digest == digest
    assert map_client.add(circle_zone("z9", east_m=3000.0)).accepted
    with ZoneStore(map_service.db_path, map_service.fleet) as store:
        last = list(store.journal())[-1]
    assert map_digest.chains(digest, last)


def test_a_change_that_does_not_chain_is_discarded_and_the_subscriber_stays_in_sync(
        map_service: MapServiceRunner, map_client: MapClient, session: zenoh.Session) -> None:
    fleet = map_service.fleet
    assert map_client.add(circle_zone("real")).accepted
    with MapSubscriber(session, fleet, audit_period_s=0.5) as subscriber:
        assert subscriber.wait_for_revision(1, 10)
        # R+1 removing the real zone, with a digest that does not chain
        session.put(keys.map_changes(fleet), _forged(fleet, 2, None, removed=["real"]))
        wait_until(lambda: subscriber.rejected_count >= 1, 10, "the forged change refused")
        assert "real" in subscriber.state.zones and subscriber.state.revision == 1
        # valid twin: the genuine R+1 is applied, and the subscriber ends in sync
        assert map_client.add(circle_zone("second", east_m=2000.0)).accepted
        wait_until(lambda: _in_sync(subscriber, map_client), 10, "in sync after the genuine R+1")
        assert set(subscriber.state.zones) == {"real", "second"}


def test_forged_then_genuine_at_the_same_revision_ends_in_sync(
        map_service: MapServiceRunner, map_client: MapClient, session: zenoh.Session) -> None:
    fleet = map_service.fleet
    assert map_client.add(circle_zone("real")).accepted
    with MapSubscriber(session, fleet, audit_period_s=60.0) as subscriber:
        assert subscriber.wait_for_revision(1, 10)
        # a forger who knows the chain: R+1 chains and is applied at first...
        forged = _forged(fleet, 2, subscriber.state.digest, removed=["real"])
        session.put(keys.map_changes(fleet), forged)
        wait_until(lambda: subscriber.state.revision == 2, 10, "the chained forgery applied")
        assert "real" not in subscriber.state.zones
        # ...until the genuine R+1 arrives: a different change at an applied revision.
        assert map_client.add(circle_zone("second", east_m=2000.0)).accepted
        wait_until(lambda: _in_sync(subscriber, map_client), 10, "in sync after genuine R+1")
        assert set(subscriber.state.zones) == {"real", "second"}
        assert subscriber.rejected_count >= 1


def test_the_audit_compares_digests_not_only_revisions(
        map_service: MapServiceRunner, map_client: MapClient, session: zenoh.Session) -> None:
    fleet = map_service.fleet
    assert map_client.add(circle_zone("real")).accepted
    lost = "genuine-2"  # the genuine R+1 is lost on the way to this subscriber
    with MapSubscriber(session, fleet, audit_period_s=0.3,
                       fault_drop=lambda change: change.request_id == lost) as subscriber:
        assert subscriber.wait_for_revision(1, 10)
        session.put(keys.map_changes(fleet), _forged(fleet, 2, subscriber.state.digest,
                                                     removed=["real"]))
        wait_until(lambda: subscriber.state.revision == 2, 10, "the chained forgery applied")
        assert map_client.edit([AddOp(zone=circle_zone("second", east_m=2000.0))],
                               request_id=lost).revision == 2
        # same revision number on both sides, different digests: only the audit sees it
        wait_until(lambda: _in_sync(subscriber, map_client), 10, "the audit's resync")
        assert set(subscriber.state.zones) == {"real", "second"}
        # valid twin: in sync (same revision and digest) → the audit re-reads nothing
        resyncs = subscriber.resync_count
        time.sleep(1.0)  # three audit periods
        assert subscriber.resync_count == resyncs
