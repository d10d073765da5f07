"""The SQLite store and the in-process service logic (no bus): durability, order, replay."""

from __future__ import annotations

import sqlite3
from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest

from fleet.contract.messages import (
    AddOp,
    EditRequest,
    OperatingArea,
    RemoveOp,
    ReplaceOp,
    to_json_bytes,
)
from fleet.services.mapservice import MapService, MapServiceConfig
from fleet.services.zone_store import StoreError, ZoneStore, replay
from tests.conftest import AREA_RADIUS_M, ORIGIN, circle_zone, square_zone


class FakeClock:
    def __init__(self) -> None:
        self.now = datetime(2026, 6, 1, 12, 0, tzinfo=UTC)

    def __call__(self) -> datetime:
        return self.now


def _service(db: Path, clock: FakeClock | None = None) -> MapService:
    config = MapServiceConfig(fleet="unit", area=OperatingArea(origin=ORIGIN,
                                                               radius_m=AREA_RADIUS_M),
                              db_path=db)
    return MapService(config, clock or FakeClock())


def test_pragmas_are_wal_and_full_sync(tmp_path: Path) -> None:
    store = ZoneStore(tmp_path / "z.db", "unit")
    with store:
        mode = store._conn.execute("PRAGMA journal_mode").fetchone()[0]
        sync = store._conn.execute("PRAGMA synchronous").fetchone()[0]
    assert (mode, sync) == ("wal", 2)  # 2 == FULL


def test_edits_survive_reopening_and_match_the_journal(tmp_path: Path) -> None:
    db = tmp_path / "z.db"
    service = _service(db)
    assert service.handle_edit(EditRequest(ops=[AddOp(zone=circle_zone("a")),
                                                AddOp(zone=square_zone("b", 900))])).accepted
    assert service.handle_edit(EditRequest(ops=[ReplaceOp(zone=circle_zone("a", 50))])).accepted
    assert service.handle_edit(EditRequest(ops=[RemoveOp(zone_id="b")])).accepted
    before = service.snapshot()
    service._store.close()
    reopened = _service(db)
    assert reopened.snapshot() == before and reopened.revision == 3
    with ZoneStore(db, "unit") as store:
        replayed = replay(store.journal())
    assert replayed.zones == {z.id: z for z in before.zones}
    assert replayed.revision == 3


def test_commit_refuses_out_of_order_changes_and_other_fleets(tmp_path: Path) -> None:
    db = tmp_path / "z.db"
    service = _service(db)
    assert service.handle_edit(EditRequest(ops=[AddOp(zone=circle_zone("a"))])).accepted
    change = next(service._store.journal())
    with pytest.raises(StoreError, match="does not follow"):
        service._store.commit(change)  # revision 1 again
    service._store.close()
    with pytest.raises(StoreError, match="holds the zones of fleet 'unit'"):
        ZoneStore(db, "another")


def test_journal_with_a_hole_is_refused(tmp_path: Path) -> None:
    db = tmp_path / "z.db"
    service = _service(db)
    for index in range(3):
        assert service.handle_edit(EditRequest(ops=[AddOp(zone=circle_zone(f"z{index}"))]))
    service._store.close()
    with sqlite3.connect(db) as conn:
        conn.execute("DELETE FROM journal WHERE revision = 2")
    conn.close()
    with pytest.raises(StoreError, match="holes"):
        ZoneStore(db, "unit")


def test_validity_transitions_are_changes_and_catch_up_after_downtime(tmp_path: Path) -> None:
    clock = FakeClock()
    db = tmp_path / "z.db"
    service = _service(db, clock)
    window = {"start": (clock.now + timedelta(minutes=10)).isoformat(),
              "end": (clock.now + timedelta(minutes=20)).isoformat()}
    assert service.handle_edit(EditRequest(ops=[AddOp(zone=circle_zone("w", validity=window))]))
    assert service.snapshot().active_zone_ids == []
    assert service._wait_s() == 0  # a heartbeat is due (none sent yet)
    service._send_heartbeat()  # (no bus here: only its schedule)
    # the worker sleeps until the next heartbeat, not until the window opens 10 min later,
    # and does not spin
    assert 0 < service._wait_s() <= service.config.lease_heartbeat_s
    clock.now += timedelta(minutes=10)
    service._apply_due_validity()
    assert service.revision == 2 and service.snapshot().active_zone_ids == ["w"]
    service._store.close()
    clock.now += timedelta(hours=1)  # the service was down when the window closed
    restarted = _service(db, clock)
    restarted._apply_validity()
    assert restarted.revision == 3 and restarted.snapshot().active_zone_ids == []
    journal = list(restarted._store.journal())
    assert [c.cause for c in journal] == ["edit", "validity", "validity"]
    assert journal[1].activated == ["w"] and journal[2].deactivated == ["w"]


