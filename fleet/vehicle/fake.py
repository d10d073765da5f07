"""An in-process autopilot behind the :class:`~fleet.vehicle.driver.VehicleDriver` interface,
with fault switches, for fast conformance tests of a vehicle agent's control logic.

It flies the route it was given kinematically (straight lines at the route's speed, climbs and
descents at ``climb_m_s``), the way a MAVLink autopilot does: a ``DO_CHANGE_SPEED`` item is
executed at once and never reported current; a ``NAV_TAKEOFF`` climbs; a ``NAV_WAYPOINT`` is
reached at its point, then held for its param1 seconds; the last waypoint ends the mission in
HOLD; a ``NAV_LAND`` lands and disarms. A reposition (:meth:`goto`) switches to HOLD and flies
to the point. Progress samples (``mission_current``) are sent on every change and once a
second, as PX4 does.

Fault switches (:class:`Faults`, changed at any time by the test):

- ``reject_uploads``: the next N uploads are rejected (:class:`UploadRejected`);
- ``max_items``: an upload longer than this is rejected as too many items (the agent then
  uploads in windows);
- ``upload_timeouts``: the next N uploads get no answer (:class:`LinkError` after
  ``upload_timeout_s``);
- link loss (:meth:`lose_link` / :meth:`restore_link`): the state stream stops
  (``connected`` False, nothing updated), every command fails with :class:`LinkError`; the
  vehicle flies on by itself. On restore the autopilot may have lost its mission
  (``mission_lost``: it holds where it is, with no mission, as after a reboot in the air);
- stream failure (:meth:`fail_stream` / :meth:`restore_stream`): the position stream stops
  while the link is up; it is counted as a restart every ``STREAM_STALE_S`` (as the MAVSDK
  driver's supervisor does).

Every command the driver receives is recorded in :attr:`FakeDriver.calls` (name, detail). The
mission it holds, the commands and the state stream are every in-process autopilot's
(``fleet.vehicle.inprocess.InProcessAutopilot``); the flight and the switches are the fake's.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from fleet.vehicle.driver import (
    CMD_DO_CHANGE_SPEED,
    CMD_NAV_LAND,
    CMD_NAV_TAKEOFF,
    CMD_NAV_WAYPOINT,
    LinkError,
    RouteItem,
    UploadRejected,
)
from fleet.vehicle.inprocess import InProcessAutopilot

STREAM_STALE_S = 3.0


@dataclass
class Faults:
    reject_uploads: int = 0
    max_items: int | None = None
    upload_timeouts: int = 0
    upload_timeout_s: float = 0.5


class FakeDriver(InProcessAutopilot):
    """A simulated autopilot at ``home`` (lon, lat), on the ground, disarmed. ``time_scale``
    speeds the flight up (the hover times and motion; the agent's own clocks are not)."""

    def __init__(self, home: tuple[float, float], *, ground_amsl_m: float = 0.0,
                 speed_m_s: float = 10.0, climb_m_s: float = 5.0,
                 faults: Faults | None = None, time_scale: float = 1.0) -> None:
        super().__init__(home, ground_amsl_m=ground_amsl_m, time_scale=time_scale)
        self.faults = faults or Faults()
        self.velocity = (0.0, 0.0, 0.0)  # east, north, up
        self.speed_m_s = speed_m_s
        self.climb_m_s = climb_m_s
        self._link_up = False
        self._stream_up = True
        self._stale_since: float | None = None
        #: the agent's state kept across an agent restart (in memory: the driver object
        #: outlives the agent in a test; ``driver.KeepsAgentState``)
        self.restored_agent_state: dict[str, Any] | None = None
        self.agent_saves = 0

    # --- fault switches -------------------------------------------------------------------
    def lose_link(self) -> None:
        self._link_up = False
        self.state.connected = False

    def restore_link(self, mission_lost: bool = False) -> None:
        if mission_lost:  # e.g. a reboot in the air: no mission, it holds where it is
            self.items, self.current = [], 0
            self.mode, self.hold_xy, self.hold_alt_m = "HOLD", self.xy, self.alt_m
        self._link_up = True
        self.state.connected = True
        self._send_progress()
        self._publish()

    def fail_stream(self) -> None:
        self._stream_up = False
        self._stale_since = time.monotonic()

    def restore_stream(self) -> None:
        self._stream_up = True
        self._stale_since = None

    def persist_agent_state(self, data: dict[str, Any]) -> None:
        self.restored_agent_state = data
        self.agent_saves += 1

    # --- the hooks of InProcessAutopilot --------------------------------------------------
    async def open(self, timeout_s: float) -> float:
        self._link_up = True
        return await super().open(timeout_s)

    def _command(self, name: str, detail: str = "") -> None:
        super()._command(name, detail)
        if not self._link_up:
            raise LinkError(f"{name}: the link is down")

    async def _check_upload(self, specs: Sequence[RouteItem]) -> None:
        f = self.faults
        if f.upload_timeouts > 0:
            f.upload_timeouts -= 1
            await asyncio.sleep(f.upload_timeout_s)
            raise LinkError(f"mission upload: no answer within {f.upload_timeout_s:g} s")
        if f.reject_uploads > 0:
            f.reject_uploads -= 1
            raise UploadRejected("mission upload: DENIED")
        if f.max_items is not None and len(specs) > f.max_items:
            raise UploadRejected("mission upload: TOO_MANY_MISSION_ITEMS", too_many=True)

    def _linked(self) -> bool:
        return self._link_up

    def _position_flows(self) -> bool:
        if self._stream_up:
            return True
        s, now = self.state, time.monotonic()
        if self._stale_since is not None and now - self._stale_since >= STREAM_STALE_S:
            self._stale_since = now  # one restart per silence, as the MAVSDK driver
            s.stream_restarts["position"] = s.stream_restarts.get("position", 0) + 1
            s.stream_errors["position"] = f"no position for {STREAM_STALE_S:g} s"
        return False

    def velocity_enu(self) -> tuple[float, float, float]:
        return self.velocity

    # --- the simulation -------------------------------------------------------------------
    def step(self, dt: float) -> None:
        self.velocity = (0.0, 0.0, 0.0)
        if dt <= 0:
            return
        if self.mode == "HOLD":
            if self.hold_xy is not None:
                self._fly_to(self.hold_xy, self.hold_alt_m, dt)
        elif self.mode == "LAND":
            self._descend(dt)
        elif self.mode == "MISSION":
            self._mission(dt)

    def _mission(self, dt: float) -> None:
        while self.current < len(self.items) and \
                self.items[self.current].command == CMD_DO_CHANGE_SPEED:
            self.speed_m_s = self.items[self.current].param2 or self.speed_m_s
            self._advance()
        if self.current >= len(self.items):
            return
        item = self.items[self.current]
        if item.command == CMD_NAV_TAKEOFF:
            if self._climb_to(item.z, dt):
                self._advance()
        elif item.command == CMD_NAV_WAYPOINT:
            if not self._fly_to(self._item_xy(item), item.z, dt):
                return
            if self._hover_left is None:
                self._hover_left = item.param1
            self._hover_left -= dt
            if self._hover_left > 0:
                return
            self._hover_left = None
            if self.current + 1 < len(self.items):
                self._advance()
            else:  # the end of the mission: hold there
                self.mode, self.hold_xy, self.hold_alt_m = "HOLD", self.xy, self.alt_m
        elif item.command == CMD_NAV_LAND:
            if self._fly_to(self._item_xy(item), None, dt):
                self._descend(dt)
        else:
            self._advance()

    def _advance(self) -> None:
        self.current += 1
        self._send_progress()

    def _climb_to(self, alt_m: float, dt: float) -> bool:
        dz = alt_m - self.alt_m
        step = math.copysign(min(abs(dz), self.climb_m_s * dt), dz)
        self.alt_m += step
        self.velocity = (self.velocity[0], self.velocity[1], step / dt)
        return abs(alt_m - self.alt_m) < 1e-6

    def _fly_to(self, xy: tuple[float, float], alt_m: float | None, dt: float) -> bool:
        """One step toward ``xy`` (and ``alt_m``); True once there."""
        level = alt_m is None or self._climb_to(alt_m, dt)
        dx, dy = xy[0] - self.xy[0], xy[1] - self.xy[1]
        dist = math.hypot(dx, dy)
        if dist > 1e-9:
            move = min(dist, self.speed_m_s * dt)
            self.xy = (self.xy[0] + dx / dist * move, self.xy[1] + dy / dist * move)
            self.velocity = (dx / dist * move / dt, dy / dist * move / dt, self.velocity[2])
            dist -= move
        return level and dist <= 1e-9

    def _descend(self, dt: float) -> None:
        self._climb_to(0.0, dt)
        if self.alt_m <= 1e-6:
            self.alt_m = 0.0
            self.armed = False
            self.mode = "HOLD"
            self.hold_xy = None
