"""Talking to the map service: :class:`MapClient` (requests) and :class:`MapSubscriber` (changes).

Both take an open Zenoh session and a fleet name; neither owns the session.

:class:`MapSubscriber` guarantees, for any number of lost, late or duplicated samples:

1. its :attr:`~MapSubscriber.state` is always the service's zone set at *some* committed
   revision, never a mix of two revisions;
2. the revision never goes backwards (unless the service itself was reset, see below);
3. changes are applied strictly in order (``previous_revision == state.revision``); on a gap,
   a Zenoh sample-miss notice, or a (re)appearing map service, it re-reads the snapshot and
   then applies the buffered changes that follow it;
3a. a resync first asks the service's status (a small reply): when the changes heard (a late
   joiner's history from the advanced publisher's cache) lead from the held state, or from the
   empty map at revision 0, to the status's revision and digest, they are applied and the
   snapshot is not read (``catch_up_count``); otherwise the snapshot is read
   (``snapshot_count``);
3b. when no change arrived for ``audit_period_s``, it asks the service's status and, if the
   service is ahead, gives the change stream ``AUDIT_GRACE_S`` to deliver the missing changes
   (a change committed just before the status answer is usually still in flight) before it
   re-reads the snapshot, so even a lost *last* change is caught within that period, and a
   change in flight is applied as itself, never replaced by a snapshot;
4. ``on_update(state, change)`` is called from one thread, once per applied change
   (``change`` set) or per snapshot re-read (``change is None``), in revision order.

5. every applied change *chains* (:mod:`fleet.contract.map_digest`): its digest is the hash
   of the held state's digest and the change itself. A change that does not chain, or a
   *different* change (other digest) at a revision already applied, is discarded (counted in
   :attr:`~MapSubscriber.rejected_count`) and the snapshot is re-read; the audit (3b) compares
   the service's digest with the held one, not only the revisions. So a forged change, even
   one that got past the ACL, leaves the subscriber in sync with the real service.

If the service answers a snapshot with a *lower* revision than the subscriber holds (its
database was replaced), the subscriber adopts it: the service is the only source of truth.

``changes_heartbeat=False`` (a holder that hears the map heartbeat anyway, e.g. the planner,
issue 17): the change stream's own heartbeats are not subscribed to (no Zenoh recovery from
the publisher's cache); the holder hands every map heartbeat's revision and digest to
:meth:`MapSubscriber.heard` instead, checked as the audit (3b) checks the status. The service
sends a heartbeat only after every change it covers was published, so a lost change, even
the last one, is caught at the next heartbeat, then re-read after ``AUDIT_GRACE_S`` at most:
within a heartbeat period (0.5 s) + 1 s + the snapshot's round trip.
"""

from __future__ import annotations

import logging
import queue
import random
import threading
import time
import uuid
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType, TracebackType

import zenoh
from pydantic import ValidationError
from zenoh import ext

from fleet.contract import keys, map_digest
from fleet.contract.bus import json_encoding
from fleet.contract.errors import NoAnswerError
from fleet.contract.geodesy import GeodesyError, LocalFrame
from fleet.contract.messages import (
    AddOp,
    EditOp,
    EditReply,
    EditRequest,
    MapChange,
    MapSnapshot,
    MapStatus,
    RemoveOp,
    ReplaceOp,
    Zone,
    to_json_bytes,
)
from fleet.contract.operating_area import AreaCheck
from fleet.services.zone_store import apply_change

log = logging.getLogger("fleet.map_client")
DEFAULT_TIMEOUT_S = 5.0
_RETRY_PAUSE_S = 0.1
#: Status and edit queries (and so their replies: a reply travels at its query's priority) go
#: one priority above the fleet's data, in their own Zenoh queue on every link: at 100 UAVs they
#: waited behind 90 KB snapshot / history replies and the telemetry of 100 vehicles, all at
#: ``DATA``, and timed out (issue 17). The bulky snapshot stays at ``DATA``.
CONTROL_PRIORITY = zenoh.Priority.DATA_HIGH


class MapServiceUnreachable(NoAnswerError, RuntimeError):
    """No map service answered in time (is it running, on this fleet and router?)."""


class MapServiceError(NoAnswerError, RuntimeError):
    """The map service answered with an error instead of a reply message."""