def test_raw_bytes_entry_point_rejects_and_changes_nothing(tmp_path: Path) -> None:
    service = _service(tmp_path / "z.db")
    reply = service.handle_edit_bytes(b"\x00\x01")
    assert not reply.accepted and service.revision == 0
    good = to_json_bytes(EditRequest(ops=[AddOp(zone=circle_zone("a"))]))
    assert service.handle_edit_bytes(good).accepted


def test_group_commit_gives_each_edit_its_revision(tmp_path: Path) -> None:
    service = _service(tmp_path / "z.db")
    replies = service.handle_edit_group([
        EditRequest(ops=[AddOp(zone=circle_zone("a"))]),
        EditRequest(ops=[RemoveOp(zone_id="ghost")]),  # rejected, the others still go in
        EditRequest(ops=[AddOp(zone=circle_zone("b", 300))]),
        EditRequest(ops=[AddOp(zone=circle_zone("a"))]),  # duplicate of the first one
    ])
    assert [(r.accepted, r.revision) for r in replies] == [(True, 1), (False, 1), (True, 2),
                                                           (False, 2)]
    assert [c.revision for c in service._store.journal()] == [1, 2]


def test_failed_commit_rejects_the_group_and_changes_nothing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    service = _service(tmp_path / "z.db")
    assert service.handle_edit(EditRequest(ops=[AddOp(zone=circle_zone("a"))])).accepted
    before = service.snapshot()

    def disk_full(_changes: object) -> None:
        raise sqlite3.OperationalError("database or disk is full")

    monkeypatch.setattr(service._store, "commit_many", disk_full)
    replies = service.handle_edit_group([EditRequest(ops=[AddOp(zone=circle_zone("b"))]),
                                         EditRequest(ops=[RemoveOp(zone_id="a")])])
    assert all(not r.accepted and r.revision == 1 for r in replies)
    assert all(r.rejection is not None and r.rejection.code == "internal" for r in replies)
    assert service.snapshot() == before
    monkeypatch.undo()
    assert service.handle_edit(EditRequest(ops=[RemoveOp(zone_id="a")])).revision == 2


def test_a_retried_request_is_applied_once_even_after_a_restart(tmp_path: Path) -> None:
    db = tmp_path / "z.db"
    service = _service(db)
    request = EditRequest(request_id="req-1", ops=[AddOp(zone=circle_zone("a"))])
    assert service.handle_edit(request).revision == 1
    again = service.handle_edit(request)  # without the id this would be duplicate_id
    assert again.accepted and again.revision == 1 and service.revision == 1
    replies = service.handle_edit_group([request, EditRequest(
        request_id="req-2", ops=[RemoveOp(zone_id="a")]), request])
    assert [r.revision for r in replies] == [1, 2, 1]
    service._store.close()
    restarted = _service(db)
    assert restarted.handle_edit(request).revision == 1
    assert restarted.handle_edit(EditRequest(request_id="req-2", ops=[RemoveOp(
        zone_id="a")])).revision == 2
    assert restarted.revision == 2
    assert [c.request_id for c in restarted._store.journal()] == ["req-1", "req-2"]


