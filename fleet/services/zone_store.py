"""The map service's durable state: one SQLite file (stdlib ``sqlite3``, WAL, ``synchronous=FULL``).

Tables:

- ``meta``: the fleet name the file belongs to (a file is never reused for another fleet);
- ``journal``: one row per revision, the :class:`MapChange` exactly as published (with its
  digest, :mod:`fleet.contract.map_digest`), the edit request id behind it (retries of an
  accepted request are recognised by it) and the authenticated operator who made the edit
  (``''`` for validity changes and edits on an insecure bus);
- ``request_digests``: the digest of each accepted request's operations, by request id (the
  same id with other operations is a conflict, not a retry);
- ``zones``: the current zone set (JSON of each :class:`Zone`) and whether each is active.

Invariants:

- :meth:`ZoneStore.commit_many` writes the journal rows and the zone rows of one or more
  consecutive changes in one transaction and returns only once SQLite has fsynced it (WAL +
  ``synchronous=FULL``): after it returns, a ``kill -9`` or a power cut loses nothing;
- journal revisions are exactly ``1..revision`` (primary key, checked on every commit);
- :attr:`StoredState.digest` is the digest chain of the journal replayed from revision 1
  (journals written before digests existed are chained on load);
- the ``zones`` table equals the journal replayed from revision 1 (:func:`replay` checks it).
"""

from __future__ import annotations

import sqlite3
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path

