"""What every in-process autopilot behind :class:`~fleet.vehicle.driver.VehicleDriver` shares:
the mission it holds, the commands (each recorded in ``calls``), the progress and the state
stream. Two fly it: the fake with fault switches (``fleet.vehicle.fake.FakeDriver``) and the
sim's kinematics (``sim_agents.vehicle.driver.KinematicDriver``); each supplies
:meth:`InProcessAutopilot.step` (the flight) and may refuse a command or an upload (the hooks).

As a MAVLink autopilot: an upload replaces the mission, item ``current`` flagged current; the
mission is flown only armed and in MISSION mode; a reposition (:meth:`~InProcessAutopilot.goto`)
switches to HOLD at a point; a landing to LAND. Progress samples (``mission_current``) are
sent on every change and once a second (as PX4 does); the state stream is published every
``STEP_S`` wall seconds, the flight stepped by the wall time elapsed × ``time_scale``.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import Callable, Sequence

from fleet.contract.geodesy import LocalFrame
from fleet.vehicle import waits
from fleet.vehicle.driver import (
    DEFAULT_HOLD_DECEL_M_S2,
    DEFAULT_STILL_M_S,
    CurrentNotConfirmed,
    DriverState,
    LinkError,
    RouteItem,
)

STEP_S = 0.05
PROGRESS_EVERY_S = 1.0


class InProcessAutopilot:
    """An autopilot at ``home`` (lon, lat), on the ground, disarmed (see the module)."""

    def __init__(self, home: tuple[float, float], *, ground_amsl_m: float = 0.0,
                 time_scale: float = 1.0) -> None:
        self.time_scale = time_scale  # simulated seconds per wall-clock second
        self.frame = LocalFrame.at(home)
        self.ground_amsl_m = ground_amsl_m
        self.state = DriverState()
        self.hold_decel_m_s2 = DEFAULT_HOLD_DECEL_M_S2
        self.still_m_s = DEFAULT_STILL_M_S
        self.on_position: Callable[[], None] | None = None
        self.calls: list[tuple[str, str]] = []
        # the truth (what the vehicle does, heard or not)
        self.xy = (0.0, 0.0)
        self.alt_m = 0.0
        self.armed = False
        self.mode = "HOLD"
        self.items: list[RouteItem] = []
        self.fence: list[RouteItem] = []
        self.current = 0
        self.hold_xy: tuple[float, float] | None = None
        self.hold_alt_m: float | None = None
        self._hover_left: float | None = None
        self._progress_at = 0.0
        self._task: asyncio.Task[None] | None = None

    # --- what a subclass supplies ---------------------------------------------------------
    def step(self, dt_s: float) -> None:
        """Fly ``dt_s`` simulated seconds."""
        raise NotImplementedError

    def velocity_enu(self) -> tuple[float, float, float]:
        """East, north, up (m/s), as the last step left it."""
        raise NotImplementedError

    def _command(self, name: str, detail: str = "") -> None:
        """A command arrives: recorded; a subclass may refuse it (raise ``LinkError``)."""
        self.calls.append((name, detail))

    async def _check_upload(self, specs: Sequence[RouteItem]) -> None:
        """An upload arrives (after ``_command``); a subclass may refuse it."""

    def _linked(self) -> bool:
        """The link is up: progress and state are heard."""
        return True

    def _position_flows(self) -> bool:
        """Position samples flow (the link up): a subclass may stop them."""
        return True

    def _commanded(self, name: str) -> None:
        """After ``start_mission``, ``goto`` or ``land`` changed the mode."""

    # --- the interface --------------------------------------------------------------------
    async def open(self, timeout_s: float) -> float:
        self.state.connected = True
        self._publish()
        self._task = asyncio.create_task(self._run())
        return 0.0

    def refresh(self) -> None:
        """Nothing to do: the state stream is published every ``STEP_S`` (a subclass that
        steps from event to event flies up to now here)."""

    async def close(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
            self._task = None

    async def upload_mission(self, specs: Sequence[RouteItem], current: int = 0
                             ) -> tuple[float, float]:
        self._command("upload_mission", f"{len(specs)} items, current {current}")
        await self._check_upload(specs)
        self.items = list(specs)
        self.current = min(max(current, 0), len(self.items) - 1) if self.items else 0
        self._hover_left = None
        self._send_progress()
        return 0.0, 0.0

    async def mission_matches(self, specs: Sequence[RouteItem]) -> bool:
        self._command("mission_matches")
        return [s.key() for s in self.items] == [s.key() for s in specs]

    async def upload_fence(self, specs: Sequence[RouteItem]) -> int:
        self._command("upload_fence", f"{len(specs)} items")
        self.fence = list(specs)
        return len(specs)

    async def wait_current(self, seq: int, total: int, timeout_s: float,
                           after: int | None = None) -> bool:
        """Wait until the autopilot reports ``seq`` of a ``total``-item mission (a
        MISSION_CURRENT sample newer than ``after``); False on timeout."""
        return await waits.wait_current(self.state, seq, total, timeout_s, after)

    async def set_current(self, seq: int, total: int) -> None:
        self._command("set_current", str(seq))
        if not 0 <= seq < len(self.items) or total != len(self.items):
            raise CurrentNotConfirmed(f"item {seq} of {total}: the autopilot holds "
                                      f"{len(self.items)} items")
        self.current = seq
        self._hover_left = None
        self._send_progress()

    async def start_mission(self) -> None:
        self._command("start_mission")
        if not self.items:
            raise LinkError("start mission: no mission")
        if not self.armed:
            raise LinkError("start mission: not armed")
        self.mode = "MISSION"
        self._commanded("start_mission")

    async def arm(self) -> None:
        self._command("arm")
        self.armed = True

    async def goto(self, lat_deg: float, lon_deg: float, abs_alt_m: float) -> None:
        self._command("goto", f"{lat_deg:.7f},{lon_deg:.7f}")
        self.mode = "HOLD"
        self.hold_xy = self.frame.to_local(lon_deg, lat_deg)
        self.hold_alt_m = abs_alt_m - self.ground_amsl_m if math.isfinite(abs_alt_m) \
            else self.alt_m
        self._commanded("goto")

    async def land(self) -> None:
        self._command("land")
        self.mode = "LAND"
        self._commanded("land")

    # --- the loop and the state stream ----------------------------------------------------
    async def _run(self) -> None:
        last = time.monotonic()
        while True:
            await asyncio.sleep(STEP_S)
            now = time.monotonic()
            self.step((now - last) * self.time_scale)
            last = now
            if now - self._progress_at >= PROGRESS_EVERY_S and self.items:
                self._send_progress()
            self._publish()

    def _item_xy(self, item: RouteItem) -> tuple[float, float]:
        return self.frame.to_local(item.y / 1e7, item.x / 1e7)

    def _send_progress(self) -> None:
        if not self._linked() or not self.items:
            return
        s = self.state
        s.mission_current, s.mission_total = self.current, len(self.items)
        s.progress_seq += 1
        self._progress_at = time.monotonic()

    def _publish(self) -> None:
        if not self._linked():
            return
        s = self.state
        in_air = self.alt_m > 0.1
        s.armed = self.armed
        s.in_air = in_air
        s.air_known = True
        s.flight_mode = self.mode
        s.landed_state = "IN_AIR" if in_air else "ON_GROUND"
        if self.mode == "LAND" and in_air:
            s.landed_state = "LANDING"
        if not self._position_flows():
            return
        e, n, u = self.velocity_enu()
        s.velocity_ned = (n, e, -u)
        s.lon_deg, s.lat_deg = self.frame.to_wgs84(*self.xy)
        s.rel_alt_m = self.alt_m
        s.abs_alt_m = self.ground_amsl_m + self.alt_m
        s.position_seen = True
        s.position_at = time.monotonic()
        if self.on_position is not None:
            self.on_position()
