"""The map service: sole owner of a fleet's zone set.

One worker thread does everything that reads or changes the zone set: Zenoh callbacks only
enqueue queries, the edits in a queue of their own, taken first (at every wake, and again
between every ``_READ_CHUNK`` reads), so an operator's edit never waits behind the reads of a
fleet's agents (issue 17). For an edit it decodes, validates, commits to SQLite (fsynced),
publishes the :class:`MapChange` on the advanced publisher, then replies. Edits that queued up
meanwhile are committed together (group commit: one transaction, one fsync, each edit still
its own revision), then published and replied to in order. Between requests it
opens and closes validity windows at their times, each as a change of its own.

Every change carries the digest chain (:mod:`fleet.contract.map_digest`); the snapshot and the
status carry the digest of their revision. Edits come on ``map/edit`` (anonymous: an insecure
bus) or on ``map/edit/<operator>`` (:func:`fleet.contract.keys.map_edit_by`): on a secured
bus the router's ACL lets only that operator's credential query that key, so the key names the
authenticated operator, who is recorded with the edit in the journal (``fleet zones history``).

Bus surface (keys in :mod:`fleet.contract.keys`): edit, snapshot and status queryables, the
``map/changes`` advanced publisher (cache of the last ``cache_max_samples`` changes, sample-miss
detection with heartbeats, publisher detection for late joiners), a liveliness token, and the
map heartbeat (:class:`MapHeartbeat` on ``map/heartbeat`` every ``lease_heartbeat_s``: revision,
digest, the fleet's lease), which holders renew their map lease with (:mod:`fleet.contract.lease`).
A heartbeat is sent only from the worker, after every change it announces has been published.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable
from contextlib import ExitStack
from dataclasses import dataclass
from datetime import datetime, timedelta
from pathlib import Path

import zenoh
from zenoh import ext

from fleet.contract import keys, map_digest
from fleet.contract.bus import declare_message_publisher, json_encoding, reply_error
from fleet.contract.inbox import Inbox
from fleet.contract.lease import DEFAULT_HEARTBEAT_S, DEFAULT_LEASE_S
from fleet.contract.messages import (
    ChangeCause,
    EditReply,
    EditRequest,
    MapChange,
    MapHeartbeat,
    MapSnapshot,
    MapStatus,
    OperatingArea,
    Rejection,
    RejectionCode,
    Zone,
    to_json_bytes,
    utc_now,
)
from fleet.contract.rejections import Rejections
from fleet.services.zone_store import ZoneStore, apply_change
from fleet.services.zone_validation import (
    DEFAULT_MAX_REQUEST_BYTES,
    apply_request,
    decode_edit_request,
    request_digest,
    sniff_request_id,
)

log = logging.getLogger("fleet.map_service")


def _earliest(first: datetime | None, second: datetime | None) -> datetime | None:
    if first is None or second is None:
        return first or second
    return min(first, second)


Clock = Callable[[], datetime]
#: The zones (None: absent) and the active ids among the ids a change touches, before it.
_Saved = tuple[dict[str, Zone | None], set[str]]
_MAX_IDLE_WAIT_S = 0.25
_RETRY_AFTER_FAILURE = timedelta(seconds=1)
#: How many accepted request ids the service remembers to recognise retries (ordered dict).
_RETRY_WINDOW = 100_000
#: Most edit requests committed in one SQLite transaction (one fsync) when they queue up.
_GROUP_COMMIT_MAX = 64
#: Most queries the worker takes in one wake (edits, snapshot and status reads together): a
#: fleet starting sends hundreds of reads at once, and on a loaded machine each wake of the
#: worker waits for a CPU; one query per wake answered too few of them within their timeouts.
#: The heartbeat is sent when due between edit transactions and between read chunks, so a
#: wake of any length keeps the fleet's map lease (review10 S1).
_BATCH_MAX = 512
#: Reads (snapshot, status) answered between two looks at the edit queue: an edit that comes
#: while the worker answers a batch of reads waits for at most this many replies, not for
#: the whole batch nor for the reads queued before it (issue 17: at 100 UAVs an operator's
#: edit went unanswered for 5 s).
_READ_CHUNK = 32
#: An edit that waited longer than this for the worker, or a wake that took longer, is logged
#: as a warning (what the wake held and where its time went).
_SLOW_S = 1.0
#: The map heartbeat: a small message every holder's lease waits on, sent one priority above
#: the fleet's data (telemetry, intents, paths, the snapshot and the change history are all
#: ``DATA``). Zenoh queues each priority apart on every link (2 batches each by default), so at
#: 100 UAVs it no longer waits, or is dropped, behind 90 KB snapshot and history replies and
#: the telemetry of 100 vehicles (issue 17). The status and edit queries go at the same
#: priority (``map_client.CONTROL_PRIORITY``), and their replies with them; so do the map
#: changes, so that a heartbeat or status naming revision N never arrives before change N
#: (each priority is its own FIFO queue: at DATA the change could be seconds behind, and
#: every holder would read the snapshot; review8 #22).
_CONTROL_PRIORITY = zenoh.Priority.DATA_HIGH


@dataclass(frozen=True)
class MapServiceConfig:
    fleet: str
    area: OperatingArea
    db_path: Path
    max_request_bytes: int = DEFAULT_MAX_REQUEST_BYTES
    cache_max_samples: int = 1000
    heartbeat_s: float = 0.5
    #: the fleet's map lease (announced in heartbeats) and the map heartbeat period
    map_lease_s: float = DEFAULT_LEASE_S
    lease_heartbeat_s: float = DEFAULT_HEARTBEAT_S

    def __post_init__(self) -> None:
        if not 0 < self.lease_heartbeat_s <= self.map_lease_s / 3:
            raise ValueError(f"the map heartbeat period ({self.lease_heartbeat_s:g} s) must be "
                             f"positive and at most a third of the lease ({self.map_lease_s:g} s)")


class MapService:
    """The zone set in memory, mirrored by the store; changed only through :meth:`_stage`
    then :meth:`_commit_staged`, from the worker thread."""

    def __init__(self, config: MapServiceConfig, clock: Clock = utc_now) -> None:
        self.config = config
        self._clock = clock
        self._store = ZoneStore(config.db_path, config.fleet)
        state = self._store.load()
        self._zones: dict[str, Zone] = state.zones
        self._active: set[str] = set(state.active_ids)
        self._revision = state.revision  # == the store's, except while a group is staged
        self._digest = state.digest  # the digest chain at self._revision
        #: request id → revision of the last _RETRY_WINDOW accepted requests (safe retries)
        self._accepted_requests = self._store.request_revisions(_RETRY_WINDOW)
        self._request_digests = self._store.request_digests(self._accepted_requests)
        self.rejections = Rejections(log)
        self._started_at = clock()
        self._started_monotonic = time.monotonic()
        self._queries: Inbox[tuple[str, zenoh.Query]] = Inbox()
        #: edits (monotonic arrival, query): apart from the reads, taken first at every wake
        #: and between every _READ_CHUNK reads (a deque: appended by Zenoh's threads, popped
        #: by the worker; both atomic)
        self._edits: deque[tuple[float, zenoh.Query]] = deque()
        #: the monotonic arrival of each queued read, in queue order (the slow warning's)
        self._read_arrivals: deque[float] = deque()
        self._publisher: ext.AdvancedPublisher | None = None
        self._snapshot_cache: tuple[int, bytes] | None = None
        self._next_transition_at = self._next_transition()
        self._heartbeat_pub: zenoh.Publisher | None = None
        self._heartbeat_seq = 0
        self._next_heartbeat = 0.0  # monotonic

    @property
    def revision(self) -> int:
        return self._revision

    # --- the loop ---------------------------------------------------------------------

    def serve(self, session: zenoh.Session, stop: threading.Event,
              ready: Callable[[], None] | None = None) -> None:
        """Declare the bus surface and serve until ``stop`` is set."""
        fleet = self.config.fleet
        publisher = declare_message_publisher(
            session, keys.map_changes(fleet), "map_change",
            cache_samples=self.config.cache_max_samples, heartbeat_s=self.config.heartbeat_s,
            priority=_CONTROL_PRIORITY)  # in the heartbeat's queue: never overtaken by it
        with (
            publisher,
            session.declare_queryable(keys.map_edit(fleet), self._enqueue_edit),
            session.declare_queryable(keys.map_edit_any(fleet), self._enqueue_named_edit),
            session.declare_queryable(keys.map_snapshot(fleet), self._enqueue("snapshot")),
            session.declare_queryable(keys.map_status(fleet), self._enqueue("status")),
            session.liveliness().declare_token(keys.map_service_alive(fleet)),
            session.declare_publisher(keys.map_heartbeat(fleet),
                                      encoding=json_encoding("map_heartbeat"),
                                      priority=_CONTROL_PRIORITY,
                                      congestion_control=zenoh.CongestionControl.DROP
                                      ) as heartbeat_pub,
        ):
            self._publisher = publisher
            self._heartbeat_pub = heartbeat_pub
            self._apply_validity()  # windows that opened or closed while we were down
            self._send_heartbeat()
            if ready is not None:
                ready()
            # everything queued is taken in one wake: edits committed together (group commit,
            # up to _GROUP_COMMIT_MAX a transaction), then the reads answered
            self._queries.serve(stop, self._serve_one, self._wait_s, max_items=_BATCH_MAX)
            self._publisher = None
            self._heartbeat_pub = None
        self._store.close()

    def _enqueue(self, what: str) -> Callable[[zenoh.Query], None]:
        def callback(query: zenoh.Query) -> None:
            self._read_arrivals.append(time.monotonic())  # (the slow warning's read wait)
            self._queries.put((what, query))

        return callback

    def _enqueue_edit(self, query: zenoh.Query) -> None:
        """An edit: into the edit queue, and the worker woken (it takes the edits first)."""
        self._edits.append((time.monotonic(), query))
        self._queries.wake()

    def _enqueue_named_edit(self, query: zenoh.Query) -> None:
        """An edit on ``map/edit/<operator>``. A glob (``map/edit/**``) that might also meet
        the bare ``map/edit`` queryable is left to that one, so an edit is never taken twice."""
        if self._operator_of(str(query.key_expr)):
            self._enqueue_edit(query)

    def _wait_s(self) -> float:
        idle_s = min(_MAX_IDLE_WAIT_S, max(self._next_heartbeat - time.monotonic(), 0.0))
        if self._next_transition_at is None:
            return idle_s
        wait_s = (self._next_transition_at - self._clock()).total_seconds()
        return min(max(wait_s, 0.0), idle_s)

    def heartbeat(self) -> MapHeartbeat:
        """The heartbeat for the current (committed) revision."""
        return MapHeartbeat(fleet=self.config.fleet, revision=self._revision,
                            digest=self._digest, time=self._clock(), seq=self._heartbeat_seq,
                            period_s=self.config.lease_heartbeat_s,
                            lease_s=self.config.map_lease_s)

    def _send_heartbeat(self) -> None:
        self._next_heartbeat = time.monotonic() + self.config.lease_heartbeat_s
        if self._heartbeat_pub is None:
            return
        try:
            self._heartbeat_pub.put(to_json_bytes(self.heartbeat()))
            self._heartbeat_seq += 1
        except Exception as error:  # a bus hiccup must not stop the service
            log.warning("map heartbeat not sent: %s", error)

    def _serve_one(self, batch: list[tuple[str, zenoh.Query]]) -> None:
        """A batch of reads (none: an edit came, a validity window or the heartbeat fell due),
        every queued edit taken first."""
        started = time.monotonic()
        read_waited_s = 0.0
        for _ in batch:
            if not self._read_arrivals:
                break
            read_waited_s = max(read_waited_s, started - self._read_arrivals.popleft())
        self._apply_due_validity()
        edits, waited_s, edits_s = self._answer(batch)
        self._heartbeat_if_due()
        took_s = time.monotonic() - started
        if max(waited_s, read_waited_s, took_s) > _SLOW_S:
            log.warning("slow: %d edits (the longest waited %.0f ms for the worker, answered "
                        "in %.0f ms) and %d reads (the longest waited %.0f ms): %.0f ms in all",
                        edits, waited_s * 1e3, edits_s * 1e3, len(batch), read_waited_s * 1e3,
                        took_s * 1e3)

    def _answer_queued_edits(self) -> tuple[int, float]:
        """Every edit queued now, in arrival order (``_GROUP_COMMIT_MAX`` a transaction, at
        most ``_BATCH_MAX`` in all: the reads are not starved); (how many, the longest wait)."""
        count, waited_s = 0, 0.0
        while self._edits and count < _BATCH_MAX:
            group: list[zenoh.Query] = []
            while self._edits and len(group) < _GROUP_COMMIT_MAX:
                arrived, query = self._edits.popleft()
                waited_s = max(waited_s, time.monotonic() - arrived)
                group.append(query)
            self._guarded("edit", group, self._answer_edits)
            count += len(group)
            self._heartbeat_if_due()
        return count, waited_s

    def _heartbeat_if_due(self) -> None:
        """The heartbeat, if due: between the transactions and read chunks of a long wake too
        (it names the committed revision, right at any point; a wake of thousands of edits
        must not let the fleet's map lease lapse)."""
        if time.monotonic() >= self._next_heartbeat:
            self._send_heartbeat()

    def _answer(self, batch: list[tuple[str, zenoh.Query]]) -> tuple[int, float, float]:
        """The queued edits (and a batch's own, after them) in arrival order, then the batch's
        reads ``_READ_CHUNK`` at a time, each kind of a chunk from one serialisation, the
        edits queued meanwhile answered before each chunk (a read that came before an edit is
        answered with the state after it: the two were concurrent). (How many edits, the
        longest an edit waited, the seconds the first edits took.)"""
        started = time.monotonic()
        self._edits.extend((started, query) for what, query in batch if what == "edit")
        reads = [(what, query) for what, query in batch if what != "edit"]
        edits, waited_s = self._answer_queued_edits()
        edits_s = time.monotonic() - started
        for i in range(0, len(reads), _READ_CHUNK):
            if i:
                self._heartbeat_if_due()
                count, waited = self._answer_queued_edits()
                edits, waited_s = edits + count, max(waited_s, waited)
            chunk = reads[i:i + _READ_CHUNK]
            for what, answer in (("snapshot", self._answer_snapshot),
                                 ("status", self._answer_status)):
                kind_reads = [query for kind, query in chunk if kind == what]
                if kind_reads:
                    self._guarded(what, kind_reads, answer)
        return edits, waited_s, edits_s

    def _guarded(self, what: str, queries: list[zenoh.Query],
                 answer: Callable[[list[zenoh.Query]], None]) -> None:
        with ExitStack() as finalize:  # a query is finalised (its reply sent) on exit
            for query in queries:
                finalize.enter_context(query)
            try:
                answer(queries)
            except Exception as error:  # a bug: report it, count it, keep serving
                self.rejections.failed(keys.map_edit(self.config.fleet) if what == "edit"
                                       else what, f"{len(queries)} {what} queries", error)
                if what == "edit":  # nothing staged and uncommitted may stay in memory
                    self._reload()
                for query in queries:
                    reply_error(query, f"internal error: {error}")

    def _answer_edits(self, queries: list[zenoh.Query]) -> None:
        payloads = [q.payload.to_bytes() if q.payload is not None else b"" for q in queries]
        operators = [self._operator_of(str(q.key_expr)) for q in queries]
        replies = self.handle_edit_group(
            [decode_edit_request(payload, self.config.max_request_bytes) for payload in payloads],
            [sniff_request_id(payload) for payload in payloads],
            operators,
        )
        # Committed: each reply in its own try, so one that cannot be sent (its querier gone)
        # neither keeps the others from theirs nor has them told "internal error" (_guarded).
        for query, operator, reply in zip(queries, operators, replies, strict=True):
            try:
                # reply on the queryable's own key (a query's may glob)
                key = (keys.map_edit_by(self.config.fleet, operator) if operator
                       else keys.map_edit(self.config.fleet))
                query.reply(key, to_json_bytes(reply), encoding=json_encoding("edit_reply"))
            except Exception as error:
                log.warning("the reply to edit %r (revision %d, accepted %s) was not sent: %s",
                            reply.request_id, reply.revision, reply.accepted, error)

    def _operator_of(self, key_expr: str) -> str:
        """The operator an edit key names (``''``: the anonymous ``map/edit``)."""
        return keys.edit_operator(self.config.fleet, key_expr)

    def _answer_snapshot(self, queries: list[zenoh.Query]) -> None:
        self._reply_each(queries, keys.map_snapshot(self.config.fleet), self.snapshot_bytes(),
                         "map_snapshot")  # one serialisation per revision

    def _answer_status(self, queries: list[zenoh.Query]) -> None:
        self._reply_each(queries, keys.map_status(self.config.fleet),
                         to_json_bytes(self.status()), "map_status")  # one per batch

    @staticmethod
    def _reply_each(queries: list[zenoh.Query], key: str, body: bytes, kind: str) -> None:
        """The same reply to each query; one that cannot be sent (its querier gone) does not
        keep the others from theirs. (A reply travels at its query's priority, whatever the
        replier sets: the client picks it, ``map_client``.)"""
        for query in queries:
            try:
                query.reply(key, body, encoding=json_encoding(kind))
            except Exception as error:
                log.warning("a %s reply was not sent: %s", kind, error)

    # --- edits ------------------------------------------------------------------------

    def handle_edit_bytes(self, payload: bytes) -> EditReply:
        decoded = decode_edit_request(payload, self.config.max_request_bytes)
        return self.handle_edit_group([decoded])[0]

    def handle_edit(self, request: EditRequest) -> EditReply:
        return self.handle_edit_group([request])[0]

    def handle_edit_group(self, requests: list[EditRequest | Rejection],
                          request_ids: list[str] | None = None,
                          operators: list[str] | None = None) -> list[EditReply]:
        """Apply edit requests in order, each under its own revision, then commit them in one
        transaction (one fsync: group commit). Replies are valid only once this returns.
        ``operators[i]``: the authenticated operator behind request i (journal only).

        A request whose ``request_id`` was already accepted with the same operations (same
        digest) gets its original reply again; with other operations it is rejected as
        ``conflict``. ``request_ids`` names the requests that could not be decoded (sniffed
        from their bytes), so even a ``too_large`` reply carries its id.
        """
        durable_revision = self._revision
        staged: list[MapChange] = []
        digests: dict[str, str] = {}
        replies: list[EditReply] = []
        by_revision: dict[int, str] = {}
        for index, request in enumerate(requests):
            if isinstance(request, EditRequest):
                request_id, digest = request.request_id, request_digest(request)
            else:
                request_id, digest = (request_ids[index] if request_ids else ""), ""
            if request_id in self._accepted_requests and isinstance(request, EditRequest):
                known = self._request_digests.get(request_id)
                if known is None or known == digest:  # a retry: answer, do not re-apply
                    replies.append(EditReply(request_id=request_id, accepted=True,
                                             revision=self._accepted_requests[request_id]))
                    continue
                request = Rejection(
                    code=RejectionCode.CONFLICT,
                    message=f"request id {request_id!r} was accepted at revision "
                    f"{self._accepted_requests[request_id]} with other operations; "
                    "a new edit needs a new request id")
            undo_revision, undo_digest = self._revision, self._digest
            saved: _Saved | None = None  # what _stage changes, saved just before it
            try:
                outcome = (request if isinstance(request, Rejection)
                           else apply_request(self._zones, request, self.config.area))
                change = (None if isinstance(outcome, Rejection)
                          else self._edit_change(outcome, request_id))
                if change is not None:
                    saved = self._save_touched(change)
                    self._stage(change)
            except Exception as error:  # a bug on this request: it alone fails, in memory too
                log.exception("edit %r failed", request_id)
                if saved is not None:
                    self._restore(saved)
                self._revision, self._digest = undo_revision, undo_digest
                if self._accepted_requests.get(request_id) == undo_revision + 1:  # staged
                    del self._accepted_requests[request_id]
                outcome = Rejection(code=RejectionCode.INTERNAL,
                                    message=f"internal error: {error}; nothing changed")
                change = None
            if change is None:
                assert isinstance(outcome, Rejection)
                replies.append(EditReply(request_id=request_id, accepted=False,
                                         revision=self._revision, rejection=outcome))
                self.rejections.reject(f"{keys.map_edit(self.config.fleet)} "
                                       f"request {request_id!r}", "edit",
                                       f"{outcome.code}: {outcome.message}")
                continue
            if request_id:
                self._request_digests[request_id] = digests[request_id] = digest
            staged.append(change)
            if operators is not None and operators[index]:
                by_revision[change.revision] = operators[index]
                log.info("revision %d: edit by operator %s", change.revision, operators[index])
            replies.append(EditReply(request_id=request_id, accepted=True,
                                     revision=change.revision))
        if staged and not self._commit_staged(staged, digests, by_revision):
            failed = Rejection(code=RejectionCode.INTERNAL,
                               message="the commit failed; nothing changed")
            replies = [
                reply if reply.accepted and reply.revision <= durable_revision else
                reply.model_copy(update={"accepted": False, "revision": self._revision,
                                         "rejection": reply.rejection or failed})
                for reply in replies
            ]
        return replies

    def _edit_change(self, touched: dict[str, Zone | None], request_id: str) -> MapChange:
        revision = self._revision + 1
        now = self._clock()
        upserted = [zone.model_copy(update={"revision": revision})
                    for zone in touched.values() if zone is not None]
        removed = sorted(i for i, zone in touched.items() if zone is None and i in self._zones)
        active_now = {zone.id for zone in upserted if zone.is_active(now)}
        was_active = {zone.id for zone in upserted if zone.id in self._active}
        return map_digest.stamp(self._digest, MapChange(
            fleet=self.config.fleet, revision=revision, previous_revision=self._revision,
            committed_at=now, cause=ChangeCause.EDIT, request_id=request_id,
            upserted=upserted, removed=removed, activated=sorted(active_now - was_active),
            deactivated=sorted(was_active - active_now),
        ))

    def _save_touched(self, change: MapChange) -> _Saved:
        """The zones and activity of the ids ``change`` touches (the undo of :meth:`_stage`:
        proportional to the change, not to the zone set; review7 #21)."""
        ids = ({zone.id for zone in change.upserted} | set(change.removed)
               | set(change.activated) | set(change.deactivated))
        return {i: self._zones.get(i) for i in ids}, {i for i in ids if i in self._active}

    def _restore(self, saved: _Saved) -> None:
        zones, active = saved
        for zone_id, zone in zones.items():
            if zone is None:
                self._zones.pop(zone_id, None)
            else:
                self._zones[zone_id] = zone
        self._active.difference_update(zones)
        self._active.update(active)

    def _stage(self, change: MapChange) -> None:
        """Apply in memory only; :meth:`_commit_staged` makes it durable (or undoes it)."""
        apply_change(self._zones, self._active, change)
        self._revision = change.revision
        self._digest = change.digest
        if change.request_id:
            self._accepted_requests[change.request_id] = change.revision
            if len(self._accepted_requests) > _RETRY_WINDOW + _RETRY_WINDOW // 10:
                for request_id in list(self._accepted_requests)[: _RETRY_WINDOW // 10]:
                    del self._accepted_requests[request_id]

    def _commit_staged(self, changes: list[MapChange],
                       digests: dict[str, str] | None = None,
                       operators: dict[int, str] | None = None) -> bool:
        try:
            # durable (fsynced) before anyone hears of it
            self._store.commit_many(changes, digests, operators)
        except Exception:
            log.exception("commit of revisions %d..%d failed; reloading the store",
                          changes[0].revision, changes[-1].revision)
            self._reload()
            return False
        self._snapshot_cache = None
        # Durable from here: nothing below may turn the accepted replies into errors (review7
        # #20). A failure is logged; a change not published is a gap its subscribers fill from
        # the heartbeat and the snapshot.
        try:
            if any(change.cause is ChangeCause.VALIDITY for change in changes):
                self._next_transition_at = self._next_transition()
            else:
                upserted = [zone for change in changes for zone in change.upserted]
                self._next_transition_at = _earliest(self._next_transition_at,
                                                     self._next_transition(upserted))
        except Exception:
            log.exception("revisions %d..%d committed; their next validity time failed "
                          "(looked at again in %s)", changes[0].revision, changes[-1].revision,
                          _RETRY_AFTER_FAILURE)
            self._next_transition_at = self._clock() + _RETRY_AFTER_FAILURE
        if self._publisher is not None:
            for change in changes:
                try:
                    self._publisher.put(to_json_bytes(change))
                except Exception:
                    log.exception("revision %d committed but not published", change.revision)
        return True

    def _reload(self) -> None:
        state = self._store.load()
        self._zones, self._active = state.zones, set(state.active_ids)
        self._revision = state.revision
        self._digest = state.digest
        self._accepted_requests = self._store.request_revisions(_RETRY_WINDOW)
        self._request_digests = self._store.request_digests(self._accepted_requests)
        self._snapshot_cache = None
        self._next_transition_at = self._next_transition()

    # --- validity windows ---------------------------------------------------------------

    def _next_transition(self, zones: Iterable[Zone] | None = None) -> datetime | None:
        """The next validity start or end after now, over ``zones`` (default: all)."""
        now = self._clock()
        times = [
            moment
            for zone in (self._zones.values() if zones is None else zones)
            if zone.validity is not None
            and (moment := zone.validity.next_transition_after(now)) is not None
        ]
        return min(times, default=None)

    def _apply_due_validity(self) -> None:
        due = self._next_transition_at
        if due is not None and due <= self._clock():
            self._apply_validity()

    def _apply_validity(self) -> None:
        now = self._clock()
        should = {zone_id for zone_id, zone in self._zones.items() if zone.is_active(now)}
        if should == self._active:
            self._next_transition_at = self._next_transition()
            return
        change = map_digest.stamp(self._digest, MapChange(
            fleet=self.config.fleet, revision=self.revision + 1,
            previous_revision=self.revision, committed_at=now, cause=ChangeCause.VALIDITY,
            activated=sorted(should - self._active), deactivated=sorted(self._active - should),
        ))
        self._stage(change)
        if not self._commit_staged([change]):
            self._next_transition_at = now + _RETRY_AFTER_FAILURE  # do not spin on a bad disk

    # --- reads --------------------------------------------------------------------------

    def snapshot(self) -> MapSnapshot:
        return MapSnapshot(
            fleet=self.config.fleet, revision=self.revision,
            zones=sorted(self._zones.values(), key=lambda zone: zone.id),
            active_zone_ids=sorted(self._active), digest=self._digest,
        )

    def snapshot_bytes(self) -> bytes:
        if self._snapshot_cache is None or self._snapshot_cache[0] != self.revision:
            self._snapshot_cache = (self.revision, to_json_bytes(self.snapshot()))
        return self._snapshot_cache[1]

    def status(self) -> MapStatus:
        return MapStatus(
            fleet=self.config.fleet, revision=self.revision, zone_count=len(self._zones),
            active_zone_count=len(self._active),
            uptime_s=time.monotonic() - self._started_monotonic, started_at=self._started_at,
            area=self.config.area, max_request_bytes=self.config.max_request_bytes,
            rejected_inputs=self.rejections.count, last_rejection=self.rejections.last,
            digest=self._digest,
        )
