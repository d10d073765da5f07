"""A map client that could not reach the map service backs off (issue 17, 100 UAVs starting):
jittered pauses doubling to a cap, a timeout that grows after a Zenoh timeout, and a reset on
success. On a real router, against a status / snapshot queryable that first takes no query, then
lets one time out, then answers (its twin answers at once: no pause at all)."""

from __future__ import annotations

import contextlib
import random
import threading
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import zenoh

from fleet.contract import keys
from fleet.contract.messages import OperatingArea
from fleet.services.map_client import (
    Backoff,
    MapClient,
    MapServiceTimeout,
    MapServiceUnreachable,
    MapSubscriber,
)
from fleet.services.mapservice import MapService, MapServiceConfig
from tests.conftest import AREA_RADIUS_M, ORIGIN


def test_pauses_double_to_the_cap_with_jitter_and_reset_after_a_success():
    b = Backoff(5.0, first_s=0.2, cap_s=2.0, max_factor=4.0, rng=random.Random(1))
    no_reply = MapServiceUnreachable("nobody took it")
    for nominal in (0.2, 0.4, 0.8, 1.6, 2.0, 2.0):
        pause = b.failed(no_reply)
        assert nominal / 2 <= pause <= nominal
        assert b.timeout_s == 5.0  # nothing timed out: the timeout stays
    assert len(set(b.pauses)) == len(b.pauses)  # jittered: no two the same
    timeouts = []
    for _ in range(3):
        b.failed(MapServiceTimeout("Timeout"))
        timeouts.append(b.timeout_s)
    assert timeouts == [10.0, 20.0, 20.0]  # doubled, then capped at 4x
    b.reset()
    assert b.timeout_s == 5.0
    assert 0.1 <= b.failed(no_reply) <= 0.2  # from the first pause again


def test_two_backoffs_seeded_differently_do_not_retry_in_step():
    a, b = Backoff(1.0, rng=random.Random(1)), Backoff(1.0, rng=random.Random(2))
    err = MapServiceUnreachable("x")
    assert [a.failed(err) for _ in range(4)] != [b.failed(err) for _ in range(4)]


@pytest.fixture
def service(tmp_path: Path, fleet_name: str) -> MapService:
    """The real service's serialisations (not served: a scripted queryable replies with them)."""
    return MapService(MapServiceConfig(
        fleet=fleet_name, area=OperatingArea(origin=ORIGIN, radius_m=AREA_RADIUS_M),
        db_path=tmp_path / "map.db"))


@pytest.fixture
def scripted(session: zenoh.Session) -> Iterator[Callable[[str, list[str], bytes],
                                                          list[zenoh.Query]]]:
    """A queryable on ``key`` that handles its queries by ``script``: ``drop`` (finalised at
    once without a reply), ``hold`` (kept unanswered: the querier's Zenoh times out), then
    ``answer`` for every later one. Yields the queries it saw (held ones included)."""
    declared: list[zenoh.Queryable[None]] = []
    every: list[zenoh.Query] = []

    def make(key: str, script: list[str], body: bytes) -> list[zenoh.Query]:
        lock = threading.Lock()
        seen: list[zenoh.Query] = []

        def on_query(query: zenoh.Query) -> None:
            with lock:
                step = script[len(seen)] if len(seen) < len(script) else "answer"
                seen.append(query)
                every.append(query)
            if step == "answer":
                with query:
                    query.reply(key, body)
            elif step == "drop":
                query.drop()

        declared.append(session.declare_queryable(key, on_query))
        return seen

    yield make
    for q in declared:
        q.undeclare()
    for query in every:  # finalise the held ones
        with contextlib.suppress(Exception):  # already finalised
            query.drop()


def test_wait_for_area_backs_off_and_waits_longer_after_a_timeout(session, fleet_name,
                                                                  service, scripted):
    from fleet.contract.messages import to_json_bytes

    seen = scripted(keys.map_status(fleet_name), ["drop", "hold"],
                    to_json_bytes(service.status()))
    retry = Backoff(0.3, first_s=0.05, cap_s=0.2, rng=random.Random(3))
    area = MapClient(session, fleet_name, 0.3).wait_for_area(threading.Event(), backoff=retry)
    assert area is not None
    assert tuple(area.area.origin) == pytest.approx(ORIGIN)
    assert len(seen) == 3
    assert len(retry.pauses) == 2  # after the drop and after the timeout
    assert retry.timeout_s == pytest.approx(0.6)  # the third query waited twice as long