from fleet.contract import map_digest
from fleet.contract.messages import MapChange, Zone

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS journal (
    revision INTEGER PRIMARY KEY,
    previous_revision INTEGER NOT NULL,
    request_id TEXT NOT NULL,
    change_json TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS request_digests (
    request_id TEXT PRIMARY KEY,
    digest TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS zones (
    id TEXT PRIMARY KEY,
    revision INTEGER NOT NULL,
    active INTEGER NOT NULL,
    zone_json TEXT NOT NULL
);
"""


class StoreError(RuntimeError):
    """The database belongs to another fleet, or its journal is inconsistent."""


@dataclass(frozen=True)
class StoredState:
    revision: int
    zones: dict[str, Zone]
    active_ids: frozenset[str]
    digest: str = map_digest.GENESIS


@dataclass(frozen=True)
class JournalEntry:
    change: MapChange
    operator: str


class ZoneStore:
    """Open (or create) the store at ``path`` for ``fleet``. Use from one thread at a time."""

    def __init__(self, path: Path, fleet: str) -> None:
        self.path = path
        self._conn = sqlite3.connect(str(path), isolation_level=None, check_same_thread=False)
        self._conn.execute("PRAGMA journal_mode=WAL")
        self._conn.execute("PRAGMA synchronous=FULL")
        self._conn.executescript(_SCHEMA)
        columns = {row[1] for row in self._conn.execute("PRAGMA table_info(journal)")}
        if "operator" not in columns:  # a journal from before operator identities
            self._conn.execute("ALTER TABLE journal ADD COLUMN operator TEXT NOT NULL DEFAULT ''")
        self._claim(fleet)
        self._revision = self._max_revision()
        self._digest = self._tip_digest()

    def _claim(self, fleet: str) -> None:
        row = self._conn.execute("SELECT value FROM meta WHERE key='fleet'").fetchone()
        if row is None:
            self._conn.execute("INSERT INTO meta VALUES ('fleet', ?)", (fleet,))
        elif row[0] != fleet:
            raise StoreError(f"{self.path} holds the zones of fleet {row[0]!r}, not {fleet!r}")

    def _max_revision(self) -> int:
        row = self._conn.execute("SELECT MAX(revision), COUNT(*) FROM journal").fetchone()
        revision = int(row[0] or 0)
        if revision != int(row[1]):
            raise StoreError(f"{self.path}: journal has holes ({row[1]} rows, max {revision})")
        return revision

    def _tip_digest(self) -> str:
        row = self._conn.execute(
            "SELECT change_json FROM journal ORDER BY revision DESC LIMIT 1").fetchone()
        if row is None:
            return map_digest.GENESIS
        last = MapChange.model_validate_json(row[0])
        if last.digest:
            return last.digest
        digest = map_digest.GENESIS  # written before digests: chain the whole journal
        for change in self.journal():
            digest = map_digest.chain(digest, change)
        return digest

    @property
    def revision(self) -> int:
        return self._revision

    @property
    def digest(self) -> str:
        return self._digest

    def load(self) -> StoredState:
        zones: dict[str, Zone] = {}
        active: set[str] = set()
        for zone_id, is_active, zone_json in self._conn.execute(
            "SELECT id, active, zone_json FROM zones"
        ):
            zones[zone_id] = Zone.model_validate_json(zone_json)
            if is_active:
                active.add(zone_id)
        return StoredState(self._revision, zones, frozenset(active), self._digest)

    def commit(self, change: MapChange) -> None:
        """Durably apply ``change`` (whose revision must be the next one) in one transaction."""
        self.commit_many([change])

    def commit_many(self, changes: list[MapChange],
                    digests: Mapping[str, str] | None = None,
                    operators: dict[int, str] | None = None) -> None:
        """Durably apply consecutive ``changes`` in one transaction (one fsync), or none;
        ``digests``: request id → digest of its operations, stored in the same transaction;
        ``operators``: revision → the authenticated operator behind that edit."""
        expected = self._revision
        for change in changes:
            if change.previous_revision != expected or change.revision != expected + 1:
                raise StoreError(
                    f"change {change.previous_revision}->{change.revision} does not follow "
                    f"revision {expected}"
                )
            expected = change.revision
        conn = self._conn
        conn.execute("BEGIN IMMEDIATE")
        try:
            for change in changes:
                self._write(change, (operators or {}).get(change.revision, ""))
            conn.executemany("INSERT OR REPLACE INTO request_digests VALUES (?, ?)",
                             list((digests or {}).items()))
            conn.execute("COMMIT")
        except BaseException:
            conn.execute("ROLLBACK")
            raise
        self._revision = expected
        if changes[-1].digest:
            self._digest = changes[-1].digest

    def _write(self, change: MapChange, operator: str) -> None:
        conn = self._conn
        conn.execute(
            "INSERT INTO journal (revision, previous_revision, request_id, change_json, "
            "operator) VALUES (?, ?, ?, ?, ?)",
            (change.revision, change.previous_revision, change.request_id,
             change.model_dump_json(), operator),
        )
        for zone in change.upserted:
            conn.execute(
                "INSERT INTO zones VALUES (?, ?, 0, ?) ON CONFLICT(id) DO UPDATE SET "
                "revision=excluded.revision, zone_json=excluded.zone_json",
                (zone.id, zone.revision, zone.model_dump_json()),
            )
        conn.executemany("DELETE FROM zones WHERE id=?", [(i,) for i in change.removed])
        self._set_active(change.deactivated, False)
        self._set_active(change.activated, True)

    def _set_active(self, zone_ids: Iterable[str], active: bool) -> None:
        self._conn.executemany(
            "UPDATE zones SET active=? WHERE id=?", [(int(active), i) for i in zone_ids]
        )

    def request_revisions(self, limit: int) -> dict[str, int]:
        """Revision of each of the last ``limit`` accepted edits that had a request id."""
        rows = self._conn.execute(
            "SELECT request_id, revision FROM journal WHERE request_id != '' "
            "ORDER BY revision DESC LIMIT ?", (limit,),
        )
        newest_first = rows.fetchall()
        return {request_id: revision for request_id, revision in reversed(newest_first)}

    def request_digests(self, request_ids: Iterable[str]) -> dict[str, str]:
        """The stored digest of each of ``request_ids`` that has one."""
        wanted = set(request_ids)
        rows = self._conn.execute("SELECT request_id, digest FROM request_digests")
        return {str(i): str(d) for i, d in rows if i in wanted}

    def journal(self, from_revision: int = 1) -> Iterator[MapChange]:
        rows = self._conn.execute(
            "SELECT change_json FROM journal WHERE revision >= ? ORDER BY revision",
            (from_revision,),
        )
        for (change_json,) in rows:
            yield MapChange.model_validate_json(change_json)

    def history(self, from_revision: int = 1) -> Iterator[JournalEntry]:
        """Every journal entry from ``from_revision`` on, with the operator behind it."""
        rows = self._conn.execute(
            "SELECT change_json, operator FROM journal WHERE revision >= ? ORDER BY revision",
            (from_revision,),
        )
        for change_json, operator in rows:
            yield JournalEntry(MapChange.model_validate_json(change_json), operator)

    def close(self) -> None:
        self._conn.close()

    def __enter__(self) -> ZoneStore:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


def apply_change(
    zones: dict[str, Zone], active_ids: set[str], change: MapChange
) -> None:
    """Apply one change in place, in the documented order (upserts, removals, activity)."""
    for zone in change.upserted:
        zones[zone.id] = zone
    for zone_id in change.removed:
        zones.pop(zone_id, None)
        active_ids.discard(zone_id)
    active_ids.difference_update(change.deactivated)
    active_ids.update(change.activated)


def replay(changes: Iterable[MapChange]) -> StoredState:
    """The state obtained by applying ``changes`` from an empty map; checks their sequence."""
    zones: dict[str, Zone] = {}
    active: set[str] = set()
    revision = 0
    digest = map_digest.GENESIS
    for change in changes:
        if change.previous_revision != revision:
            raise StoreError(f"journal jumps from {revision} to {change.previous_revision}")
        apply_change(zones, active, change)
        revision = change.revision
        digest = map_digest.chain(digest, change)
    return StoredState(revision, zones, frozenset(active), digest)
