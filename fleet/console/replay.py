"""``fleet replay``'s source: a recorded run (what ``fleet up`` writes) at any moment.

It reads, from the run directory: the map service's journal ``map.db`` (SQLite, opened
read-only: every committed change with its ``committed_at``), and the recordings
``telemetry.jsonl``, ``paths.jsonl``, ``progress.jsonl``, ``allocation.jsonl`` and
``intents.jsonl`` (one ``{"t": monotonic, "msg": <wire message>}`` per line). Everything is
placed on the wall clock the messages carry (``time``, ``planned_at``, ``committed_at``,
``updated_at``; an intent at its path's ``planned_at``, else its ``t0``), so the state at
time *t* is exactly what a live console would have shown at *t*: the same
:class:`~fleet.console.state.ConsoleState` fed every message up to *t*.
"""

from __future__ import annotations

import bisect
import json
import sqlite3
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any

from pydantic import ValidationError

from fleet.console.state import ConsoleState
from fleet.contract import messages as wire
from fleet.services.map_client import MapState
from fleet.services.zone_store import apply_change

RECORDINGS = ("telemetry", "paths", "progress", "allocation", "intents")


class RunDirError(ValueError):
    """The directory is not a recorded run."""


def message_time(message: wire.WireModel) -> float | None:
    if isinstance(message, wire.Telemetry | wire.Progress):
        return message.time.timestamp()
    if isinstance(message, wire.Path):
        return message.planned_at.timestamp()
    if isinstance(message, wire.CoordinatorStatus):
        return message.updated_at.timestamp()
    if isinstance(message, wire.Intent):
        return message.t0.timestamp()  # load_run moves it to its path's planned_at
    return None


def read_journal(db_path: Path) -> tuple[str, list[wire.MapChange]]:
    """The fleet name and every committed change of a map service's database (read-only)."""
    try:
        conn = sqlite3.connect(f"file:{db_path}?mode=ro", uri=True)
    except sqlite3.Error as error:
        raise RunDirError(f"{db_path}: {error}") from error
    try:
        row = conn.execute("SELECT value FROM meta WHERE key='fleet'").fetchone()
        rows = conn.execute("SELECT change_json FROM journal ORDER BY revision").fetchall()
    except sqlite3.Error as error:
        raise RunDirError(f"{db_path}: not a zone journal ({error})") from error
    finally:
        conn.close()
    return (row[0] if row else ""), [wire.MapChange.model_validate_json(r[0]) for r in rows]


def read_recording(path: Path) -> list[tuple[float, wire.WireModel]]:
    out: list[tuple[float, wire.WireModel]] = []
    if not path.exists():
        return out
    for line in path.read_text().splitlines():
        if not line.strip():
            continue
        try:
            message = wire.parse_message(json.dumps(json.loads(line)["msg"]))
        except (ValueError, KeyError, TypeError, ValidationError):
            continue  # a torn last line of a killed run
        at = message_time(message)
        if at is not None:
            out.append((at, message))
    return out


@dataclass
class Recording:
    fleet: str
    changes: list[wire.MapChange]
    messages: list[tuple[float, wire.WireModel]]  # sorted by time

    @property
    def start(self) -> float:
        return self.messages[0][0] if self.messages else 0.0

    @property
    def end(self) -> float:
        return self.messages[-1][0] if self.messages else 0.0


def load_run(run_dir: Path) -> Recording:
    db = run_dir / "map.db"
    if not db.is_file():
        raise RunDirError(f"{run_dir} is not a run directory of `fleet up` (no map.db)")
    fleet, changes = read_journal(db)
    messages = [m for name in RECORDINGS for m in read_recording(run_dir / f"{name}.jsonl")]
    planned = {(m.uav_id, m.path_revision): at for at, m in messages
               if isinstance(m, wire.Path)}
    # an intent goes out with its path: its t0 may be later (a UAV held on the ground)
    messages = [(planned.get((m.uav_id, m.path_revision), at), m)
                if isinstance(m, wire.Intent) else (at, m) for at, m in messages]
    messages.sort(key=lambda m: m[0])
    if not messages:
        raise RunDirError(f"{run_dir} holds no recorded telemetry, paths or progress")
    return Recording(fleet, changes, messages)


class ReplaySource:
    """The console's source for a recorded run: the page seeks, the server answers a state."""

    def __init__(self, recording: Recording, tiles: str | None = None) -> None:
        self.rec = recording
        self.tiles = tiles
        self._times = [at for at, _ in recording.messages]

    def hello(self) -> dict[str, Any]:
        return {"type": "hello", "mode": "replay", "fleet": self.rec.fleet, "operator": None,
                "tiles": self.tiles,
                "replay": {"start": self.rec.start, "end": self.rec.end}}

    def state_at(self, t: float) -> dict[str, Any]:
        state = ConsoleState(clock=lambda: t)
        zones: dict[str, wire.Zone] = {}
        active: set[str] = set()
        revision = 0
        for change in self.rec.changes:
            if change.committed_at.timestamp() > t:
                break
            apply_change(zones, active, change)
            revision = change.revision
        state.on_map(MapState(revision, MappingProxyType(zones), frozenset(active)))
        for at, message in self.rec.messages[:bisect.bisect_right(self._times, t)]:
            if isinstance(message, wire.Telemetry):
                state.on_telemetry(message)
            elif isinstance(message, wire.Path):
                state.on_path(message, received_at=at)
            elif isinstance(message, wire.Progress):
                state.on_progress(message)
            elif isinstance(message, wire.CoordinatorStatus):
                state.on_allocation(message)
            elif isinstance(message, wire.Intent):
                state.on_intent(message, received_at=at)
        return state.full()

    def full(self) -> dict[str, Any]:
        return self.state_at(self.rec.start)

    def take_update(self) -> dict[str, Any] | None:
        return None

    def handle(self, message: dict[str, Any]) -> dict[str, Any] | None:
        if message.get("type") != "seek":
            return {"type": "error", "message": "a replay only answers seek"}
        t = message.get("t")
        if not isinstance(t, int | float) or isinstance(t, bool):
            return {"type": "error", "message": "seek: t must be a number (wall seconds)"}
        return self.state_at(min(max(float(t), self.rec.start), self.rec.end))