def test_wait_for_area_answered_at_once_does_not_pause(session, fleet_name, service,
                                                       scripted):
    from fleet.contract.messages import to_json_bytes

    seen = scripted(keys.map_status(fleet_name), [], to_json_bytes(service.status()))
    retry = Backoff(0.3, first_s=0.05, rng=random.Random(3))
    assert MapClient(session, fleet_name, 0.3).wait_for_area(threading.Event(),
                                                             backoff=retry) is not None
    assert len(seen) == 1 and retry.pauses == [] and retry.timeout_s == 0.3


@pytest.mark.parametrize("script", [["drop", "hold"], []], ids=["after-two-failures", "at-once"])
def test_the_subscribers_snapshot_read_backs_off_then_holds_the_map(session, fleet_name,
                                                                   service, scripted, script):
    """No change stream on this bus: the status (revision 1) cannot be reached from the
    changes heard, so the snapshot is read, with the scripted failures first."""
    from fleet.contract.messages import AddOp, EditRequest, to_json_bytes
    from tests.conftest import circle_zone

    assert service.handle_edit(EditRequest(ops=[AddOp(zone=circle_zone("a"))])).accepted
    scripted(keys.map_status(fleet_name), [], to_json_bytes(service.status()))
    seen = scripted(keys.map_snapshot(fleet_name), script, service.snapshot_bytes())
    with MapSubscriber(session, fleet_name, timeout_s=0.3) as sub:
        assert sub.wait_for_revision(1, 20.0)
        assert sub.state.digest == service.snapshot().digest and set(sub.state.zones) == {"a"}
        pauses = list(sub._resync_backoff.pauses)
        assert (sub.snapshot_count, sub.catch_up_count) == (1, 0)
    assert len(seen) == len(script) + 1
    assert len(pauses) == len(script)
    assert all(p <= 2.0 for p in pauses)


@pytest.mark.parametrize("failing", [8, 0], ids=["snapshot-failing", "answered-at-once"])
def test_events_do_not_bring_the_next_snapshot_read_forward(session, fleet_name, service,
                                                            scripted, failing):
    """Review8 #18: events arriving at 50 Hz (a map heartbeat, a service reappearing) while
    the snapshot cannot be read do not make the subscriber ask faster than its back-off: the
    gaps between its snapshot queries add up to at least the pauses it drew. Twin: answered at
    once, one snapshot query however many events come."""
    import time

    from fleet.contract.messages import AddOp, EditRequest, to_json_bytes
    from tests.conftest import circle_zone

    assert service.handle_edit(EditRequest(ops=[AddOp(zone=circle_zone("a"))])).accepted
    scripted(keys.map_status(fleet_name), [], to_json_bytes(service.status()))
    arrivals: list[float] = []
    seen = scripted(keys.map_snapshot(fleet_name), ["drop"] * failing, service.snapshot_bytes())
    sub = MapSubscriber(session, fleet_name, timeout_s=0.3)
    sub._resync_backoff = Backoff(0.3, first_s=0.1, cap_s=0.4, rng=random.Random(5))
    done = threading.Event()

    def storm() -> None:
        while not done.is_set():
            sub._events.put(("alive", b""))  # what a reappearing service's token queues
            if len(seen) > len(arrivals):
                arrivals.append(time.monotonic())
            done.wait(0.02)

    thread = threading.Thread(target=storm)
    with sub:
        thread.start()
        try:
            assert sub.wait_for_revision(1, 30.0)
            extra = time.monotonic() + 0.5  # the storm goes on a while after the success
            while time.monotonic() < extra:
                time.sleep(0.05)
        finally:
            done.set()
            thread.join()
        pauses = list(sub._resync_backoff.pauses)
    assert set(sub.state.zones) == {"a"}
    assert len(seen) == failing + 1 and sub.snapshot_count == 1
    assert len(pauses) == failing
    if failing:
        # each gap follows a pause; the storm thread samples arrivals every 20 ms
        assert arrivals[failing] - arrivals[0] >= sum(pauses) - 0.02 * (failing + 1)
