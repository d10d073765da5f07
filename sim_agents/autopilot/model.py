"""The emulated autopilot's vehicle and mission executor (pure: no MAVSDK, no clock).

A multicopter as a kinematic point: it flies straight at ``speed_m_s`` toward its goal, climbs
and descends at ``climb_rate_m_s``, stops dead (no acceleration model). Positions are local
metres about home (``fleet.contract.geodesy.LocalFrame``) and a height above home.

It follows the PX4 semantics the MAVSDK client relies on:

- modes ``ready`` (on the ground), ``takeoff`` (climb to the takeoff altitude, then ``hold``),
  ``mission``, ``hold`` (fly to the hold point, if any, and stay), ``land`` (descend where it is,
  disarm on the ground);
- mission items (MAVLink ``MISSION_ITEM_INT``, frame ``GLOBAL_RELATIVE_ALT(_INT)``):
  ``NAV_WAYPOINT`` (param1 hold time s, param2 acceptance radius m: a waypoint without hold time
  is flown through once within its acceptance radius), ``NAV_LOITER_TIME`` (param1 s),
  ``NAV_TAKEOFF``, ``NAV_LAND`` (fly to its position if given, land, disarm),
  ``DO_CHANGE_SPEED`` (param2 m/s); any other command is skipped. After the last item the
  vehicle holds where it is (PX4 multicopter behaviour). Starting a mission resumes at the
  current item.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

CMD_NAV_WAYPOINT = 16
CMD_NAV_LOITER_TIME = 19
CMD_NAV_LAND = 21
CMD_NAV_TAKEOFF = 22
CMD_DO_CHANGE_SPEED = 178
FRAMES_RELATIVE = (3, 6)  # MAV_FRAME_GLOBAL_RELATIVE_ALT, ..._INT
DEFAULT_ACCEPTANCE_M = 2.0
#: Closer than this to a hold-time waypoint or a hold point, the vehicle is on it.
ON_POINT_M = 0.05

XY = tuple[float, float]


@dataclass(frozen=True)
class Item:
    """One mission item, in the vehicle's local frame (``xy`` None: no position)."""

    seq: int
    command: int
    xy: XY | None
    alt_m: float
    param1: float = 0.0
    param2: float = 0.0


