"""The map service over the real bus: edits, replies, snapshot, status, liveliness, changes."""

from __future__ import annotations

from collections.abc import Callable
from datetime import UTC, datetime, timedelta
from pathlib import Path

import zenoh

from fleet.contract.messages import AddOp, MapChange, RejectionCode, RemoveOp, ReplaceOp
from fleet.services.map_client import MapClient, MapState, MapSubscriber
from tests.conftest import (
    MapServiceRunner,
    Processes,
    Router,
    circle_zone,
    square_zone,
    wait_until,
)


def test_add_replace_remove_batch_snapshot_status(
    map_service: MapServiceRunner, map_client: MapClient
) -> None:
    reply = map_client.add(circle_zone("a"))
    assert reply.accepted and reply.revision == 1
    reply = map_client.replace(circle_zone("a", radius_m=250.0))
    assert reply.accepted and reply.revision == 2
    reply = map_client.batch([AddOp(zone=square_zone("b", 1000)), AddOp(zone=circle_zone("c")),
                              RemoveOp(zone_id="a")])
    assert reply.accepted and reply.revision == 3
    snapshot = map_client.snapshot()
    assert snapshot.revision == 3
    assert [z.id for z in snapshot.zones] == ["b", "c"]
    assert all(z.revision == 3 for z in snapshot.zones)
    assert snapshot.active_zone_ids == ["b", "c"]
    status = map_client.status()
    assert (status.revision, status.zone_count, status.active_zone_count) == (3, 2, 2)
    assert status.uptime_s > 0
    assert map_client.is_alive()


def test_rejected_batch_changes_nothing(map_service: MapServiceRunner,
                                        map_client: MapClient) -> None:
    assert map_client.add(circle_zone("keep")).accepted
    reply = map_client.batch([AddOp(zone=circle_zone("new")), RemoveOp(zone_id="ghost")])
    assert not reply.accepted and reply.revision == 1
    assert reply.rejection is not None
    assert reply.rejection.code is RejectionCode.UNKNOWN_ID and reply.rejection.op_index == 1
    assert [z.id for z in map_client.snapshot().zones] == ["keep"]
    reply = map_client.replace(circle_zone("ghost"))
    assert reply.rejection is not None and reply.rejection.code is RejectionCode.UNKNOWN_ID
    reply = map_client.add(circle_zone("keep"))
    assert reply.rejection is not None and reply.rejection.code is RejectionCode.DUPLICATE_ID


def test_subscriber_follows_changes_in_order(
    map_service: MapServiceRunner, map_client: MapClient, session: zenoh.Session
) -> None:
    seen: list[int] = []

    def on_update(state: MapState, change: MapChange | None) -> None:
        if change is not None:
            seen.append(change.revision)

    with MapSubscriber(session, map_client.fleet, on_update=on_update) as subscriber:
        assert subscriber.wait_for_revision(0, 10)
        for index in range(20):
            assert map_client.add(circle_zone(f"z{index}", 100.0 * index)).accepted
        assert map_client.batch([ReplaceOp(zone=circle_zone("z0", radius_m=50.0)),
                                 RemoveOp(zone_id="z1")]).accepted
        assert subscriber.wait_for_revision(21, 10)
        state = subscriber.state
    assert seen == list(range(1, 22))
    snapshot = map_client.snapshot()
    assert state.revision == snapshot.revision == 21
    assert dict(state.zones) == {z.id: z for z in snapshot.zones}
    assert state.active_zone_ids == frozenset(snapshot.active_zone_ids)


def test_validity_window_opens_and_closes_on_time(
    map_service: MapServiceRunner, map_client: MapClient, session: zenoh.Session
) -> None:
    now = datetime.now(UTC)
    start, end = now + timedelta(seconds=1.5), now + timedelta(seconds=2.5)
    zone = circle_zone("later", validity={"start": start.isoformat(), "end": end.isoformat()})
    changes: list[MapChange] = []
    with MapSubscriber(session, map_client.fleet,
                       on_update=lambda _s, c: changes.append(c) if c else None) as subscriber:
        assert subscriber.wait_for_revision(0, 10)
        assert map_client.add(zone).accepted
        assert subscriber.wait_for_revision(3, 10)
    added, opened, closed = changes
    assert added.upserted[0].id == "later" and added.activated == []
    assert opened.activated == ["later"] and opened.cause == "validity"
    assert closed.deactivated == ["later"]
    late = timedelta(seconds=1.0)  # the service wakes at the exact time; slack for a busy CI
    assert start <= opened.committed_at < start + late
    assert end <= closed.committed_at < end + late
    assert map_client.snapshot().active_zone_ids == []