@pytest.mark.parametrize("failing", [None, 1], ids=["three-good", "second-raises"])
def test_an_edit_that_raises_fails_alone_and_leaves_nothing_uncommitted(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, failing: int | None
) -> None:
    """A bug on one edit of a group (apply_request raising on the 2nd of 3) rejects that edit
    as internal; the 1st and 3rd are committed, and memory is exactly what the store holds
    (no staged, uncommitted revision served). Twin: three good edits, all committed."""
    import fleet.services.mapservice as mapservice

    service = _service(tmp_path / "z.db")
    real = mapservice.apply_request
    calls = []

    def apply_request(*args: object, **kwargs: object) -> object:
        calls.append(1)
        if len(calls) - 1 == failing:
            raise ValueError("a GEOS bug on an odd geometry")
        return real(*args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(mapservice, "apply_request", apply_request)
    replies = service.handle_edit_group([
        EditRequest(request_id=f"r{i}", ops=[AddOp(zone=circle_zone(z))])
        for i, z in enumerate("abc")])
    if failing is None:
        assert [(r.accepted, r.revision) for r in replies] == [(True, 1), (True, 2), (True, 3)]
        assert [z.id for z in service.snapshot().zones] == ["a", "b", "c"]
    else:
        assert [(r.accepted, r.revision) for r in replies] == [(True, 1), (False, 1),
                                                               (True, 2)]
        assert replies[1].rejection is not None and replies[1].rejection.code == "internal"
        assert [z.id for z in service.snapshot().zones] == ["a", "c"]
    stored = service._store.load()
    snapshot = service.snapshot()
    assert (snapshot.revision, snapshot.digest) == (stored.revision, stored.digest)
    assert [c.revision for c in service._store.journal()] == list(range(1, stored.revision + 1))
    assert sorted(stored.zones) == [z.id for z in snapshot.zones]
    if failing is not None:  # the failed request's id is free: its retry is applied
        monkeypatch.undo()
        retry = service.handle_edit(EditRequest(request_id="r1",
                                                ops=[AddOp(zone=circle_zone("b"))]))
        assert retry.accepted and retry.revision == 3
    service._store.close()


class _Publisher:
    """The advanced publisher's one method the service calls; ``fail_at``: the revision whose
    ``put`` raises (as a Zenoh ``ZError`` would while the session closes)."""

    def __init__(self, fail_at: int | None) -> None:
        self.fail_at = fail_at
        self.published: list[int] = []

    def put(self, payload: bytes) -> None:
        from fleet.contract.messages import MapChange

        revision = MapChange.model_validate_json(payload).revision
        if revision == self.fail_at:
            raise RuntimeError("session closing")
        self.published.append(revision)


@pytest.mark.parametrize("fault", [None, "publish", "transition"])
def test_a_failure_after_the_commit_leaves_the_edits_accepted(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, fault: str | None
) -> None:
    """Review7 #20: once the group is committed, a failing ``put`` (of revision 2 of 3) or a
    failing next-validity computation does not report the durable edits as internal errors;
    the other changes are still published. Twin (None): the same group, nothing failing."""
    service = _service(tmp_path / "z.db")
    publisher = _Publisher(2 if fault == "publish" else None)
    service._publisher = publisher  # type: ignore[assignment]
    if fault == "transition":
        def broken(zones: object = None) -> None:
            raise ValueError("a validity bug")

        monkeypatch.setattr(service, "_next_transition", broken)
    replies = service.handle_edit_group([
        EditRequest(request_id=f"r{i}", ops=[AddOp(zone=circle_zone(z))])
        for i, z in enumerate("abc")])
    assert [(r.accepted, r.revision) for r in replies] == [(True, 1), (True, 2), (True, 3)]
    assert publisher.published == ([1, 3] if fault == "publish" else [1, 2, 3])
    assert service._store.load().revision == 3 == service.revision
    if fault == "transition":  # looked at again later, not never
        assert service._next_transition_at is not None
    service._store.close()


@pytest.mark.parametrize("failing", [1, None], ids=["half-applied-raises", "all-good"])
def test_an_edit_that_raises_half_applied_is_undone_zone_for_zone(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, failing: int | None
) -> None:
    """Review7 #21: the undo saves only the ids the change touches. The 2nd of 3 edits
    (replace a, remove b) raises *after* ``apply_change`` changed memory: a's old version, b and
    both activities come back exactly, the 1st and 3rd are committed, and memory equals the
    store. Twin: the same three edits, none raising."""
    import fleet.services.mapservice as mapservice

    service = _service(tmp_path / "z.db")
    assert service.handle_edit(EditRequest(ops=[AddOp(zone=circle_zone("a")),
                                                AddOp(zone=square_zone("b", 900))])).accepted
    before = {z.id: z for z in service.snapshot().zones}
    real = mapservice.apply_change
    calls = []

    def apply_change(*args: object) -> None:
        real(*args)  # type: ignore[arg-type]
        calls.append(1)
        if len(calls) - 1 == failing:
            raise ValueError("a bug after the zones were changed")

    monkeypatch.setattr(mapservice, "apply_change", apply_change)
    replies = service.handle_edit_group([
        EditRequest(request_id="r0", ops=[AddOp(zone=circle_zone("c", 2000))]),
        EditRequest(request_id="r1", ops=[ReplaceOp(zone=circle_zone("a", 50)),
                                          RemoveOp(zone_id="b")]),
        EditRequest(request_id="r2", ops=[AddOp(zone=circle_zone("d", -2000))])])
    snapshot = service.snapshot()
    zones = {z.id: z for z in snapshot.zones}
    if failing is None:
        assert [(r.accepted, r.revision) for r in replies] == [(True, 2), (True, 3), (True, 4)]
        assert sorted(zones) == ["a", "c", "d"] and zones["a"] != before["a"]
    else:
        assert [(r.accepted, r.revision) for r in replies] == [(True, 2), (False, 2),
                                                               (True, 3)]
        assert sorted(zones) == ["a", "b", "c", "d"]
        assert zones["a"] == before["a"] and zones["b"] == before["b"]
        assert {"a", "b"} <= set(snapshot.active_zone_ids)
    stored = service._store.load()
    assert (snapshot.revision, snapshot.digest) == (stored.revision, stored.digest)
    assert stored.zones == zones and set(stored.active_ids) == set(snapshot.active_zone_ids)
    service._store.close()
