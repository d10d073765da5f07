"""The planner's telemetry costs nothing while nothing happens (issue 17), and changes nothing
it decides: its samples wait in a ring on the bus side and wake no one; the worker applies
every one of them, in order, before its next input. The real planner node runs in this
process on a real router with a real map service.

- While the UAV flies and nothing happens, samples (a malformed one among them) do not wake
  the worker; the valid twin: the next input (a status query) finds every one of them applied,
  in order: the position of the last one, the malformed one rejected, and each valid sample
  in the track its intent conformance is measured on.
- A plan that waits for telemetry still gets it without any other input: a plan made before
  the UAV was heard is re-made once a sample shows it flying, and a plan deferred until the
  first sample is made when that sample comes (long before the settle time).
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from datetime import UTC, datetime, timedelta
from typing import Any

import pytest
import zenoh

from agents.planner.node import PlannerNode
from fleet.contract import keys
from fleet.contract import messages as wire
from tests.conftest import FRAME, MapServiceRunner, wait_until
from tests.fleet_fixtures import mission

UAV = "uav1"
STOPS = [(-300.0, 0.0), (0.0, 200.0), (300.0, 0.0)]


class _StepCounting(PlannerNode):
    """The real planner node, counting its worker's steps (all else is real)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.steps = 0

    def _step(self, batch: list[tuple[str, object]], publisher: Any) -> None:
        self.steps += 1
        super()._step(batch, publisher)


@pytest.fixture
def serving() -> Iterator[list[tuple[threading.Event, threading.Thread]]]:
    started: list[tuple[threading.Event, threading.Thread]] = []
    yield started
    for stop, worker in started:
        stop.set()
        worker.join(30)
        assert not worker.is_alive()


def serve(node: PlannerNode, started: list[tuple[threading.Event, threading.Thread]]) -> None:
    stop, ready = threading.Event(), threading.Event()
    worker = threading.Thread(target=node.serve, args=(stop, ready.set), daemon=True)
    worker.start()
    started.append((stop, worker))
    assert ready.wait(30), "the planner did not start"


def sample(fleet: str, seq: int, xy: tuple[float, float], at: datetime,
           state: wire.VehicleState = wire.VehicleState.EN_ROUTE) -> wire.Telemetry:
    return wire.Telemetry(fleet=fleet, uav_id=UAV, seq=seq, time=at, position=FRAME.to_wgs84(*xy),
                          alt_m=40.0 + seq, velocity_m_s=(10.0, 0.0, 0.0), state=state,
                          mission_id="m1", path_revision=1)


def status(session: zenoh.Session, fleet: str) -> wire.PlannerStatus:
    for reply in session.get(keys.uav(fleet, UAV, "planner_status"), timeout=10.0):
        assert reply.ok is not None
        return wire.PlannerStatus.model_validate_json(reply.ok.payload.to_bytes())
    raise AssertionError("no status reply")


def test_idle_telemetry_wakes_nothing_and_the_next_input_applies_every_sample_in_order(
        session: zenoh.Session, fleet_name: str, map_service: MapServiceRunner,
        serving: list[tuple[threading.Event, threading.Thread]]) -> None:
    node = _StepCounting(session, fleet_name, UAV, settle_s=0.0, telemetry_drain_s=3600.0)
    serve(node, serving)
    key = keys.telemetry(fleet_name, UAV)
    heard: list[bytes] = []
    spy = session.declare_subscriber(key, lambda s: heard.append(s.payload.to_bytes()))
    try:
        session.put(keys.mission(fleet_name, UAV),
                    wire.to_json_bytes(mission(fleet_name, UAV, STOPS)))
        wait_until(lambda: node.published == 1, 30, "the first plan (made before any sample)")
        assert node.core is not None and node.core.waits_for_telemetry()
        # a sample that shows the UAV flying re-plans from where it is, with no other input
        now = datetime.now(UTC)
        session.put(key, wire.to_json_bytes(sample(fleet_name, 0, (-300.0, 0.0), now)))
        wait_until(lambda: node.published == 2, 30, "the re-plan from the first sample")
        assert node.core.path is not None and node.core.path.repair.cause == "resync"
        assert not node.core.waits_for_telemetry()
        sep = node.separation
        assert sep is not None and sep.trajectory is not None
        wait_until(lambda: len(heard) == 1, 30, "the spy to hear the first sample")
        steps = node.steps
        sent = [sample(fleet_name, k, (-300.0 + 20.0 * k, 5.0 * k),
                       datetime.fromtimestamp(sep.trajectory.t_start, UTC)
                       + timedelta(seconds=0.2 * k)) for k in range(1, 11)]
        for k, t in enumerate(sent):
            session.put(key, wire.to_json_bytes(t))
            if k == 4:
                session.put(key, b'{"kind": "telemetry", "fleet": "not a sample"')
        wait_until(lambda: len(heard) == 1 + len(sent) + 1, 30, "the spy to hear every sample")
        assert node.steps == steps  # nothing woke the worker
        assert node.rejections.count == 0 and len(sep._flown) == 0  # nothing applied yet
        # the map heartbeat (heard on Zenoh's own thread) renews the lease and wakes nothing
        wait_until(lambda: node.lease_state()[0] == "fresh", 30, "a map heartbeat")
        assert node.steps == steps
        # the valid twin: the next input finds every sample applied, in order
        got = status(session, fleet_name)
        assert node.steps == steps + 1
        assert got.rejected_inputs == 1 and "telemetry" in got.last_rejection
        assert got.map_lease == "fresh"
        last = sent[-1]
        assert node.core.progress.position == FRAME.to_local(*last.position)
        assert sep.alt_m == last.alt_m
        assert sep._flown == [(t.time.timestamp(), *FRAME.to_local(*t.position), t.alt_m)
                              for t in sent]
        assert got.conformance is not None and got.conformance.flown_s == pytest.approx(1.8)
        assert node.published == 2  # position only: no plan
    finally:
        spy.undeclare()  # type: ignore[no-untyped-call]


def test_a_plan_deferred_until_the_first_sample_is_made_when_it_comes(
        session: zenoh.Session, fleet_name: str, map_service: MapServiceRunner,
        serving: list[tuple[threading.Event, threading.Thread]]) -> None:
    node = PlannerNode(session, fleet_name, UAV, settle_s=600.0, telemetry_drain_s=3600.0)
    serve(node, serving)
    session.put(keys.mission(fleet_name, UAV),
                wire.to_json_bytes(mission(fleet_name, UAV, STOPS)))
    wait_until(lambda: node.core is not None and node.core.mission is not None
               and node.core.map is not None, 30, "the mission and the map")
    assert node.core is not None and node.published == 0 and node.core.waits_for_telemetry()
    session.put(keys.telemetry(fleet_name, UAV), wire.to_json_bytes(
        sample(fleet_name, 0, (-300.0, 0.0), datetime.now(UTC), wire.VehicleState.IDLE)))
    wait_until(lambda: node.published == 1, 30, "the deferred plan (its settle time is 600 s)")
    assert node.core.path is not None and node.core.path.repair.cause == "mission"
    assert not node.core.waits_for_telemetry()