def test_restart_recovers_state_and_continues_revisions(
    map_service: MapServiceRunner, map_client: MapClient
) -> None:
    for index in range(5):
        assert map_client.add(circle_zone(f"r{index}", 200.0 * index)).accepted
    before = map_client.snapshot()
    map_service.kill9()
    wait_until(lambda: not map_client.is_alive(), 10, "the liveliness token to go")
    map_service.start(map_client)
    assert map_client.snapshot() == before
    assert map_client.remove("r0").revision == 6
    assert map_service.proc is not None
    map_service.proc.terminate()  # SIGTERM: a clean stop
    wait_until(lambda: map_service.proc is not None and map_service.proc.poll() is not None, 10,
               "the map service to stop")
    assert map_service.proc.returncode == 0
    map_service.start(map_client)
    assert map_client.status().revision == 6


def test_two_fleets_share_a_router(router: Router, map_service: MapServiceRunner,
                                   map_client: MapClient, session: zenoh.Session,
                                   processes: Processes, tmp_path: Path) -> None:
    other = MapClient(session, f"{map_client.fleet}-other")
    MapServiceRunner(router, other.fleet, tmp_path / "other.db", processes, tmp_path).start(other)
    with MapSubscriber(session, other.fleet) as other_view:
        assert map_client.add(circle_zone("mine")).accepted
        assert other.add(circle_zone("theirs")).accepted
        assert other_view.wait_for_revision(1, 10)
        assert [z.id for z in map_client.snapshot().zones] == ["mine"]
        assert list(other_view.state.zones) == ["theirs"]
        assert other.status().revision == 1


