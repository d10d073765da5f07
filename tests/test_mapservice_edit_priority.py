"""An operator's edit is answered before the reads queued ahead of it (issue 17: at 100 UAVs
the map service answered no edit within 5 s while the fleet's agents read the map).

The real map service serves a real router in this process; its worker is held inside a status
query's batch, so a flood of snapshot reads from four sessions (more than one batch of the
worker, ``_BATCH_MAX``) and then one edit queue up behind it deterministically; no timing is
asserted. Each snapshot reply names the revision it was answered at: a read answered before
the edit says 0, after it 1.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from contextlib import ExitStack
from pathlib import Path

import pytest
import zenoh

from fleet.contract import keys
from fleet.contract.bus import open_session
from fleet.contract.messages import (
    AddOp,
    EditReply,
    EditRequest,
    MapHeartbeat,
    MapSnapshot,
    OperatingArea,
    to_json_bytes,
)
from fleet.services import mapservice
from fleet.services.map_client import MapClient
from fleet.services.mapservice import MapService, MapServiceConfig
from tests.conftest import AREA_RADIUS_M, ORIGIN, Router, circle_zone, wait_until

#: more than two batches of the worker: before the fix the edit waited behind two of them
FLOOD = 2 * mapservice._BATCH_MAX + 200
SESSIONS = 4


class HeldService(MapService):
    """The real service; once ``armed``, its next status batch waits for ``release`` (the
    worker busy)."""

    def __init__(self, config: MapServiceConfig) -> None:
        super().__init__(config)
        self.armed = threading.Event()
        self.entered = threading.Event()
        self.release = threading.Event()

    def _answer_status(self, queries: list[zenoh.Query]) -> None:
        if self.armed.is_set():
            self.armed.clear()
            self.entered.set()
            assert self.release.wait(60), "never released"
        super()._answer_status(queries)

    def queued(self) -> int:
        """Queries waiting for the worker (reads and edits)."""
        return self._queries._queue.qsize() + len(getattr(self, "_edits", ()))


def _serving(service: HeldService, router: Router) -> Iterator[HeldService]:
    stop, ready = threading.Event(), threading.Event()
    with open_session(router.settings()) as served:
        worker = threading.Thread(target=service.serve, args=(served, stop, ready.set),
                                  name="map-service", daemon=True)
        worker.start()
        assert ready.wait(30)
        with open_session(router.settings()) as probe:  # the router knows its queryables
            wait_until(MapClient(probe, service.config.fleet, timeout_s=5.0).answers, 30,
                       "the map service to answer")
        try:
            yield service
        finally:
            service.release.set()
            stop.set()
            worker.join(timeout=30)
    assert not worker.is_alive()


def _config(fleet: str, tmp_path: Path, **extra: float) -> MapServiceConfig:
    return MapServiceConfig(
        fleet=fleet, area=OperatingArea(origin=ORIGIN, radius_m=AREA_RADIUS_M),
        db_path=tmp_path / "map.db", **extra)  # type: ignore[arg-type]


@pytest.fixture
def held(router: Router, fleet_name: str, tmp_path: Path) -> Iterator[HeldService]:
    yield from _serving(HeldService(_config(fleet_name, tmp_path)), router)


def _flood_then(service: HeldService, router: Router, fleet: str,
                edit: bool) -> tuple[list[int], EditReply | None]:
    """Hold the worker, queue FLOOD snapshot reads (then the edit), release it: the revision
    each read was answered at, and the edit's reply."""
    with ExitStack() as stack:
        sessions = [stack.enter_context(open_session(router.settings()))
                    for _ in range(SESSIONS)]
        client = MapClient(sessions[0], fleet, timeout_s=60.0)
        assert client.status().revision == 0  # the router knows the queryables
        service.armed.set()  # the next status batch holds the worker
        held_status = threading.Thread(target=client.status, daemon=True)
        held_status.start()
        assert service.entered.wait(30)
        key = keys.map_snapshot(fleet)
        pending = [sessions[i % SESSIONS].get(key, timeout=60.0) for i in range(FLOOD)]
        wait_until(lambda: service.queued() >= FLOOD, 60, "every read to queue")
        reply: list[EditReply] = []
        editor = threading.Thread(
            target=lambda: reply.append(client.add(circle_zone("flooded"))), daemon=True)
        if edit:
            editor.start()
            wait_until(lambda: service.queued() >= FLOOD + 1, 60, "the edit to queue")
        service.release.set()
        revisions = []
        for handler in pending:
            answers = [r.ok for r in handler]
            assert len(answers) == 1 and answers[0] is not None  # every read answered
            revisions.append(MapSnapshot.model_validate_json(
                answers[0].payload.to_bytes()).revision)
        if edit:
            editor.join(timeout=60)
        held_status.join(timeout=60)
    return revisions, (reply[0] if reply else None)


