"""The vehicle agent on the bus, below every driver: flies its planner's paths on whatever
autopilot its :class:`~fleet.vehicle.driver.VehicleDriver` drives (MAVSDK → PX4 in
``agents.mavsdk_vehicle``; the in-process fake of ``fleet.vehicle.fake``). It imports neither
``mavsdk``, ``agents`` nor ``sim_agents`` (``tests/test_architecture.py``).

Same bus shell as the simulated vehicle (``fleet.vehicle.shell``: declarations, input guards,
telemetry and progress messages, the exact track log) and the same rules
(``fleet.vehicle.rules``: flattening, zone view by its own clock, join, hold, lease); subscribes
``uav/<id>/path`` (advanced subscriber with history: a late start gets the planner's cached
path) and the map (``MapSubscriber``); publishes ``uav/<id>/telemetry`` (5 Hz) and
``uav/<id>/progress``; answers ``uav/<id>/vehicle_status``; holds ``alive/vehicle/<id>``.

What it does with the autopilot (a ``fleet.vehicle.driver.VehicleDriver``: MAVSDK's
``agents.mavsdk_vehicle.link.Link`` in production, ``fleet.vehicle.fake.FakeDriver`` in the
fast conformance tests; the control logic below talks only to that interface):

- **two state machines** (``states``: the flight phase IDLE, TAKING_OFF, FLYING, HOLDING,
  LANDING, LANDED, and the link CONNECTING, UP, DOWN, RESYNC_DUE; every change is an event
  looked up in a ``(state, event) -> state`` table, logged, and for the flight printed as a
  ``phase`` event; an event the table does not have is refused, logged and printed as an
  ``error`` event): every behaviour asks the phase, so nothing survives a new path;
- **first path** (vehicle on the ground): upload the mission with a ``NAV_TAKEOFF`` first item
  (altitude relative to home: unambiguous) flagged current, read it back and compare, confirm
  the current item, arm, start the mission: PX4 takes off and flies on by itself (no mode
  change as its takeoff completes). The takeoff is verified: done when PX4 has moved past the
  takeoff item *and* the altitude is reached; failed (``error`` event, back to IDLE, retried)
  when PX4 stays on the ground;
- **a newer path in flight** (a repair): join it from where the vehicle is (``choose_join``),
  upload the remaining part with its first *navigation* item flagged current (PX4 never
  reports a DO_ item as current), read it back, confirm the current item (bounded: a few
  MISSION_SET_CURRENT, then the upload is redone), and start the mission again if the
  vehicle was holding. No landing, no return. A path arriving during the takeoff waits for it;
- **level first**: a path at another altitude (``LEVEL_TOL_M``) is joined once the vehicle
  has climbed (or descended) to it where it is, as the planner's intent has it;
- **hold first**: a map change that makes the leg being flown enter a zone runs the hold rule
  at once (before any window or fence upload): a reposition to the hold point before the zone
  once it is due, where it is only within the braking distance; it resumes on the repair;
- **hold rule** (``plan.decide_hold``): before a known active zone the route enters, reposition
  to the hold point (``DO_REPOSITION``: PX4 holds there); resume when a new path arrives or the
  zone is gone;
- **deconfliction holds** (``Path.holds``, ``fleet.vehicle.separation_hold``, the sim node's
  rule): the mission uploaded ends at the start of a held leg while its hold is due (the
  autopilot holds at a mission's end); the rest goes up once ``until`` has passed on the
  fleet's wall clock (never the autopilot's hover or simulated time); a hold on leg 0 keeps the
  vehicle on the ground (a later take-off); ``waiting_for_separation`` in the telemetry;
- **restart**: a driver that keeps the agent's state (``driver.KeepsAgentState``) is handed
  the flown path (its holds in it), the targets done and the mission completed whenever they
  change, and gives them back to the next agent, which flies that path on from where it is;
- **progress**: mission item → target (``MissionPlan.targets``); a target is reached when the
  autopilot's current item has moved past its item *and* the vehicle was near the target point
  (so a stale progress sample from the previous mission never ticks one off);
- **geofence**: the nearest active zones at the path's flight altitude, uploaded as PX4
  exclusion fences (``plan.select_fence``, stable order) only when the *set* of zones changes;
- **acceptance radius per waypoint** (``plan.acceptance_radii``): the vertex's clearance from
  the zones minus PX4's corner overshoot, so a corner cut stays out of the zones;
- **map lease** (``fleet.contract.lease``, ``map/heartbeat``): when the agent has not heard the
  latest map for the lease, it stops on its route (``rules.lease_stop_m``: the driver's
  braking distance after ``LEASE_REACTION_S``, the point by ``rules.stop_on_route``; a
  reposition there on the leg it flies, a mission cut there beyond a corner: that stretch was
  checked against every zone it knew), takes no new path, reports why (``hold_reason``,
  ``map_lease`` in telemetry; a ``hold`` event ``by: "lease"``), and resumes once it has the
  latest revision again. The control loop wakes at least every 0.1 s, so it acts at the
  expiry even when no input arrives;
- **exact track log** (``--track-file``): every position sample of the autopilot's stream and
  every mission waypoint reached (``_track_sample``), so the run's incursion check is exact;
- **link loss**: the agent keeps its state, MAVSDK keeps listening; when the autopilot is back it
  downloads the mission, and re-uploads the remaining part if it is not what it uploaded.

Every step that a test or an operator may want to time is printed on stdout as one JSON line
(``event``: ready, connected, phase, upload, takeoff, takeoff_level, started, repair, hold,
resumed, fence, window, resync, link, stream, zone_dropped, rejected, margin, complete, retry,
error).
"""

from __future__ import annotations

import asyncio
import contextlib
import enum
import json
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path as FilePath
from typing import Any

import zenoh
from pydantic import ValidationError

from fleet.contract import keys
from fleet.contract import messages as wire
from fleet.contract.errors import ExitCode
from fleet.contract.geodesy import GeodesyError, LocalFrame
from fleet.contract.lease import DEFAULT_LEASE_S, MapLease, hear_heartbeat
from fleet.contract.operating_area import AreaCheck
from fleet.contract.rejections import Rejections
from fleet.services.map_client import (
    MapClient,
    MapServiceError,
    MapServiceUnreachable,
    MapState,
)
from fleet.vehicle import mission as pl
from fleet.vehicle.driver import (
    CMD_NAV_WAYPOINT,
    CurrentNotConfirmed,
    KeepsAgentState,
    LinkError,
    NoAutopilot,
    UploadRejected,
    VehicleDriver,
)
from fleet.vehicle.rules import (
    HOLD_BUFFER_M,
    JOIN_FAR_M,
    LEASE_REACTION_S,
    Flat,
    LeaseHold,
    Polyline,
    RouteStop,
    Zone,
    ZoneCache,
    at_altitude,
    braking_distance,
    choose_join,
    first_entry,
    flatten,
    inside,
    lease_stop_m,
    passed_targets,
    prefers_first,
    segment_clear,
    stop_on_route,
    zone_intervals,
    zone_view,
)
from fleet.vehicle.separation_hold import REASON as SEPARATION_REASON
from fleet.vehicle.separation_hold import VertexHold, hold_vertex
from fleet.vehicle.shell import (
    PathGate,
    StatusReply,
    TrackLog,
    progress_bytes,
    telemetry_message,
    vehicle_bus,
)
from fleet.vehicle.states import (
    Event,
    LinkEvent,
    LinkPhase,
    Phase,
    flight_machine,
    link_machine,
)

log = logging.getLogger("fleet.vehicle.agent")
FENCE_PERIOD_S = 2.0
#: the takeoff is done within this of the mission altitude (PX4's own takeoff acceptance)
TAKEOFF_TOL_M = 1.5
#: a path whose altitude is further than this from the vehicle's is joined only once the
#: vehicle has climbed (or descended) to it where it stands: the planner's intent climbs in
#: place before it moves on (its first two vertices share their position), while a mission
#: waypoint at another altitude is flown climbing along the leg (the kinematic sim; PX4 flies
#: a 3-D line): flown that way, a level change (deconfliction's "level") met its neighbour
#: below the vertical minimum (tests/test_fleet_up.py's restart run: 25 m apart, 13.7 m above)
LEVEL_TOL_M = TAKEOFF_TOL_M
#: PX4 left on the ground this long after the mission start: the takeoff failed
TAKEOFF_GRACE_S = 8.0
TAKEOFF_TRIES = 3
#: after an upload, how long to wait for PX4 to report the item flagged current before asking
#: for it (PX4 sends MISSION_CURRENT at once only when its index changes, else about 1 Hz:
#: waiting for that cost up to 1 s per repair on PX4 SITL)
CURRENT_ON_UPLOAD_S = 0.15
#: at a deconfliction hold waypoint: within this distance of it (PX4's acceptance radius is at
#: most 2 m here) and slower than this, the vehicle says it waits for separation
SEPARATION_HOLD_AT_M = 3.0
SEPARATION_HOLD_SPEED_M_S = 1.0
#: the control loop sleeps until its next event: an input, a driver state change (mission
#: progress, mode, armed, in air, connected: ``_on_sample``) or a deadline (lease expiry, a zone's
#: validity, a hold's end, the hold rule's due time, the fence period); at most this long (a
#: link loss shows as no samples at all: noticed within it) ...
MAX_SLEEP_S = 1.0
#: ... and this often while a phase needs watching (taking off, a path waiting to be flown)
POLL_S = 0.1
#: the hold rule runs again at least this often while nothing it reads has changed (the route,
#: the current item, the zones, the phase: the vehicle only moved along the route it checked)
SUPERVISE_EVERY_S = 1.0
MIN_SLEEP_S = 0.005
#: the version of what the agent asks a ``KeepsAgentState`` driver to keep across a restart
AGENT_STATE_VERSION = 1
#: a restarted agent publishes the progress its driver kept (targets reached, the mission
#: complete) again this long after the bus is up, with this detail (at-least-once: a kill can
#: lose an event that was put but not yet sent; consumers keep targets done as sets, so a
#: repeat changes nothing; the sim node's rule and string)
REPLAY_AFTER_S = 1.0
REPLAYED = "replayed after a restart"