def test_refuses_a_database_of_another_fleet(router: Router, map_service: MapServiceRunner,
                                             processes: Processes, tmp_path: Path) -> None:
    import subprocess

    argv = MapServiceRunner(router, "intruder", map_service.db_path, processes,
                            tmp_path).argv()
    result = subprocess.run(argv, capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and "holds the zones of fleet" in result.stderr


def test_one_batch_answers_every_queued_read_after_its_edits(
        router: Router, fleet_name: str, tmp_path: Path) -> None:
    """What a fleet's start sends the map service at once (many status and snapshot reads, an
    edit among them) is answered from one batch of the worker: the edits in arrival order, each
    its own revision, then every read, with the state after them, the snapshot's bytes the same
    for every reader (one serialisation). Real queries on a real router, handed to the service's
    batch handler together."""
    import threading

    from fleet.contract import keys
    from fleet.contract.bus import open_session
    from fleet.contract.messages import EditReply, MapSnapshot, MapStatus, OperatingArea
    from fleet.services.mapservice import MapService, MapServiceConfig
    from tests.conftest import AREA_RADIUS_M, ORIGIN

    service = MapService(MapServiceConfig(
        fleet=fleet_name, area=OperatingArea(origin=ORIGIN, radius_m=AREA_RADIUS_M),
        db_path=tmp_path / "map.db"))
    queued: list[tuple[str, zenoh.Query]] = []
    lock = threading.Lock()

    def keep(what: str) -> Callable[[zenoh.Query], None]:
        def on_query(query: zenoh.Query) -> None:
            with lock:
                queued.append((what, query))
        return on_query

    with open_session(router.settings()) as served, open_session(router.settings()) as asking:
        qs = [served.declare_queryable(keys.map_edit(fleet_name), keep("edit")),
              served.declare_queryable(keys.map_snapshot(fleet_name), keep("snapshot")),
              served.declare_queryable(keys.map_status(fleet_name), keep("status"))]
        client = MapClient(asking, fleet_name, timeout_s=30.0)
        replies: dict[str, list[bytes]] = {"snapshot": [], "status": []}
        edits: list[EditReply] = []

        def read(what: str) -> None:
            key = keys.map_snapshot(fleet_name) if what == "snapshot" else \
                keys.map_status(fleet_name)
            body = next(iter(asking.get(key, timeout=30.0))).ok
            assert body is not None
            with lock:
                replies[what].append(body.payload.to_bytes())

        threads = [threading.Thread(target=read, args=(what,))
                   for what in ["status", "snapshot"] * 30]
        threads[30:30] = [threading.Thread(target=lambda z=z: edits.append(
            client.add(circle_zone(z)))) for z in ("a", "b")]
        for t in threads:
            t.start()
        wait_until(lambda: len(queued) == 62, 30, "every query to arrive")
        service._answer(list(queued))  # one batch, as the worker takes it
        for t in threads:
            t.join(timeout=30)
        for q in qs:
            q.undeclare()
    assert sorted(r.revision for r in edits) == [1, 2] and all(r.accepted for r in edits)
    assert len(replies["snapshot"]) == len(replies["status"]) == 30
    assert len(set(replies["snapshot"])) == 1  # one serialisation, every reader the same bytes
    snapshot = MapSnapshot.model_validate_json(replies["snapshot"][0])
    assert snapshot.revision == 2 and [z.id for z in snapshot.zones] == ["a", "b"]
    assert {MapStatus.model_validate_json(b).revision for b in replies["status"]} == {2}
    service._store.close()


def test_an_edit_reply_that_cannot_be_sent_leaves_the_others_accepted(
        router: Router, fleet_name: str, tmp_path: Path) -> None:
    """Three edits answered from one batch; the reply to the second raises (its querier gone).
    All three are committed; the first and third are told "accepted" (the valid twins), and
    none is told "internal error" for an edit that was committed."""
    import threading

    from fleet.contract import keys
    from fleet.contract.bus import open_session
    from fleet.contract.messages import EditReply, OperatingArea
    from fleet.services.mapservice import MapService, MapServiceConfig
    from tests.conftest import AREA_RADIUS_M, ORIGIN

    class Unsendable:
        """A real query whose reply fails (as for a querier gone)."""

        def __init__(self, query: zenoh.Query) -> None:
            self._query = query

        def __getattr__(self, name: str) -> object:
            return getattr(self._query, name)

        def __enter__(self) -> Unsendable:
            self._query.__enter__()
            return self

        def __exit__(self, *exc: object) -> None:
            self._query.__exit__(*exc)

        def reply(self, *args: object, **kwargs: object) -> None:
            raise zenoh.ZError("the querier is gone")

    service = MapService(MapServiceConfig(
        fleet=fleet_name, area=OperatingArea(origin=ORIGIN, radius_m=AREA_RADIUS_M),
        db_path=tmp_path / "map.db"))
    queued: list[zenoh.Query] = []
    lock = threading.Lock()

    def keep(query: zenoh.Query) -> None:
        with lock:
            queued.append(query)

    with open_session(router.settings()) as served, open_session(router.settings()) as asking:
        queryable = served.declare_queryable(keys.map_edit(fleet_name), keep)
        status = keys.map_status(fleet_name)  # declared after it: once it answers, the router
        probe = served.declare_queryable(status, lambda q: q.reply(status, b"{}"))  # knows both

        def declared() -> bool:
            return any(r.ok is not None for r in asking.get(status, timeout=5.0))

        wait_until(declared, 30, "the router to know the queryables")
        client = MapClient(asking, fleet_name, timeout_s=30.0)
        outcomes: dict[str, EditReply | Exception] = {}

        def add(zone_id: str) -> None:
            try:
                outcomes[zone_id] = client.add(circle_zone(zone_id))
            except Exception as error:
                outcomes[zone_id] = error

        threads = []
        for zone_id, count in (("a", 1), ("b", 2), ("c", 3)):  # one at a time: arrival order
            threads.append(threading.Thread(target=add, args=(zone_id,)))
            threads[-1].start()
            wait_until(lambda count=count: len(queued) == count, 30, f"edit {zone_id} to arrive")
        batch = [("edit", query) for query in queued]
        batch[1] = ("edit", Unsendable(queued[1]))  # type: ignore[arg-type]
        service._answer(batch)
        for t in threads:
            t.join(timeout=30)
        queryable.undeclare()
        probe.undeclare()
    for zone_id, revision in (("a", 1), ("c", 3)):
        reply = outcomes[zone_id]
        assert isinstance(reply, EditReply) and reply.accepted and reply.revision == revision
    assert not isinstance(outcomes["b"], EditReply)  # no reply at all, not a wrong one
    assert "internal error" not in str(outcomes["b"])
    assert [z.id for z in service.snapshot().zones] == ["a", "b", "c"]
    assert [c.revision for c in service._store.journal()] == [1, 2, 3]
    service._store.close()
