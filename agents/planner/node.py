"""The planner agent on the bus: wires a :class:`PlannerCore` to Zenoh.

Subscribes (all under ``fleet/<name>/``): the map (``MapSubscriber``: in revision order, a gap
or a miss re-reads the snapshot), ``uav/<id>/mission`` (advanced subscriber with history, so a
restarted agent gets the current mission from the publisher's cache) and
``uav/<id>/telemetry``. Publishes ``uav/<id>/path`` on an advanced publisher (cache: a vehicle
that starts late gets the latest path). Answers ``uav/<id>/planner_status``; holds the
liveliness token ``alive/planner/<id>``.

One worker thread handles every input in arrival order. Map states that queue up while a plan
is being computed are coalesced (the latest wins; telemetry and missions are applied first), so
a burst of edits costs one repair.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable

import zenoh
from pydantic import ValidationError
from zenoh import ext

from agents.planner.core import PlannerCore
from fleet.contract import keys
from fleet.contract import messages as wire
from fleet.services.map_client import (
    MapClient,
    MapState,
    MapSubscriber,
)

log = logging.getLogger("agents.planner")
PLANNER_ROLE = "planner"
PATH_CACHE_SAMPLES = 4


class PlannerNode:
    """One UAV's planner agent on an open session (which it does not own)."""

    def __init__(self, session: zenoh.Session, fleet: str, uav_id: str, *,
                 full_replan: bool = False, ground_amsl_m: float = 0.0,
                 settle_s: float = 1.0) -> None:
        self.session = session
        self.fleet = keys.check_chunk(fleet)
        self.uav_id = keys.check_chunk(uav_id)
        self.full_replan = full_replan
        self.ground_amsl_m = ground_amsl_m
        self.settle_s = settle_s
        self.core: PlannerCore | None = None
        self._events: queue.Queue[tuple[str, object]] = queue.Queue()
        self.published = 0

    def _key(self, topic: str) -> str:
        return keys.uav(self.fleet, self.uav_id, topic)


    def serve(self, stop: threading.Event, ready: Callable[[], None] | None = None) -> None:
        frame = MapClient(self.session, self.fleet).wait_for_frame(stop)
        if frame is None:
            return
        self.core = PlannerCore(self.fleet, self.uav_id, frame, full_replan=self.full_replan,
                                ground_amsl_m=self.ground_amsl_m, settle_s=self.settle_s)
        put = self._events.put
        session = self.session
        publisher = ext.declare_advanced_publisher(
            session, self._key("path"),
            cache=ext.CacheConfig(max_samples=PATH_CACHE_SAMPLES),
            sample_miss_detection=ext.MissDetectionConfig(heartbeat=0.5, sporadic_heartbeat=None),
            publisher_detection=True,
        )
        mission_sub = ext.declare_advanced_subscriber(
            session, self._key("mission"),
            lambda s: put(("mission", s.payload.to_bytes())),
            history=ext.HistoryConfig(detect_late_publishers=True, max_samples=1),
            recovery=ext.RecoveryConfig(heartbeat=True, periodic_queries=None),
        )
        telemetry_sub = session.declare_subscriber(
            self._key("telemetry"), lambda s: put(("telemetry", s.payload.to_bytes())))
        status_q = session.declare_queryable(self._key("planner_status"),
                                             lambda q: put(("status", q)))
        token = session.liveliness().declare_token(
            keys.alive(self.fleet, PLANNER_ROLE, self.uav_id))
        with MapSubscriber(session, self.fleet, on_update=lambda st, _c: put(("map", st))):
            try:
                if ready is not None:
                    ready()
                while not stop.is_set():
                    self._step(publisher, timeout_s=0.2)
            finally:
                for declared in (token, status_q, telemetry_sub, mission_sub, publisher):
                    declared.undeclare()  # type: ignore[no-untyped-call]

    def _step(self, publisher: ext.AdvancedPublisher, timeout_s: float) -> None:
        try:
            first = self._events.get(timeout=timeout_s)
        except queue.Empty:
            assert self.core is not None
            self._publish(self.core.tick(), publisher)
            return
        batch = [first]
        while True:
            try:
                batch.append(self._events.get_nowait())
            except queue.Empty:
                break
        maps = [payload for what, payload in batch if what == "map"]
        for what, payload in batch:
            if what != "map":
                self._handle(what, payload, publisher)
        if maps:
            self._handle("map", maps[-1], publisher)
        assert self.core is not None
        self._publish(self.core.tick(), publisher)

    def _handle(self, what: str, payload: object, publisher: ext.AdvancedPublisher) -> None:
        core = self.core
        assert core is not None
        path: wire.Path | None = None
        try:
            if what == "mission":
                assert isinstance(payload, bytes)
                mission = wire.Mission.model_validate_json(payload)
                if mission.fleet != self.fleet or mission.uav_id != self.uav_id:
                    log.warning("ignoring a mission for %s/%s", mission.fleet, mission.uav_id)
                    return
                path = core.on_mission(mission)
            elif what == "telemetry":
                assert isinstance(payload, bytes)
                telemetry = wire.Telemetry.model_validate_json(payload)
                if telemetry.fleet != self.fleet or telemetry.uav_id != self.uav_id:
                    return
                path = core.on_telemetry(telemetry)
            elif what == "map":
                assert isinstance(payload, MapState)
                path = core.on_map(payload)
            elif what == "status":
                assert isinstance(payload, zenoh.Query)
                payload.reply(payload.key_expr, wire.to_json_bytes(core.status()))
        except ValidationError as error:
            log.warning("ignoring a malformed %s: %s", what, error.errors()[:1])
            return
        self._publish(path, publisher)

    def _publish(self, path: wire.Path | None, publisher: ext.AdvancedPublisher) -> None:
        if path is not None:
            publisher.put(wire.to_json_bytes(path))
            self.published += 1
            info = path.repair
            log.info("path %d for map %d: %s, %d legs (%d recomputed) in %.1f ms",
                     path.path_revision, path.map_revision,
                     "full plan" if info.full_plan else "repair", len(path.legs),
                     len(info.recomputed), info.compute_ms)


def wait_ready(node: PlannerNode, timeout_s: float) -> bool:
    """Poll until the node has its map frame (for in-process use)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if node.core is not None:
            return True
        time.sleep(0.05)
    return False
