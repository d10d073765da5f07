"""The coordinator's durable state: one SQLite file (stdlib ``sqlite3``, WAL,
``synchronous=FULL``), so a coordinator killed with ``kill -9`` and restarted continues the same
fleet mission and never gives a target to a second UAV.

Tables:

- ``meta``: the fleet the file belongs to (a file is never reused for another fleet);
- ``state``: one row, the coordinator's whole state as JSON (the fleet mission, the allocation
  revision, every UAV's track — visited and assigned targets, mission epoch, distance flown —,
  the targets visited and by whom, the (UAV, target) pairs found unreachable, and the last
  :class:`~fleet.contract.messages.Mission` sent to each UAV).

Invariant: :meth:`CoordinatorStore.save` returns once SQLite has fsynced the row. The
coordinator saves *before* it publishes missions (so whatever a UAV heard is on disk) and after
each visit it learns of; on restart it re-publishes the saved missions unchanged.
"""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path
from typing import Any

STATE_VERSION = 1

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS state (
    id INTEGER PRIMARY KEY CHECK (id = 1),
    version INTEGER NOT NULL,
    revision INTEGER NOT NULL,
    state_json TEXT NOT NULL
);
"""


class CoordinatorStoreError(RuntimeError):
    """The file belongs to another fleet or holds a state of another version."""


class CoordinatorStore:
    """Open (or create) the state file at ``path`` for ``fleet``. One thread at a time."""

    def __init__(self, path: Path, fleet: str) -> None:
        self.path = path
        path.parent.mkdir(parents=True, exist_ok=True)
        self._conn = sqlite3.connect(str(path), isolation_level=None, check_same_thread=False)
        self._conn.execute("PRAGMA journal_mode=WAL")
        self._conn.execute("PRAGMA synchronous=FULL")
        self._conn.executescript(_SCHEMA)
        row = self._conn.execute("SELECT value FROM meta WHERE key='fleet'").fetchone()
        if row is None:
            self._conn.execute("INSERT INTO meta VALUES ('fleet', ?)", (fleet,))
        elif row[0] != fleet:
            raise CoordinatorStoreError(
                f"{path} holds the coordinator state of fleet {row[0]!r}, not {fleet!r}")
        self.saves = 0

    def load(self) -> dict[str, Any] | None:
        """The saved state, or ``None`` if nothing was saved yet."""
        row = self._conn.execute("SELECT version, state_json FROM state WHERE id=1").fetchone()
        if row is None:
            return None
        if row[0] != STATE_VERSION:
            raise CoordinatorStoreError(f"{self.path}: state version {row[0]}, "
                                        f"expected {STATE_VERSION}")
        state: dict[str, Any] = json.loads(row[1])
        return state

    def save(self, state: dict[str, Any], revision: int) -> None:
        """Replace the saved state, durably (fsynced) before returning."""
        self._conn.execute(
            "INSERT INTO state VALUES (1, ?, ?, ?) ON CONFLICT(id) DO UPDATE SET "
            "version=excluded.version, revision=excluded.revision, "
            "state_json=excluded.state_json",
            (STATE_VERSION, revision, json.dumps(state, separators=(",", ":"))))
        self.saves += 1

    def close(self) -> None:
        self._conn.close()
