"""What a planner does with each intent it hears (issue 17: its cost must not grow with what
cannot matter), checked to change nothing it decides.

- :func:`checked_points`, the operating-area check fused with the conversion to local metres,
  takes exactly the intents :meth:`AreaCheck.problem` takes, says what it says, and gives the
  points :func:`intent_points` gives.
- On the bus (a real router, the real planner node in this process): the exact bytes of the
  intent a planner keeps for a UAV, heard again, are dropped before they are parsed (and the
  planner's own intent, heard back); a new revision, and a malformed message on the same key,
  still reach the worker (taken, and rejected).
- An idle intent publisher keeps sending its heartbeat (periodic: a missed last intent is
  detected again until it is recovered), at ``keys.INTENT``'s longer period (every planner
  subscribes to every intent): fewer than a path publisher's in the same window."""

from __future__ import annotations

import collections
import json
import threading
from datetime import UTC, datetime
from typing import Any

import pytest
import zenoh

from agents.planner.node import PlannerNode
from agents.planner.separation import checked_points, intent_points
from fleet.contract import keys
from fleet.contract import messages as wire
from fleet.contract.bus import declare_topic_publisher, open_session
from fleet.contract.operating_area import FLIGHT_REACH_FACTOR, AreaCheck
from tests.conftest import (
    AREA_RADIUS_M,
    FRAME,
    ORIGIN,
    MapServiceRunner,
    Router,
    wait_until,
)
from tests.fleet_fixtures import mission

AREA = AreaCheck(wire.OperatingArea(origin=ORIGIN, radius_m=AREA_RADIUS_M))
REACH_M = FLIGHT_REACH_FACTOR * AREA_RADIUS_M


def an_intent(fleet: str, uav: str, revision: int, vertex: tuple[float, float] | None = None,
              north_m: float = 0.0) -> wire.Intent:
    """A straight west-east intent at ``north_m`` (its second vertex replaced by ``vertex``,
    lon/lat, if given)."""
    pts = [(-500.0, north_m, 0.0, 0.0), (-500.0, north_m, 40.0, 10.0),
           (500.0, north_m, 40.0, 110.0), (500.0, north_m, 0.0, 120.0)]
    verts = [(*FRAME.to_wgs84(x, y), z, t) for x, y, z, t in pts]
    if vertex is not None:
        verts[1] = (*vertex, 40.0, 10.0)
    return wire.Intent(fleet=fleet, uav_id=uav, mission_id=f"m-{uav}", path_revision=revision,
                       map_revision=0, t0=datetime.now(UTC), vertices=verts)


