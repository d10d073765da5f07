"""``fleet zones history --db FILE``: the map journal (an audit log), one line per revision, with
the authenticated operator behind each edit."""

from __future__ import annotations

import json
import sqlite3
import sys
from pathlib import Path

from fleet.cli.main import EXIT_OK, EXIT_USAGE
from fleet.services.zone_store import StoreError, ZoneStore


def print_history(db: Path, fleet: str | None, as_json: bool) -> int:
    if not db.exists():
        print(f"fleet zones history: no database at {db}", file=sys.stderr)
        return EXIT_USAGE
    try:
        if fleet is None:
            with sqlite3.connect(f"file:{db}?mode=ro", uri=True) as conn:
                row = conn.execute("SELECT value FROM meta WHERE key='fleet'").fetchone()
            fleet = str(row[0]) if row else "default"
        with ZoneStore(db, fleet) as store:
            for entry in store.history():
                change = entry.change
                row = {"revision": change.revision, "committed_at": change.committed_at.isoformat(),
                       "cause": change.cause.value, "operator": entry.operator,
                       "request_id": change.request_id,
                       "upserted": [zone.id for zone in change.upserted],
                       "removed": change.removed, "activated": change.activated,
                       "deactivated": change.deactivated, "digest": change.digest}
                if as_json:
                    print(json.dumps(row))
                    continue
                what = ", ".join(
                    [*(f"+{i}" for i in row["upserted"]), *(f"-{i}" for i in change.removed),
                     *(f"on:{i}" for i in change.activated),
                     *(f"off:{i}" for i in change.deactivated)])
                who = entry.operator or ("-" if change.cause.value != "edit" else "(anonymous)")
                print(f"r{change.revision:<5} {row['committed_at']}  {change.cause.value:<8} "
                      f"{who:<16} {what}  {change.digest[:12]}")
    except (StoreError, sqlite3.Error) as error:
        print(f"fleet zones history: {error}", file=sys.stderr)
        return EXIT_USAGE
    return EXIT_OK
