"""The simulated vehicle as a :class:`~fleet.vehicle.driver.VehicleDriver`: the kinematic point
mass of :mod:`sim_agents.vehicle.kinematics`, flying the mission items it is given.

It is a peer of the MAVSDK driver and of the fake one: the shared agent
(``fleet.vehicle.agent.VehicleAgent``) flies it with the same control logic. The motion is
the sim's own (its :class:`~sim_agents.vehicle.kinematics.Limits`, its exact trapezoidal
profile along straight lines, its vertical rate), integrated analytically between events: a
step of any length ends exactly at the next event (a waypoint reached, a hover over, a climb
or descent done, a stop after braking) and goes on from there, so the tick length does not
change the track.

How it flies a MAVLink mission (as an autopilot does, and as the fake does):

- ``DO_CHANGE_SPEED``: executed at once, never reported current; its param2 caps the speed
  (with ``Limits.max_speed_m_s``);
- ``NAV_TAKEOFF``: a vertical climb where it stands, at ``climb_rate_m_s``;
- ``NAV_WAYPOINT``: straight to its point; it turns there without slowing (the sim models no
  lateral acceleration) unless the waypoint is a *stop*: one with a hover time (param1 > 0,
  held for that long) or the mission's last waypoint (the mission ends there, in HOLD). The
  speed along the way never exceeds what lets it brake at ``max_accel_m_s2`` to stand still
  on the next stop; its altitude moves toward the item's at the vertical rate meanwhile;
- ``NAV_LAND``: to its point (a stop), then a vertical descent; on the ground it disarms.

**Hold** (:meth:`KinematicDriver.goto`, a reposition): HOLD mode at the point. Moving toward
it already with room to brake, it brakes onto it; otherwise it first brakes along its
heading (standing still after ``v² / 2a``), then flies to the point and stops on it.
:meth:`KinematicDriver.land` brakes likewise, then descends where it is.

Progress (``mission_current``) is reported on every change and once a second. The flight is
stepped from event to event (:meth:`KinematicDriver.next_event_s`: a waypoint reached, a hover
over, a stop, a climb or descent done; at least every ``IDLE_TICK_S``), not on a fixed tick:
between events the motion is analytic, and whoever reads the state in between (the agent's
telemetry and control loop, every command) first brings it up to now
(:meth:`KinematicDriver.refresh`, which publishes the state stream). ``max_items`` declares how many
mission items it takes (a longer upload is rejected as too many: the agent then uploads in
windows); ``None``: any number. It has no link fault switches (the fake,
``fleet.vehicle.fake.FakeDriver``, has them; ``crash`` is the process's
``--fault-crash-after-s``); every command is recorded in ``calls``. The
mission it holds, the commands and the state stream are every in-process autopilot's
(``fleet.vehicle.inprocess.InProcessAutopilot``); the flight is the sim's.

**Turn points** (:meth:`KinematicDriver.take_turn_points`): every point where it changed
direction while moving, came to a stop or started moving, in order; between two of them (and
the position samples) it flew a straight line, so the agent's track log, which adds them before
each sample, is exact even for a brake-and-fly-back inside one tick. Exact horizontally (what
the incursion check reads); the altitude between two points is the samples' (a climb that
levels off inside a tick is not a point).

**State file** (``state_file``): the vehicle's flight state (position, speed and heading,
altitude, armed, mode, the mission items and the current one, the hold point, the hover in
progress, the braking) and the agent's own part (:meth:`KinematicDriver.persist_agent_state`,
an opaque JSON-able dict) are written atomically (``fleet.vehicle.statefile.write_atomic``,
the sim node's writer) at every change of mode, item, arming or hold, and at least every
``STATE_EVERY_S`` while it moves or hovers. Built with a state file that exists, the driver
resumes from it: it stands (or flies) where it was, with its mission, so the agent sees a
vehicle already in the air and takes over (as with PX4 after an agent restart). A file that
cannot be used (not JSON, another version, another vehicle's) is logged and ignored: the
vehicle starts at ``home``, on the ground.
"""

from __future__ import annotations