CASES = {
    "inside": FRAME.to_wgs84(-400.0, 300.0),
    "just inside the reach": FRAME.to_wgs84(REACH_M - 1.0, 0.0),
    "just beyond the reach": FRAME.to_wgs84(REACH_M + 1.0, 0.0),
    "far beyond the reach": FRAME.to_wgs84(3 * REACH_M, 0.0),
    "near the pole": (11.0, 89.99),
    "far in longitude": (ORIGIN[0] + 40.0, ORIGIN[1]),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_checked_points_take_what_the_area_check_takes_and_say_what_it_says(case: str) -> None:
    intent = an_intent("f", "uav2", 1, vertex=CASES[case])
    points, problem = checked_points(intent, AREA)
    expected = AREA.problem(intent)
    assert problem == expected
    if expected is None:  # the valid twins: converted, to exactly the same local points
        assert case in ("inside", "just inside the reach")
        assert points == intent_points(intent, FRAME)
    else:
        assert points is None and "vertices[1]" in expected


class _CountingPlanner(PlannerNode):
    """The real planner node, counting the intents its subscriber hears and those its worker
    handles (all else is real)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.heard: list[str] = []
        self.handled: list[str] = []

    def _hear_intent(self, key: str, raw: bytes, put: Any) -> None:
        self.heard.append(key)
        super()._hear_intent(key, raw, put)

    def _on_intent(self, payload: object) -> wire.Path | None:
        assert isinstance(payload, tuple)
        self.handled.append(payload[0])
        return super()._on_intent(payload)


def test_the_kept_intent_heard_again_is_not_parsed_and_a_new_revision_is_taken(
        session: zenoh.Session, fleet_name: str, map_service: MapServiceRunner) -> None:
    node = _CountingPlanner(session, fleet_name, "uav1", settle_s=0.0)
    other = keys.intent(fleet_name, "uav2")
    own = keys.intent(fleet_name, "uav1")
    stop, ready = threading.Event(), threading.Event()
    worker = threading.Thread(target=node.serve, args=(stop, ready.set), daemon=True)
    worker.start()
    pub = declare_topic_publisher(session, keys.INTENT, fleet_name, "uav2")
    try:
        assert ready.wait(30), "the planner did not start"
        sep = node.separation
        assert sep is not None

        def held() -> int:
            got = sep.others.get("uav2")
            return got[0].path_revision if got else 0

        first = wire.to_json_bytes(an_intent(fleet_name, "uav2", 1, north_m=2000.0))
        pub.put(first)
        wait_until(lambda: held() == 1, 30, "the first intent to be kept")
        assert node.handled.count(other) == 1
        pub.put(first)  # the same bytes again (what a re-delivery is)
        wait_until(lambda: node.heard.count(other) == 2, 30, "the copy to be heard")
        # the valid twin: a new revision of it is parsed and taken
        pub.put(wire.to_json_bytes(an_intent(fleet_name, "uav2", 2, north_m=2000.0)))
        wait_until(lambda: held() == 2, 30, "the new revision to be kept")
        assert node.handled.count(other) == 2  # the copy never reached the worker
        # a malformed message on the same key still reaches the worker, and is rejected
        bad = json.loads(wire.to_json_bytes(an_intent(fleet_name, "uav2", 3)))
        bad["vertices"] = []
        pub.put(json.dumps(bad).encode())
        wait_until(lambda: node.rejections.count == 1, 30, "the malformed intent's rejection")
        assert node.handled.count(other) == 3 and held() == 2
        # its own intent, heard back through the fleet-wide subscriber, is not parsed either
        session.put(keys.mission(fleet_name, "uav1"), wire.to_json_bytes(
            mission(fleet_name, "uav1", [(-200.0, 0.0), (0.0, 100.0), (200.0, 0.0)])))
        wait_until(lambda: own in node.heard, 30, "its own intent to be heard")
        assert own not in node.handled and node.rejections.count == 1
        assert sep.intent is not None and sep.intent.uav_id == "uav1"
    finally:
        stop.set()
        worker.join(30)
        pub.undeclare()  # type: ignore[no-untyped-call]
    assert not worker.is_alive()


def test_an_idle_intent_publisher_keeps_its_heartbeat_at_the_longer_period(
        router: Router, session: zenoh.Session, fleet_name: str) -> None:
    heard: collections.Counter[str] = collections.Counter()
    lock = threading.Lock()

    def count(sample: zenoh.Sample) -> None:
        with lock:
            heard[str(sample.key_expr).split("/@adv/")[0]] += 1

    def heartbeats(key: str) -> int:
        with lock:
            return heard[key]

    assert keys.INTENT.heartbeat_s > keys.PATH.heartbeat_s
    intent, path = keys.intent(fleet_name, "uav2"), keys.path(fleet_name, "uav2")
    subs = [session.declare_subscriber(f"{k}/@adv/**", count) for k in (intent, path)]
    with open_session(router.settings(fleet_name)) as other:
        pubs = [declare_topic_publisher(other, topic, fleet_name, "uav2")
                for topic in (keys.INTENT, keys.PATH)]
        try:
            for pub in pubs:
                pub.put(b"{}")
            # idle from here on: the intent's heartbeat keeps coming (a miss is retried) ...
            wait_until(lambda: heartbeats(intent) >= 2, 30, "the idle intent's heartbeats")
            with lock:
                got_intent, got_path = heard[intent], heard[path]
            # ... at the longer period: at most one per period since the put (timers come late
            # on a loaded machine, never early), while the path's twice a second go on
            periods = got_path * keys.PATH.heartbeat_s / keys.INTENT.heartbeat_s
            assert got_intent <= periods + 2
            assert got_path > got_intent
        finally:
            for d in (*pubs, *subs):
                d.undeclare()  # type: ignore[attr-defined]
