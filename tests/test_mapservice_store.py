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
    assert service._wait_s() > 0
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