def test_an_edit_is_answered_before_the_reads_queued_ahead_of_it(
        held: HeldService, router: Router, fleet_name: str) -> None:
    revisions, reply = _flood_then(held, router, fleet_name, edit=True)
    assert reply is not None and reply.accepted and reply.revision == 1
    # the edit went first: every read, queued before it, is answered with its revision
    # (before the fix 2 * _BATCH_MAX of them were answered at revision 0, ahead of it)
    assert len(revisions) == FLOOD
    assert set(revisions) == {1}
    assert [z.id for z in held.snapshot().zones] == ["flooded"]


def test_the_same_flood_without_an_edit_is_all_answered(
        held: HeldService, router: Router, fleet_name: str) -> None:
    """The valid twin: no edit, every read answered, at the unchanged revision."""
    revisions, reply = _flood_then(held, router, fleet_name, edit=False)
    assert reply is None
    assert len(revisions) == FLOOD
    assert set(revisions) == {0}
    assert held.revision == 0


#: the heartbeat period of the slow service below: every edit transaction and every read
#: chunk takes at least this long, so a heartbeat falls due after each one
PERIOD_S = 0.1
TRANSACTIONS = 10


class SlowService(HeldService):
    """The real service; each edit transaction and each chunk of snapshot reads takes at
    least a heartbeat period (as on a slow disk or a starved CPU)."""

    def _answer_edits(self, queries: list[zenoh.Query]) -> None:
        super()._answer_edits(queries)
        time.sleep(PERIOD_S)

    def _answer_snapshot(self, queries: list[zenoh.Query]) -> None:
        super()._answer_snapshot(queries)
        time.sleep(PERIOD_S)


@pytest.fixture
def slow(router: Router, fleet_name: str, tmp_path: Path) -> Iterator[HeldService]:
    yield from _serving(SlowService(_config(fleet_name, tmp_path, lease_heartbeat_s=PERIOD_S)),
                        router)


def _heartbeats_while(service: HeldService, router: Router, fleet: str,
                      queue_them: Callable[[zenoh.Session], list[object]]) -> list[int]:
    """Hold the worker, queue what ``queue_them`` sends (its reply handlers), release it:
    the revisions of the heartbeats heard until every reply came."""
    heard: list[int] = []
    answering = threading.Event()

    def on_beat(sample: zenoh.Sample) -> None:
        if answering.is_set():
            heard.append(MapHeartbeat.model_validate_json(sample.payload.to_bytes()).revision)

    with open_session(router.settings()) as asking:
        client = MapClient(asking, fleet, timeout_s=60.0)
        assert client.status().revision == 0
        beats = asking.declare_subscriber(keys.map_heartbeat(fleet), on_beat)
        service.armed.set()
        held_status = threading.Thread(target=client.status, daemon=True)
        held_status.start()
        assert service.entered.wait(30)
        pending = queue_them(asking)
        wait_until(lambda: service.queued() >= len(pending), 60, "every query to queue")
        answering.set()
        service.release.set()
        for handler in pending:
            answers = [r.ok for r in handler]  # type: ignore[attr-defined]
            assert len(answers) == 1 and answers[0] is not None  # every query answered
        answering.clear()
        held_status.join(timeout=60)
        beats.undeclare()  # type: ignore[no-untyped-call]
    return heard


def test_heartbeats_keep_coming_between_the_transactions_of_a_long_wake(
        slow: HeldService, router: Router, fleet_name: str) -> None:
    """Ten transactions' worth of edits queued at once, each transaction a heartbeat period
    long: a heartbeat after each one, naming the revision committed so far (before the fix
    only the end of the wake sent one: 4.1 s without a heartbeat for 4,000 edits, review10)."""
    count = TRANSACTIONS * mapservice._GROUP_COMMIT_MAX

    def edits(session: zenoh.Session) -> list[object]:
        return [session.get(keys.map_edit(fleet_name), timeout=60.0, payload=to_json_bytes(
            EditRequest(request_id=f"r{i}", ops=[AddOp(zone=circle_zone(f"z{i}"))])))
            for i in range(count)]

    heard = _heartbeats_while(slow, router, fleet_name, edits)
    assert slow.revision == count
    between = {r for r in heard if 0 < r < count}
    assert len(between) >= TRANSACTIONS // 2, heard  # heartbeats between the transactions
    assert all(r % mapservice._GROUP_COMMIT_MAX == 0 for r in heard)  # each a committed one


def test_heartbeats_keep_coming_between_the_read_chunks_of_a_long_wake(
        slow: HeldService, router: Router, fleet_name: str) -> None:
    """The twin without edits: ten chunks of snapshot reads, each a heartbeat period long,
    answered in one wake: heartbeats come between the chunks, all at revision 0."""
    def reads(session: zenoh.Session) -> list[object]:
        return [session.get(keys.map_snapshot(fleet_name), timeout=60.0)
                for _ in range(TRANSACTIONS * mapservice._READ_CHUNK)]

    heard = _heartbeats_while(slow, router, fleet_name, reads)
    assert len(heard) >= TRANSACTIONS // 2, heard
    assert set(heard) == {0}
