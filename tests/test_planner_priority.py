"""A map change reaches the UAV's path before the intents queued with it (issue 17: at 50 UAVs a
change waited behind up to 166 intents and the re-plans they made, seconds), and the intents
still all count: every one is checked after it, and those that conflict make one re-plan, not
one each. The real planner node runs in this process on a real router with a real map
service; its worker is held (in a status query's batch) while the inputs queue up, so they
are taken in one batch whatever the timing.

- 1,000 intents of other UAVs, then a zone across the planned path, queued behind a held
  batch: the worker's next batch handles the map first (its repaired path published, for the
  new revision, before any of the intents is looked at); the valid twin: every one of the
  1,000 intents is then checked and kept.
- Three conflicting higher-priority intents in one batch: one re-plan (cause ``separation``),
  made after the last of them and deconflicted against all three; the twin: sent one batch
  each, the first asks for a re-plan at once, made knowing that one intent only.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from datetime import UTC, datetime
from typing import Any

import pytest
import zenoh

from agents.planner.node import PlannerNode
from fleet.contract import keys
from fleet.contract import messages as wire
from fleet.services.map_client import MapClient
from tests.conftest import FRAME, MapServiceRunner, square_zone, wait_until
from tests.fleet_fixtures import mission
from tests.test_separation_intents import an_intent

UAV = "uavz"  # below every "a..." UAV in priority (the lower id goes first)
STOPS = [(-300.0, 0.0), (0.0, 200.0), (300.0, 0.0)]


class _Held(PlannerNode):
    """The real planner node; a batch holding a status query waits for ``release`` (all else
    is real), and every input it handles is recorded in order, with the paths published."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.holding = threading.Event()
        self.release = threading.Event()
        self.order: list[str] = []
        #: (inputs handled before it, the path, its deconfliction's resolution)
        self.paths: list[tuple[int, wire.Path, wire.IntentResolution | None]] = []

    def _step(self, batch: list[tuple[str, object]], publisher: Any) -> None:
        if any(what == "status" for what, _ in batch):
            self.holding.set()
            assert self.release.wait(60)
        super()._step(batch, publisher)

    def _handle(self, what: str, payload: object, publisher: Any,
                marks: list[float] | None = None) -> wire.Path | None:
        if what not in ("tick", "telemetry", "status"):
            self.order.append(what)
        path = super()._handle(what, payload, publisher, marks)
        if path is not None:
            sep = self.separation
            self.paths.append((len(self.order), path, sep.stats.last if sep else None))
        return path

    def queued(self) -> int:
        return self._inbox._queue.qsize()


@pytest.fixture
def serving() -> Iterator[list[tuple[threading.Event, threading.Thread, _Held]]]:
    started: list[tuple[threading.Event, threading.Thread, _Held]] = []
    yield started
    for stop, worker, node in started:
        node.release.set()
        stop.set()
        worker.join(30)
        assert not worker.is_alive()


def planned(session: zenoh.Session, fleet: str,
            started: list[tuple[threading.Event, threading.Thread, _Held]]) -> _Held:
    node = _Held(session, fleet, UAV, settle_s=0.0)
    stop, ready = threading.Event(), threading.Event()
    worker = threading.Thread(target=node.serve, args=(stop, ready.set), daemon=True)
    worker.start()
    started.append((stop, worker, node))
    assert ready.wait(30), "the planner did not start"
    session.put(keys.mission(fleet, UAV), wire.to_json_bytes(mission(fleet, UAV, STOPS)))
    wait_until(lambda: node.published == 1, 30, "the first plan")
    return node


def hold(session: zenoh.Session, fleet: str, node: _Held) -> threading.Thread:
    """A status query whose batch holds the worker until ``node.release``."""
    asking = threading.Thread(target=lambda: list(session.get(
        keys.uav(fleet, UAV, "planner_status"), timeout=60.0)), daemon=True)
    asking.start()
    assert node.holding.wait(30), "the worker did not take the status query"
    return asking