def next_due(due: float, period: float, now: float) -> float:
    """The next deadline of a periodic loop after ``due``: one period on, or, if that is
    already past (the loop was late by more than a period), one period from ``now``."""
    nxt = due + period
    return nxt if nxt > now else now + period


def emit(event: str, **fields: Any) -> None:
    print(json.dumps({"event": event, **fields}), flush=True)


@dataclass(frozen=True)
class Options:
    connect: str = "udpin://0.0.0.0:14540"
    sysid: int | None = None
    rate_hz: float = 5.0
    autopilot_timeout_s: float = 30.0
    acceptance_m: float = pl.DEFAULT_ACCEPTANCE_M
    geofence: bool = True
    max_fence_items: int = pl.MAX_FENCE_ITEMS
    max_mission_items: int | None = None  # window size (None: the whole path at once)
    ground_amsl_m: float = 0.0
    map_lease_s: float | None = None  # None: the fleet's, announced in the map heartbeats
    track_file: FilePath | None = None  # the exact flown track (JSON lines), None: not logged


class VehicleAgent:
    def __init__(self, session: zenoh.Session, fleet: str, uav_id: str, options: Options,
                 link: VehicleDriver) -> None:
        self.session = session
        self.fleet = keys.check_chunk(fleet)
        self.uav_id = keys.check_chunk(uav_id)
        self.opt = options
        #: the autopilot, behind the driver interface (MAVSDK's ``link.Link`` in production)
        self.link = link
        self.frame: LocalFrame | None = None
        self.area: AreaCheck | None = None  # the operating area, from the map service
        self.rejections = Rejections(log)  # inputs dropped (counted in the telemetry)
        self._telemetry_error = ""  # the last error of the telemetry loop (logged once)
        self._inbox: asyncio.Queue[tuple[str, Any]] = asyncio.Queue()
        self._wake = asyncio.Event()
        self._map_revision = -1
        self._zones: tuple[Zone, ...] = ()
        #: the zones' conversions, reused while a zone is the same (a map change converts only
        #: the zones it changed: 24 ms per change for 184 zones without it, 0.1 ms with it)
        self._zone_cache = ZoneCache()
        self._zones_version = 0
        self._zones_checked = 0  # the zones version the hold-first rule last looked at
        self.zones_dropped: dict[str, str] = {}  # zone id -> why its conversion failed
        self.machine = flight_machine(self._on_phase, self._on_refused)
        self.link_machine = link_machine(refused=self._on_refused)
        # what is flown
        self.path: wire.Path | None = None
        self.flat: Flat | None = None
        self.mission: pl.MissionPlan | None = None
        self._pending: wire.Path | None = None
        self._applying: wire.Path | None = None  # the path the control step is flying onto
        self._pending_since: float | None = None
        self.mission_id: str | None = None
        self.targets_done: list[str] = []
        self._completed_mission: str | None = None
        self.state = wire.VehicleState.IDLE
        self._hold_reason = ""
        self._leveling = 0  # the path a level-first hold was commanded for (_level_first)
        self._escaping_announced: int | None = None
        self._window = options.max_mission_items
        self._fresh_after: int | None = None
        self._next_window: int | None = None
        self._known_current: int | None = None
        self._fence_key: tuple[tuple[str, ...], tuple[str, ...]] | None = None
        self._fence_at = 0.0
        self._takeoff_at = 0.0
        self._takeoff_tries = 0
        self._takeoff_received = 0.0
        self._margin_told: int | None = None
        self._streams_told: dict[str, int] = {}
        self._seq = 0
        self._status = StatusReply(self._key("vehicle_status"))  # the latest telemetry
        self.gate = PathGate(
            self.fleet, self.uav_id, self.rejections, log,
            on_reject=lambda what, reason: emit("rejected", what=what, reason=reason),
            on_refuse=lambda path, reason: emit("path_refused", path_revision=path.path_revision,
                                                reason=reason))
        self.track = TrackLog(options.track_file)  # the exact flown track (see _track_sample)
        self._track_item: tuple[pl.MissionPlan, int] | None = None  # (mission, item) logged
        self._stop: asyncio.Event | None = None
        self.lease = MapLease(options.map_lease_s or DEFAULT_LEASE_S)
        self._lease_hold = LeaseHold()  # the lost-link rule (holds where it is, once)
        self._map_state: MapState | None = None
        self._validity_due: datetime | None = None  # next validity change, own clock
        #: (path revision, hold point) of the hold rule's last decision (it never creeps on)
        self._prev_hold: tuple[int, tuple[float, float]] | None = None
        #: deconfliction holds (``Path.holds``, wall-clock ``until``): the mission flown ends at
        #: a hold still due (mission, hold) and goes on after it; a hold on the first point
        #: keeps the vehicle on the ground (a later take-off)
        self._sep_stop: tuple[pl.MissionPlan, VertexHold] | None = None
        #: a hold that keeps the newest path pending (on the ground: a later take-off; in the
        #: air: the held leg's start is not reachable, so it holds where it is) until ``until``
        self._pending_hold: VertexHold | None = None
        self._kept: tuple[Any, ...] | None = None  # what the driver last kept for us
        self._restored: wire.Path | None = None  # the path the driver gave back (``_restore``)
        #: progress to publish again after a restart (``_restore``): its targets done (and its
        #: mission complete), at ``_replay_at`` (monotonic), if its mission is still the one
        self._replay: list[tuple[str, str | None]] = []
        self._replay_mission: str | None = None
        self._replay_at = math.inf
        #: the point of the reposition it holds at (``_hold``; None: none, or a mission cut)
        self._held_at: tuple[float, float] | None = None
        # the event-driven loop: the driver state it last woke for, the hold rule's next due
        # time and what it read then (``_supervise``), and the count of wake-ups (a bench's)
        self._sample_key: tuple[Any, ...] | None = None
        self._supervised: tuple[Any, ...] | None = None
        self._supervise_at = 0.0
        self.wakeups = 0

    @property
    def phase(self) -> Phase:
        return self.machine.state

    def _on_phase(self, old: Phase, event: Event, new: Phase, why: str) -> None:
        emit("phase", old=old.value, new=new.value, on=event.value, why=why[:300])

    def _on_refused(self, state: enum.Enum, event: enum.Enum, why: str) -> None:
        emit("error", reason=f"refused event {event.value} in state {state.value} ({why})"[:500])

    def _key(self, topic: str) -> str:
        return keys.uav(self.fleet, self.uav_id, topic)

    # --- setup ----------------------------------------------------------------------------
    async def _wait_for_map_service(self, stop: asyncio.Event) -> AreaCheck | None:
        """The operating area from the map service's status (its origin is the frame's): the
        check every path is held to before a coordinate of it is converted."""
        client = MapClient(self.session, self.fleet, timeout_s=2.0)
        loop = asyncio.get_running_loop()
        while not stop.is_set():
            try:
                status = await loop.run_in_executor(None, client.status)
                return AreaCheck(status.area)
            except (MapServiceUnreachable, MapServiceError, ValidationError,
                    GeodesyError) as error:
                log.info("waiting for the map service: %s", error)
                await asyncio.sleep(0.2)
        return None

    async def serve(self, stop: asyncio.Event, ready: Callable[[], None] | None = None) -> int:
        """Run until ``stop``; returns an exit code (``OK``, or ``NO_AUTOPILOT`` in time)."""
        self._stop = stop
        area = await self._wait_for_map_service(stop)
        if area is None:
            return 0
        self.area = self.gate.area = area
        self.frame = area.frame
        opening = asyncio.create_task(self.link.open(self.opt.autopilot_timeout_s))
        stopping = asyncio.create_task(stop.wait())
        await asyncio.wait({opening, stopping}, return_when=asyncio.FIRST_COMPLETED)
        stopping.cancel()
        if not opening.done():  # stopped while waiting for the autopilot
            opening.cancel()
            await asyncio.gather(opening, return_exceptions=True)
            await self.link.close()
            return 0
        try:
            took = opening.result()
        except (LinkError, NoAutopilot) as error:
            emit("error", reason=str(error))
            log.error("%s", error)
            return ExitCode.NO_AUTOPILOT
        emit("connected", url=self.opt.connect, sysid=self.opt.sysid,
             ms=round(took * 1e3, 1))
        self.link_machine.fire(LinkEvent.OPENED, f"autopilot found on {self.opt.connect}")
        loop = asyncio.get_running_loop()

        def deliver(item: tuple[str, Any]) -> None:
            if item[0] == "heartbeat":  # renews the lease; wakes the loop only if it was stale
                now = time.monotonic()
                was = self.lease.fresh(now)
                self._guarded(keys.map_heartbeat(self.fleet), "map heartbeat",
                              self._on_heartbeat, *item[1])
                if not was and self.lease.fresh(time.monotonic()):
                    self._wake.set()
                return
            self._inbox.put_nowait(item)
            self._wake.set()  # the control loop acts at once, not at its next tick

        def put(what: str, payload: Any) -> None:
            loop.call_soon_threadsafe(deliver, (what, payload))

        self._restore()
        self.link.on_position = self._on_sample
        waker = asyncio.create_task(self._wake_on(stop))
        try:
            with vehicle_bus(self.session, self.fleet, self.uav_id, put, self._status) as bus, \
                    self.track:
                self._progress_pub = bus.progress
                if ready is not None:
                    ready()
                publisher = asyncio.create_task(self._telemetry_loop(stop, bus.telemetry))
                try:
                    await self._control_loop(stop)
                finally:
                    publisher.cancel()
                    await asyncio.gather(publisher, return_exceptions=True)
        finally:
            waker.cancel()
            self.link.on_position = None
            await self.link.close()
        return 0

    async def _wake_on(self, stop: asyncio.Event) -> None:
        await stop.wait()
        self._wake.set()

    def _on_sample(self) -> None:
        """A position sample (``VehicleDriver.on_position``): the track log; the control loop
        wakes when the driver's state changed in a way a rule reads (not for the position: the
        hold rule has its own due time)."""
        self._track_sample()
        s = self.link.state
        key = (s.progress_seq, s.mission_current, s.mission_total, s.flight_mode, s.armed,
               s.in_air, s.landed_state, s.connected, s.air_known, s.position_seen)
        if key != self._sample_key:
            self._sample_key = key
            self._wake.set()

    # --- inputs ---------------------------------------------------------------------------
    def _drain(self) -> None:
        while True:
            try:
                what, payload = self._inbox.get_nowait()
            except asyncio.QueueEmpty:
                return
            if what == "map":
                self._guarded("map", "map", self._on_map, payload)
            elif what == "path":
                self._guarded(payload[0], "path", self._on_path_bytes, *payload)
            elif what == "mission":
                self._guarded(self._key("mission"), "mission", self._on_mission_bytes,
                              payload)
            elif what == "heartbeat":
                self._guarded(keys.map_heartbeat(self.fleet), "map heartbeat",
                              self._on_heartbeat, *payload)

    def _guarded(self, sender: str, what: str, handle: Callable[..., None],
                 *args: Any) -> None:
        """The one guard per input: whatever it raises is a logged, counted rejection (as in
        the sim vehicle); the agent keeps flying what it flies."""
        try:
            handle(*args)
        except Exception as error:  # a bug or an input nobody foresaw: drop it, keep flying
            self.rejections.failed(sender, what, error)
            emit("rejected", what=what, reason=self.rejections.last)

    def _on_heartbeat(self, heard_at: float, raw: bytes) -> None:
        hear_heartbeat(self.lease, raw, heard_at, fleet=self.fleet, rejections=self.rejections,
                       lease_s_fixed=self.opt.map_lease_s is not None)

    def _on_mission_bytes(self, raw: bytes) -> None:
        untrusted = self.gate.on_mission(raw)
        if untrusted is not None:  # a path refused for want of this mission
            self._on_path(*untrusted)

    def _on_map(self, state: MapState) -> None:
        """The zone view (``fleet.vehicle.rules.zone_view``: active by the vehicle's own
        clock; a zone whose conversion fails is logged, counted (``zones_dropped``, a
        ``zone_dropped`` event) and left out; the others apply)."""
        assert self.frame is not None
        self._map_state = state
        view = zone_view(state.zones, state.active_zone_ids, self.frame, wire.utc_now(),
                         self.opt.ground_amsl_m, self._zone_cache)
        self._validity_due = view.next_change
        for zone_id, why in view.dropped:
            if self.zones_dropped.get(zone_id) != why:
                log.error("zone %s dropped: cannot convert it (%s)", zone_id, why)
                emit("zone_dropped", zone_id=zone_id, reason=why, map_revision=state.revision)
            self.zones_dropped[zone_id] = why
        self._zones = view.zones
        self._zones_version += 1
        self._map_revision = state.revision
        self.lease.applied(state.revision, state.digest)

    def _validity_tick(self) -> None:
        """A zone's validity window opens or closes by the vehicle's own clock: the zone
        view is evaluated again (the control loop wakes at least every 0.1 s)."""
        if self._validity_due is not None and self._map_state is not None \
                and wire.utc_now() >= self._validity_due:
            self._guarded("map", "map", self._on_map, self._map_state)

    def _on_path_bytes(self, key_expr: str, raw: bytes, received: float) -> None:
        path = self.gate.parse(key_expr, raw)
        if path is not None:
            self._on_path(key_expr, path, received)

    def _on_path(self, key_expr: str, path: wire.Path, received: float) -> None:
        newest = max(self.path.path_revision if self.path is not None else 0,
                     self._pending.path_revision if self._pending is not None else 0)
        flown = self.path.path_revision if self.path is not None else 0
        if self.gate.judge(path, key_expr, newest, flown, self._completed_mission,
                           received) is None:
            self._pending = path
            self._pending_since = received  # when it came off the bus

    # --- geometry helpers -----------------------------------------------------------------
    def position_xy(self) -> tuple[float, float] | None:
        s = self.link.state
        if not s.position_seen or self.frame is None:
            return None
        return self.frame.to_local(s.lon_deg, s.lat_deg)

    def _zones_at(self, alt_m: float) -> tuple[Zone, ...]:
        return at_altitude(self._zones, alt_m)

    def _speed(self) -> float:
        n, e, _d = self.link.state.velocity_ned
        return math.hypot(n, e)

    # --- the control loop -----------------------------------------------------------------
    def _replay_due(self) -> None:
        """Publish again what the restored state had done (``REPLAYED``), once, when due; not
        if another mission replaced it meanwhile."""
        if not self._replay or time.monotonic() < self._replay_at:
            return
        replay, self._replay = self._replay, []
        if self.mission_id != self._replay_mission:
            return
        for event, target in replay:
            self._progress(event, target_id=target, detail=REPLAYED)

    async def _control_loop(self, stop: asyncio.Event) -> None:
        while not stop.is_set():
            self._replay_due()
            self._drain()
            self._validity_tick()
            self._applying = None
            try:
                await self._control_step()
            except LinkError as error:  # rejected, timed out, link down: reported, retried
                log.warning("autopilot call failed (will retry): %s", error)
                emit("retry", reason=str(error)[:500], kind=type(error).__name__)
                await asyncio.sleep(0.5)
            except Exception as error:  # a bug or an input nobody foresaw: keep serving
                self._step_failed(error)
                await asyncio.sleep(0.5)  # a bug that repeats does not spin
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._wake.wait(), self._sleep_s())
            self._wake.clear()
            self.wakeups += 1

    def _sleep_s(self) -> float:
        """How long the loop may sleep: until its next deadline (``MAX_SLEEP_S``)."""
        now = time.monotonic()
        wake = now + MAX_SLEEP_S
        if self.phase is Phase.TAKING_OFF or (self._pending is not None
                                              and self._pending_hold is None):
            wake = now + POLL_S
        if self._replay:
            wake = min(wake, self._replay_at)
        lease = self.lease.deadline(now)
        if lease is not None:
            wake = min(wake, lease)
        if self._validity_due is not None:
            wake = min(wake, now + (self._validity_due - wire.utc_now()).total_seconds())
        wall = time.time()
        for hold in (self._separation_due(), self._pending_hold):
            if hold is not None:
                wake = min(wake, now + hold.until_unix - wall)
        if self.path is not None and self.phase in (Phase.FLYING, Phase.HOLDING):
            wake = min(wake, self._supervise_at)
            if self.opt.geofence:
                wake = min(wake, self._fence_at + FENCE_PERIOD_S)
        return max(wake - now, MIN_SLEEP_S)

    def _step_failed(self, error: Exception) -> None:
        """A control step raised: counted and logged as a rejection of the path it was
        applying (dropped, so it is not tried again), else of the step itself (a path
        waiting to be flown stays)."""
        applying, self._applying = self._applying, None
        if applying is not None:
            sender, what = self._key("path"), f"path {applying.path_revision}"
            if self._pending is applying:
                self._pending = None
                self._pending_since = None
        else:
            sender, what = "control loop", "step"
        self.rejections.failed(sender, what, error)
        emit("error", reason=self.rejections.last)

    def _report_streams(self) -> None:
        s = self.link.state
        for name, count in s.stream_restarts.items():
            if self._streams_told.get(name) != count:
                self._streams_told[name] = count
                emit("stream", name=name, restarts=count, error=s.stream_errors.get(name, ""))

    def _refresh(self) -> None:
        """A driver that computes its state on demand (the kinematic sim's ``refresh``: it
        steps from event to event) brings it up to now before it is read."""
        self.link.refresh()

    async def _control_step(self) -> None:
        self._refresh()
        connected = self.link.state.connected
        was_connected = self.link_machine.state in (LinkPhase.UP, LinkPhase.RESYNC_DUE)
        if connected != was_connected:
            emit("link", connected=connected)
            if connected:
                self.link_machine.fire(
                    LinkEvent.BACK if self.mission is not None else LinkEvent.BACK_EMPTY,
                    "the autopilot is heard again")
                self._fence_key = None
            else:
                self.link_machine.fire(LinkEvent.LOST, "the autopilot is not heard")
        self._report_streams()
        s = self.link.state
        if not connected or not (s.position_seen and s.air_known):
            return  # not before knowing where it is and whether it flies
        if self.phase is Phase.IDLE and s.in_air and s.armed:
            # already flying (this agent was restarted): take over
            self.machine.fire(Event.TAKE_OVER, "the vehicle is already in the air: taking over")
        if self.link_machine.state is LinkPhase.RESYNC_DUE:
            await self._resync()
        if self.phase is Phase.TAKING_OFF:
            await self._check_takeoff()
        if await self._lease_rule():
            self._track_progress()  # a target passed while braking still counts
            self._keep()
            return  # holding for the map: no new path, no next window until it is back
        if self._pending is not None and self.phase is not Phase.TAKING_OFF:
            self._applying = self._pending
            await self._apply_path(self._pending)
            self._applying = None
        await self._hold_first()
        self._track_progress()
        self._keep()  # a target reached: kept before anything else (a kill loses none)
        if self._next_window is not None and self._pending is None \
                and self._separation_due() is None:
            await self._continue_window(self._next_window)
        await self._supervise()
        if self.opt.geofence:
            await self._update_fence()
        self._keep()

    # --- paths ----------------------------------------------------------------------------
    def _done(self) -> set[str]:
        return set(self.targets_done)

    async def _apply_path(self, path: wire.Path) -> None:
        assert self.frame is not None
        flat = flatten(path, self.frame.to_local)
        pos = self.position_xy()
        received = self._pending_since or time.monotonic()
        if path.mission_id != self.mission_id:
            self.mission_id = path.mission_id
            # what the planner knows was visited (e.g. before this agent was restarted)
            self.targets_done = list(path.done_targets)
        if not flat.points:
            log.warning("path %d has no points", path.path_revision)
            self._pending = None
            return
        s = self.link.state
        if self.phase in (Phase.IDLE, Phase.LANDED):
            if not s.in_air and not s.armed:
                ground = self._separation(path, flat, 0)
                if ground is not None and ground.vertex == 0:  # a later take-off
                    if self._pending_hold != ground:
                        log.info("path %d: %s, on the ground until %s", path.path_revision,
                                 SEPARATION_REASON, ground.until_unix)
                        emit("separation", path_revision=path.path_revision, vertex=0,
                             until=ground.until_unix, on_ground=True)
                    self._pending_hold = ground
                    return  # still pending: it takes off once the hold is over
                self._pending_hold = None
                await self._first_flight(path, flat, received)
            return  # armed on the ground (not by us): wait until it is disarmed or flies
        if pos is None or s.flight_mode == "TAKEOFF":
            return  # PX4's own takeoff: never switch modes as it completes (it ends the mission)
        if s.in_air and math.isfinite(s.abs_alt_m) and \
                abs(s.rel_alt_m - path.altitude_m) > LEVEL_TOL_M:
            await self._level_first(pos, path)
            return  # still pending: joined once at the path's altitude
        zones = self._zones_at(path.altitude_m)
        k = choose_join(pos, flat.points, zones, prefers_first(flat, self._done()))
        if k is not None and k >= 1:
            k, here = self._join_at_hold(pos, path, flat, k, zones)
            if here is not None:  # the held leg's start is out of reach: wait where it is
                if self._pending_hold != here:
                    emit("separation", path_revision=path.path_revision, vertex=here.vertex,
                         until=here.until_unix, on_ground=False, where_it_is=True)
                self._pending_hold = here
                if self.phase is not Phase.HOLDING:  # on the route it flies, braking
                    stop_m = lease_stop_m(self._speed(), self.link.hold_decel_m_s2,
                                          LEASE_REACTION_S)
                    await self._hold_on_route(stop_on_route(pos, self._route_ahead(), stop_m),
                                              pos, SEPARATION_REASON)
                return  # still pending: joined once the hold is over
        if k is not None and k > 1:
            # joined ahead: the targets behind were visited (by this vehicle, before). Passed
            # under this agent's own mission (e.g. during a link gap): each one is reported,
            # once, in order. After a take-over (a restart: no mission yet) they are taken as
            # visited only: the last agent may have reported them already
            passed = passed_targets(flat, k, self._done())
            announce = self.mission is not None
            for target in passed:
                self.targets_done.append(target)
                if announce:
                    self._keep()  # kept before it is published
                    self._progress("target_reached", target_id=target)
            log.warning("joined path %d ahead, at vertex %d; taken as visited: %s",
                        path.path_revision, k, passed)
        if k is None:
            if self.phase is not Phase.HOLDING:
                await self._hold(pos, f"no clear join onto path {path.path_revision}")
            return  # retried on the next step (zones may change, a new path may come)
        mission = await self._upload(flat, k, path)
        t_up = time.monotonic()
        was_holding = self.phase is Phase.HOLDING
        self._adopt(path, flat, mission)
        if not await self._confirm_current(mission):
            return  # re-uploaded on the next step
        if was_holding or s.flight_mode != "MISSION":
            await self.link.start_mission()
        t_cont = time.monotonic()
        emit("repair", path_revision=path.path_revision, map_revision=path.map_revision,
             items=len(mission.specs), join_vertex=k,
             upload_ms=round((t_up - received) * 1e3, 1),
             continue_ms=round((t_cont - received) * 1e3, 1), was_holding=was_holding)
        if was_holding:
            self._resumed(f"new path {path.path_revision}")
        elif self.phase is Phase.LANDING:
            self.machine.fire(Event.NEW_PATH, f"new path {path.path_revision} before touch-down")

    async def _confirm_current(self, mission: pl.MissionPlan) -> bool:
        """PX4 took the item flagged current on upload (it says so in MISSION_CURRENT), or a
        bounded set-current makes it; False (the path is pending again: re-uploaded on the
        next step) if neither is confirmed."""
        total = len(mission.specs)
        try:
            if not await self.link.wait_current(mission.start, total, CURRENT_ON_UPLOAD_S):
                await self.link.set_current(mission.start, total)
        except CurrentNotConfirmed as error:
            emit("error", reason=f"{error}: uploading again")
            log.warning("%s: uploading again", error)
            if self.path is not None:
                self._pending = self.path
            return False
        self._set_current_done()
        return True

    async def _continue_window(self, vertex: int) -> None:
        path, flat = self.path, self.flat
        self._next_window = None
        if path is None or flat is None:
            return
        t0 = time.monotonic()
        mission = await self._upload(flat, vertex, path)
        self._adopt(path, flat, mission)
        if not await self._confirm_current(mission):
            return
        if self.link.state.flight_mode != "MISSION":
            await self.link.start_mission()
        emit("window", first_vertex=vertex, last_vertex=mission.last_vertex,
             ms=round((time.monotonic() - t0) * 1e3, 1))

    async def _first_flight(self, path: wire.Path, flat: Flat, received: float) -> None:
        """Upload the mission with its takeoff item, arm, start: PX4 takes off and flies on."""
        try:
            mission = await self._upload(flat, 0, path, takeoff=True)
            self._adopt(path, flat, mission)
            if not await self._confirm_current(mission):
                return
            await self.link.arm()
            await self.link.start_mission()
        except LinkError:
            if self._pending is None:
                self._pending, self._pending_since = path, received  # tried again
            raise
        self._takeoff_at = time.monotonic()
        self._takeoff_received = received
        self.machine.fire(Event.TAKEOFF, f"path {path.path_revision}: takeoff to "
                        f"{path.altitude_m:g} m above home (mission item)")
        emit("takeoff", path_revision=path.path_revision, altitude_m=path.altitude_m,
             items=len(mission.specs), ms=round((time.monotonic() - received) * 1e3, 1))

    async def _check_takeoff(self) -> None:
        """TAKING_OFF ends when PX4 has moved past the takeoff item and the altitude is
        reached (FLYING), or fails when PX4 stays on (or goes back to) the ground."""
        s, m, path = self.link.state, self.mission, self.path
        assert m is not None and path is not None
        if await self._takeoff_level():
            return  # the same takeoff, to the newer path's altitude: checked on the next step
        current = self._current_item()
        if current is not None and current > 0 and s.in_air and \
                s.rel_alt_m >= path.altitude_m - TAKEOFF_TOL_M:
            self._takeoff_tries = 0
            self.machine.fire(Event.TAKEOFF_DONE, f"takeoff done at {s.rel_alt_m:.1f} m")
            emit("started", path_revision=path.path_revision, items=len(m.specs),
                 alt_m=round(s.rel_alt_m, 2),
                 ms=round((time.monotonic() - self._takeoff_received) * 1e3, 1))
            return
        waited = time.monotonic() - self._takeoff_at
        on_ground = not s.in_air and (not s.armed or s.flight_mode == "HOLD")
        timeout = 60.0 + 3.0 * path.altitude_m
        if (waited > TAKEOFF_GRACE_S and on_ground) or waited > timeout:
            self._takeoff_tries += 1
            why = (f"takeoff failed: {'still on the ground' if on_ground else 'not at altitude'}"
                   f" after {waited:.0f} s (altitude {s.rel_alt_m:.1f} m, mode "
                   f"{s.flight_mode}, armed {s.armed})")
            emit("error", reason=why, attempt=self._takeoff_tries)
            if not on_ground:  # flying, if low: the mission goes on (its waypoints climb)
                self.machine.fire(Event.TAKEOFF_LOW, why)
                return
            self.machine.fire(Event.TAKEOFF_FAILED, why)
            if self._takeoff_tries < TAKEOFF_TRIES and self._pending is None:
                self._pending, self._pending_since = path, time.monotonic()
                self.path = None  # the same path again, from the ground

    async def _takeoff_level(self) -> bool:
        """A newer path at another altitude than the takeoff climbs to (deconfliction's level
        change made just after the first path): its mission is uploaded now, with its own
        takeoff item, so the climb goes on (or stops) at its altitude and the takeoff is done
        there. The planner's intent climbs straight to the new level: the vehicle never climbs
        through the level it was moved away from, nor stops at it, and the mission's speed
        item is flown after the takeoff as on a first flight. True when it did so."""
        s, path, p = self.link.state, self.path, self._pending
        if p is None or path is None or not s.in_air or p.mission_id != path.mission_id or \
                abs(p.altitude_m - path.altitude_m) <= LEVEL_TOL_M or self.frame is None:
            return False
        flat = flatten(p, self.frame.to_local)
        if not flat.points:
            return False
        mission = await self._upload(flat, 0, p, takeoff=True)
        self._adopt(p, flat, mission)
        log.info("takeoff: path %d flies at %g m: the takeoff climbs to it", p.path_revision,
                 p.altitude_m)
        emit("takeoff_level", path_revision=p.path_revision, altitude_m=p.altitude_m,
             at_m=round(s.rel_alt_m, 2))
        if await self._confirm_current(mission) and s.flight_mode != "MISSION":
            await self.link.start_mission()
        return True

    async def _upload(self, flat: Flat, first_vertex: int,
                      path: wire.Path, takeoff: bool = False) -> pl.MissionPlan:
        zones = self._zones_at(path.altitude_m)
        radii = pl.acceptance_radii(flat, zones, path.speed_m_s, self.opt.acceptance_m)
        short = pl.corner_shortfalls(flat, zones, path.speed_m_s)
        if short and self._margin_told != path.path_revision:
            self._margin_told = path.path_revision
            emit("margin", path_revision=path.path_revision, vertices=short[:20],
                 need_m=round(pl.MIN_ACCEPTANCE_M + pl.corner_overshoot_m(path.speed_m_s), 2))
        sep = self._separation(path, flat, first_vertex)
        while True:
            mission = pl.build_mission(flat, first_vertex, path.altitude_m, path.speed_m_s,
                                       self._done(), self._window, radii, takeoff,
                                       stop_vertex=sep.vertex if sep is not None else None)
            try:
                up_s, verify_s = await self.link.upload_mission(mission.specs, mission.start)
            except UploadRejected as error:
                if error.too_many and len(mission.specs) > 3:
                    self._window = max(1, (len(mission.specs) - 2) // 2)
                    log.warning("%s: uploading in windows of %d waypoints", error,
                                self._window)
                    continue
                raise
            emit("upload", path_revision=path.path_revision, items=len(mission.specs),
                 first_vertex=first_vertex, last_vertex=mission.last_vertex,
                 current=mission.start, upload_ms=round(up_s * 1e3, 1),
                 verify_ms=round(verify_s * 1e3, 1))
            stops = sep is not None and mission.last_vertex == sep.vertex
            self._sep_stop = (mission, sep) if stops and sep is not None else None
            if stops and sep is not None:
                emit("separation", path_revision=path.path_revision, vertex=sep.vertex,
                     until=sep.until_unix, on_ground=False)
            return mission

    # --- deconfliction holds (wall clock) -------------------------------------------------
    @staticmethod
    def _separation(path: wire.Path, flat: Flat, from_vertex: int) -> VertexHold | None:
        """The first deconfliction hold of ``path`` still due at or after ``from_vertex``
        (``fleet.vehicle.separation_hold``: by the fleet's wall clock, never the autopilot's
        simulated time)."""
        if not path.holds:
            return None
        return hold_vertex(flat.seg_legs, path.holds, from_vertex, time.time())

    def _separation_due(self) -> VertexHold | None:
        """The hold the flown mission ends at, while it is not over (None: none)."""
        stop = self._sep_stop
        if stop is None or stop[0] is not self.mission or time.time() >= stop[1].until_unix:
            return None
        return stop[1]

    def _join_at_hold(self, pos: tuple[float, float], path: wire.Path, flat: Flat, k: int,
                      zones: tuple[Zone, ...]) -> tuple[int, VertexHold | None]:
        """Joining toward vertex ``k`` on a leg that must wait at its start (vertex ``k - 1``,
        a hold still due, e.g. "hold where you are", or a restart at the hold point): fly to
        that start and wait there, if it is near (``JOIN_FAR_M``) and the way there is clear
        (``k - 1``, None); else wait where it is (``k``, the hold), as the sim node stops on
        such a leg at once. No hold due there: ``k``, None."""
        sep = self._separation(path, flat, k - 1)
        if sep is None or sep.vertex != k - 1:
            return k, None
        back = flat.points[k - 1]
        if math.dist(pos, back) <= JOIN_FAR_M and segment_clear(pos, back, zones):
            return k - 1, None
        return k, sep

    # --- what a KeepsAgentState driver keeps across a restart -----------------------------
    def _keep(self) -> None:
        """Hand the driver the agent's own state when it changed (the flown path, with its
        deconfliction holds; the targets done; the mission completed)."""
        link = self.link
        if not isinstance(link, KeepsAgentState):
            return
        path = self._pending if self._pending_hold is not None and self._pending is not None \
            else self.path
        key = (id(path), path.path_revision if path else 0, self.mission_id,
               tuple(self.targets_done), self._completed_mission)
        if key == self._kept:
            return
        link.persist_agent_state({
            "version": AGENT_STATE_VERSION,
            "path": path.model_dump(mode="json") if path is not None else None,
            "mission_id": self.mission_id, "targets_done": list(self.targets_done),
            "completed_mission": self._completed_mission})
        self._kept = key

    def _restore(self) -> None:
        """What the driver kept of the last run (``_keep``): the flown path is pending again
        (joined from where the driver says the vehicle is; its holds still count by their
        wall-clock ``until``). Unusable: logged and ignored."""
        link = self.link
        if not isinstance(link, KeepsAgentState) or not link.restored_agent_state:
            return
        data = link.restored_agent_state
        try:
            if data.get("version") != AGENT_STATE_VERSION:
                raise ValueError(f"version {data.get('version')!r}")
            raw = data.get("path")
            path = wire.Path.model_validate(raw) if raw is not None else None
            if path is not None and (path.fleet != self.fleet or path.uav_id != self.uav_id):
                raise ValueError("a path of another vehicle")
            targets = [str(t) for t in data.get("targets_done") or []]
            completed = data.get("completed_mission")
        except (ValueError, TypeError, AttributeError) as error:
            log.error("ignoring the unusable agent state the driver kept: %s", error)
            return
        self._completed_mission = str(completed) if completed else None
        if path is None:
            return
        self.mission_id = path.mission_id
        self.targets_done = targets
        self._replay = [("target_reached", t) for t in targets]
        if self._completed_mission == path.mission_id:
            self._replay.append(("mission_complete", None))
        self._replay_mission = path.mission_id
        self._replay_at = time.monotonic() + REPLAY_AFTER_S
        if self._completed_mission != path.mission_id:
            self._pending, self._pending_since = path, time.monotonic()
            self._restored = path
        log.warning("resumed from the driver's state: path %d of mission %s, done %s",
                    path.path_revision, path.mission_id, targets)

    def _adopt(self, path: wire.Path, flat: Flat, mission: pl.MissionPlan) -> None:
        if self._pending is path:
            self._pending = None
            self._pending_since = None
        self.path, self.flat, self.mission = path, flat, mission
        self._pending_hold = None
        self._known_current = mission.start
        self._fresh_after = None  # progress samples after this seq are ours

    def _set_current_done(self) -> None:
        """The current item is confirmed: MISSION_CURRENT samples from now on are of our
        mission (MAVLink is processed in order; earlier ones may be the previous mission's)."""
        self._fresh_after = self.link.state.progress_seq - 1

    # --- progress -------------------------------------------------------------------------
    def _current_item(self) -> int | None:
        """The autopilot's current item of *our* mission, or None if not known yet."""
        m, s = self.mission, self.link.state
        if m is None:
            return None
        fresh = self._fresh_after is not None and s.progress_seq > self._fresh_after
        if not fresh or s.mission_total != len(m.specs):
            return self._known_current  # not ours yet (or a stray sample): the last one
        self._known_current = s.mission_current
        return s.mission_current

    def _track_progress(self) -> None:
        m, flat = self.mission, self.flat
        if m is None or flat is None or self.phase is Phase.TAKING_OFF:
            return
        current = self._current_item()
        if current is None:
            return
        finished = current >= len(m.specs) - 1 and self.link.state.flight_mode == "HOLD" \
            and self.phase is not Phase.HOLDING
        for i, target in enumerate(m.targets):
            if target is None or target in self.targets_done:
                continue
            passed = i < current or (finished and i == current)
            if passed:
                self.targets_done.append(target)
                self._keep()  # kept before it is published: a restart never repeats it
                self._progress("target_reached", target_id=target)
        # a window ends: the next one is uploaded from its last vertex
        if not m.complete and not m.cut and current >= len(m.specs) - 1 \
                and self._pending is None:
            self._next_window = m.last_vertex

    def _state_now(self) -> wire.VehicleState:
        s = self.link.state
        m = self.mission
        phase = self.phase
        simple = {Phase.IDLE: wire.VehicleState.IDLE, Phase.LANDED: wire.VehicleState.LANDED,
                  Phase.TAKING_OFF: wire.VehicleState.CLIMBING,
                  Phase.HOLDING: wire.VehicleState.HOLDING,
                  Phase.LANDING: wire.VehicleState.LANDING}
        if phase is Phase.HOLDING and not self._stands():
            return wire.VehicleState.EN_ROUTE  # braking onto (or flying to) its hold point
        if phase in simple:
            return simple[phase]
        if s.landed_state == "LANDING" or s.flight_mode == "LAND":
            return wire.VehicleState.LANDING
        current = self._current_item()
        if m is not None and current is not None and 0 <= current < len(m.targets):
            target = m.targets[current]
            if target is not None and target not in self.targets_done:
                v = m.vertices[current]
                pos = self.position_xy()
                if v is not None and pos is not None and self.flat is not None and \
                        math.dist(pos, self.flat.points[v]) <= self.opt.acceptance_m:
                    return wire.VehicleState.AT_TARGET
        if s.flight_mode == "HOLD" and m is not None and current is not None and \
                current >= len(m.specs) - 1 and self._stands():
            return wire.VehicleState.HOLDING
        return wire.VehicleState.EN_ROUTE

    def _stands(self) -> bool:
        """Slower than the driver's ``still_m_s`` (PX4: 0.5 m/s, its hover wanders; the
        kinematic sim: 0, its motion is exact): a vehicle in the HOLDING phase is reported
        ``HOLDING`` only then. Braking onto (or flying to) its hold point it is en route: a
        HOLDING with a speed would be a lie about the vehicle."""
        n, e, _d = self.link.state.velocity_ned
        return math.hypot(n, e) <= self.link.still_m_s

    # --- the exact track -----------------------------------------------------------------
    def _track_sample(self) -> None:
        """A position sample from the autopilot (``Link.on_position``): logged, after the
        position of every mission item reached since the previous sample (the vehicle turned
        there: a straight line between two samples would cut that corner)."""
        if not self.track.enabled or self.frame is None:
            return
        s = self.link.state
        if not s.position_seen:
            return
        now = time.monotonic()
        m, flat = self.mission, self.flat
        current = self._current_item()
        take_turns = getattr(self.link, "take_turn_points", None)  # the kinematic driver's
        if take_turns is not None:  # every point where it turned, started or stopped: exact
            for lon, lat, alt in take_turns():
                self.track.point(self.frame.to_local(lon, lat), alt, now, "turn")
        elif m is not None and flat is not None and current is not None:
            if self._track_item is not None and self._track_item[0] is m:
                for i in range(self._track_item[1], min(current, len(m.vertices))):
                    v = m.vertices[i]
                    if v is not None and m.specs[i].command == CMD_NAV_WAYPOINT:
                        self.track.point(flat.points[v], s.rel_alt_m, now, "item_reached")
            self._track_item = (m, current)
        self.track.point(self.frame.to_local(s.lon_deg, s.lat_deg), s.rel_alt_m, now,
                         self.state.value)

    # --- the hold rule --------------------------------------------------------------------
    def _ahead(self) -> list[tuple[float, float]]:
        m, flat = self.mission, self.flat
        if m is None or flat is None:
            return []
        current = self._current_item()
        start = m.first_vertex
        if current is not None:
            vs = [v for v in m.vertices[max(current, 0):] if v is not None]
            start = vs[0] if vs else (m.last_vertex + 1 if m.cut else len(flat.points) - 1)
        return flat.points[start:]

    async def _hold_first(self) -> None:
        """A map change that makes the leg being flown (here → the next waypoint) enter a
        zone: hold at once, before the repaired path is there (it resumes the flight), so the
        vehicle is held while the repair is uploaded and confirmed rather than flying on
        toward the old corner. It holds at the hold rule's point (``decide_hold``: just before
        the zone; where it is only when that is within the braking distance), commanded now
        (a reposition on the leg being flown): never hundreds of metres early while the
        repair may be on its way. Flying to such a hold point, a new zone across the rest of
        the way moves the hold point back the same way."""
        if self._zones_checked == self._zones_version:
            return
        self._zones_checked = self._zones_version
        path, pos = self.path, self.position_xy()
        if path is None or pos is None:
            return
        if self.phase is Phase.HOLDING:
            target = self._held_at
        elif self.phase is Phase.FLYING:
            target = None
        else:
            return
        if self._pending is not None and self._pending.map_revision >= self._map_revision:
            return  # the repair is already here: it is flown next
        ahead = self._ahead()
        if not ahead:
            return
        zones = self._zones_at(path.altitude_m)
        if self.phase is Phase.HOLDING:
            if target is None or segment_clear(pos, target, zones):
                return  # held by a mission cut, or the way to the hold point is clear
            ahead = [target]
        elif segment_clear(pos, ahead[0], zones):
            return
        prev = self._prev_hold[1] if self._prev_hold is not None \
            and self._prev_hold[0] == path.path_revision else None
        d = pl.decide_hold(pos, ahead, zones, path.map_revision >= self._map_revision,
                           self._speed(), self.link.hold_decel_m_s2, prev)
        if d.hold_at is None:
            return
        self._prev_hold = (path.path_revision, d.hold_at)
        hit = [z.id for z in zones if not segment_clear(pos, ahead[0], [z])]
        reason = d.reason or f"zone {', '.join(hit)} across the leg being flown"
        reason = f"map revision {self._map_revision}: {reason} (hold first)"
        if d.inside and d.hold_at == pos and self.phase is Phase.FLYING:
            await self._stop_inside(pos, reason)
        else:
            await self._hold(d.hold_at, reason)

    async def _stop_inside(self, pos: tuple[float, float], reason: str) -> None:
        """Stop as soon as it can inside a zone (the hold rule: inside, with a path not valid
        for the map): on the route ahead, where braking after ``LEASE_REACTION_S`` ends, or at
        the route's end if that is nearer (an escape's end: outside the zone) -- as the lease
        hold stops. Not a reposition to ``pos``, where it is: moving, the vehicle brakes past
        it and flies back to it, and ``pos`` is already behind it when the command acts (the
        position read before the step's awaits). Out of the zone by then (an escape near its
        end), it flew back in: issue 17, 11 entries up to 7.3 m deep at 50 UAVs. A zone the
        route enters ahead (another one, or this one again) moves the stop back to
        ``HOLD_BUFFER_M`` before its entry, never nearer than the braking distance (review
        NOTE V-a: the reaction's metres were flown into a zone across the route)."""
        self._refresh()  # from where it is now (a driver that computes its state on demand)
        pos = self.position_xy() or pos
        speed, decel = self._speed(), self.link.hold_decel_m_s2
        ahead = self._route_ahead()
        stop_m = lease_stop_m(speed, decel, LEASE_REACTION_S)
        if self.path is not None:  # never past the entry of another zone it can stop before
            zones = self._zones_at(self.path.altitude_m)
            entry = first_entry(zone_intervals(Polyline([pos, *ahead]), zones), 0.0,
                                frozenset(inside(zones, pos)))
            if entry is not None:
                stop_m = min(stop_m, max(entry.s_in - HOLD_BUFFER_M,
                                         braking_distance(speed, decel)))
        await self._hold_on_route(stop_on_route(pos, ahead, stop_m), pos, reason)

    async def _lease_rule(self) -> bool:
        """The lost-link rule (``fleet.vehicle.rules.LeaseHold``): True while the vehicle
        holds because its map lease ran out (it holds where it is, once, and stays until the
        lease is fresh again, then flies the newest path it has from there)."""
        now = time.monotonic()
        fresh = self.lease.fresh(now)
        pos = self.position_xy()
        if not fresh and not self._lease_hold.holding and not (
                self.phase is Phase.HOLDING or (self.phase is Phase.FLYING and pos is not None)):
            return False  # on the ground, taking off, landing: as it is
        if not fresh and not self._lease_hold.holding and self.mission is None \
                and self._pending is not None and self._pending is self._restored:
            # taken over after a restart, the lease not heard yet: the path it was flying (the
            # driver kept it) is joined first, so the stop is on that route, past its corners
            # (not where it is: braking straight on). A new path waits for the lease.
            return False
        speed, decel = self._speed(), self.link.hold_decel_m_s2
        step = self._lease_hold.step(
            fresh, 0, lambda: lease_stop_m(speed, decel, LEASE_REACTION_S),
            lambda: self.lease.reason(now))
        if step.ended:
            if self.phase is Phase.HOLDING and self.path is not None:
                self._pending = self._pending or self.path  # fly on from here
                emit("lease", fresh=True, map_revision=self._map_revision)
            return False
        if step.hold is None:
            return False
        if not step.started:
            return True
        stop_m, reason = step.hold
        if self.phase is Phase.HOLDING:  # held already (a zone): it stays, for the map now
            self._hold_reason = reason
        else:
            assert pos is not None
            try:
                await self._hold_on_route(stop_on_route(pos, self._route_ahead(), stop_m),
                                          pos, reason)
            except BaseException:
                self._lease_hold.held = None  # not held: tried again at the next step
                raise
            if self.machine.state is not Phase.HOLDING:  # the hold was not confirmed
                self._lease_hold.held = None  # not held (not confirmed): tried again
                return True
        emit("lease", fresh=False, reason=reason, map_revision=self._map_revision)
        return True

    def _route_ahead(self) -> list[tuple[float, float]]:
        """The route's vertices ahead (``_ahead``), up to a deconfliction hold the mission
        ends at: a stop on the route never passes it."""
        ahead = self._ahead()
        due = self._separation_due()
        if due is not None and self.flat is not None:
            ahead = ahead[:max(due.vertex - (len(self.flat.points) - len(ahead)) + 1, 1)]
        return ahead

    async def _hold_on_route(self, stop: RouteStop, pos: tuple[float, float],
                             reason: str) -> None:
        """Hold at ``stop``, on the route (checked against every zone known): on the leg
        being flown, a reposition there (the autopilot brakes onto it); beyond its next
        waypoint(s), the mission cut there (it turns at the corners on the way, never cutting
        one). A mission already cut (a hold ahead): where it is."""
        m, path = self.mission, self.path
        if stop.vertices_before == 0:
            await self._hold(stop.xy, reason)
        elif m is None or path is None or m.cut:
            await self._hold(pos, reason)
        else:
            await self._hold_ahead(pl.HoldDecision(stop.xy, reason,
                                                   vertices_before=stop.vertices_before,
                                                   distance_m=stop.distance_m), path)

    async def _supervise(self) -> None:
        path, m = self.path, self.mission
        s = self.link.state
        phase = self.phase
        if phase not in (Phase.FLYING, Phase.HOLDING, Phase.LANDING) or path is None \
                or m is None:
            return
        current = self._current_item()
        # completion
        if m.lands and not s.armed and not s.in_air and \
                s.landed_state in ("ON_GROUND", "UNKNOWN") and current is not None and \
                current > m.start:
            if self._completed_mission != path.mission_id:
                self._completed_mission = path.mission_id
                self.machine.fire(Event.TOUCHDOWN, "on the ground")
                self.machine.fire(Event.COMPLETE, f"mission {path.mission_id} complete")
                self._keep()  # before it is published
                self._progress("mission_complete")
                emit("complete", mission_id=path.mission_id, targets_done=self.targets_done)
            return
        if s.flight_mode == "LAND" or s.landed_state == "LANDING":
            self.machine.fire(Event.PX4_LANDS, f"PX4 lands ({s.flight_mode})")
            return
        if phase is Phase.LANDING or s.flight_mode == "TAKEOFF":
            return
        pos = self.position_xy()
        if pos is None:
            return
        now = time.monotonic()
        read = (path.path_revision, id(m), current, self._zones_version, self._map_revision,
                phase, self._pending is None, s.flight_mode)
        if read == self._supervised and now < self._supervise_at:
            return  # nothing it reads changed, and it was not due yet
        zones = self._zones_at(path.altitude_m)
        valid = path.map_revision >= self._map_revision
        prev = self._prev_hold[1] if self._prev_hold is not None \
            and self._prev_hold[0] == path.path_revision else None
        decel = self.link.hold_decel_m_s2  # the driver's braking, not a constant of ours
        d = pl.decide_hold(pos, self._ahead(), zones, valid, self._speed(), decel, prev)
        self._prev_hold = (path.path_revision, d.hold_at) if d.hold_at is not None else None
        if d.inside and d.hold_at is None and path.escape and \
                self._escaping_announced != path.path_revision:
            self._escaping_announced = path.path_revision
            self._progress("escaping", detail=f"leaving {', '.join(d.inside)}")
        speed = self._speed()
        due_m = speed * speed / (2 * decel) + speed * pl.HOLD_LOOKAHEAD_S + pl.HOLD_LOOKAHEAD_M
        due = d.distance_m <= due_m
        self._supervised = read
        self._supervise_at = now + SUPERVISE_EVERY_S
        if (d.hold_at is not None or d.inside) and not (phase is Phase.HOLDING
                                                        and self._stands()):
            # the decision moves with the vehicle: every wake, and at least every POLL_S (as
            # before; the autopilot's own clock may run faster than the wall's: a sim or an
            # emulator at --time-scale reports its simulated speed). Not while it stands held
            # (issue 17, session 10): where it stands, the decision changes only with what
            # ``read`` has (path, map, zones, mode, item), and at SUPERVISE_EVERY_S; polled at
            # 10 Hz, a held vehicle cost 2.4 % of a core (0.8 % flying), and at 50 UAVs most
            # vehicles hold after the edits
            self._supervised = None
            self._supervise_at = now + POLL_S
        if d.hold_at is not None and phase is Phase.FLYING and due:
            if d.inside and d.hold_at == pos:
                await self._stop_inside(pos, d.reason)
            elif d.vertices_before > 0 and self.flat is not None:
                await self._hold_ahead(d, path)
            else:
                await self._hold(d.hold_at, d.reason)
        elif d.hold_at is None and phase is Phase.HOLDING and self._pending is None:
            self._pending = path  # the route is clear again: fly the path on from here
            self._hold_reason = self._hold_reason or "the route is clear again"

    async def _hold_ahead(self, d: pl.HoldDecision, path: wire.Path) -> None:
        """Hold at a point beyond the next waypoint(s): fly the mission up to it (a mission cut
        at the hold point: PX4 holds at the end of a mission), so targets on the way are still
        visited and no corner is cut on the way there."""
        flat, m = self.flat, self.mission
        assert flat is not None and m is not None and d.hold_at is not None
        ahead_from = len(flat.points) - len(self._ahead())
        if m.cut:
            return
        radii = pl.acceptance_radii(flat, self._zones_at(path.altitude_m), path.speed_m_s,
                                    self.opt.acceptance_m)
        cut = pl.hold_mission(flat, ahead_from, d.vertices_before, d.hold_at, path.altitude_m,
                              path.speed_m_s, self._done(), radii, self._to_wgs84)
        up_s, _verify_s = await self.link.upload_mission(cut.specs, cut.start)
        before = (self.mission, self._known_current, self._fresh_after)
        self.mission = cut
        self._known_current = cut.start
        self._fresh_after = None
        if not await self._confirm_current(cut):
            # not held: a retry cuts the mission again (never "where it is" for want of it)
            self.mission, self._known_current, self._fresh_after = before
            return
        if self.link.state.flight_mode != "MISSION":
            await self.link.start_mission()
        self._hold_reason = d.reason
        self._held_at = None  # held by the mission's end, not a reposition
        self.machine.fire(Event.HOLD, d.reason)
        self._progress("holding", detail=d.reason[:512])
        lon, lat = self._to_wgs84(*d.hold_at)
        emit("hold", reason=d.reason, at=[lon, lat], map_revision=self._map_revision,
             path_revision=path.path_revision, by="mission", items=len(cut.specs),
             upload_ms=round(up_s * 1e3, 1))

    def _to_wgs84(self, x: float, y: float) -> tuple[float, float]:
        assert self.frame is not None
        return self.frame.to_wgs84(x, y)

    async def _level_first(self, pos: tuple[float, float], path: wire.Path) -> None:
        """Climb (or descend) to ``path``'s altitude where the vehicle is before joining it
        (``LEVEL_TOL_M``): a hold there at that altitude (a reposition; moving, at the stop
        point on the leg being flown, as the lease hold brakes), commanded once per path;
        the path stays pending and is joined from the hold once the vehicle is level."""
        if self._leveling == path.path_revision:
            return
        self._leveling = path.path_revision
        s = self.link.state
        xy = pos
        if self.phase is Phase.HOLDING and self._held_at is not None:
            xy = self._held_at  # held already (before a zone, say): it climbs there
        elif not self._stands() and self.path is not None:
            stop = stop_on_route(pos, self._route_ahead(), lease_stop_m(
                self._speed(), self.link.hold_decel_m_s2, LEASE_REACTION_S))
            if stop.vertices_before == 0:  # on this leg: brake onto it, climb there
                xy = stop.xy
        reason = (f"path {path.path_revision}: to {path.altitude_m:g} m above home where it "
                  f"is, from {s.rel_alt_m:.1f} m (level first)")
        await self._hold(xy, reason, s.abs_alt_m - s.rel_alt_m + path.altitude_m)

    async def _hold(self, xy: tuple[float, float], reason: str,
                    abs_alt_m: float | None = None) -> None:
        """Hold at ``xy``: a reposition there, at ``abs_alt_m`` (AMSL; None: where it is)."""
        assert self.frame is not None
        lon, lat = self.frame.to_wgs84(*xy)
        await self.link.goto(lat, lon, self.link.state.abs_alt_m if abs_alt_m is None
                             else abs_alt_m)
        if abs_alt_m is None:
            self._leveling = 0  # a hold where it is ends a level-first climb: asked again
        self._held_at = xy
        self._hold_reason = reason
        self.machine.fire(Event.HOLD, reason)
        self._progress("holding", detail=reason[:512])
        emit("hold", reason=reason, at=[lon, lat], map_revision=self._map_revision,
             path_revision=self.path.path_revision if self.path else 0, by="reposition")

    def _resumed(self, why: str) -> None:
        self.machine.fire(Event.RESUME, why)
        self._held_at = None
        self._progress("resumed", detail=(self._hold_reason or why)[:512])
        emit("resumed", why=why)
        self._hold_reason = ""

    # --- resync after a link loss ---------------------------------------------------------
    async def _resync(self) -> None:
        m = self.mission
        # the resync runs once, whatever its outcome (a failed one is not retried)
        self.link_machine.fire(LinkEvent.RESYNC, "the autopilot's mission is checked")
        if m is None:
            return
        same = await self.link.mission_matches(m.specs)
        emit("resync", mission_intact=same, current=self.link.state.mission_current,
             pending=self._pending is not None,
             autopilot_mission_id=self.link.state.mission_id)  # PX4: its mission checksum
        if not same and self.path is not None and self._pending is None and \
                self.phase is not Phase.TAKING_OFF:
            await self._apply_path(self.path)  # the same path again, from where it is

    # --- geofence -------------------------------------------------------------------------
    async def _update_fence(self) -> None:
        """Upload the fence when its *set* of zones changes (never before a path: the fence
        is built for the path's flight altitude)."""
        now = time.monotonic()
        path = self.path
        pos = self.position_xy()
        if path is None or pos is None or self.frame is None or \
                now - self._fence_at < FENCE_PERIOD_S:
            return
        self._fence_at = now
        fence = pl.select_fence(self._zones, pos, path.altitude_m, self.frame.to_wgs84,
                                self.opt.max_fence_items)
        key = (tuple(fence.zone_ids), tuple(fence.simplified))
        if key == self._fence_key or (self._fence_key is None and not fence.zone_ids):
            return
        t0 = time.monotonic()
        try:
            n = await self.link.upload_fence(fence.specs)
        except LinkError as error:
            log.warning("geofence not uploaded (retried in %g s): %s", FENCE_PERIOD_S, error)
            return
        self._fence_key = key
        emit("fence", items=n, zones=fence.zone_ids, simplified=fence.simplified,
             left_out=fence.left_out, map_revision=self._map_revision,
             alt_m=path.altitude_m, ms=round((time.monotonic() - t0) * 1e3, 1))

    # --- outputs --------------------------------------------------------------------------
    def _progress(self, event: str, target_id: str | None = None, detail: str = "") -> None:
        self._progress_pub.put(progress_bytes(
            fleet=self.fleet, uav_id=self.uav_id, mission_id=self.mission_id, event=event,
            target_id=target_id, path_revision=self.path.path_revision if self.path else 0,
            detail=detail))
        log.info("progress: %s %s %s", event, target_id or "", detail)

    def telemetry(self) -> wire.Telemetry | None:
        self._refresh()
        s = self.link.state
        if not s.position_seen:
            return None
        self._seq += 1
        n, e, d = s.velocity_ned
        m, flat = self.mission, self.flat
        leg: int | None = None
        next_target: str | None = None
        current = self._current_item()
        if m is not None and flat is not None and current is not None:
            for i in range(max(current, 0), len(m.specs)):
                v = m.vertices[i]
                if v is not None and leg is None and flat.seg_legs:
                    leg = flat.seg_legs[max(min(v - 1, len(flat.seg_legs) - 1), 0)]
                t = m.targets[i]
                if t is not None and t not in self.targets_done:
                    next_target = t
                    break
        self.state = self._state_now()
        waiting = self._waiting_for_separation(current)
        return telemetry_message(
            fleet=self.fleet, uav_id=self.uav_id, seq=self._seq,
            position=(s.lon_deg, s.lat_deg), alt_m=s.rel_alt_m, velocity_m_s=(e, n, -d),
            state=self.state, mission_id=self.mission_id,
            path_revision=self.path.path_revision if self.path else 0, leg_index=leg,
            next_target=next_target, targets_done=self.targets_done,
            rejections=self.rejections,
            hold_reason=self._hold_reason or (SEPARATION_REASON if waiting else ""),
            lease_fresh=self.lease.fresh(time.monotonic()), waiting_for_separation=waiting)

    def _waiting_for_separation(self, current: int | None) -> bool:
        """Waiting for a deconfliction hold's ``until``: on the ground before a later take-off,
        or at the hold point the flown mission ends at (its last item current, within
        ``SEPARATION_HOLD_AT_M`` of it and nearly still)."""
        n, e, _d = self.link.state.velocity_ned
        still = math.hypot(n, e) < SEPARATION_HOLD_SPEED_M_S
        pending = self._pending_hold
        if pending is not None and self._pending is not None \
                and time.time() < pending.until_unix:
            return self.phase in (Phase.IDLE, Phase.LANDED) or (
                self.phase is Phase.HOLDING and still)
        hold = self._separation_due()
        m, flat, here = self.mission, self.flat, self.position_xy()
        if hold is None or m is None or flat is None or current is None or here is None \
                or current < len(m.specs) - 1:
            return False
        return math.dist(here, flat.points[hold.vertex]) <= SEPARATION_HOLD_AT_M and still

    async def _telemetry_loop(self, stop: asyncio.Event, pub: zenoh.Publisher) -> None:
        """At ``rate_hz``, on a deadline (not a full period after each sample's work: that
        published ~1.4 % below the rate, review9 k9); a loop late by more than a period
        starts its clock again from now (no burst to catch up)."""
        period = 1.0 / self.opt.rate_hz
        due = time.monotonic()
        while not stop.is_set():
            try:
                telemetry = self.telemetry()
                if telemetry is not None:
                    payload = wire.to_json_bytes(telemetry)
                    self._status.latest = payload
                    self.track.flush()
                    pub.put(payload)
            except Exception as error:  # e.g. an autopilot sample no message takes: go on
                text = f"{type(error).__name__}: {error}"
                if text != self._telemetry_error:  # logged once, not 5 times a second
                    self._telemetry_error = text
                    log.error("telemetry not published: %s", text, exc_info=error)
            due = next_due(due, period, time.monotonic())
            await asyncio.sleep(max(due - time.monotonic(), 0.0))
