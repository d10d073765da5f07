"""The coordinator on the bus: :class:`CoordinatorNode` wires a
:class:`~fleet.services.coordinator.CoordinatorCore` to Zenoh (see that module's docstring for
the keys and the re-allocation rules).

One worker loop handles every input in arrival order, each behind one guard (a failing input
is a logged, counted rejection); it saves the state (``--state-db``) before it publishes any
mission, and resumes from it on start.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Any

import zenoh
from pydantic import ValidationError
from zenoh import ext

from fleet.contract import keys
from fleet.contract import messages as wire
from fleet.contract.bus import (
    declare_message_publisher,
    declare_topic_publisher,
    json_encoding,
    reply_error,
)
from fleet.contract.inbox import Inbox
from fleet.contract.operating_area import AreaCheck
from fleet.contract.rejections import Rejections, validation_reason
from fleet.services.allocation import SearchLimits
from fleet.services.coordinator import (
    DEFAULT_LOST_AFTER_S,
    DEFAULT_UNREACHABLE_MAX_S,
    CoordinatorCore,
)
from fleet.services.coordinator_store import CoordinatorStore
from fleet.services.map_client import MapClient, MapSubscriber
from fleet.vehicle.rules import VEHICLE_ROLE

log = logging.getLogger("fleet.coordinator")


def _enqueue(put: Callable[[tuple[str, Any]], None], topic: str
             ) -> Callable[[zenoh.Sample], None]:
    def on_sample(sample: zenoh.Sample) -> None:
        put((topic, (str(sample.key_expr), sample.payload.to_bytes())))

    return on_sample


class CoordinatorNode:
    """The coordinator on an open session (which it does not own)."""

    def __init__(self, session: zenoh.Session, fleet: str, *,
                 limits: SearchLimits | None = None,
                 lost_after_s: float = DEFAULT_LOST_AFTER_S,
                 unreachable_max_s: float = DEFAULT_UNREACHABLE_MAX_S,
                 store: CoordinatorStore | None = None) -> None:
        self.session = session
        self.store = store
        self._saved: tuple[int, int, int] | None = None
        self._saved_at = 0.0
        self.fleet = keys.check_chunk(fleet)
        self.limits = limits
        self.lost_after_s = lost_after_s
        self.unreachable_max_s = unreachable_max_s
        self.core: CoordinatorCore | None = None
        self._inbox: Inbox[tuple[str, Any]] = Inbox()
        self._mission_pubs: dict[str, ext.AdvancedPublisher] = {}
        self._published_revision = 0
        self.area: AreaCheck | None = None
        self.rejections = Rejections(log)


    def serve(self, stop: threading.Event, ready: Callable[[], None] | None = None) -> None:
        area = MapClient(self.session, self.fleet).wait_for_area(stop)
        if area is None:
            return
        self.area = area
        self.core = CoordinatorCore(self.fleet, area.frame, limits=self.limits)
        saved = self.store.load() if self.store is not None else None
        if saved is not None:
            self.core.restore(saved, time.monotonic())
            self._saved = self.core.fingerprint()
            log.warning("resumed from %s: mission %s, allocation %d, %d targets visited",
                        self.store.path if self.store else "", saved["mission"] and
                        saved["mission"]["mission_id"], self.core.revision,
                        len(self.core.done))
        put = self._inbox.put
        s = self.session
        declared: list[Any] = [
            s.declare_queryable(keys.coordinator_submit(self.fleet), lambda q: put(("submit", q))),
            s.declare_queryable(keys.coordinator_status(self.fleet), lambda q: put(("status", q))),
        ]
        for topic in ("telemetry", "progress", "path"):
            declared.append(s.declare_subscriber(keys.every_uav(self.fleet, topic),
                                                 _enqueue(put, topic)))
        declared.append(s.liveliness().declare_subscriber(
            keys.alive_all(self.fleet, VEHICLE_ROLE),
            lambda sample: put(("alive", (str(sample.key_expr).rsplit("/", 1)[-1],
                                          sample.kind == zenoh.SampleKind.PUT))),
            history=True))
        self._status_pub = declare_message_publisher(
            s, keys.coordinator_allocation(self.fleet), "coordinator_status")
        declared.append(self._status_pub)
        declared.append(s.liveliness().declare_token(
            keys.alive(self.fleet, keys.COORDINATOR_ROLE)))
        if saved is not None:
            self._republish()
        try:
            with MapSubscriber(s, self.fleet, on_update=lambda st, _c: put(("map", st))):
                if ready is not None:
                    ready()
                # a batch of inputs, or none in 0.2 s: then check for lost UAVs
                self._inbox.serve(stop, self._step, lambda: 0.2)
        finally:
            for d in reversed(declared):
                d.undeclare()
            for pub in self._mission_pubs.values():
                pub.undeclare()  # type: ignore[no-untyped-call]

    def _step(self, batch: list[tuple[str, Any]]) -> None:
        core = self.core
        assert core is not None
        replies: list[tuple[zenoh.Query, bytes, str]] = []  # query, body, message kind
        for what, payload in batch:
            sender = (payload[0] if isinstance(payload, tuple)
                      and what != "alive" else what)
            try:  # the one guard per input: whatever it raises is a counted rejection
                self._handle(what, payload, replies)
            except Exception as error:
                self.rejections.failed(str(sender), what, error)
                self._answer_failed(what, payload, error, replies)
        core.check_lost(time.monotonic(), self.lost_after_s, self.unreachable_max_s)
        try:
            missions = core.reallocate()
        except Exception as error:  # a bug: keep the last allocation, keep serving
            self.rejections.failed("coordinator", "re-allocation", error)
            missions = []
        self._save()  # durable before any UAV hears of it
        self._publish(missions)
        for query, body, kind in replies:  # answered once the allocation is published
            own_key = (keys.coordinator_status(self.fleet) if kind == "coordinator_status"
                       else keys.coordinator_submit(self.fleet))  # a query may glob
            try:
                query.reply(own_key, body, encoding=json_encoding(kind))
            except Exception as error:  # e.g. the querier gave up: the others still answered
                log.warning("could not answer a %s query: %s", kind, error)

    def _answer_failed(self, what: str, payload: Any, error: Exception,
                       replies: list[tuple[zenoh.Query, bytes, str]]) -> None:
        """A query whose handling raised still gets an answer, never silence: a submit is
        rejected with the error (the operator's tool does not wait for its timeout), a status
        query gets an error reply."""
        if what not in ("submit", "status") or any(q is payload for q, _b, _k in replies):
            return
        text = f"internal error {type(error).__name__}: {error}"
        if what == "status":
            try:
                reply_error(payload, text)
            except Exception as failure:
                log.warning("could not answer a status query: %s", failure)
            return
        core = self.core
        reply = wire.FleetMissionReply(
            accepted=False, revision=core.revision if core is not None else 0,
            message=(f"{text} (not accepted; `fleet mission status` shows the mission "
                     "the coordinator holds)")[:4096])
        replies.append((payload, wire.to_json_bytes(reply), "fleet_mission_reply"))

    def status(self) -> wire.CoordinatorStatus:
        assert self.core is not None
        return self.core.status().model_copy(update={
            "rejected_inputs": self.rejections.count, "last_rejection": self.rejections.last})

    def _handle(self, what: str, payload: Any,
                replies: list[tuple[zenoh.Query, bytes, str]]) -> None:
        core, area = self.core, self.area
        assert core is not None and area is not None
        if what == "map":
            core.on_map(payload)
        elif what in ("telemetry", "progress", "path"):
            sender, raw = payload
            models: dict[str, type[wire.Telemetry] | type[wire.Progress] | type[wire.Path]] = {
                "telemetry": wire.Telemetry, "progress": wire.Progress, "path": wire.Path}
            try:
                message = models[what].model_validate_json(raw)
            except ValidationError as error:
                self.rejections.reject(sender, what, validation_reason(error))
                return
            problem = area.problem(message)
            if problem is not None:
                self.rejections.reject(sender, what, problem)
                return
            if isinstance(message, wire.Telemetry):
                core.on_telemetry(message)
            elif isinstance(message, wire.Progress):
                core.on_progress(message)
            else:
                core.on_path(message)
        elif what == "alive":
            uav_id, alive = payload
            core.on_alive(uav_id, alive, time.monotonic())
            if not alive:
                log.warning("vehicle %s: liveliness gone", uav_id)
        elif what == "status":
            replies.append((payload, wire.to_json_bytes(self.status()), "coordinator_status"))
        elif what == "submit":
            query: zenoh.Query = payload
            raw = query.payload.to_bytes() if query.payload is not None else b""
            try:
                fm = wire.FleetMission.model_validate_json(raw)
            except ValidationError as error:
                reply = wire.FleetMissionReply(accepted=False,
                                               message=validation_reason(error)[:4096])
            else:
                problem = area.problem(fm)
                reply = core.submit(fm) if problem is None else wire.FleetMissionReply(
                    mission_id=fm.mission_id, accepted=False, revision=core.revision,
                    message=problem[:4096])
            if not reply.accepted:
                self.rejections.reject(str(query.key_expr), "fleet mission", reply.message)
            log.info("fleet mission %s: %s %s", reply.mission_id,
                     "accepted" if reply.accepted else "rejected", reply.message)
            replies.append((query, wire.to_json_bytes(reply), "fleet_mission_reply"))

    def _save(self, period_s: float = 2.0) -> None:
        """Save the state if a restart would lose something (an allocation, a visit), and
        every ``period_s`` while a mission runs (distance flown, positions)."""
        core = self.core
        if self.store is None or core is None or core.mission is None:
            return
        now = time.monotonic()
        if core.fingerprint() == self._saved and now - self._saved_at < period_s:
            return
        self.store.save(core.to_state(), core.revision)
        self._saved, self._saved_at = core.fingerprint(), now

    def _republish(self) -> None:
        """After a restart: the saved missions again, unchanged (same revisions), so a planner
        that restarts later still finds its mission in the publishers' caches."""
        core = self.core
        assert core is not None
        self._published_revision = core.revision - 1
        self._publish(list(core.last_missions.values()))

    def _publish(self, missions: list[wire.Mission]) -> None:
        core = self.core
        assert core is not None
        if core.revision == self._published_revision:
            return
        self._published_revision = core.revision
        for m in missions:
            pub = self._mission_pubs.get(m.uav_id)
            if pub is None:
                pub = declare_topic_publisher(self.session, keys.MISSION, self.fleet, m.uav_id)
                self._mission_pubs[m.uav_id] = pub
            pub.put(wire.to_json_bytes(m))
        status = self.status()
        self._status_pub.put(wire.to_json_bytes(status))
        log.info("allocation %d (%s), %.0f ms (%d targets moved, search budget %s): %s; "
                 "unassigned: %s", status.revision, status.cause, status.solve_ms, core.moved,
                 "none" if core.budget_s is None else f"{core.budget_s:.2f} s",
                 "; ".join(f"{u.uav_id} [{u.state}] {' '.join(u.targets) or '-'}"
                           f" (done {len(u.done)})" for u in status.uavs),
                 ", ".join(f"{t.id} ({t.reason})" for t in status.unassigned) or "none")