class MapServiceTimeout(MapServiceError):
    """Zenoh's own "Timeout" reply: the query was routed, no answer came within its timeout
    (a subclass of :class:`MapServiceError`, which is what it was raised as before)."""


class Backoff:
    """How a client waits between tries of a query that failed (a fleet of agents starting).

    The pause starts at ``first_s`` and doubles with each failure up to ``cap_s``; each pause
    is drawn uniformly from [half, all] of it (jitter), so hundreds of agents that failed
    together do not ask again together. After a :class:`MapServiceTimeout` the query's timeout
    doubles too, up to ``max_factor`` times ``timeout_s``: a slow service's answer in flight is
    waited for instead of being asked for again (the service answers every query it got, also
    those whose querier gave up). :meth:`reset` after a success. ``rng``: for tests.
    """

    def __init__(self, timeout_s: float, first_s: float = 0.2, cap_s: float = 2.0,
                 max_factor: float = 4.0, rng: random.Random | None = None) -> None:
        self.base_timeout_s = timeout_s
        self.first_s = first_s
        self.cap_s = cap_s
        self.max_factor = max_factor
        self._rng = rng or random.Random()
        self.pauses: list[float] = []  # drawn so far (reports and tests)
        self.reset()

    def reset(self) -> None:
        self.timeout_s = self.base_timeout_s
        self._pause_s = self.first_s

    def failed(self, error: BaseException) -> float:
        """The pause before the next try (seconds); grows the timeout after a timeout."""
        if isinstance(error, MapServiceTimeout):
            self.timeout_s = min(2.0 * self.timeout_s, self.max_factor * self.base_timeout_s)
        pause = self._rng.uniform(0.5, 1.0) * self._pause_s
        self._pause_s = min(2.0 * self._pause_s, self.cap_s)
        self.pauses.append(pause)
        return pause


