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

What PX4 really does, and the agent has to live with (each seen on PX4 SITL, each covered by a
test that failed on the agent before it learnt it):

- **DO_ items are never current**: a DO_ item (``DO_CHANGE_SPEED``) that becomes current is
  executed at once and the next item is current instead; a set-current to one is therefore
  never confirmed (MISSION_CURRENT never says its seq). Every set-current restarts the item
  (a hover waypoint's hold time starts again). Starting at an item replays the last
  ``DO_CHANGE_SPEED`` before it (PX4 caches and replays it on activation);
- **a new mission keeps the old index** unless an item is flagged ``current`` (PX4's carry-over,
  constrained to the new mission's length);
- **takeoff altitude**: ``takeoff(alt)`` is the relative target; the server reads the takeoff
  command's param7 as AMSL, and a target not above the vehicle is refused ("Already higher than
  takeoff altitude"): the vehicle stays on the ground and, armed and idle there for
  ``AUTO_DISARM_S``, disarms;
- **a mode change as the takeoff completes ends the mission**: Mission mode asked for while a
  takeoff is within ``TAKEOFF_RACE_M`` of its altitude marks the mission finished and the
  vehicle holds over home;
- **corner cutting**: a fly-through waypoint is left once within its acceptance radius;
- **braking overshoot**: a hold (reposition) commanded while moving brakes at ``brake_m_s2``
  (``--brake-m-s2``, default ``BRAKE_M_S2``, served as PX4's ``MPC_ACC_HOR``) along the current
  velocity first (the vehicle stops ``v²/2a`` beyond where it was), then
  flies to the hold point.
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
AUTO_DISARM_S = 10.0  # PX4 COM_DISARM_PRFLT
TAKEOFF_RACE_M = 1.0
BRAKE_M_S2 = 4.0
DO_COMMANDS = (CMD_DO_CHANGE_SPEED,)
#: the PX4 behaviours above, each one switchable (tests turn one on at a time to show that the
#: agent lives with it); all on by default
QUIRKS = frozenset({"do_never_current", "carry_over", "takeoff_amsl", "takeoff_race", "brake"})
#: faults injected once, off unless named (``--px4-quirks``), each to show one recovery of the
#: agent (handled by ``sim_agents.autopilot.node``, at the MAVLink level):
#: ``set_current_lost_once``: the first mission uploaded in the air keeps its old index (as if
#: no item were flagged current) and every set-current is ignored until the next upload (PX4
#: never confirms a set-current to a DO_ item; here it happens once to a navigation item);
#: ``fence_busy_once``: a geofence upload is answered ``MISSION_ACK`` ``MAV_MISSION_ERROR``
#: (PX4's "IGN MISSION_COUNT: Busy" while it re-checks its mission), once
FAULTS = frozenset({"set_current_lost_once", "fence_busy_once"})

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

    @property
    def is_do(self) -> bool:
        return self.command in DO_COMMANDS or 176 <= self.command < 300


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
    _idle_armed_s: float = 0.0
    _brake: tuple[float, float] | None = None  # the velocity (east, north) being braked
    refused: str = ""  # why the last command was refused (PX4's message)
    quirks: frozenset[str] = QUIRKS
    brake_m_s2: float = BRAKE_M_S2  # served as PX4's MPC_ACC_HOR (the agent reads it)

    # --- commands -------------------------------------------------------------------------
    def arm(self, arm: bool) -> bool:
        if not arm and self.alt_m > 0.1:
            return False  # no disarm in the air
        self.armed = arm
        return True

    def takeoff(self, alt_m: float | None = None) -> bool:
        """Take off to ``alt_m`` above home (None: ``takeoff_alt_m``); refused if that is not
        above the vehicle (PX4: "Already higher than takeoff altitude")."""
        if not self.armed:
            return False
        target = self.takeoff_alt_m if alt_m is None else alt_m
        if target <= self.alt_m + 0.1:
            self.refused = "Already higher than takeoff altitude"
            return False
        self.takeoff_alt_m = target
        self.mode = "takeoff"
        return True

    def start_mission(self) -> bool:
        if not self.armed or not self.items:
            return False
        if "takeoff_race" in self.quirks and self.mode == "takeoff" and \
                self.alt_m >= self.takeoff_alt_m - TAKEOFF_RACE_M:
            # the mode change lands as the takeoff completes: the mission is over, hold home
            self.mission_finished = True
            self.current = len(self.items)
            self.hold()
            return True
        self.mode = "mission"
        self._settle()
        self._replay_speed()
        self.mission_finished = self.current >= len(self.items)
        return True

    def hold(self, xy: XY | None = None, alt_m: float | None = None,
             brake: bool = False) -> None:
        """Hold at ``xy`` (None: here). ``brake``: commanded while moving (a reposition):
        brake along the current velocity first, as PX4 does."""
        moving = math.hypot(self.velocity[0], self.velocity[1])
        brake = brake and "brake" in self.quirks and moving > 0.1
        self._brake = (self.velocity[0], self.velocity[1]) if brake else None
        self.mode = "hold"
        self.hold_xy = xy if xy is not None else self.xy
        self.hold_alt_m = alt_m if alt_m is not None else self.alt_m

    def land(self) -> None:
        self.mode = "land"
        self.hold_xy = None

    def set_items(self, items: list[Item], current: int | None = None) -> None:
        """A new mission, starting at the item flagged ``current``; None: PX4 keeps the old
        index (constrained to the new mission)."""
        self.items = items
        if current is None or "carry_over" not in self.quirks:
            current = min(max(self.current, 0), max(len(items) - 1, 0)) \
                if "carry_over" in self.quirks else 0
        self.current = current
        self._loiter_left_s = None
        self.mission_finished = False
        if self.mode == "mission":
            self._settle()

    def set_current(self, seq: int) -> bool:
        """Make ``seq`` current (restarting it); a DO_ item is executed at once and the next
        item becomes current: the reported current is never a DO_ item."""
        if not 0 <= seq < max(len(self.items), 1):
            return False
        self.current = seq
        self._loiter_left_s = None
        self.mission_finished = False
        self._settle()
        self._replay_speed()
        return True

    def _settle(self) -> None:
        """Execute the DO_ items at the current index at once (PX4 never reports them)."""
        if "do_never_current" not in self.quirks:
            return
        while self.current < len(self.items) and self.items[self.current].is_do:
            self._do(self.items[self.current])
            self.current += 1

    def _do(self, item: Item) -> None:
        if item.command == CMD_DO_CHANGE_SPEED and item.param2 > 0:
            self.speed_m_s = item.param2

    def _replay_speed(self) -> None:
        if "do_never_current" not in self.quirks:
            return
        for item in reversed(self.items[:self.current]):
            if item.command == CMD_DO_CHANGE_SPEED:
                self._do(item)
                return

    # --- the step -------------------------------------------------------------------------
    def step(self, dt_s: float) -> list[int]:
        """Advance ``dt_s`` seconds; returns the mission items completed (in order)."""
        done: list[int] = []
        self.velocity = (0.0, 0.0, 0.0)
        if dt_s <= 0:
            return done
        if self.mode == "ready" and self.armed and self.landed:
            self._idle_armed_s += dt_s
            if self._idle_armed_s >= AUTO_DISARM_S:
                self.armed = False  # PX4's preflight auto-disarm
        else:
            self._idle_armed_s = 0.0
        if self.mode == "takeoff":
            self._vertical(self.takeoff_alt_m, dt_s)
            if abs(self.alt_m - self.takeoff_alt_m) < 1e-6:
                self.hold()
        elif self.mode == "hold":
            target_alt = self.hold_alt_m if self.hold_alt_m is not None else self.alt_m
            self._vertical(target_alt, dt_s)
            if self._brake is not None:
                self._braking(dt_s)
            elif self.hold_xy is not None:
                self._horizontal(self.hold_xy, dt_s)
        elif self.mode == "land":
            self._land(dt_s)
        elif self.mode == "mission":
            done = self._mission(dt_s)
        return done

    def _braking(self, dt_s: float) -> None:
        assert self._brake is not None
        ve, vn = self._brake
        v = math.hypot(ve, vn)
        slower = max(0.0, v - self.brake_m_s2 * dt_s)
        mean = (v + slower) / 2
        self.xy = (self.xy[0] + ve / v * mean * dt_s, self.xy[1] + vn / v * mean * dt_s)
        self.velocity = (ve / v * slower, vn / v * slower, self.velocity[2])
        self._brake = (ve / v * slower, vn / v * slower) if slower > 0 else None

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
                self._settle()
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
