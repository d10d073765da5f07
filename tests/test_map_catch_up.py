"""A late joiner whose change history reaches the service's revision and digest joins without
the snapshot (issue 17: 200 agents each read a 90 KB snapshot right after the history had
brought them the same zones). Real router, real map service, real advanced publisher cache.
Twins: a history with a hole (a change lost on the way) still ends in the service's state,
through the snapshot; and an empty map joins from the genesis digest."""

from __future__ import annotations

import zenoh

from fleet.contract.messages import MapChange
from fleet.services.map_client import MapClient, MapSubscriber
from tests.conftest import MapServiceRunner
from tests.test_mapservice_recovery import _assert_same_as_service, _edits


def test_a_late_joiner_with_the_whole_history_reads_no_snapshot(
        map_service: MapServiceRunner, map_client: MapClient, session: zenoh.Session) -> None:
    _edits(map_client, 12)  # adds, replaces and removes: revisions 1..12
    with MapSubscriber(session, map_client.fleet) as subscriber:
        assert subscriber.wait_for_revision(12, 20)
        _assert_same_as_service(subscriber.state, map_client)
        assert subscriber.state.digest == map_client.status().digest
        assert (subscriber.catch_up_count, subscriber.snapshot_count) == (1, 0)


def test_a_late_joiner_missing_a_change_of_its_history_reads_the_snapshot(
        map_service: MapServiceRunner, map_client: MapClient, session: zenoh.Session) -> None:
    _edits(map_client, 12)
    dropped: list[int] = []

    def lose_seven(change: MapChange) -> bool:
        if change.revision == 7 and not dropped:
            dropped.append(7)
            return True
        return False

    with MapSubscriber(session, map_client.fleet, fault_drop=lose_seven) as subscriber:
        assert subscriber.wait_for_revision(12, 20)
        _assert_same_as_service(subscriber.state, map_client)
        assert subscriber.state.digest == map_client.status().digest
        assert dropped == [7]
        assert subscriber.snapshot_count >= 1 and subscriber.catch_up_count == 0


def test_a_joiner_of_an_empty_map_starts_from_the_genesis_digest(
        map_service: MapServiceRunner, map_client: MapClient, session: zenoh.Session) -> None:
    with MapSubscriber(session, map_client.fleet) as subscriber:
        assert subscriber.wait_for_revision(0, 20)
        assert subscriber.state.digest == map_client.status().digest
        assert (subscriber.catch_up_count, subscriber.snapshot_count) == (1, 0)
        _edits(map_client, 3)  # and follows the stream from there
        assert subscriber.wait_for_revision(3, 20)
        _assert_same_as_service(subscriber.state, map_client)


def test_the_heartbeat_status_and_edit_replies_travel_above_the_fleets_data(
        map_service: MapServiceRunner, map_client: MapClient, session: zenoh.Session) -> None:
    """The map heartbeat, the map changes, the client's status and edit queries and so their
    replies travel at priority ``DATA_HIGH`` (their own Zenoh queue on every link, not behind
    90 KB snapshots and 100 UAVs' telemetry); the twin, the bulky snapshot, stays at ``DATA``.
    The client runs on the real session through a proxy that records each reply's priority."""
    import threading
    from typing import Any

    from fleet.contract import keys
    from tests.conftest import circle_zone

    fleet = map_client.fleet
    heard: list[zenoh.Priority] = []
    got = threading.Event()

    def on_heartbeat(sample: zenoh.Sample) -> None:
        heard.append(sample.priority)
        got.set()

    class Recording:
        def __init__(self) -> None:
            self.priorities: dict[str, list[zenoh.Priority]] = {}

        def get(self, key: str, **kwargs: Any) -> list[zenoh.Reply]:
            replies = list(session.get(key, **kwargs))
            self.priorities.setdefault(key.rsplit("/", 1)[1], []).extend(
                r.ok.priority for r in replies if r.ok is not None)
            return replies

    recording = Recording()
    client = MapClient(recording, fleet)  # type: ignore[arg-type]
    with session.declare_subscriber(keys.map_heartbeat(fleet), on_heartbeat):
        assert got.wait(10)
    assert heard[0] == zenoh.Priority.DATA_HIGH
    client.status()
    changes: list[zenoh.Priority] = []
    changed = threading.Event()

    def on_change(sample: zenoh.Sample) -> None:
        changes.append(sample.priority)
        changed.set()

    with session.declare_subscriber(keys.map_changes(fleet), on_change):
        assert client.add(circle_zone("p")).accepted
        assert changed.wait(10)
    # the change in the heartbeat's queue: a heartbeat naming it never overtakes it
    assert changes == [zenoh.Priority.DATA_HIGH]
    assert client.snapshot().revision == 1
    assert recording.priorities == {"status": [zenoh.Priority.DATA_HIGH],
                                    "edit": [zenoh.Priority.DATA_HIGH],
                                    "snapshot": [zenoh.Priority.DATA]}
