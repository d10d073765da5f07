"""The planner's map subscriber without the change stream's own heartbeats (issue 17): a lost
map change, even the last one, is still recovered, from the map heartbeat the planner hears
anyway (``MapSubscriber(changes_heartbeat=False)`` + :meth:`MapSubscriber.heard`). A real
router and a real map service; the loss is the subscriber's ``fault_drop`` switch, and the
status audit is off, so the map heartbeat is the only way back.

- A change that arrives is applied as itself (no re-read), and heartbeats that match the held
  state wake nothing: the valid twins.
- The last change lost: re-read from the snapshot at the next heartbeat.
- A heartbeat at the held revision with another digest (another history): re-read, and the
  snapshot's digest is the service's.
"""

from __future__ import annotations

import threading

import zenoh

from fleet.contract import keys
from fleet.contract import messages as wire
from fleet.services.map_client import MapClient, MapSubscriber
from tests.conftest import MapServiceRunner, square_zone, wait_until


def test_a_lost_last_map_change_is_recovered_from_the_map_heartbeat(
        session: zenoh.Session, fleet_name: str, map_service: MapServiceRunner,
        map_client: MapClient) -> None:
    lose: set[int] = set()
    lost: list[int] = []

    def drop(change: wire.MapChange) -> bool:
        if change.revision in lose:
            lost.append(change.revision)
            return True
        return False

    maps = MapSubscriber(session, fleet_name, changes_heartbeat=False, audit_period_s=3600.0,
                         fault_drop=drop)
    beats: list[int] = []
    lock = threading.Lock()

    def on_beat(sample: zenoh.Sample) -> None:
        beat = wire.MapHeartbeat.model_validate_json(sample.payload.to_bytes())
        maps.heard(beat.revision, beat.digest)
        with lock:
            beats.append(beat.revision)

    def beats_heard() -> int:
        with lock:
            return len(beats)

    sub = session.declare_subscriber(keys.map_heartbeat(fleet_name), on_beat)
    try:
        with maps:
            assert maps.wait_for_revision(0, 20)
            resyncs = maps.resync_count
            # the valid twin: a change that arrives is applied as itself
            first = map_client.add(square_zone("a", 0.0, 0.0))
            assert first.accepted and maps.wait_for_revision(first.revision, 20)
            assert maps.resync_count == resyncs and maps.applied_count == 1
            # heartbeats that match the held state: done on the caller's thread, no re-read
            heard = beats_heard()
            wait_until(lambda: beats_heard() >= heard + 3, 20, "three more heartbeats")
            assert maps.resync_count == resyncs
            maps.heard(maps.state.revision, maps.state.digest)
            assert maps._events.qsize() == 0
            # the last change lost: the next heartbeats announce its revision, and it is re-read
            lose.add(first.revision + 1)
            second = map_client.add(square_zone("b", 500.0, 0.0))
            assert second.accepted and second.revision == first.revision + 1
            assert maps.wait_for_revision(second.revision, 20)
            assert lost == [second.revision]
            assert maps.resync_count == resyncs + 1 and maps.applied_count == 1
            assert set(maps.state.zones) == {"a", "b"}
            assert maps.state.digest == map_client.status().digest
            # the same revision with another digest: another history, re-read
            good = maps.state.digest
            maps.heard(maps.state.revision, "0" * 64)
            wait_until(lambda: maps.resync_count == resyncs + 2, 20, "the re-read")
            assert maps.state.revision == second.revision and maps.state.digest == good
    finally:
        sub.undeclare()  # type: ignore[no-untyped-call]
