"""The planner agent on the bus: wires a :class:`PlannerCore` to Zenoh.

Subscribes (all under ``fleet/<name>/``): the map (``MapSubscriber``: in revision order, a gap
or a miss re-reads the snapshot; a lost change is caught with the map heartbeat's revision),
``uav/<id>/mission`` (advanced subscriber with history, so a
restarted agent gets the current mission from the publisher's cache) and
``uav/<id>/telemetry`` (into a ring, see below), and ``map/heartbeat`` (on the bus thread:
the planner's own map lease, reported in its status as ``map_lease``; a path made while it is
expired is logged as such — the planner still plans on the map it has, the vehicle holds on
its own lease). Publishes
``uav/<id>/path`` on an advanced publisher (cache: a vehicle that starts late gets the latest
path). Answers ``uav/<id>/planner_status``; holds the
liveliness token ``alive/planner/<id>``.

One worker thread handles its inputs in batches and does nothing between inputs (it
blocks on its :class:`~fleet.contract.inbox.Inbox`; the only timed duty, a plan deferred while
waiting for the UAV's first telemetry, sets the wait's timeout). Map states that queue up while
a plan is being computed are coalesced (the latest wins; telemetry and missions are applied
first), so a burst of edits costs one repair; the map goes before the batch's intents, whose
re-plans are coalesced into one after the last of them (``_step``, issue 17).

Telemetry does not wake the worker (issue 17: at 5 Hz it was most of an idle planner's work):
its samples wait in a ring on the bus side (:data:`TELEMETRY_RING`, no Python callback), and
the worker applies every one of them, in order, first thing when it wakes for any input, or at
the latest every ``telemetry_drain_s``. The telemetry only records where the UAV is, except
while a plan waits for it (``PlannerCore.waits_for_telemetry``): then the worker looks every
:data:`TELEMETRY_POLL_S` (a deferred plan) or :data:`BLIND_POLL_S` (a plan made blind). So
every path, status reply and intent is made from every sample heard by the time the worker
handles its batch, in order: the same samples as when each one woke it, or newer ones
(within a batch, telemetry was already applied first).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable

import zenoh
from pydantic import ValidationError
from zenoh import ext

from agents.planner.core import PlannerCore
from agents.planner.separation import SeparationAgent, checked_points
from fleet.contract import keys
from fleet.contract import messages as wire
from fleet.contract.bus import (
    declare_topic_publisher,
    declare_topic_subscriber,
    json_encoding,
)
from fleet.contract.inbox import Inbox
from fleet.contract.lease import MapLease, hear_heartbeat
from fleet.contract.operating_area import AreaCheck
from fleet.contract.rejections import Rejections, validation_reason
from fleet.services.map_client import (
    MapClient,
    MapState,
    MapSubscriber,
)

log = logging.getLogger("agents.planner")
PLANNER_ROLE = "planner"
#: The telemetry ring's size: 51 s at 5 Hz, far longer than the worker leaves it undrained
#: (:data:`TELEMETRY_DRAIN_S`, or a plan being computed); the oldest sample goes first.
TELEMETRY_RING = 256
#: The longest the worker leaves telemetry in its ring while no other input comes.
TELEMETRY_DRAIN_S = 10.0
#: How often the worker looks at the ring while a deferred plan waits for the first sample
#: (at most the settle time, ``settle_s``).
TELEMETRY_POLL_S = 0.1
#: How often it looks while a plan made blind waits for a sample showing the UAV flying (it
#: may wait on the ground for long): one look per sample at the vehicles' 5 Hz, no more
#: wake-ups than the samples themselves made before.
BLIND_POLL_S = 0.2
DEFAULT_MINIMA = wire.SeparationMinima()
#: At most this many map states' arrival stamps wait for the worker (it pops them as it handles
#: them; a bound so a stalled worker cannot grow the dict)
MAP_HEARD_KEPT = 1024
#: The edit trace's logger: one INFO line per map state handled (``--log-level INFO``), with the
#: monotonic stamps of its stages, what its batch held and the repair's CPU time
trace_log = logging.getLogger("agents.planner.trace")


class PlannerNode:
    """One UAV's planner agent on an open session (which it does not own)."""

    def __init__(self, session: zenoh.Session, fleet: str, uav_id: str, *,
                 full_replan: bool = False, ground_amsl_m: float = 0.0,
                 settle_s: float = 1.0,
                 separation: wire.SeparationMinima | None = DEFAULT_MINIMA,
                 time_scale: float = 1.0,
                 telemetry_drain_s: float = TELEMETRY_DRAIN_S) -> None:
        self.session = session
        self.fleet = keys.check_chunk(fleet)
        self.uav_id = keys.check_chunk(uav_id)
        self.full_replan = full_replan
        self.ground_amsl_m = ground_amsl_m
        self.settle_s = settle_s
        self.core: PlannerCore | None = None
        self._inbox: Inbox[tuple[str, object]] = Inbox()
        self.published = 0
        self.area: AreaCheck | None = None
        self.rejections = Rejections(log)
        self.minima = separation  # None: no deconfliction (no intents published)
        self.time_scale = time_scale
        self.separation: SeparationAgent | None = None
        self._intent_pub: ext.AdvancedPublisher | None = None
        #: intent key -> the bytes of the intent kept for it (this UAV's: the one it published);
        #: written by the worker, read by the subscriber's callback (see ``_hear_intent``). One
        #: entry per UAV of the fleet whose intent was ever kept: bounded by the fleet's UAV
        #: ids (the ACL lets only the fleet's planners publish on ``uav/*/intent``)
        self._kept_intents: dict[str, bytes] = {}
        self.lease = MapLease()  # heard on the bus thread, applied on the worker: the lock
        #: taken by the map heartbeat's callback on Zenoh's own thread: every section under it
        #: is O(1) and makes no bus call (a long one would stall Zenoh's reception)
        self._lease_lock = threading.Lock()
        self.telemetry_drain_s = telemetry_drain_s
        self._telemetry: zenoh.Subscriber[zenoh.Handler[zenoh.Sample]] | None = None
        self._maps: MapSubscriber | None = None
        #: map revision -> monotonic time the map subscriber handed it over (its thread),
        #: popped by the worker when it handles that state (the edit trace, see ``_step``)
        self._map_heard: dict[int, float] = {}
        #: an intent of the batch being handled conflicts: one re-plan after its last intent
        self._replan_asked = False

    def _key(self, topic: str) -> str:
        return keys.uav(self.fleet, self.uav_id, topic)


    def serve(self, stop: threading.Event, ready: Callable[[], None] | None = None) -> None:
        area = MapClient(self.session, self.fleet).wait_for_area(stop)
        if area is None:
            return
        self.area = area
        self.core = PlannerCore(self.fleet, self.uav_id, area.frame, full_replan=self.full_replan,
                                ground_amsl_m=self.ground_amsl_m, settle_s=self.settle_s)
        put = self._inbox.put
        session = self.session
        publisher = declare_topic_publisher(session, keys.PATH, self.fleet, self.uav_id)
        declared: list[object] = []
        if self.minima is not None:
            self.separation = SeparationAgent(self.fleet, self.uav_id, area.frame, self.minima,
                                              time_scale=self.time_scale)
            declared = intent_declarations(session, self.fleet, self.uav_id,
                                           lambda key, raw: self._hear_intent(key, raw, put))
            self._intent_pub = declared[0]  # type: ignore[assignment]
        mission_sub = declare_topic_subscriber(
            session, keys.mission(self.fleet, self.uav_id),
            lambda s: put(("mission", (str(s.key_expr), s.payload.to_bytes()))))
        telemetry_sub = self._telemetry = session.declare_subscriber(
            self._key("telemetry"), zenoh.handlers.RingChannel(TELEMETRY_RING))
        status_q = session.declare_queryable(self._key("planner_status"),
                                             lambda q: put(("status", q)))
        # the map heartbeat also tells the map subscriber the service's revision: it catches a
        # lost map change with it, instead of the change stream's own heartbeats (2 Hz more)
        maps = self._maps = MapSubscriber(session, self.fleet, changes_heartbeat=False,
                                          on_update=self._hear_map)
        # off the worker, which stays idle, and on Zenoh's own thread (not indirect: no Python
        # thread woken twice a second to hand it over; the callback is short: a parse, the
        # lease lock's O(1) sections, a queue put)
        on_beat: zenoh.handlers.Callback[zenoh.Sample] = zenoh.handlers.Callback(
            lambda s: self._on_heartbeat(s.payload.to_bytes()), indirect=False)
        heartbeat_sub = session.declare_subscriber(keys.map_heartbeat(self.fleet), on_beat)
        token = session.liveliness().declare_token(
            keys.alive(self.fleet, PLANNER_ROLE, self.uav_id))
        with maps:
            # idle between messages: the worker blocks on its inbox; a stop request and the
            # one timed duty (a plan deferred until the UAV's telemetry settles) wake it
            try:
                if ready is not None:
                    ready()
                self._inbox.serve(stop, lambda batch: self._step(batch, publisher),
                                  self._timeout_s)
            finally:
                for d in (*declared, token, status_q, heartbeat_sub, telemetry_sub, mission_sub,
                          publisher):
                    d.undeclare()  # type: ignore[attr-defined]

    def _hear_map(self, state: MapState, _change: object) -> None:
        """The map subscriber's update (its own thread): stamped, then queued."""
        if len(self._map_heard) < MAP_HEARD_KEPT:
            self._map_heard[state.revision] = time.monotonic()
        self._inbox.put(("map", state))

    def _on_heartbeat(self, raw: bytes) -> None:
        with self._lease_lock:
            beat = hear_heartbeat(self.lease, raw, time.monotonic(), fleet=self.fleet,
                                  rejections=self.rejections, lease_s_fixed=False)
        if beat is not None and self._maps is not None:
            self._maps.heard(beat.revision, beat.digest)

    def lease_state(self) -> tuple[str | None, str]:
        """("fresh" | "expired" | None before any heartbeat, why it is not fresh)."""
        with self._lease_lock:
            now = time.monotonic()
            if self.lease.heard_revision < 0:
                return None, self.lease.reason(now)
            return ("fresh" if self.lease.fresh(now) else "expired"), self.lease.reason(now)

    def _timeout_s(self) -> float | None:
        """How long the worker may block: until a deferred plan falls due, or the telemetry
        is to be looked at (:data:`TELEMETRY_POLL_S` while a plan waits for it)."""
        core = self.core
        assert core is not None
        look = (self.telemetry_drain_s if not core.waits_for_telemetry()
                else TELEMETRY_POLL_S if core.next_tick_in_s() is not None else BLIND_POLL_S)
        due = core.next_tick_in_s()
        return look if due is None else min(due, look)

    def _step(self, batch: list[tuple[str, object]], publisher: ext.AdvancedPublisher) -> None:
        """One batch of inputs (none: a timed duty): the telemetry that came first, then the
        batch's missions and status queries, then its map states (coalesced: the latest),
        then its intents, their re-plans coalesced: one at the end if any asked for it.

        The map goes before the intents (issue 17: at 50 UAVs a change waited behind up to 166
        intents and the re-plans they made, seconds): the repaired path is deconflicted
        against the intents held so far and published at once; the intents queued with it are
        then all checked, and any conflict they bring is resolved by the one re-plan after
        them (the same re-plan each would have asked for, made from every intent at once)."""
        taken = time.monotonic()
        drained = self._drain_telemetry(publisher)
        maps = [payload for what, payload in batch if what == "map"]
        for what, payload in batch:
            if what not in ("map", "intent"):
                self._handle(what, payload, publisher)
        if maps:
            self._handle_map(maps, batch, taken, drained, publisher)
        self._replan_asked = False
        for what, payload in batch:
            if what == "intent":
                self._handle(what, payload, publisher)
        if self._replan_asked:
            self._replan_asked = False
            self._handle("replan", None, publisher)
        self._handle("tick", None, publisher)

    def _handle_map(self, maps: list[object], batch: list[tuple[str, object]], taken: float,
                    drained: int, publisher: ext.AdvancedPublisher) -> None:
        """The batch's latest map state, traced: when each coalesced state was heard, when its
        handling started, the repair finished and the path was published, what the batch held
        and the CPU time of the repair and of the deconfliction + put."""
        latest = maps[-1]
        assert isinstance(latest, MapState)
        heard = [(s.revision, self._map_heard.pop(s.revision, math.nan)) for s in maps
                 if isinstance(s, MapState)]
        marks: list[float] = []
        start, cpu0 = time.monotonic(), time.thread_time()
        path = self._handle("map", latest, publisher, marks)
        if not trace_log.isEnabledFor(logging.INFO):
            return
        end, cpu1 = time.monotonic(), time.thread_time()
        repaired, cpu_r = marks if marks else (end, cpu1)
        ahead = [what for what, _ in batch]
        trace_log.info(
            "map %d trace: heard %s; taken %.4f start %.4f repaired %.4f published %.4f; "
            "batch: %d telemetry, %d intents, %d missions, %d other, %d maps; "
            "repair %.2f ms CPU, deconfliction+put %.2f ms CPU; path %s",
            latest.revision, ",".join(f"{r}@{t:.4f}" for r, t in heard), taken, start,
            repaired, end, drained, ahead.count("intent"), ahead.count("mission"),
            len(ahead) - ahead.count("intent") - ahead.count("mission") - len(maps), len(maps),
            1e3 * (cpu_r - cpu0), 1e3 * (cpu1 - cpu_r),
            "-" if path is None else path.path_revision)

    def _drain_telemetry(self, publisher: ext.AdvancedPublisher) -> int:
        """Apply every telemetry sample in the ring, oldest first (at most a ring's worth, so
        a flood cannot hold the worker); how many."""
        ring = self._telemetry
        if ring is None:
            return 0
        for n in range(TELEMETRY_RING):
            try:
                sample = ring.try_recv()
            except Exception as error:  # the subscriber gone (stopping): nothing to apply
                self.rejections.failed("telemetry ring", "telemetry", error)
                return n
            if sample is None:
                return n
            self._handle("telemetry", (str(sample.key_expr), sample.payload.to_bytes()),
                         publisher)
        return TELEMETRY_RING

    def _handle(self, what: str, payload: object, publisher: ext.AdvancedPublisher,
                marks: list[float] | None = None) -> wire.Path | None:
        """One input; the one guard: whatever it raises is a logged, counted rejection. The
        path it published, if any; ``marks`` gets the monotonic time and the thread's CPU time
        between the input's handling and the publication."""
        sender = payload[0] if isinstance(payload, tuple) else what
        try:
            path = self._apply(what, payload)
        except Exception as error:  # a bug or an input nobody foresaw: drop it, keep serving
            self.rejections.failed(str(sender), what, error)
            return None
        if marks is not None:
            marks.extend((time.monotonic(), time.thread_time()))
        try:  # deconfliction and the puts: a failure there must not end the planner either
            return self._publish(path, publisher)
        except Exception as error:
            self.rejections.failed(str(sender), f"{what} (publishing its path)", error)
            return None

    def _apply(self, what: str, payload: object) -> wire.Path | None:
        core, area = self.core, self.area
        assert core is not None and area is not None
        if what == "tick":
            return core.tick()
        if what == "replan":  # asked for by the batch's intents (see ``_step``)
            return core.replan("separation")
        if what == "map":
            assert isinstance(payload, MapState)
            with self._lease_lock:
                self.lease.applied(payload.revision, payload.digest)
            return core.on_map(payload)
        if what == "intent":
            return self._on_intent(payload)
        if what == "status":
            assert isinstance(payload, zenoh.Query)
            lease, why = self.lease_state()
            status = core.status().model_copy(update={
                "map_lease": lease, "map_lease_reason": why,
                "rejected_inputs": self.rejections.count,
                "last_rejection": self.rejections.last,
                **(separation_status(self.separation) if self.separation else {})})
            payload.reply(self._key("planner_status"), wire.to_json_bytes(status),
                          encoding=json_encoding("planner_status"))
            return None
        assert isinstance(payload, tuple)
        sender, raw = payload
        model = wire.Mission if what == "mission" else wire.Telemetry
        try:
            message = model.model_validate_json(raw)
        except ValidationError as error:
            self.rejections.reject(sender, what, validation_reason(error))
            return None
        if message.fleet != self.fleet or message.uav_id != self.uav_id:
            self.rejections.reject(sender, what,
                                   f"for {message.fleet}/{message.uav_id}, not this UAV")
            return None
        problem = area.problem(message)
        if problem is not None:
            self.rejections.reject(sender, what, problem)
            return None
        if isinstance(message, wire.Mission):
            return core.on_mission(message)
        assert isinstance(message, wire.Telemetry)
        # one conversion per sample: the area check's (the frame keeps its last conversion,
        # so the core's point and the separation agent's are that one, not the series again)
        local = area.frame.to_local(*message.position)
        if self.separation is not None:
            self.separation.on_telemetry(message)
        return core.on_telemetry(message, local)

    def _hear_intent(self, key: str, raw: bytes,
                     put: Callable[[tuple[str, object]], None]) -> None:
        """The intent subscriber's callback (a Zenoh thread). Bytes identical to the intent
        kept for ``key`` are dropped unparsed: parsed, they would be the same valid intent at
        the same ``path_revision``, which the worker ignores (this UAV's own intent, heard
        back through the fleet-wide subscriber, likewise). Anything else goes to the worker."""
        if self._kept_intents.get(key) == raw:
            return
        put(("intent", (key, raw)))

    def _on_intent(self, payload: object) -> wire.Path | None:
        """Another UAV's intent: re-plan from here if it is above this UAV and conflicts."""
        assert isinstance(payload, tuple) and self.separation is not None
        sender, raw = payload
        try:
            intent = wire.Intent.model_validate_json(raw)
        except ValidationError as error:
            self.rejections.reject(sender, "intent", validation_reason(error))
            return None
        if sender != keys.intent(self.fleet, intent.uav_id):
            self.rejections.reject(sender, "intent", f"intent of {intent.uav_id} on {sender}")
            return None
        assert self.area is not None
        # the area check before a vertex is used, and the conversion, in one pass
        points, problem = checked_points(intent, self.area)
        if problem is not None:
            self.rejections.reject(sender, "intent", problem)
            return None
        same_frame = self.area.frame == self.separation.frame
        replan = self.separation.on_intent(intent, points if same_frame else None)
        held = self.separation.others.get(intent.uav_id)
        if held is not None and held[0] is intent:
            self._kept_intents[sender] = raw  # kept: its exact bytes again need no parsing
        if replan:  # made once, after the batch's last intent (``_step``)
            self._replan_asked = True
        return None

    def _publish(self, path: wire.Path | None,
                 publisher: ext.AdvancedPublisher) -> wire.Path | None:
        """Deconflict ``path`` (if any) and publish it with its intent; the path published."""
        if path is not None:
            intent = None
            core = self.core
            if self.separation is not None and core is not None and core.plan is not None \
                    and core.mission is not None:
                path, intent = self.separation.apply(path, core.plan, core.mission,
                                                     core.progress.flying)
            publisher.put(wire.to_json_bytes(path))
            if intent is not None and self._intent_pub is not None:
                data = wire.to_json_bytes(intent)
                self._kept_intents[keys.intent(self.fleet, self.uav_id)] = data  # its echo
                self._intent_pub.put(data)
            self.published += 1
            info = path.repair
            lease, why = self.lease_state()
            if lease == "expired":  # it says so: the path may miss zones it cannot know of
                log.warning("path %d planned on map %d with the map lease expired (%s)",
                            path.path_revision, path.map_revision, why)
            log.info("path %d for map %d: %s, %d legs (%d recomputed) in %.1f ms",
                     path.path_revision, path.map_revision,
                     "full plan" if info.full_plan else "repair", len(path.legs),
                     len(info.recomputed), info.compute_ms)
        return path


def intent_declarations(session: zenoh.Session, fleet: str, uav_id: str,
                        hear: Callable[[str, bytes], None]) -> list[object]:
    """This UAV's intent publisher (cache 1: a late planner gets it) and the subscriber to
    every intent of the fleet (with history), which hands ``hear`` each sample's key and
    bytes."""
    pub = declare_topic_publisher(session, keys.INTENT, fleet, uav_id)
    sub = declare_topic_subscriber(
        session, keys.intent_all(fleet), lambda s: hear(str(s.key_expr), s.payload.to_bytes()))
    return [pub, sub]


def separation_status(sep: SeparationAgent) -> dict[str, object]:
    st = sep.stats
    return {"conflicts_found": st.conflicts_found, "conflicts_resolved": dict(st.resolved),
            "conflicts_unresolved": st.unresolved, "last_resolution": st.last,
            "conformance": sep.conformance()}


def wait_ready(node: PlannerNode, timeout_s: float) -> bool:
    """Poll until the node has its map frame (for in-process use)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if node.core is not None:
            return True
        time.sleep(0.05)
    return False
