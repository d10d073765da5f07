"""The simulated vehicle on the bus: wires a :class:`Flight` and the safety rule to Zenoh.

The bus shell is every vehicle's (``fleet.vehicle.shell``): it subscribes (under
``fleet/<name>/``) ``uav/<id>/path`` (advanced subscriber with history, so a vehicle started
after its planner gets the current path from the planner's cache) and the map
(``MapSubscriber``: the zone set in revision order). Publishes ``uav/<id>/telemetry`` at the
telemetry rate (one serialisation per sample, also the status reply; a sample at once when it
starts flying a new path, the rate's phase restarting there) and ``uav/<id>/progress``
events; answers ``uav/<id>/vehicle_status`` with the latest telemetry; holds the liveliness
token ``alive/vehicle/<id>``.

One loop (the caller's thread) does everything, event-driven: it sleeps until an input arrives
(the Zenoh callbacks queue them) or the earliest deadline — telemetry due, the flight's next
event (a vertex, a stop point, the end of a climb, hover or landing: ``Flight.next_event_s``),
or a rule's deadline (``add_deadline``) — then steps the flight *exactly* to now (the kinematics
are integrated analytically, dt from the monotonic clock × time scale, capped at
``MAX_WALL_DT_S`` past the planned wake so a paused process does not teleport), applies the
inputs, and publishes. The safety decision (``safety.decide``) is exact against the whole
polyline ahead, so it is computed only when the route or the map changes; the track log gets
every vertex passed and the position at every step; the state file is written at every state
change, vertex reached and path accepted, with the flown path's deconfliction holds (a
restarted vehicle keeps waiting for separation). Which paths are flown:

- only paths the input guards let through (``fleet.vehicle.shell.PathGate``, the trust rule
  ``fleet.contract.path_trust.judge_path``): on its own
  path key, for this fleet and UAV, for the mission assigned on ``uav/<id>/mission`` (an
  advanced subscriber with history, like the path), with a ``path_revision`` above the one
  flown; any other path is refused with a logged reason and the vehicle keeps its last valid
  path (or holds);
- another ``mission_id`` replaces the mission (its progress is forgotten); once a mission is
  complete (landed), further paths of the same mission are ignored;
- the vehicle joins a new path from where it is (``route.join``, by the shared join rule of
  ``fleet.vehicle.rules``), keeping its visited targets
  and a hover in progress; if no straight join is clear of the known zones it holds and retries.

The map lease (:mod:`fleet.contract.lease`, ``map/heartbeat``): while the vehicle has not heard
the latest map for ``lease_s``, it can no longer know about new zones, so it stops on its
current route within its braking distance (the lost-link action *hold*: that stretch of the
route was checked against every zone it knew), reports why (``Telemetry.hold_reason``,
``map_lease``, a ``holding`` progress event), and goes on only once the lease is fresh again,
i.e. with the latest revision applied. The rule is one call per loop step
(:meth:`VehicleNode._lease_rule`); a loop that sleeps until its next event must also wake at
``self.lease.deadline(now)``, the moment the lease runs out by itself. The heartbeats (2 Hz)
renew the lease on the bus thread and wake the loop only when the lease was not fresh and now
is: a renewal of a fresh lease changes no verdict before the deadline the loop sleeps towards.

Zones with a validity window count as active by the vehicle's own clock
(``fleet.contract.zone_timing``: from 1 s before the window opens), not only once the map
service announces it; the zone set is re-evaluated at the next window change
(``self._validity_due``: an event-driven loop wakes then too).
"""

from __future__ import annotations

import json
import logging
import math
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path as FilePath
from typing import Any

import zenoh