@dataclass
class Vehicle:
    speed_m_s: float = 10.0
    climb_rate_m_s: float = 3.0
    xy: XY = (0.0, 0.0)
    alt_m: float = 0.0
    armed: bool = False
    mode: str = "ready"  # ready | takeoff | mission | hold | land
    takeoff_alt_m: float = 2.5
    items: list[Item] = field(default_factory=list)
    current: int = 0
    hold_xy: XY | None = None
    hold_alt_m: float | None = None
    velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)  # east, north, up (m/s)
    _loiter_left_s: float | None = None
    mission_finished: bool = False

    # --- commands -------------------------------------------------------------------------
    def arm(self, arm: bool) -> bool:
        if not arm and self.alt_m > 0.1:
            return False  # no disarm in the air
        self.armed = arm
        return True

    def takeoff(self) -> bool:
        if not self.armed:
            return False
        self.mode = "takeoff"
        return True

    def start_mission(self) -> bool:
        if not self.armed or not self.items:
            return False
        self.mode = "mission"
        self.mission_finished = self.current >= len(self.items)
        return True

    def hold(self, xy: XY | None = None, alt_m: float | None = None) -> None:
        self.mode = "hold"
        self.hold_xy = xy if xy is not None else self.xy
        self.hold_alt_m = alt_m if alt_m is not None else self.alt_m

    def land(self) -> None:
        self.mode = "land"
        self.hold_xy = None

    def set_items(self, items: list[Item]) -> None:
        """A new mission (PX4 restarts at item 0 unless told otherwise)."""
        self.items = items
        self.current = 0
        self._loiter_left_s = None
        self.mission_finished = False

    def set_current(self, seq: int) -> bool:
        if not 0 <= seq < max(len(self.items), 1):
            return False
        self.current = seq
        self._loiter_left_s = None
        self.mission_finished = False
        return True

    # --- the step -------------------------------------------------------------------------
    def step(self, dt_s: float) -> list[int]:
        """Advance ``dt_s`` seconds; returns the mission items completed (in order)."""
        done: list[int] = []
        self.velocity = (0.0, 0.0, 0.0)
        if dt_s <= 0:
            return done
        if self.mode == "takeoff":
            self._vertical(self.takeoff_alt_m, dt_s)
            if abs(self.alt_m - self.takeoff_alt_m) < 1e-6:
                self.hold()
        elif self.mode == "hold":
            target_alt = self.hold_alt_m if self.hold_alt_m is not None else self.alt_m
            self._vertical(target_alt, dt_s)
            if self.hold_xy is not None:
                self._horizontal(self.hold_xy, dt_s)
        elif self.mode == "land":
            self._land(dt_s)
        elif self.mode == "mission":
            done = self._mission(dt_s)
        return done

    def _vertical(self, alt_m: float, dt_s: float) -> None:
        dz = alt_m - self.alt_m
        step = math.copysign(min(abs(dz), self.climb_rate_m_s * dt_s), dz)
        self.alt_m += step
        self.velocity = (self.velocity[0], self.velocity[1], step / dt_s)

    def _horizontal(self, xy: XY, dt_s: float, speed: float | None = None) -> float:
        """Fly toward ``xy``; returns the distance left."""
        dx, dy = xy[0] - self.xy[0], xy[1] - self.xy[1]
        dist = math.hypot(dx, dy)
        if dist <= 1e-9:
            return 0.0
        move = min(dist, (speed or self.speed_m_s) * dt_s)
        self.xy = (self.xy[0] + dx / dist * move, self.xy[1] + dy / dist * move)
        self.velocity = (dx / dist * move / dt_s, dy / dist * move / dt_s, self.velocity[2])
        return dist - move

    def _land(self, dt_s: float) -> None:
        self._vertical(0.0, dt_s)
        if self.alt_m <= 1e-6:
            self.alt_m = 0.0
            self.armed = False
            self.mode = "ready"

    def _mission(self, dt_s: float) -> list[int]:
        done: list[int] = []
        budget = dt_s
        while budget > 1e-9 and self.mode == "mission":
            if self.current >= len(self.items):
                if not self.mission_finished:
                    self.mission_finished = True
                self.hold()
                break
            item = self.items[self.current]
            used, complete = self._fly_item(item, budget)
            budget -= used
            if complete:
                done.append(item.seq)
                self.current += 1
                self._loiter_left_s = None
            elif used <= 0:
                break
        return done

    def _fly_item(self, item: Item, dt_s: float) -> tuple[float, bool]:
        """Fly ``item`` for up to ``dt_s``: (time used, item complete)."""
        cmd = item.command
        if cmd == CMD_DO_CHANGE_SPEED:
            if item.param2 > 0:
                self.speed_m_s = item.param2
            return 0.0, True
        if cmd == CMD_NAV_TAKEOFF:
            self._vertical(item.alt_m, dt_s)
            return dt_s, abs(self.alt_m - item.alt_m) < 1e-6
        if cmd == CMD_NAV_LAND:
            if item.xy is not None and math.dist(self.xy, item.xy) > ON_POINT_M:
                self._horizontal(item.xy, dt_s)
                return dt_s, False
            self._land(dt_s)
            if self.mode == "ready":
                self.mission_finished = True
                return dt_s, True
            self.mode = "mission"  # still descending as part of the mission
            return dt_s, False
        if cmd not in (CMD_NAV_WAYPOINT, CMD_NAV_LOITER_TIME) or item.xy is None:
            return 0.0, True  # unsupported: skipped
        hold_s = item.param1 if item.param1 > 0 else 0.0
        accept = item.param2 if cmd == CMD_NAV_WAYPOINT and item.param2 > 0 \
            else DEFAULT_ACCEPTANCE_M
        if hold_s > 0:
            accept = ON_POINT_M
        if self._loiter_left_s is None:
            dz = item.alt_m - self.alt_m
            if abs(dz) > 0.5:  # climb first when far off the altitude
                self._vertical(item.alt_m, dt_s)
                return dt_s, False
            self._vertical(item.alt_m, dt_s)
            dist = math.dist(self.xy, item.xy)
            if dist > accept:
                speed = self.speed_m_s
                time_to = (dist - accept) / speed
                if time_to >= dt_s:
                    self._horizontal(item.xy, dt_s)
                    return dt_s, False
                self._horizontal(item.xy, time_to + 1e-9)
                used = time_to
            else:
                used = 0.0
            if hold_s > 0:
                self.xy = item.xy
                self._loiter_left_s = hold_s
                return used, False
            return used, True
        left = self._loiter_left_s - dt_s
        if left > 0:
            self._loiter_left_s = left
            return dt_s, False
        used = self._loiter_left_s
        self._loiter_left_s = None
        return max(used, 0.0), True

    @property
    def landed(self) -> bool:
        return self.alt_m <= 1e-6