class MapClient:
    """Requests to a fleet's map service.

    Every edit carries a request id (random unless given). With ``retry_s > 0`` an edit that
    got no answer is sent again, same id, until ``retry_s`` has passed: the service applies it
    at most once and answers a retry of an accepted edit with the original revision. With
    ``retry_s == 0`` (the default) :class:`MapServiceUnreachable` means the outcome is unknown;
    sending the same request id again later resolves it.
    """

    def __init__(self, session: zenoh.Session, fleet: str,
                 timeout_s: float = DEFAULT_TIMEOUT_S, retry_s: float = 0.0,
                 operator: str = "") -> None:
        self.session = session
        self.fleet = keys.check_chunk(fleet)
        self.timeout_s = timeout_s
        self.retry_s = retry_s
        #: edits go to ``map/edit/<operator>`` (the operator's own key on a secured bus)
        self.operator = keys.check_chunk(operator) if operator else ""

    @property
    def edit_key(self) -> str:
        return (keys.map_edit_by(self.fleet, self.operator) if self.operator
                else keys.map_edit(self.fleet))

    def _query(self, key: str, payload: bytes | None = None,
               timeout_s: float | None = None) -> bytes:
        """Ask ``key``; a payload is always an edit request, sent with that JSON encoding."""
        timeout_s = self.timeout_s if timeout_s is None else timeout_s
        priority = zenoh.Priority.DATA if key.endswith("/snapshot") else CONTROL_PRIORITY
        if payload is None:
            replies = self.session.get(key, timeout=timeout_s, priority=priority)
        else:
            replies = self.session.get(key, payload=payload, timeout=timeout_s,
                                       encoding=json_encoding("edit_request"),
                                       priority=priority)
        for reply in replies:
            if reply.ok is not None:
                return reply.ok.payload.to_bytes()
            if reply.err is not None:
                text = reply.err.payload.to_string()
                if text == "Timeout":  # Zenoh's, not the service's
                    raise MapServiceTimeout(
                        f"no answer on {key} within {timeout_s:g} s (Zenoh: Timeout)")
                raise MapServiceError(text)
        # No reply and no timeout: nothing on the bus took the query (no map service, or this
        # session has not yet heard of its queryable)
        raise MapServiceUnreachable(
            f"no map service answered on {key} within {timeout_s:g} s"
        )

    def send_raw(self, payload: bytes) -> EditReply:
        """Send raw bytes as an edit request (tools and tests of bad input)."""
        return EditReply.model_validate_json(self._query(self.edit_key, payload))

    def edit(self, ops: Sequence[EditOp], request_id: str | None = None) -> EditReply:
        request = EditRequest(request_id=request_id or uuid.uuid4().hex, ops=list(ops))
        payload = to_json_bytes(request)
        deadline = time.monotonic() + self.retry_s
        while True:
            try:
                return self.send_raw(payload)
            except MapServiceUnreachable:
                if time.monotonic() >= deadline:
                    raise
                time.sleep(min(_RETRY_PAUSE_S, max(0.0, deadline - time.monotonic())))

    def add(self, zone: Zone) -> EditReply:
        return self.edit([AddOp(zone=zone)])

    def replace(self, zone: Zone) -> EditReply:
        return self.edit([ReplaceOp(zone=zone)])

    def remove(self, zone_id: str) -> EditReply:
        return self.edit([RemoveOp(zone_id=zone_id)])

    def batch(self, ops: Sequence[EditOp]) -> EditReply:
        """All ``ops`` atomically under one new revision, or none of them."""
        return self.edit(ops)

    def snapshot(self, timeout_s: float | None = None) -> MapSnapshot:
        return MapSnapshot.model_validate_json(
            self._query(keys.map_snapshot(self.fleet), timeout_s=timeout_s))

    def status(self, timeout_s: float | None = None) -> MapStatus:
        return MapStatus.model_validate_json(
            self._query(keys.map_status(self.fleet), timeout_s=timeout_s))

    def answers(self) -> bool:
        """Whether the map service answers a status query now."""
        try:
            self.status()
        except (MapServiceUnreachable, MapServiceError, ValidationError):
            return False
        return True

    def frame(self) -> LocalFrame:
        """The fleet's local frame (about the origin the service reports); raises if it does
        not answer."""
        return LocalFrame.at(self.status().area.origin)

    def wait_for_frame(self, stop: threading.Event, poll_s: float = 0.2) -> LocalFrame | None:
        """Poll until the service answers with the fleet origin; None if ``stop`` is set."""
        check = self.wait_for_area(stop, poll_s)
        return None if check is None else check.frame

    def wait_for_area(self, stop: threading.Event, poll_s: float = 0.2,
                      backoff: Backoff | None = None) -> AreaCheck | None:
        """Ask until the service answers with the operating area (origin, radius): the
        check every role applies to its inputs; None if ``stop`` is set. Between tries it
        backs off (:class:`Backoff`: from ``poll_s``, jittered, the timeout growing after a
        timeout): at 100 UAVs, 200 agents asking every 0.2 s kept the router and the map
        service busy with queries whose askers had already given up."""
        retry = backoff or Backoff(self.timeout_s, first_s=poll_s)
        while not stop.is_set():
            try:
                return AreaCheck(self.status(retry.timeout_s).area)
            except (MapServiceUnreachable, MapServiceError, ValidationError,
                    GeodesyError) as error:
                pause = retry.failed(error)
                log.info("waiting for the map service: %s (again in %.2f s)", error, pause)
                stop.wait(pause)
        return None

    def is_alive(self) -> bool:
        """Whether the map service's liveliness token is on the bus."""
        replies = self.session.liveliness().get(
            keys.map_service_alive(self.fleet), timeout=self.timeout_s
        )
        return any(reply.ok is not None for reply in replies)


@dataclass(frozen=True)
class MapState:
    """The zone set at one map revision (read-only). ``revision == -1``: not yet known."""

    revision: int = -1
    zones: Mapping[str, Zone] = field(default_factory=dict)
    active_zone_ids: frozenset[str] = frozenset()
    digest: str = ""  # the digest chain at ``revision`` ("" while not yet known)

    def active_zones(self) -> list[Zone]:
        return [self.zones[zone_id] for zone_id in sorted(self.active_zone_ids)]

    @classmethod
    def from_snapshot(cls, snapshot: MapSnapshot) -> MapState:
        return cls(snapshot.revision, MappingProxyType({z.id: z for z in snapshot.zones}),
                   frozenset(snapshot.active_zone_ids), snapshot.digest)


UpdateCallback = Callable[[MapState, MapChange | None], None]
_RESYNC_RETRY_S = 0.5
#: How many applied (revision → digest) pairs a subscriber keeps to spot a conflicting change.
_DIGESTS_KEPT = 1000
DEFAULT_AUDIT_PERIOD_S = 5.0
#: How long an audit that found the service ahead waits for the changes in flight.
AUDIT_GRACE_S = 1.0