from fleet.contract import keys
from fleet.contract import messages as wire
from fleet.contract.geodesy import LocalFrame
from fleet.contract.inbox import Inbox
from fleet.contract.lease import DEFAULT_LEASE_S, MapLease, hear_heartbeat
from fleet.contract.operating_area import AreaCheck
from fleet.contract.rejections import Rejections
from fleet.services.map_client import (
    MapClient,
    MapState,
)
from fleet.vehicle.fault_injection import CrashAfter, TelemetryFaults
from fleet.vehicle.rules import (
    Decision,
    Interval,
    LeaseHold,
    Zone,
    ZoneCache,
    at_altitude,
    decide,
    flatten,
    lease_stop_m,
    nearer,
    passed_targets,
    zone_intervals,
    zone_view,
)
from fleet.vehicle.separation_hold import REASON as SEPARATION_REASON
from fleet.vehicle.separation_hold import hold_point
from fleet.vehicle.shell import (
    PathGate,
    StatusReply,
    TrackLog,
    progress_bytes,
    telemetry_message,
    vehicle_bus,
)
from fleet.vehicle.statefile import write_atomic
from sim_agents.vehicle.flight import Event, Flight
from sim_agents.vehicle.kinematics import Limits
from sim_agents.vehicle.route import Route, join

log = logging.getLogger("sim_agents.vehicle")
MAX_WALL_DT_S = 0.25
#: The loop wakes at least this often (to notice a stop request) ...
MAX_SLEEP_S = 0.5
#: ... and at most this often for the flight's own events (no busy loop on a zero interval).
MIN_WAKE_S = 0.001
#: While it moves, the state file is rewritten at least this often (wall seconds).
STATE_EVERY_S = 1.0
#: A deadline provider (see :meth:`VehicleNode.add_deadline`).
Deadline = Callable[[], float | None]
#: A path valid for the current map that still enters a zone: logged loudly after this long.
REFUSAL_GRACE_S = 2.0
STATE_FILE_VERSION = 1
#: after a restart from the state file, the progress events it had published are published
#: again this long after the bus is up (at-least-once: a kill can lose an event that was put
#: but not yet sent; consumers keep targets done as sets, so a repeat changes nothing)
REPLAY_AFTER_S = 1.0
REPLAYED = "replayed after a restart"


@dataclass(frozen=True)
class Options:
    start: tuple[float, float] | None = None  # (lon, lat)
    rate_hz: float = 5.0
    time_scale: float = 1.0
    limits: Limits = field(default_factory=Limits)
    state_file: FilePath | None = None
    track_file: FilePath | None = None
    fault_seed: int = 0
    fault_drop_telemetry: float = 0.0
    fault_delay_s: float = 0.0
    fault_crash_after_s: float | None = None
    #: the map lease; None: the fleet's, announced in the map heartbeats
    map_lease_s: float | None = None