import asyncio
import dataclasses
import json
import logging
import math
import time
from collections import deque
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from fleet.contract.geodesy import LocalFrame
from fleet.vehicle.driver import (
    CMD_DO_CHANGE_SPEED,
    CMD_NAV_LAND,
    CMD_NAV_TAKEOFF,
    CMD_NAV_WAYPOINT,
    RouteItem,
    UploadRejected,
)
from fleet.vehicle.fault_injection import CrashAfter
from fleet.vehicle.inprocess import PROGRESS_EVERY_S, STEP_S, InProcessAutopilot
from fleet.vehicle.statefile import write_atomic
from sim_agents.vehicle.kinematics import Limits, advance, time_to, vertical

log = logging.getLogger("sim_agents.vehicle.driver")
XY = tuple[float, float]
_EPS_M = 1e-9
_EPS_S = 1e-12
#: moving toward a hold point within this angle of its heading, it brakes onto the point
_ALIGNED_COS = math.cos(math.radians(1.0))
#: events one step may pass through before it gives up the rest of its time (a guard)
_MAX_EVENTS = 10_000
#: a change of heading by more than this (its sine) while moving is a turn point
_TURN_SIN = 1e-9
#: turn points kept while nobody takes them (the oldest dropped beyond)
_MAX_TURNS = 10_000
#: exact path points kept (know_exact; all forgotten beyond, then the latest path's)
_MAX_EXACT = 100_000
STATE_FILE_VERSION = 1
#: while it moves or hovers, the state file is rewritten at least this often (wall seconds)
STATE_EVERY_S = 1.0
#: the longest the flight loop sleeps between two events (the agent refreshes the state
#: whenever it reads it: :meth:`KinematicDriver.refresh`); progress goes out once a second
IDLE_TICK_S = PROGRESS_EVERY_S
#: the shortest: an event due at once (a zero-time change) is taken by the next step
MIN_TICK_S = 0.001