class MapSubscriber:
    """Follows a fleet's zone set, in revision order, from any moment (see module docstring).

    Use as a context manager. ``fault_drop`` is a test switch: changes for which it returns
    True are discarded on arrival, as if the network had lost them.
    """

    def __init__(self, session: zenoh.Session, fleet: str, *,
                 on_update: UpdateCallback | None = None,
                 timeout_s: float = DEFAULT_TIMEOUT_S,
                 audit_period_s: float = DEFAULT_AUDIT_PERIOD_S,
                 fault_drop: Callable[[MapChange], bool] | None = None,
                 changes_heartbeat: bool = True) -> None:
        self._session = session
        self.fleet = keys.check_chunk(fleet)
        self._client = MapClient(session, fleet, timeout_s)
        #: pauses between failed snapshot reads (a change event still wakes the worker)
        self._resync_backoff = Backoff(timeout_s, first_s=_RESYNC_RETRY_S)
        #: monotonic time before which no resync is tried (the back-off's pause): events still
        #: wake the worker and are handled meanwhile, but do not bring the next try forward
        self._resync_due_at = 0.0
        self._history_waited = False  # the first resync waits for a joiner's history
        self._on_update = on_update
        self._fault_drop = fault_drop
        self._audit_period_s = audit_period_s
        self._changes_heartbeat = changes_heartbeat
        self._checking = False  # an audit is waiting for changes in flight
        self._events: queue.Queue[tuple[str, bytes]] = queue.Queue()
        self._state = MapState()
        self._cond = threading.Condition()
        self._buffer: dict[int, MapChange] = {}
        self._needs_resync = True
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="map-subscriber", daemon=True)
        self._declared: list[object] = []
        self._applied: dict[int, str] = {}  # revision → digest of what was applied there
        self.resync_count = 0  # snapshot re-reads and catch-ups (:meth:`_catch_up`)
        self.catch_up_count = 0  # resyncs from the changes heard, without the snapshot
        self.snapshot_count = 0
        self.applied_count = 0
        self.miss_count = 0
        self.rejected_count = 0

    # --- lifecycle ----------------------------------------------------------------------

    def start(self) -> MapSubscriber:
        session = self._session
        subscriber = ext.declare_advanced_subscriber(
            session, keys.map_changes(self.fleet),
            lambda sample: self._events.put(("change", sample.payload.to_bytes())),
            history=ext.HistoryConfig(detect_late_publishers=True),
            recovery=ext.RecoveryConfig(heartbeat=True, periodic_queries=None)
            if self._changes_heartbeat else None,
            subscriber_detection=True,
        )
        miss_listener = subscriber.sample_miss_listener(
            lambda miss: self._events.put(("miss", str(miss.nb).encode()))
        )
        alive = session.liveliness().declare_subscriber(
            keys.map_service_alive(self.fleet),
            self._on_alive,
        )
        self._declared = [miss_listener, alive, subscriber]
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        self._events.put(("stop", b""))
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)
        for declared in self._declared:
            undeclare = getattr(declared, "undeclare", None)
            if undeclare is not None:
                undeclare()
        self._declared = []

    def __enter__(self) -> MapSubscriber:
        return self.start()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def heard(self, revision: int, digest: str) -> None:
        """A map heartbeat said the service is at ``revision`` (``digest``): see the module
        docstring (``changes_heartbeat=False``). Any thread; one that matches the held state
        (nearly every one) is done here and wakes nothing."""
        state = self._state  # immutable: a stale read costs at most a needless check
        if revision == state.revision and (not digest or digest == state.digest):
            return
        self._events.put(("heard", f"{revision} {digest}".encode()))

    def _on_alive(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:  # a map service (re)appeared
            self._events.put(("alive", b""))

    # --- reading ------------------------------------------------------------------------

    @property
    def state(self) -> MapState:
        with self._cond:
            return self._state

    def wait_for_revision(self, revision: int, timeout_s: float) -> bool:
        """Block until the state reaches ``revision`` (or later); False on timeout."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while self._state.revision < revision:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return False
                self._cond.wait(remaining)
            return True

    # --- the worker ---------------------------------------------------------------------

    def _run(self) -> None:
        while not self._stop.is_set():
            if self._needs_resync and time.monotonic() >= self._resync_due_at:
                self._resync()
            try:
                what, payload = self._events.get(
                    timeout=max(self._resync_due_at - time.monotonic(), 0.0)
                    if self._needs_resync else self._audit_period_s
                )
            except queue.Empty:
                self._audit()
                continue
            self._handle(what, payload)

    def _handle(self, what: str, payload: bytes) -> None:
        if what == "change":
            self._on_change_bytes(payload)
        elif what == "miss":
            self.miss_count += 1
            self._needs_resync = True
        elif what == "alive":
            self._needs_resync = True
        elif what == "heard":
            revision, _, digest = payload.decode().partition(" ")
            self._check_heard(int(revision), digest)

    def _check_heard(self, revision: int, digest: str) -> None:
        """A heartbeat's revision and digest (:meth:`heard`) against the held state."""
        if self._needs_resync or self._checking:
            return  # a re-read is due anyway, or an audit is already waiting
        state = self._state
        if revision < state.revision:
            # a heartbeat sent before the last change arrived, or the service's database was
            # replaced: its status tells which
            self._audit()
        elif revision > state.revision or (digest and digest != state.digest):
            self._ahead(revision, digest or None)  # no digest (""): nothing to compare

    def _audit(self) -> None:
        """When quiet, ask the service its revision: catches a lost *last* change."""
        if self._needs_resync:
            return
        try:
            status = self._client.status()
        except (MapServiceUnreachable, MapServiceError, ValidationError):
            return
        revision = status.revision
        if revision < self._state.revision:  # the service's database was replaced
            self._needs_resync = True
            return
        self._ahead(revision, status.digest)

    def _ahead(self, revision: int, digest: str | None) -> None:
        """The service is at ``revision`` (``digest``), at or above the held state: wait for
        the changes in flight, then re-read the snapshot if they did not come, or if the held
        state at that revision has another digest (same revision, another history)."""
        self._checking = True
        try:
            self._wait_for(revision)
        finally:
            self._checking = False
        if self._state.revision < revision:  # lost, not late: re-read the snapshot
            self._needs_resync = True
        elif (self._state.revision == revision and digest is not None
              and digest != self._state.digest):
            log.warning("map revision %d: the service's digest differs from ours; "
                        "re-reading the snapshot", revision)
            self._needs_resync = True

    def _wait_for(self, revision: int) -> None:
        deadline = time.monotonic() + AUDIT_GRACE_S
        while (self._state.revision < revision and not self._needs_resync
               and not self._stop.is_set()):
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                break
            try:  # the changes committed before the status answer may still be in flight
                what, payload = self._events.get(timeout=remaining)
            except queue.Empty:
                break
            self._handle(what, payload)

    def _on_change_bytes(self, payload: bytes) -> None:
        try:
            change = MapChange.model_validate_json(payload)
        except ValidationError:
            log.warning("ignoring a malformed map change (%d bytes)", len(payload))
            return
        if change.fleet != self.fleet or (self._fault_drop and self._fault_drop(change)):
            return
        if change.revision <= self._state.revision:
            applied = self._applied.get(change.revision)
            if applied is not None and applied != change.digest:
                self._reject(change, "a different change at an already-applied revision")
            return  # already applied (history replay or duplicate)
        self._buffer[change.revision] = change
        if not self._needs_resync:
            self._drain_buffer()
            if self._buffer:  # what remains does not follow our revision: a gap
                self._needs_resync = True

    def _drain_buffer(self) -> None:
        while self._buffer:
            revision = min(self._buffer)
            change = self._buffer[revision]
            if revision <= self._state.revision:
                del self._buffer[revision]
            elif change.previous_revision == self._state.revision:
                del self._buffer[revision]
                if map_digest.chains(self._state.digest, change):
                    self._apply(change)
                else:
                    self._reject(change, "its digest does not chain onto the held state")
                    return
            else:
                return

    def _reject(self, change: MapChange, reason: str) -> None:
        log.warning("discarding map change %d -> %d (%s); re-reading the snapshot",
                    change.previous_revision, change.revision, reason)
        self.rejected_count += 1
        self._needs_resync = True

    def _apply(self, change: MapChange) -> None:
        zones = dict(self._state.zones)
        active = set(self._state.active_zone_ids)
        apply_change(zones, active, change)
        state = MapState(change.revision, MappingProxyType(zones), frozenset(active),
                         change.digest)
        self._publish_state(state, change)
        self.applied_count += 1

    def _publish_state(self, state: MapState, change: MapChange | None) -> None:
        if change is None:  # a snapshot: what was applied before it no longer matters
            self._applied.clear()
        self._applied[state.revision] = state.digest
        if len(self._applied) > _DIGESTS_KEPT:
            del self._applied[min(self._applied)]
        with self._cond:
            self._state = state
            self._cond.notify_all()
        if self._on_update is not None:
            try:
                self._on_update(state, change)
            except Exception:
                log.exception("on_update callback failed")

    def _take_queued(self) -> None:
        """Handle the events already queued (the history a late joiner was sent), not waiting."""
        while self._handle_next(None):
            pass

    def _handle_next(self, timeout_s: float | None) -> bool:
        """Handle one queued event, waiting up to ``timeout_s`` (None: not waiting). False:
        none came, or ``stop`` (put back for the worker's loop to see)."""
        try:
            what, payload = (self._events.get_nowait() if timeout_s is None
                             else self._events.get(timeout=timeout_s))
        except queue.Empty:
            return False
        if what == "stop":
            self._events.put((what, payload))
            return False
        self._handle(what, payload)
        return True

    def _catch_up(self) -> bool:
        """Resync without the snapshot when the changes heard lead from the held state (the
        empty map at revision 0, if none is held yet) to the service's revision and digest, as
        its status (a small reply) gives them: a late joiner's advanced-subscriber history
        usually holds every change. The digest chain makes the result the service's state at
        that revision, exactly what its snapshot would be. False: not so, read the snapshot.

        At 100 UAVs, 200 agents each read the 90 KB snapshot right after their history had
        brought them the same zones; the router could not carry it in time (issue 17)."""
        status = self._client.status(self._resync_backoff.timeout_s)
        self._take_queued()
        held = self._state if self._state.revision >= 0 else MapState(0, {}, frozenset(),
                                                                      map_digest.GENESIS)
        if status.revision < held.revision:  # the service's database was replaced
            return False
        # a joiner's history may still be in flight at its first try; after a gap, a missing
        # change is lost
        deadline = time.monotonic() + (0.0 if self._history_waited else AUDIT_GRACE_S)
        self._history_waited = True
        while True:
            chain = self._chain_to(held, status.revision)
            remaining = deadline - time.monotonic()
            if chain is not None or remaining <= 0 or self._stop.is_set() \
                    or not self._handle_next(remaining):
                break
        revision, digest = (chain[-1].revision, chain[-1].digest) if chain else \
            (held.revision, held.digest)
        if chain is None or digest != status.digest:
            return False
        zones, active = dict(held.zones), set(held.active_zone_ids)
        for change in chain:
            apply_change(zones, active, change)
            del self._buffer[change.revision]
        self._needs_resync = False
        self.catch_up_count += 1
        # one update, as a snapshot's: the whole state at once
        self._publish_state(MapState(revision, MappingProxyType(zones), frozenset(active),
                                     digest), None)
        self._drain_buffer()
        if self._buffer:  # what remains does not follow: a gap
            self._needs_resync = True
        return True

    def _chain_to(self, held: MapState, revision: int) -> list[MapChange] | None:
        """The buffered changes that lead from ``held`` to ``revision``, each chaining onto the
        one before (None: one is missing or does not chain)."""
        chain: list[MapChange] = []
        at, digest = held.revision, held.digest
        while at < revision:
            change = self._buffer.get(at + 1)
            if (change is None or change.previous_revision != at
                    or not map_digest.chains(digest, change)):
                return None
            chain.append(change)
            at, digest = change.revision, change.digest
        return chain

    def _resync(self) -> None:
        retry = self._resync_backoff
        try:
            if self._catch_up():
                retry.reset()
                self._resync_due_at = 0.0
                self.resync_count += 1
                return
            snapshot = self._client.snapshot(retry.timeout_s)
        except (MapServiceUnreachable, MapServiceError, ValidationError) as error:
            pause = retry.failed(error)
            self._resync_due_at = time.monotonic() + pause
            log.info("snapshot not available yet: %s (again in %.2f s)", error, pause)
            return
        retry.reset()
        self._resync_due_at = 0.0
        self._needs_resync = False
        self.resync_count += 1
        self.snapshot_count += 1
        self._publish_state(MapState.from_snapshot(snapshot), None)
        self._drain_buffer()
        # Whatever is left arrived before the snapshot was taken yet does not follow it: only
        # possible if the service's database was replaced. The snapshot wins.
        self._buffer.clear()
