"""``fleet zones watch`` under concurrent audits: validity windows close while edits are made
and the watcher audits the service's revision every 50 ms; every change is printed once, in
order, labelled with its own cause, and never replaced by a snapshot."""

from __future__ import annotations

import json
import subprocess
import threading
from datetime import UTC, datetime, timedelta

import pytest

from fleet.contract.messages import MapChange
from fleet.operator.commands.zones_output import print_update
from fleet.services.map_client import MapClient, MapState
from tests.conftest import REPO, MapServiceRunner, Processes, Router, circle_zone, fleet_argv

WINDOWS = 8
EDITS = 8


@pytest.mark.timeout(120)
def test_watch_labels_every_change_while_windows_close_during_edits(
        router: Router, map_service: MapServiceRunner, map_client: MapClient,
        processes: Processes) -> None:
    fleet = map_client.fleet
    total = WINDOWS * 2 + EDITS  # each windowed zone added and closed, plus the edits
    watch = processes.start(fleet_argv(
        "zones", "watch", *router.bus_flags(fleet), "--json", "--audit-s", "0.05",
        "--max-changes", str(total), "--duration-s", "90"))
    assert watch.stdout is not None
    first = json.loads(watch.stdout.readline())  # the watcher is up (however slow the start)
    assert first == {"kind": "resync", "revision": 0, "zone_count": 0}
    soon = datetime.now(UTC) + timedelta(seconds=3)
    for k in range(WINDOWS):  # zones whose windows close 150 ms apart, 3 s from now
        window = {"start": None, "end": (soon + timedelta(milliseconds=150 * k)).isoformat()}
        assert map_client.add(circle_zone(f"v{k}", 300 * k, validity=window)).accepted

    def edit() -> None:  # edits interleaved with the closing windows
        for k in range(EDITS):
            threading.Event().wait(0.15)
            assert map_client.add(circle_zone(f"e{k}", -300 * (k + 1))).accepted

    threading.Event().wait(max(0.0, (soon - datetime.now(UTC)).total_seconds() - 0.5))
    editor = threading.Thread(target=edit)
    editor.start()
    lines = [watch.stdout.readline() for _ in range(total)]
    editor.join()
    kinds = [json.loads(line)["kind"] for line in lines]
    assert kinds == ["map_change"] * total, lines  # no snapshot printed instead of a change
    watch.wait(timeout=20)
    assert watch.returncode == 0
    changes = [MapChange.model_validate_json(line) for line in lines]
    assert [c.revision for c in changes] == list(range(1, total + 1))
    closed = [z for c in changes if c.cause == "validity" for z in c.deactivated]
    added = [z.id for c in changes if c.cause == "edit" for z in c.upserted]
    assert sorted(closed) == [f"v{k}" for k in range(WINDOWS)]
    assert added == [f"v{k}" for k in range(WINDOWS)] + [f"e{k}" for k in range(EDITS)]
    assert all(not c.upserted for c in changes if c.cause == "validity")


def test_watch_of_an_unknown_fleet_exits_3_like_list(router: Router, map_service: MapServiceRunner,
                                                     map_client: MapClient) -> None:
    for action in ("watch", "list"):
        done = subprocess.run(fleet_argv("zones", action, *router.bus_flags("nosuch"),
                                         "--timeout-s", "1", "--duration-s", "1")
                              if action == "watch" else
                              fleet_argv("zones", action, *router.bus_flags("nosuch"),
                                         "--timeout-s", "1"),
                              capture_output=True, text=True, timeout=60, cwd=REPO)
        assert done.returncode == 3, done.stderr
        assert "fleet/nosuch/map/" in done.stderr and done.stdout == ""
    # The valid twin: the fleet that has a map service, watched for a second, exits 0.
    done = subprocess.run(fleet_argv("zones", "watch", *router.bus_flags(map_client.fleet),
                                     "--json", "--duration-s", "1"),
                          capture_output=True, text=True, timeout=60, cwd=REPO)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout.splitlines()[0])["kind"] == "resync"


def test_a_resync_after_the_first_reports_the_net_change(capsys: pytest.CaptureFixture[str]
                                                         ) -> None:
    a, b, c = circle_zone("a"), circle_zone("b", 300), circle_zone("c", 600)
    before = MapState(3, {"a": a, "b": b}, frozenset({"a", "b"}))
    after = MapState(6, {"a": a, "c": c}, frozenset({"c"}))
    print_update(before, None, True)  # the first snapshot: as before
    print_update(after, None, True, previous=before)
    print_update(after, None, False, previous=before)
    first, second, text = capsys.readouterr().out.splitlines()
    assert json.loads(first) == {"kind": "resync", "revision": 3, "zone_count": 2}
    assert json.loads(second) == {"kind": "resync", "revision": 6, "previous_revision": 3,
                                  "zone_count": 2, "upserted": ["c"], "removed": ["b"],
                                  "activated": ["c"], "deactivated": ["a"]}
    assert text == "resync: revision 6 (after 3; the changes in between as one): +c -b on:c off:a"
    # The twin: a re-read that brought nothing new says so.
    print_update(after, None, False, previous=after)
    assert capsys.readouterr().out.endswith("(no net change)\n")