class KinematicDriver(InProcessAutopilot):
    """The simulated vehicle at ``home`` (lon, lat), on the ground, disarmed. ``time_scale``:
    simulated seconds per wall-clock second (the agent's own clocks are not scaled)."""

    def __init__(self, home: tuple[float, float] | None, *, limits: Limits | None = None,
                 ground_amsl_m: float = 0.0, max_items: int | None = None,
                 time_scale: float = 1.0, state_file: Path | None = None,
                 owner: str = "", crash: CrashAfter | None = None) -> None:
        #: ``home`` None: not placed yet (:meth:`place`): no position sample flows until then
        self.placed = home is not None
        home = home if home is not None else (0.0, 0.0)
        super().__init__(home, ground_amsl_m=ground_amsl_m, time_scale=time_scale)
        self.limits = limits or Limits()
        self.hold_decel_m_s2 = self.limits.max_accel_m_s2  # what the agent's hold counts on
        self.still_m_s = 0.0  # its motion is exact: it stands when its speed is 0
        self.max_items = max_items
        self.speed_m_s = 0.0  # along ``heading``
        self.heading: XY = (1.0, 0.0)
        self.vz_m_s = 0.0
        self.cruise_m_s = self.limits.max_speed_m_s  # the mission's speed (DO_CHANGE_SPEED)
        self._braking = False  # HOLD / LAND: standing still along the heading first
        self._stepped_at: float | None = None  # the flight stepped up to (monotonic, ``_run``)
        #: turn points not taken yet (local x, y, altitude), see :meth:`take_turn_points`
        self.turns: deque[tuple[float, float, float]] = deque(maxlen=_MAX_TURNS)
        #: (lat, lon in 1e-7 degrees) -> the exact (lon, lat) of a path point (know_exact)
        self.exact: dict[tuple[int, int], tuple[float, float]] = {}
        # the state file (module docstring); ``owner`` names the vehicle it belongs to
        self.home = home
        self.state_file = state_file
        self.owner = owner
        self._agent_state: dict[str, Any] | None = None
        #: what the agent saved in the previous run (None: nothing, or no state file)
        self.restored_agent_state: dict[str, Any] | None = None
        self.resumed = False  # it resumed from the state file
        self._saved_key: tuple[Any, ...] | None = None
        self._saved_at = -math.inf
        self._write_failed_at: float | None = None
        #: ``--fault-crash-after-s`` (``fleet.vehicle.fault_injection``): checked every step;
        #: before the exit the state file is written and ``before_crash`` runs (the agent's
        #: track log flushed)
        self.crash = crash
        self.before_crash: Callable[[], None] | None = None
        if state_file is not None and state_file.exists():
            self._restore(state_file)

    # --- the flight loop: from event to event -------------------------------------------
    async def _run(self) -> None:
        """Step when the next event is due (``next_event_s``: a waypoint reached, a hover
        over, a stop, a climb or descent done, the injected crash), at least every
        ``IDLE_TICK_S``; whoever reads the state in between (the agent's telemetry and
        control loop) refreshes it first. Between events the motion is one exact profile,
        so the track does not depend on when it is stepped."""
        self._stepped_at = time.monotonic()
        self._publish()
        while True:
            await asyncio.sleep(self._sleep_s())
            self.refresh()

    def refresh(self) -> None:
        """Fly up to now (wall time elapsed × ``time_scale``), then publish the state (the
        agent's ``on_position``); a no-op within a microsecond of the previous one."""
        if self._stepped_at is None:
            return  # not flying yet (``open``)
        now = time.monotonic()
        dt = now - self._stepped_at
        if dt < 1e-6:
            return
        self._stepped_at = now
        self.step(dt * self.time_scale)
        if now - self._progress_at >= PROGRESS_EVERY_S and self.items:
            self._send_progress()
        self._publish()

    def _sleep_s(self) -> float:
        wake = IDLE_TICK_S
        due = self.next_event_s()
        if due is not None:
            wake = min(wake, due / self.time_scale)
        if self.crash is not None:
            deadline = self.crash.deadline()
            if deadline is not None:
                wake = min(wake, deadline - time.monotonic())
            elif self.crash.limit_s is not None and self.armed:
                wake = min(wake, STEP_S)  # its clock starts once in the air
        if self.state_file is not None and (self.speed_m_s > 0.0 or self.vz_m_s != 0.0):
            wake = min(wake, STATE_EVERY_S)
        return max(wake, MIN_TICK_S)

    def next_event_s(self) -> float | None:
        """Simulated seconds until the flight's next event (see :meth:`_run`); None: none
        until a command."""
        a, rate = self.limits.max_accel_m_s2, self.limits.climb_rate_m_s
        if self.mode == "HOLD" or self.mode == "LAND":
            if self._braking:
                return self.speed_m_s / a
            if self.mode == "LAND":
                return max(self.alt_m, 0.0) / rate if self.alt_m > 0.0 else None
            if self.hold_xy is None:
                return None
            d = math.dist(self.xy, self.hold_xy)
            if d <= _EPS_M:
                return None
            return time_to(self.speed_m_s, d, d, self._v_max(), a)
        if self.mode != "MISSION" or not self.armed:
            return None
        i = self.current
        while i < len(self.items) and self.items[i].command == CMD_DO_CHANGE_SPEED:
            i += 1
        if i != self.current or i >= len(self.items):
            return 0.0
        item = self.items[i]
        if item.command == CMD_NAV_TAKEOFF:
            return abs(item.z - self.alt_m) / rate
        if item.command == CMD_NAV_WAYPOINT and self._hover_left is not None:
            return max(self._hover_left, 0.0)
        if item.command in (CMD_NAV_WAYPOINT, CMD_NAV_LAND):
            point = self._item_xy(item)
            d = math.dist(self.xy, point)
            if d <= _EPS_M:
                if item.command == CMD_NAV_LAND:
                    return max(self.alt_m, 0.0) / rate if self.alt_m > 0.0 else 0.0
                return 0.0
            stop = self._is_stop(i)
            stop_m = d if stop else max(self._stop_m(), d)
            return time_to(self.speed_m_s, stop_m, d, self._v_max(), a)
        return 0.0

    # --- the hooks of InProcessAutopilot --------------------------------------------------
    def _command(self, name: str, detail: str = "") -> None:
        """A command acts on the vehicle as it is now: flown up to now first."""
        self.refresh()
        super()._command(name, detail)

    async def _check_upload(self, specs: Sequence[RouteItem]) -> None:
        if self.max_items is not None and len(specs) > self.max_items:
            raise UploadRejected(f"mission upload: {len(specs)} items, it takes "
                                 f"{self.max_items} (TOO_MANY_MISSION_ITEMS)", too_many=True)

    async def upload_mission(self, specs: Sequence[RouteItem], current: int = 0
                             ) -> tuple[float, float]:
        """As every in-process autopilot; on disk before it is acknowledged (as PX4 stores a
        mission before its ack): a kill after the ack never resumes the previous mission."""
        took = await super().upload_mission(specs, current)
        self.write_state(time.monotonic())
        return took

    async def upload_fence(self, specs: Sequence[RouteItem]) -> int:
        count = await super().upload_fence(specs)
        self.write_state(time.monotonic())
        return count

    async def set_current(self, seq: int, total: int) -> None:
        await super().set_current(seq, total)
        self.write_state(time.monotonic())

    def _commanded(self, name: str) -> None:
        self._on_command(name)
        self.write_state(time.monotonic())  # the new mode on disk before it is acknowledged

    def _on_command(self, name: str) -> None:
        if name == "start_mission":
            self._braking = False
        elif name == "goto":
            assert self.hold_xy is not None
            self._braking = not self._can_brake_onto(self.hold_xy)
        else:  # land
            self._braking = self.speed_m_s > 0.0

    def know_exact(self, lonlat: Sequence[tuple[float, float]]) -> None:
        """The exact (lon, lat) of a path's points: a mission item whose 1e-7-degree position
        is one of them is flown to the exact point (as the sim node flies the path), not to
        its rounding (up to ~0.6 cm off: a path along a zone's edge would be flown inside)."""
        if len(self.exact) > _MAX_EXACT:
            self.exact.clear()
        for lon, lat in lonlat:
            self.exact[(round(lat * 1e7), round(lon * 1e7))] = (lon, lat)

    def _item_xy(self, item: RouteItem) -> XY:
        exact = self.exact.get((item.x, item.y))
        if exact is None:
            return super()._item_xy(item)
        return self.frame.to_local(*exact)

    def _publish(self) -> None:
        """As every in-process autopilot, and LANDING while it descends for a mission's
        NAV_LAND (as PX4 reports it; the agent's telemetry then says ``landing``)."""
        super()._publish()
        if self.state.landed_state == "IN_AIR" and self.mode == "MISSION" \
                and self.current < len(self.items) \
                and self.items[self.current].command == CMD_NAV_LAND \
                and math.dist(self.xy, self._item_xy(self.items[self.current])) <= _EPS_M:
            self.state.landed_state = "LANDING"

    def place(self, home: tuple[float, float]) -> None:
        """Stand at ``home`` (lon, lat), on the ground: where a vehicle started without one
        (``--start`` not given) stands once the first path says (its first point, as the sim
        node does). Only once, and only on the ground (a resumed vehicle is placed)."""
        if self.placed:
            return
        self.home, self.frame, self.xy, self.placed = home, LocalFrame.at(home), (0.0, 0.0), True
        log.info("placed at %.7f,%.7f (the first path's first point)", *home)

    def _position_flows(self) -> bool:
        return self.placed

    def velocity_enu(self) -> tuple[float, float, float]:
        hx, hy = self.heading
        return (hx * self.speed_m_s, hy * self.speed_m_s, self.vz_m_s)

    # --- the simulation -------------------------------------------------------------------
    def step(self, dt_s: float) -> None:
        """Advance ``dt_s`` simulated seconds (:meth:`fly`), then save the state file if due
        and check the injected crash."""
        self.fly(dt_s)
        now = time.monotonic()
        self.save_if_changed(now)
        if self.crash is not None:
            self.crash.check(self.armed and self.alt_m > 0.0, now, self._flush_before_crash)

    def _flush_before_crash(self) -> None:
        self.write_state(time.monotonic())
        if self.before_crash is not None:
            self.before_crash()

    def fly(self, dt_s: float) -> None:
        """Advance ``dt_s`` simulated seconds, event by event (each phase returns the time it
        used, at most what is left, ending exactly at its event)."""
        self.vz_m_s = 0.0
        left = dt_s
        for _ in range(_MAX_EVENTS):
            if left <= _EPS_S:
                return
            was = (self.xy, self.alt_m, self.heading, self.speed_m_s)
            used = self._phase(left)
            self._note_turn(*was)
            if used <= 0.0 and not self._changed:
                break  # nothing happens until a command: stand (or float) as it is
            left -= used
        else:
            if not self._capped:
                self._capped = True
                log.error("a step met %d events: the rest (%.3g s) is spent standing (the "
                          "track is no longer exact); logged once", _MAX_EVENTS, left)
        self._stand(left)

    def _note_turn(self, xy: XY, alt_m: float, heading: XY, speed: float) -> None:
        """After a phase that began at ``xy`` with ``heading`` and ``speed``: a turn point
        where it changed direction while moving or started moving (``xy``), or where it came
        to a stop (here). Between two turn points it flew a straight line."""
        if speed > 0.0:
            cross = heading[0] * self.heading[1] - heading[1] * self.heading[0]
            dot = heading[0] * self.heading[0] + heading[1] * self.heading[1]
            if abs(cross) > _TURN_SIN or dot < 0.0:
                self._turn(xy, alt_m)
            if self.speed_m_s == 0.0:
                self._turn(self.xy, self.alt_m)
        elif self.speed_m_s > 0.0:
            self._turn(xy, alt_m)

    def _turn(self, xy: XY, alt_m: float) -> None:
        if self.on_position is None:
            return  # nobody logs the track: nothing kept
        if not self.turns or self.turns[-1][:2] != xy:
            self.turns.append((xy[0], xy[1], alt_m))

    def take_turn_points(self) -> list[tuple[float, float, float]]:
        """Every turn point (:meth:`_note_turn`) since the last call, in order, as (lon, lat,
        altitude above home): what the agent's track log adds before each position sample,
        so a brake-and-fly-back (or a corner) inside one tick is in the log."""
        taken = [(*self.frame.to_wgs84(x, y), alt) for x, y, alt in self.turns]
        self.turns.clear()
        return taken

    _changed = False  # the last phase changed a state without using time (an event)
    _capped = False  # a step hit _MAX_EVENTS (logged once)

    def _phase(self, dt: float) -> float:
        self._changed = False
        if self.mode == "HOLD":
            if self._braking:
                return self._brake(dt)
            if self.hold_xy is None:
                return 0.0
            alt = self.hold_alt_m if self.hold_alt_m is not None else self.alt_m
            used, _arrived = self._fly_to(self.hold_xy, math.inf, self._v_max(), alt, dt,
                                          stop_there=True)
            return used
        if self.mode == "LAND":
            return self._brake(dt) if self._braking else self._descend(dt)
        if self.mode == "MISSION":
            return self._mission(dt)
        return 0.0

    def _stand(self, dt: float) -> None:
        """The rest of a step with nothing to do horizontally: altitude toward the hold's."""
        self.speed_m_s = 0.0 if not self._braking else self.speed_m_s
        if dt > 0 and self.mode == "HOLD" and self.hold_alt_m is not None and self.alt_m > 0:
            self.alt_m, self.vz_m_s = vertical(self.alt_m, self.hold_alt_m,
                                               self.limits.climb_rate_m_s, dt)

    def _mission(self, dt: float) -> float:
        while self.current < len(self.items) and \
                self.items[self.current].command == CMD_DO_CHANGE_SPEED:
            speed = self.items[self.current].param2
            if speed > 0:
                self.cruise_m_s = speed
            self._advance()
        if self.current >= len(self.items):
            self._end_mission()
            return 0.0
        item = self.items[self.current]
        if item.command == CMD_NAV_TAKEOFF:
            used = self._climb(item.z, dt)
            if self.alt_m == item.z:
                self._advance()
            return used
        if item.command == CMD_NAV_WAYPOINT:
            if self._hover_left is not None:
                used = min(dt, self._hover_left)
                self._hover_left -= used
                self.alt_m, self.vz_m_s = vertical(self.alt_m, item.z,
                                                   self.limits.climb_rate_m_s, used)
                if self._hover_left <= _EPS_S:
                    self._hover_left = None
                    if self._last_nav(self.current):
                        self._end_mission()
                    else:
                        self._advance()
                return used
            used, arrived = self._fly_to(self._item_xy(item), self._stop_m(),
                                         self._v_max(), item.z, dt,
                                         stop_there=self._is_stop(self.current))
            if arrived:
                if self._is_stop(self.current):
                    self._hover_left = max(item.param1, 0.0)
                    self._changed = True
                else:
                    self._advance()
            return used
        if item.command == CMD_NAV_LAND:
            used, arrived = self._fly_to(self._item_xy(item), self._stop_m(), self._v_max(),
                                         None, dt, stop_there=True)
            if arrived:
                return used + self._descend(dt - used)
            return used
        self._advance()
        return 0.0

    def _end_mission(self) -> None:
        self.mode, self.hold_xy, self.hold_alt_m = "HOLD", self.xy, self.alt_m
        self._braking = self.speed_m_s > 0.0
        self._changed = True

    def _advance(self) -> None:
        self.current += 1
        self._changed = True
        self._send_progress()

    # --- the route ahead ------------------------------------------------------------------
    def _v_max(self) -> float:
        return min(self.limits.max_speed_m_s, self.cruise_m_s)

    def _last_nav(self, i: int) -> bool:
        return not any(it.command in (CMD_NAV_WAYPOINT, CMD_NAV_LAND)
                       for it in self.items[i + 1:])

    def _is_stop(self, i: int) -> bool:
        """Item ``i`` is one the vehicle must stand still on (module docstring)."""
        item = self.items[i]
        if item.command == CMD_NAV_LAND:
            return True
        if item.command != CMD_NAV_WAYPOINT:
            return False
        nxt = next((it for it in self.items[i + 1:]
                    if it.command in (CMD_NAV_WAYPOINT, CMD_NAV_LAND)), None)
        return item.param1 > 0 or nxt is None or nxt.command == CMD_NAV_TAKEOFF

    def _stop_m(self) -> float:
        """The distance along the route to the next stop (from here, through the waypoints
        from the current one on)."""
        here, total = self.xy, 0.0
        for i in range(self.current, len(self.items)):
            item = self.items[i]
            if item.command not in (CMD_NAV_WAYPOINT, CMD_NAV_LAND):
                continue
            point = self._item_xy(item)
            total += math.dist(here, point)
            here = point
            if self._is_stop(i):
                return total
        return total

    # --- motion ---------------------------------------------------------------------------
    def _can_brake_onto(self, point: XY) -> bool:
        """Moving toward ``point`` (within ``_ALIGNED_COS``) with room to brake, or still."""
        v = self.speed_m_s
        if v <= 0.0:
            return True
        d = math.dist(self.xy, point)
        if d <= _EPS_M:
            return False
        ux, uy = (point[0] - self.xy[0]) / d, (point[1] - self.xy[1]) / d
        aligned = ux * self.heading[0] + uy * self.heading[1] >= _ALIGNED_COS
        return aligned and v * v <= 2.0 * self.limits.max_accel_m_s2 * d + _EPS_M

    def _brake(self, dt: float) -> float:
        """Brake along the heading at ``max_accel_m_s2`` until standing still."""
        a = self.limits.max_accel_m_s2
        v = self.speed_m_s
        t_stop = v / a
        used = min(dt, t_stop)
        speed, moved = advance(v, v * v / (2.0 * a), used, v, a)
        self._move(moved)
        self.speed_m_s = speed if used < t_stop else 0.0
        if self.speed_m_s <= 0.0:
            self.speed_m_s = 0.0
            self._braking = False
            self._changed = True
        return used

    def _fly_to(self, point: XY, stop_m: float, v_max: float, alt_m: float | None, dt: float,
                stop_there: bool) -> tuple[float, bool]:
        """Along the straight line to ``point`` for at most ``dt`` (``stop_m``: the distance to
        the next stop, ≥ the distance to ``point``; ``stop_there``: ``point`` is it); returns
        (time used, arrived)."""
        d = math.dist(self.xy, point)
        if stop_there:
            stop_m = d
        a = self.limits.max_accel_m_s2
        if d <= _EPS_M:
            self.xy = point
            if stop_there:
                self.speed_m_s = 0.0
            return 0.0, True
        self.heading = ((point[0] - self.xy[0]) / d, (point[1] - self.xy[1]) / d)
        stop_m = max(stop_m, d)
        t_reach = time_to(self.speed_m_s, stop_m, d, v_max, a)
        used = min(dt, t_reach)
        speed, moved = advance(self.speed_m_s, stop_m, used, v_max, a)
        if alt_m is not None:
            self.alt_m, self.vz_m_s = vertical(self.alt_m, alt_m, self.limits.climb_rate_m_s,
                                               used)
        if used >= t_reach:
            self.xy = point
            self.speed_m_s = 0.0 if stop_there else speed
            return used, True
        self._move(min(moved, d))
        self.speed_m_s = speed
        return used, False

    def _move(self, distance_m: float) -> None:
        hx, hy = self.heading
        self.xy = (self.xy[0] + hx * distance_m, self.xy[1] + hy * distance_m)

    def _climb(self, alt_m: float, dt: float) -> float:
        rate = self.limits.climb_rate_m_s
        used = min(dt, abs(alt_m - self.alt_m) / rate)
        self.speed_m_s = 0.0
        if used <= 0.0:
            self.alt_m = alt_m
            return 0.0
        self.alt_m, self.vz_m_s = vertical(self.alt_m, alt_m, rate, used)
        return used

    def _descend(self, dt: float) -> float:
        used = self._climb(0.0, dt)
        if self.alt_m <= 0.0:
            self.alt_m = 0.0
            self.armed = False
            self.mode, self.hold_xy, self.hold_alt_m = "HOLD", None, None
            self._changed = True
        return used

    # --- the state file -------------------------------------------------------------------
    def persist_agent_state(self, data: dict[str, Any]) -> None:
        """The agent's part of the state file (JSON-able, opaque here): replaces the previous
        one and is written at once."""
        self._agent_state = dict(data)
        self.write_state(time.monotonic())

    def _state_key(self) -> tuple[Any, ...]:
        """What, changed, makes the state file be written at once."""
        return (self.mode, self.armed, self.current, len(self.items),
                self.items[0] if self.items else None, self.hold_xy, self.hold_alt_m,
                self._braking, self._hover_left is None, self.alt_m > 0.0, self.cruise_m_s)

    def save_if_changed(self, now: float) -> None:
        """Write the state file on a change (``_state_key``), and at least every
        ``STATE_EVERY_S`` while it moves or hovers; a failed write is retried as often."""
        if self.state_file is None:
            return
        if self._write_failed_at is not None and now - self._write_failed_at < STATE_EVERY_S:
            return
        busy = self.speed_m_s > 0.0 or self.vz_m_s != 0.0 or self._hover_left is not None
        if self._state_key() != self._saved_key or (busy and now - self._saved_at
                                                    >= STATE_EVERY_S):
            self.write_state(now)

    def state_data(self) -> dict[str, Any]:
        """What the state file holds (read back by :meth:`_restore`)."""
        return {
            "version": STATE_FILE_VERSION, "owner": self.owner, "home": list(self.home),
            "ground_amsl_m": self.ground_amsl_m, "xy": list(self.xy), "alt_m": self.alt_m,
            "speed_m_s": self.speed_m_s, "heading": list(self.heading),
            "cruise_m_s": self.cruise_m_s, "braking": self._braking, "armed": self.armed,
            "mode": self.mode, "current": self.current,
            "items": [dataclasses.asdict(item) for item in self.items],
            "fence": [dataclasses.asdict(item) for item in self.fence],
            "hold_xy": list(self.hold_xy) if self.hold_xy is not None else None,
            "hold_alt_m": self.hold_alt_m, "hover_left_s": self._hover_left,
            "exact": [list(ll) for ll in self._exact_of_items()],
            "agent": self._agent_state}

    def _exact_of_items(self) -> list[tuple[float, float]]:
        """The exact points of the mission items it holds (what a restart needs of know_exact)."""
        return [ll for item in self.items if (ll := self.exact.get((item.x, item.y))) is not None]

    def write_state(self, now: float) -> None:
        path = self.state_file
        if path is None:
            return
        key = self._state_key()
        try:
            write_atomic(path, json.dumps(self.state_data()))
        except (OSError, ValueError, TypeError) as error:  # TypeError: an agent dict not JSON
            self._saved_key = None
            self._write_failed_at = now
            log.error("cannot write the state file %s: %s", path, error)
            return
        self._saved_key, self._saved_at, self._write_failed_at = key, now, None

    def _restore(self, path: Path) -> None:
        """Resume from the state file (module docstring); an unusable one is logged and
        ignored (nothing of it is applied)."""
        try:
            stored = json.loads(path.read_text())
            if not isinstance(stored, dict):
                raise ValueError("not a JSON object")
            if stored.get("version") != STATE_FILE_VERSION:
                raise ValueError(f"state file version {stored.get('version')!r}")
            if stored.get("owner") != self.owner:
                raise ValueError(f"the state file of {stored.get('owner')!r}, not "
                                 f"{self.owner!r}")
            home = (float(stored["home"][0]), float(stored["home"][1]))
            items = [_route_item(item) for item in stored["items"]]
            fence = [_route_item(item) for item in stored["fence"]]
            hold = stored["hold_xy"]
            hold_xy = (float(hold[0]), float(hold[1])) if hold is not None else None
            hold_alt = float(stored["hold_alt_m"]) if stored["hold_alt_m"] is not None \
                else None
            hover = float(stored["hover_left_s"]) if stored["hover_left_s"] is not None \
                else None
            braking, armed = stored["braking"], stored["armed"]
            if not isinstance(braking, bool) or not isinstance(armed, bool):
                raise ValueError("braking and armed must be true or false")
            agent = stored.get("agent")
            exact = [(float(ll[0]), float(ll[1])) for ll in stored.get("exact", [])]
            mode = str(stored["mode"])
            if mode not in ("HOLD", "MISSION", "LAND"):
                raise ValueError(f"mode {mode!r}")
            current = int(stored["current"])
            if not 0 <= current <= len(items):
                raise ValueError(f"current item {current} of {len(items)}")
            xy = (float(stored["xy"][0]), float(stored["xy"][1]))
            heading = (float(stored["heading"][0]), float(stored["heading"][1]))
            values = (float(stored["alt_m"]), float(stored["speed_m_s"]),
                      float(stored["cruise_m_s"]), float(stored["ground_amsl_m"]))
            finite = [*xy, *heading, *values, *(hold_xy or ()), *(v for ll in exact for v in ll),
                      *(v for v in (hold_alt, hover) if v is not None)]
            if not all(math.isfinite(v) for v in finite):
                raise ValueError("a value that is not finite")
            if agent is not None and not isinstance(agent, dict):
                raise ValueError("the agent's part is not an object")
        except (OSError, ValueError, KeyError, TypeError, IndexError) as error:
            log.error("ignoring unusable state file %s: %s", path, error)
            return
        self.home, self.frame, self.placed = home, LocalFrame.at(home), True
        self.alt_m, self.speed_m_s, self.cruise_m_s, self.ground_amsl_m = values
        self.xy, self.heading = xy, heading
        self._braking, self.armed = braking, armed
        self.mode, self.items, self.fence, self.current = mode, items, fence, current
        self.hold_xy, self.hold_alt_m, self._hover_left = hold_xy, hold_alt, hover
        self.restored_agent_state = agent
        self._agent_state = agent
        self.know_exact(exact)
        self.resumed = True
        log.warning("resumed from %s: %s at (%.1f, %.1f) %.1f m, %s, item %d of %d", path,
                    mode, xy[0], xy[1], self.alt_m, "armed" if self.armed else "disarmed",
                    current, len(items))


_ITEM_INTS = ("command", "frame", "x", "y", "mission_type")
_ITEM_FIELDS = {f.name for f in dataclasses.fields(RouteItem)}


def _route_item(raw: Any) -> RouteItem:
    """A mission item read back from the state file, its fields checked (``ValueError``)."""
    if not isinstance(raw, dict) or set(raw) != _ITEM_FIELDS:
        raise ValueError(f"not a mission item: {str(raw)[:80]}")
    for name, value in raw.items():
        kind: tuple[type, ...] = (int,) if name in _ITEM_INTS else (int, float)
        if isinstance(value, bool) or not isinstance(value, kind):
            raise ValueError(f"mission item field {name}: {value!r}")
    return RouteItem(**raw)
