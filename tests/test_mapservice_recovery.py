"""Ordering and recovery: a subscriber that joins late, loses changes, or outlives a map service
restart ends with the same zone set and revision as the service."""

from __future__ import annotations

import json
import threading
from pathlib import Path

import zenoh
from zenoh import ext

from fleet.contract import keys
from fleet.contract.messages import MapChange, RemoveOp, ReplaceOp
from fleet.services.map_client import MapClient, MapState, MapSubscriber
from tests.conftest import MapServiceRunner, Processes, Router, circle_zone, wait_until


def _edits(client: MapClient, count: int, prefix: str = "z") -> None:
    for index in range(count):
        if index % 4 == 3:
            assert client.replace(circle_zone(f"{prefix}{index - 1}", radius_m=20.0)).accepted
        elif index % 6 == 5:
            assert client.batch([RemoveOp(zone_id=f"{prefix}{index - 5}")]).accepted
        else:
            assert client.add(circle_zone(f"{prefix}{index}", 30.0 * index)).accepted


def _assert_same_as_service(state: MapState, client: MapClient) -> None:
    snapshot = client.snapshot()
    assert state.revision == snapshot.revision
    assert dict(state.zones) == {zone.id: zone for zone in snapshot.zones}
    assert state.active_zone_ids == frozenset(snapshot.active_zone_ids)


def test_late_joiner_gets_the_current_set(map_service: MapServiceRunner, map_client: MapClient,
                                          session: zenoh.Session) -> None:
    _edits(map_client, 30)
    with MapSubscriber(session, map_client.fleet) as subscriber:
        assert subscriber.wait_for_revision(30, 10)
        _edits(map_client, 5, prefix="late")
        assert subscriber.wait_for_revision(35, 10)
        _assert_same_as_service(subscriber.state, map_client)


def test_history_replays_cached_changes_in_order(
    map_service: MapServiceRunner, map_client: MapClient, session: zenoh.Session
) -> None:
    """The advanced publisher's cache: a late raw subscriber receives revisions 1..N."""
    _edits(map_client, 12)
    revisions: list[int] = []
    done = threading.Event()

    def on_sample(sample: zenoh.Sample) -> None:
        change = json.loads(sample.payload.to_bytes())
        revisions.append(change["revision"])
        if change["revision"] == 12:
            done.set()

    subscriber = ext.declare_advanced_subscriber(
        session, keys.map_changes(map_client.fleet), on_sample,
        history=ext.HistoryConfig(detect_late_publishers=True),
    )
    with subscriber:
        assert done.wait(10)
    assert revisions == list(range(1, 13))


def test_lossy_subscriber_recovers_from_gaps_and_a_lost_last_change(
    map_service: MapServiceRunner, map_client: MapClient, session: zenoh.Session
) -> None:
    lost = {5, 6, 13, 20}
    dropped: list[int] = []

    def fault_drop(change: MapChange) -> bool:
        if change.revision in lost and change.revision not in dropped:
            dropped.append(change.revision)
            return True
        return False

    with MapSubscriber(session, map_client.fleet, fault_drop=fault_drop,
                       audit_period_s=0.3) as subscriber:
        assert subscriber.wait_for_revision(0, 10)
        _edits(map_client, 20)
        assert subscriber.wait_for_revision(20, 10)  # 20 itself was lost: caught by the audit
        assert sorted(dropped) == sorted(lost)
        assert subscriber.resync_count >= 3  # start, gaps at 5-6 and 13, lost 20
        _assert_same_as_service(subscriber.state, map_client)


def test_subscriber_outlives_a_map_service_restart(
    router: Router, map_service: MapServiceRunner, map_client: MapClient,
    session: zenoh.Session
) -> None:
    updates: list[int] = []
    with MapSubscriber(session, map_client.fleet,
                       on_update=lambda state, _c: updates.append(state.revision)) as subscriber:
        _edits(map_client, 8)
        assert subscriber.wait_for_revision(8, 10)
        map_service.kill9()
        map_service.start(map_client)
        assert map_client.batch([ReplaceOp(zone=circle_zone("z1", radius_m=77.0))]).accepted
        assert subscriber.wait_for_revision(9, 10)
        _assert_same_as_service(subscriber.state, map_client)
    assert updates == sorted(updates)  # never backwards


def test_subscriber_started_before_the_service(
    router: Router, map_client: MapClient, session: zenoh.Session, processes: Processes,
    tmp_path: Path
) -> None:
    with MapSubscriber(session, map_client.fleet) as subscriber:
        assert subscriber.state.revision == -1
        runner = MapServiceRunner(router, map_client.fleet, tmp_path / "z.db", processes,
                                  tmp_path)
        runner.start(map_client)
        _edits(map_client, 3)
        wait_until(lambda: subscriber.state.revision == 3, 10, "the subscriber to catch up")
        _assert_same_as_service(subscriber.state, map_client)


def test_service_and_subscriber_survive_a_router_restart(
    processes: Processes, tmp_path: Path, fleet_name: str
) -> None:
    from fleet.contract.bus import open_session
    from fleet.services.map_client import MapServiceUnreachable
    from tests.conftest import fleet_argv, free_port, port_open

    port = free_port()
    own_router = Router(f"tcp/127.0.0.1:{port}", processes.start(
        fleet_argv("router", "--listen", f"tcp/127.0.0.1:{port}")))
    wait_until(lambda: port_open(port), 20, "the router")
    with open_session(own_router.settings(fleet_name)) as session:
        client = MapClient(session, fleet_name, timeout_s=1.0)
        MapServiceRunner(own_router, fleet_name, tmp_path / "z.db", processes,
                         tmp_path).start(client)
        with MapSubscriber(session, fleet_name, audit_period_s=0.5) as subscriber:
            assert client.add(circle_zone("before")).revision == 1
            own_router.proc.kill()
            own_router.proc.wait(timeout=10)
            processes.start(fleet_argv("router", "--listen", own_router.endpoint))

            def edit_goes_through() -> bool:
                try:
                    return client.add(circle_zone("after", 300.0)).accepted
                except MapServiceUnreachable:
                    return False

            wait_until(edit_goes_through, 30, "the bus to reconnect", poll_s=0.2)
            assert subscriber.wait_for_revision(2, 15)
            _assert_same_as_service(subscriber.state, client)