class VehicleNode:
    """One simulated vehicle on an open session (which it does not own)."""

    def __init__(self, session: zenoh.Session, fleet: str, uav_id: str, options: Options,
                 exit_now: Callable[[int], None] = os._exit) -> None:
        self.session = session
        self.fleet = keys.check_chunk(fleet)
        self.uav_id = keys.check_chunk(uav_id)
        self.opt = options
        self._exit_now = exit_now
        self._inbox: Inbox[tuple[str, Any]] = Inbox()  # fleet.contract.inbox, one worker
        self._faults = TelemetryFaults(options.fault_seed, options.fault_drop_telemetry,
                                       options.fault_delay_s)
        self._crash = CrashAfter(options.fault_crash_after_s, exit_now)
        self.frame: LocalFrame | None = None
        self.flight: Flight | None = None
        self._position_known = False
        self._zones: tuple[Zone, ...] = ()
        self._zone_cache = ZoneCache()  # each zone converted once per content (revision)
        self.zones_dropped: dict[str, str] = {}  # zone id -> why its conversion failed
        self._zones_version = 0
        self._map_revision = -1
        self._pending: wire.Path | None = None  # a path it could not join yet
        self._intervals_key: tuple[int, int] | None = None
        self._intervals: list[Interval] = []
        self._decided: Decision | None = None
        self._decision_key: tuple[int, int] | None = None
        self._deadlines: list[Deadline] = []
        self._saved_key: tuple[Any, ...] | None = None
        self._saved_at = -math.inf
        #: when the last state write failed (None: it did not), so a retry is rate-limited
        self._write_failed_at: float | None = None
        self._route_json: tuple[Route | None, str] | None = None  # (route, its JSON)
        self._route_id = 0
        self._prev_hold: tuple[int, float | None] = (0, None)
        self._escaping_announced: int | None = None
        self._refusing_since: float | None = None
        self._refusal_logged = False
        self._completed_mission: str | None = None
        self._seq = 0
        self._status = StatusReply(self._key("vehicle_status"))  # the latest telemetry
        self._track = TrackLog(options.track_file)  # the exact flown track
        self._holds: list[wire.PathHold] = []  # the flown path's deconfliction holds
        self.waiting_for_separation = False
        self.telemetry_sent = 0
        self.area: AreaCheck | None = None
        self.rejections = Rejections(log)
        self.gate = PathGate(self.fleet, self.uav_id, self.rejections, log)
        self.lease = MapLease(options.map_lease_s or DEFAULT_LEASE_S)
        #: heard on the bus thread (:meth:`_hear_heartbeat`), applied on the loop: the lock
        self._lease_lock = threading.Lock()
        self._lease_hold = LeaseHold()  # the lost-link rule's stop point while it is out
        self._map_state: MapState | None = None
        self._validity_due: datetime | None = None  # next validity change, own clock
        # the event-driven loop wakes when the lease runs out by itself, and when a zone's
        # validity window opens or closes by the vehicle's own clock
        self.add_deadline(lambda: self.lease.deadline(time.monotonic()))
        self.add_deadline(self._validity_deadline)
        self.add_deadline(self._separation_deadline)  # a deconfliction hold ends
        #: progress to publish again after a restart (at ``_replay_at``, monotonic)
        self._replay: list[Event] = []
        self._replay_mission: str | None = None
        self._replay_at = math.inf
        self.add_deadline(lambda: self._replay_at if self._replay else None)

    # --- setup ----------------------------------------------------------------------------
    def _key(self, topic: str) -> str:
        return keys.uav(self.fleet, self.uav_id, topic)


    def _initial_flight(self, frame: LocalFrame) -> Flight:
        path = self.opt.state_file
        if path is not None and path.exists():
            try:
                stored = json.loads(path.read_text())
                if stored.get("version") != STATE_FILE_VERSION:
                    raise ValueError(f"state file version {stored.get('version')!r}")
                if stored.get("fleet") != self.fleet or stored.get("uav_id") != self.uav_id:
                    raise ValueError("state file of another vehicle")
                flight = Flight.from_dict(self.opt.limits, stored["flight"])
                # the flown path's deconfliction holds: a restart keeps waiting for separation
                self._holds = [wire.PathHold.model_validate(h) for h in stored.get("holds", [])]
                self._position_known = True
                if stored.get("completed_mission"):
                    self._completed_mission = str(stored["completed_mission"])
                log.warning("resumed from %s: %s at %s, mission %s, done %s", path,
                            flight.state.value, flight.position, flight.mission_id,
                            flight.targets_done)
                self._replay = [Event("target_reached", t, REPLAYED)
                                for t in flight.targets_done]
                if self._completed_mission is not None \
                        and self._completed_mission == flight.mission_id:
                    self._replay.append(Event("mission_complete", None, REPLAYED))
                self._replay_mission = flight.mission_id
                self._replay_at = time.monotonic() + REPLAY_AFTER_S
                return flight
            except (OSError, ValueError, KeyError, TypeError) as error:
                log.error("ignoring unusable state file %s: %s", path, error)
        if self.opt.start is not None:
            self._position_known = True
            return Flight(self.opt.limits, frame.to_local(*self.opt.start))
        return Flight(self.opt.limits, (0.0, 0.0))

    def serve(self, stop: threading.Event, ready: Callable[[], None] | None = None) -> None:
        area = MapClient(self.session, self.fleet, timeout_s=2.0).wait_for_area(stop)
        if area is None:
            return
        self.area = self.gate.area = area
        frame = self.frame = area.frame
        self.flight = self._initial_flight(frame)

        def put(kind: str, payload: Any) -> None:
            if kind == "heartbeat":  # off the loop: it wakes it only if the lease came back
                self._hear_heartbeat(*payload)
            else:
                self._inbox.put((kind, payload))

        with vehicle_bus(self.session, self.fleet, self.uav_id, put, self._status) as bus, \
                self._track:
            if ready is not None:
                ready()
            self._loop(stop, bus.telemetry, bus.progress)

    # --- the loop -------------------------------------------------------------------------
    def add_deadline(self, provider: Deadline) -> None:
        """Wake the loop at ``provider()`` (a ``time.monotonic()`` instant; None: no deadline),
        even if nothing else happens then. The loop asks every provider after each wake-up and
        sleeps until the earliest instant; a rule that must act at a time (e.g. a lease that
        expires) registers its instant here and acts in the step that follows it. A rule that
        changes what safety allows calls :meth:`recheck_safety`."""
        self._deadlines.append(provider)

    def _validity_deadline(self) -> float | None:
        """``_validity_due`` (wall clock) as a ``time.monotonic()`` instant."""
        if self._validity_due is None:
            return None
        return time.monotonic() + max((self._validity_due - wire.utc_now()).total_seconds(),
                                      0.0)

    def _separation_deadline(self) -> float | None:
        """The end of the next deconfliction hold still due (wall clock ``until``), as a
        ``time.monotonic()`` instant."""
        now_unix = time.time()
        due = [h.until.timestamp() for h in self._holds if h.until.timestamp() > now_unix]
        return time.monotonic() + (min(due) - now_unix) if due else None

    def recheck_safety(self) -> None:
        """Recompute the safety decision at the next step (it is cached per route and map)."""
        self._zones_version += 1

    def _loop(self, stop: threading.Event, telemetry_pub: zenoh.Publisher,
              progress_pub: zenoh.Publisher) -> None:
        """Event-driven: sleep until an input arrives or the earliest deadline (telemetry due,
        the flight's next event, a rule's deadline), then step the flight exactly to now."""
        tel_period = 1.0 / self.opt.rate_hz
        last = planned = time.monotonic()
        next_tel = last
        taken: list[tuple[str, Any]] = []
        while not stop.is_set():
            now = time.monotonic()
            # a paused or starved process does not teleport: at most MAX_WALL_DT_S beyond the
            # instant it meant to wake up
            wall_dt = min(now - last, max(planned - last, 0.0) + MAX_WALL_DT_S)
            last = now
            self._emit(progress_pub, self._step(wall_dt * self.opt.time_scale, now))
            route_id = self._route_id
            if self._drain(taken):
                self._emit(progress_pub, self._step(0.0, now))  # the new route's safety
                if self._route_id != route_id:
                    next_tel = now  # flying a new path: say so at once (the phase restarts)
                    self._save_if_changed(now)  # the new route on disk before telemetry says so
            taken = []
            self._check_crash(now)
            if self._replay and now >= self._replay_at:
                replay, self._replay = self._replay, []
                if self.flight is not None and self.flight.mission_id == self._replay_mission:
                    for event in replay:  # not if another mission replaced it meanwhile
                        self._publish_progress(progress_pub, event)
            if now >= next_tel:
                next_tel = max(next_tel + tel_period, now) if next_tel < now \
                    else now + tel_period
                self._telemetry_tick(telemetry_pub, now)
            self.telemetry_sent += self._faults.release(now, telemetry_pub.put)
            self._save_if_changed(now)
            planned = self._next_wake(now, next_tel)
            taken = self._inbox.take(max(planned - time.monotonic(), 0.0))

    def _emit(self, progress_pub: zenoh.Publisher, events: list[Event]) -> None:
        if events:  # on disk first: a restart must not repeat an event already published
            self._write_state()
        for event in events:
            self._publish_progress(progress_pub, event)

    def _next_wake(self, now: float, next_tel: float) -> float:
        flight = self.flight
        assert flight is not None
        wake = min(next_tel, now + MAX_SLEEP_S)
        if (due := self._faults.next_due()) is not None:
            wake = min(wake, due)
        route = flight.route
        hold_s: float | None = None
        reason = ""
        if route is not None and flight.state in (wire.VehicleState.EN_ROUTE,
                                                  wire.VehicleState.HOLDING):
            d = self._decision(route)
            hold_s, reason = self._lease_rule(d.hold_s, d.reason, now)
        dt_sim = flight.next_event_s(hold_s, reason)
        if dt_sim is not None:
            wake = min(wake, now + max(dt_sim / self.opt.time_scale, MIN_WAKE_S))
        if self._refusing_since is not None and not self._refusal_logged:
            wake = min(wake, self._refusing_since + REFUSAL_GRACE_S)
        if (crash := self._crash.deadline()) is not None:
            wake = min(wake, crash)
        for provider in self._deadlines:
            at = provider()
            if at is not None:
                wake = min(wake, at)
        return wake

    def _save_if_changed(self, now: float) -> None:
        """The state file at every state change, path vertex reached and path accepted (and at
        least every ``STATE_EVERY_S`` while it moves: a restart resumes where it was), so a
        kill loses nothing acknowledged; not again for what a write in this step (an event's,
        ``_emit``) already holds. A write that failed is retried ``STATE_EVERY_S`` later."""
        flight = self.flight
        if self.opt.state_file is None or flight is None:
            return
        if self._write_failed_at is not None and now - self._write_failed_at < STATE_EVERY_S:
            return  # a failed write is retried, at most every STATE_EVERY_S (no log storm)
        moving = flight.speed_m_s > 0.0 or flight.vz_m_s != 0.0
        if self._state_key() != self._saved_key \
                or (moving and now - self._saved_at >= STATE_EVERY_S):
            self._write_state(now)

    def _state_key(self) -> tuple[Any, ...]:
        """What, changed, makes the state file be written at once (see _save_if_changed)."""
        flight = self.flight
        assert flight is not None
        route = flight.route
        return (flight.state, self._route_id, flight.path_revision, flight.mission_id,
                len(flight.targets_done), flight.hover_target,
                route.line.segment(flight.s) if route is not None else None,
                self._completed_mission)

    def _drain(self, taken: list[tuple[str, Any]]) -> bool:
        """Apply the inputs ``taken`` off the inbox and those queued since; True if the route
        or the map changed."""
        latest_map: MapState | None = None
        paths: list[tuple[str, bytes]] = []
        before = (self._route_id, self._zones_version, self.flight.state if self.flight else None)
        for what, payload in [*taken, *self._inbox.take(0)]:
            if what == "map":
                latest_map = payload
            elif what == "path":
                key_expr, raw, _received = payload
                paths.append((key_expr, raw))
            elif what == "mission":
                self._guarded(self._key("mission"), "mission", self._on_mission_bytes, payload)
        if latest_map is not None:
            self._guarded("map", "map", self._on_map, latest_map)
        for key_expr, raw in paths:
            self._guarded(key_expr, "path", self._on_path_bytes, raw, key_expr)
        if self._pending is not None and latest_map is not None and not paths:
            # standing still without a route: only a map change can clear a join
            self._guarded(self._key("path"), "path", self._try_join, self._pending)
        if self._validity_due is not None and self._map_state is not None \
                and wire.utc_now() >= self._validity_due:  # a window opens or closes
            self._guarded("map", "map", self._on_map, self._map_state)
        return before != (self._route_id, self._zones_version,
                          self.flight.state if self.flight else None)

    def _guarded(self, sender: str, what: str, handle: Callable[..., None],
                 *args: Any) -> None:
        """The one guard per input: whatever it raises is a logged, counted rejection."""
        try:
            handle(*args)
        except Exception as error:  # a bug or an input nobody foresaw: drop it, keep flying
            if what == "path":
                self._pending = None
            self.rejections.failed(sender, what, error)

    def _on_map(self, state: MapState) -> None:
        """The zone view (``fleet.vehicle.rules.zone_view``: active by the vehicle's own clock;
        a zone whose conversion fails is logged and left out, the others apply)."""
        assert self.frame is not None
        self._map_state = state
        view = zone_view(state.zones, state.active_zone_ids, self.frame, wire.utc_now(),
                         cache=self._zone_cache)
        self._validity_due = view.next_change
        for zone_id, why in view.dropped:
            if self.zones_dropped.get(zone_id) != why:
                log.error("zone %s cannot be used (ignored by this vehicle!): %s", zone_id, why)
            self.zones_dropped[zone_id] = why
        self._zones = view.zones
        self._zones_version += 1
        if state.revision != self._map_revision:
            log.info("map revision %d: %d active zones", state.revision, len(self._zones))
        self._map_revision = state.revision
        with self._lease_lock:
            self.lease.applied(state.revision, state.digest)

    def _hear_heartbeat(self, heard_at: float, raw: bytes, now: float | None = None) -> None:
        """A map heartbeat, on the bus thread (the one guard, like :meth:`_guarded`): it renews
        the lease at once; the loop is woken only when the lease's verdict changed (it was not
        fresh and now is). A fresh lease that is renewed runs out later than the deadline the
        loop sleeps towards (``lease.deadline``), so that wake-up finds it fresh and sleeps on;
        an expiry is that deadline itself. ``now``: the loop's clock (``time.monotonic()``),
        given by tests."""
        try:
            with self._lease_lock:
                now = time.monotonic() if now is None else now
                was_fresh = self.lease.fresh(now)
                hear_heartbeat(self.lease, raw, heard_at, fleet=self.fleet,
                               rejections=self.rejections,
                               lease_s_fixed=self.opt.map_lease_s is not None)
                renewed = not was_fresh and self.lease.fresh(now)
        except Exception as error:  # a bug or an input nobody foresaw: drop it, keep flying
            self.rejections.failed(keys.map_heartbeat(self.fleet), "map heartbeat", error)
            return
        if renewed:
            self._inbox.wake()

    def _on_mission_bytes(self, raw: bytes) -> None:
        untrusted = self.gate.on_mission(raw)
        if untrusted is not None:  # a path refused for want of this mission
            key_expr, path, _received = untrusted
            self._on_path(path, key_expr)

    def _on_path_bytes(self, raw: bytes, key_expr: str) -> None:
        path = self.gate.parse(key_expr, raw)
        if path is not None:
            self._on_path(path, key_expr)

    def _on_path(self, path: wire.Path, key_expr: str) -> None:
        flight = self.flight
        assert flight is not None
        newest = max(flight.path_revision,
                     self._pending.path_revision if self._pending is not None else 0)
        if self.gate.judge(path, key_expr, newest, flight.path_revision,
                           self._completed_mission) is None:
            self._try_join(path)

    def _try_join(self, path: wire.Path) -> None:
        flight, frame = self.flight, self.frame
        assert flight is not None and frame is not None
        flat = flatten(path, frame.to_local)
        if not self._position_known:
            if not flat.points:
                log.warning("path %d has no points and the start is unknown", path.path_revision)
                return
            flight.position = flat.points[0]
            self._position_known = True
        if path.mission_id != flight.mission_id:
            log.info("new mission %s (was %s)", path.mission_id, flight.mission_id)
            flight.new_mission(path.mission_id)
        done = set(flight.targets_done)
        if flight.hover_target is not None:
            done.add(flight.hover_target)
        route = join(flight.position, path, flat, self._zones, done)
        if route is None:
            if self._pending is None or self._pending.path_revision != path.path_revision:
                log.warning("path %d: no clear straight join from %s; holding",
                            path.path_revision, flight.position)
            self._pending = path
            flight.hold_without_route(f"no clear join onto path {path.path_revision}")
            return
        self._pending = None
        if route.joined_at is not None and route.joined_at > 1:
            # joined far ahead: the targets behind were visited (by this vehicle, before)
            passed = passed_targets(flat, route.joined_at, done)
            flight.targets_done.extend(passed)
            log.warning("joined path %d ahead, at point %d; taken as visited: %s",
                        path.path_revision, route.joined_at, passed)
        flight.set_route(route)
        self._holds = list(path.holds)
        self._route_id += 1
        self._refusing_since = None
        self._refusal_logged = False
        log.info("flying path %d (map %d) from %s, joined at point %s, %d stops",
                 path.path_revision, path.map_revision, flight.position, route.joined_at,
                 len(route.stops))

    # --- safety and the step --------------------------------------------------------------
    def _decision(self, route: Route) -> Decision:
        flight = self.flight
        assert flight is not None
        key = (self._route_id, self._zones_version)
        if key == self._decision_key and self._decided is not None:
            # exact against the whole polyline ahead: it holds until the route or map changes
            return self._decided
        zones = at_altitude(self._zones, route.altitude_m)
        if key != self._intervals_key:
            self._intervals = zone_intervals(route.line, zones)
            self._intervals_key = key
        path_valid = route.map_revision >= self._map_revision
        prev = self._prev_hold[1] if self._prev_hold[0] == self._route_id else None
        d = decide(self._intervals, zones, flight.position, flight.s, flight.speed_m_s,
                   self.opt.limits.max_accel_m_s2, path_valid, prev)
        self._prev_hold = (self._route_id, d.hold_s)
        self._decided, self._decision_key = d, key
        return d

    def _step(self, dt_s: float, now: float) -> list[Event]:
        flight = self.flight
        assert flight is not None
        route = flight.route
        extra: list[Event] = []
        hold_s: float | None = None
        reason = ""
        if route is not None and flight.state in (wire.VehicleState.EN_ROUTE,
                                                  wire.VehicleState.HOLDING):
            d = self._decision(route)
            hold_s, reason = d.hold_s, d.reason
            if d.inside and d.hold_s is None and route.escape \
                    and self._escaping_announced != self._route_id:
                self._escaping_announced = self._route_id
                extra.append(Event("escaping", detail=f"leaving {', '.join(sorted(d.inside))}"))
            if d.refused_valid_path:
                if self._refusing_since is None:
                    self._refusing_since = now
                elif not self._refusal_logged and now - self._refusing_since >= REFUSAL_GRACE_S:
                    self._refusal_logged = True
                    log.error("refusing path %d: it is valid for map %d yet enters zone %s; "
                              "holding before it", route.path_revision, route.map_revision,
                              d.entry_zone)
            else:
                self._refusing_since = None
            hold_s, reason = self._lease_rule(hold_s, reason, now)
        sep = hold_point(route, self._holds, flight.s, time.time(), flight.alt_m) \
            if route is not None and self._holds else None
        self.waiting_for_separation = sep is not None and (
            sep.on_ground or flight.s >= sep.s - 1e-6)
        if sep is not None and sep.on_ground and flight.state is wire.VehicleState.CLIMBING:
            dt_s = 0.0  # a later take-off: stay on the ground
        elif sep is not None and (hold_s is None or sep.s < hold_s):
            hold_s, reason = sep.s, SEPARATION_REASON
        s0 = flight.s
        events = flight.step(dt_s, hold_s, reason)
        # the exact track: every vertex passed and the position at every step (the loop steps
        # at every event, route or map change and telemetry tick: between two points the
        # vehicle flew the straight segment joining them)
        if self._track.enabled and dt_s > 0 and flight.route is route and route is not None:
            for j, c in enumerate(route.line.cum):
                if s0 < c < flight.s:
                    self._track.point(route.line.points[j], flight.alt_m, now,
                                      flight.state.value)
        if self._track.enabled and dt_s > 0 and self._position_known:
            self._track.point(flight.position, flight.alt_m, now, flight.state.value)
        for event in events:
            if event.event == "mission_complete":
                self._completed_mission = flight.mission_id
        return extra + events

    def _lease_rule(self, hold_s: float | None, reason: str,
                    now: float) -> tuple[float | None, str]:
        """The lost-link rule (``fleet.vehicle.rules.LeaseHold``) on top of the zone rule's
        ``hold_s``: while the map lease is not fresh, stop within braking distance on the
        current route (a stop point fixed when the lease ran out, or when a route was joined
        while it was out) and say why."""
        flight = self.flight
        assert flight is not None
        step = self._lease_hold.step(
            self.lease.fresh(now), self._route_id,
            lambda: flight.s + lease_stop_m(flight.speed_m_s, self.opt.limits.max_accel_m_s2),
            lambda: self._lease_reason(now))
        if step.ended:
            log.warning("map lease fresh again (revision %d): resuming",
                        self.lease.applied_revision)
        if step.started and step.hold is not None:
            log.warning("%s: holding on the current path", step.hold[1])
        hold = nearer(None if hold_s is None else (hold_s, reason), step.hold)
        return (None, reason) if hold is None else hold

    def _lease_reason(self, now: float) -> str:
        with self._lease_lock:
            return self.lease.reason(now)

    def _check_crash(self, now: float) -> None:
        flight = self.flight
        assert flight is not None
        self._crash.check(flight.airborne, now, self._track.flush)  # fleet.vehicle.fault_injection

    # --- outputs --------------------------------------------------------------------------
    def _publish_progress(self, pub: zenoh.Publisher, event: Event) -> None:
        flight = self.flight
        assert flight is not None
        pub.put(progress_bytes(fleet=self.fleet, uav_id=self.uav_id,
                               mission_id=flight.mission_id, event=event.event,
                               target_id=event.target_id, path_revision=flight.path_revision,
                               detail=event.detail))
        log.info("progress: %s %s %s", event.event, event.target_id or "", event.detail)

    def telemetry(self) -> wire.Telemetry | None:
        flight, frame = self.flight, self.frame
        if flight is None or frame is None or not self._position_known:
            return None
        self._seq += 1
        return telemetry_message(
            fleet=self.fleet, uav_id=self.uav_id, seq=self._seq,
            position=frame.to_wgs84(*flight.position), alt_m=flight.alt_m,
            velocity_m_s=flight.velocity(), state=flight.state, mission_id=flight.mission_id,
            path_revision=flight.path_revision, leg_index=flight.leg_index,
            next_target=flight.next_target, targets_done=flight.targets_done,
            rejections=self.rejections, hold_reason=flight.hold_reason,
            lease_fresh=self.lease.fresh(time.monotonic()),
            waiting_for_separation=self.waiting_for_separation)

    def _telemetry_tick(self, pub: zenoh.Publisher, now: float) -> None:
        telemetry = self.telemetry()
        if telemetry is None:
            return
        payload = wire.to_json_bytes(telemetry)
        self._status.latest = payload
        self._track.flush()
        if self._faults.send(payload, now, pub.put):  # fleet.vehicle.fault_injection
            self.telemetry_sent += 1

    def _state_data(self) -> dict[str, Any]:
        """What the state file holds (read back by ``_initial_flight``)."""
        flight = self.flight
        assert flight is not None
        return {"version": STATE_FILE_VERSION, "fleet": self.fleet, "uav_id": self.uav_id,
                "completed_mission": self._completed_mission, "flight": flight.to_dict(),
                "holds": [h.model_dump(mode="json") for h in self._holds]}

    def _state_text(self) -> str:
        """``json.dumps(self._state_data())``, the route serialised once per route (the bulk
        of the text: rewritten every second while moving, it was the cost)."""
        flight = self.flight
        assert flight is not None
        route = flight.route
        if self._route_json is None or self._route_json[0] is not route:
            self._route_json = (route, json.dumps(route.to_dict() if route is not None
                                                  else None))
        head = json.dumps({"version": STATE_FILE_VERSION, "fleet": self.fleet,
                           "uav_id": self.uav_id, "completed_mission": self._completed_mission})
        holds = json.dumps([h.model_dump(mode="json") for h in self._holds])
        return (f"{head[:-1]}, \"flight\": {flight.to_json(self._route_json[1])}, "
                f"\"holds\": {holds}}}")

    def _write_state(self, now: float | None = None) -> None:
        path = self.opt.state_file
        flight = self.flight
        if path is None or flight is None:
            return
        at = time.monotonic() if now is None else now
        key = self._state_key()
        try:
            write_atomic(path, self._state_text())
        except OSError as error:
            # not written: the loop's _save_if_changed tries again (every STATE_EVERY_S)
            self._saved_key = None
            self._write_failed_at = at
            log.error("cannot write the state file %s: %s", path, error)
            return
        # what this write covers: the loop's next _save_if_changed writes only after a change
        self._saved_key = key
        self._saved_at = at
        self._write_failed_at = None