def test_a_map_change_goes_before_a_thousand_queued_intents_and_every_intent_still_counts(
        session: zenoh.Session, fleet_name: str, map_service: MapServiceRunner,
        map_client: MapClient,
        serving: list[tuple[threading.Event, threading.Thread, _Held]]) -> None:
    node = planned(session, fleet_name, serving)
    first = node.paths[-1][1]
    asking = hold(session, fleet_name, node)
    n = 1000
    for k in range(n):  # far north of the path: none conflicts
        session.put(keys.intent(fleet_name, f"a{k:04d}"), wire.to_json_bytes(
            an_intent(fleet_name, f"a{k:04d}", 1, north_m=3000.0 + k)))
    reply = map_client.add(square_zone("cut", -150.0, 100.0, side_m=40.0))  # across leg 0
    assert reply.accepted
    wait_until(lambda: node.queued() >= n + 1 and reply.revision in node._map_heard, 30,
               "the intents and the change to queue behind the held batch")
    before = len(node.order)
    node.release.set()
    asking.join(30)
    sep = node.separation
    assert sep is not None
    wait_until(lambda: len(sep.others) == n, 60, "every intent to be handled")
    batch = node.order[before:]
    assert batch[0] == "map" and batch[1:] == ["intent"] * n
    handled_before, repaired = next((k, p) for k, p, _r in node.paths if p is not first)
    assert handled_before == before + 1  # published before any intent was looked at
    assert repaired.map_revision == reply.revision and not repaired.repair.full_plan
    # the valid twin: every intent was checked and kept, none asked for a re-plan
    assert sorted(sep.others) == [f"a{k:04d}" for k in range(n)]
    assert all(sep.others[f"a{k:04d}"][0].path_revision == 1 for k in range(n))
    assert node.paths[-1][1] is repaired and node.rejections.count == 0


def hovering(fleet: str, uav: str, xy: tuple[float, float]) -> bytes:
    """A higher-priority intent hovering on the UAV's planned path, at its altitude, for the
    next five minutes."""
    ll = FRAME.to_wgs84(*xy)
    return wire.to_json_bytes(wire.Intent(
        fleet=fleet, uav_id=uav, mission_id=f"m-{uav}", path_revision=1, map_revision=0,
        t0=datetime.now(UTC), vertices=[(*ll, 40.0, 0.0), (*ll, 40.0, 300.0)]))


@pytest.mark.parametrize("one_batch", [True, False])
def test_conflicting_intents_in_one_batch_make_one_replan_after_the_last(
        one_batch: bool, session: zenoh.Session, fleet_name: str,
        map_service: MapServiceRunner,
        serving: list[tuple[threading.Event, threading.Thread, _Held]]) -> None:
    node = planned(session, fleet_name, serving)
    sep = node.separation
    assert sep is not None and sep.trajectory is not None
    # three points of the first leg, (-300, 0) -> (0, 200)
    others = {"a1": (-225.0, 50.0), "a2": (-150.0, 100.0), "a3": (-75.0, 150.0)}
    if one_batch:
        asking = hold(session, fleet_name, node)
        for uav, xy in others.items():
            session.put(keys.intent(fleet_name, uav), hovering(fleet_name, uav, xy))
        wait_until(lambda: node.queued() >= len(others), 30, "the intents to queue")
        before = len(node.order)
        node.release.set()
        asking.join(30)
    else:  # the twin: one batch each (each handled before the next is sent)
        before = len(node.order)
        for k, (uav, xy) in enumerate(others.items(), 1):
            session.put(keys.intent(fleet_name, uav), hovering(fleet_name, uav, xy))
            wait_until(lambda n=k: len(sep.others) == n, 30,  # type: ignore[misc]
                       f"intent {k} to be handled")
    wait_until(lambda: len(sep.others) == len(others), 30, "every intent to be handled")
    wait_until(lambda: any(p.repair.cause == "separation" for _, p, _r in node.paths), 30,
               "the re-plan")
    replans = [(k, r) for k, p, r in node.paths if p.repair.cause == "separation"]
    assert all(r is not None and r.against for _, r in replans)  # each resolved a conflict
    if one_batch:
        # one re-plan, after the third intent, deconflicted against all three
        assert node.order[before:] == ["intent"] * 3 + ["replan"]
        assert [(k, r.known_intents) for k, r in replans] == [(before + 4, 3)]  # type: ignore
    else:
        # the first intent alone asked for a re-plan, made at once from the one intent known
        k, first = replans[0]
        assert first is not None and first.known_intents == 1
        assert node.order[before:k] == ["intent", "replan"]
