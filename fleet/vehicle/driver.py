"""The interface between a vehicle agent's control logic and the autopilot it flies.

Pure: typing, asyncio-free declarations and dataclasses only (no zenoh, no mavsdk). The MAVSDK
agent's control logic (``fleet.vehicle.agent``) talks only to a :class:`VehicleDriver`;
two drivers implement it:

- ``agents.mavsdk_vehicle.link.Link``: MAVSDK → PX4 (or the MAVLink emulator
  ``sim_agents.autopilot``);
- :class:`fleet.vehicle.fake.FakeDriver`: an in-process autopilot with fault switches (upload
  rejected, upload timeout, link loss and reconnect, stream failure), for fast tests.

What a driver does (the issue's names → the methods):

================================ ===============================================================
fly a route from an index        :meth:`~VehicleDriver.upload_mission` (items, ``current``: the
                                 index it flies from), then :meth:`~VehicleDriver.start_mission`
resume                           :meth:`~VehicleDriver.start_mission` (the current item on)
hold at a point                  :meth:`~VehicleDriver.goto` (the vehicle flies there and stays)
land                             :meth:`~VehicleDriver.land`
the state stream                 :attr:`~VehicleDriver.state` (position, velocity, armed, in
                                 air, landed state, flight mode, mission progress, connection,
                                 stream restarts), kept up to date by the driver;
                                 :attr:`~VehicleDriver.on_position` runs on every position
================================ ===============================================================

A route is a list of :class:`RouteItem` (MAVLink ``MISSION_ITEM_INT`` fields: every autopilot
the fleet flies speaks MAVLink missions). Errors: :class:`NoAutopilot` (none in time),
:class:`UploadRejected` (the autopilot said no; ``too_many`` when it has too few slots: the
agent uploads in windows), :class:`CurrentNotConfirmed` (a set-current not confirmed: upload
again), :class:`LinkError` (anything else, e.g. the link is down or a call timed out: retry).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

CMD_NAV_WAYPOINT = 16
CMD_NAV_LAND = 21
CMD_NAV_TAKEOFF = 22
CMD_DO_CHANGE_SPEED = 178
CMD_FENCE_POLYGON_EXCLUSION = 5002
CMD_FENCE_CIRCLE_EXCLUSION = 5004
FRAME_GLOBAL_INT = 5
FRAME_GLOBAL_RELATIVE_ALT_INT = 6
FRAME_MISSION = 2
MISSION_TYPE_MISSION = 0
MISSION_TYPE_FENCE = 1
#: the braking an autopilot is taken to have unless its driver says otherwise (PX4
#: ``MPC_ACC_HOR``-like): the agent's hold rule counts on it
DEFAULT_HOLD_DECEL_M_S2 = 4.0
#: the horizontal speed (m/s) below which an autopilot's vehicle stands, unless its driver says
#: otherwise: PX4's hover wanders by a few cm/s (the agent reports HOLDING only then)
DEFAULT_STILL_M_S = 0.5


@dataclass(frozen=True)
class RouteItem:
    """One MAVLink mission item (``MISSION_ITEM_INT`` fields; x, y in degE7)."""

    command: int
    frame: int
    x: int = 0
    y: int = 0
    z: float = 0.0
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    mission_type: int = MISSION_TYPE_MISSION

    def key(self) -> tuple[int, int, int, int, float, float, float, float]:
        """What a download must give back (floats as 32-bit values round them)."""
        def f32(v: float) -> float:
            return 0.0 if math.isnan(v) else round(v, 3)
        return (self.command, self.frame, self.x, self.y, f32(self.z), f32(self.param1),
                f32(self.param2), f32(self.param3))


@dataclass
class DriverState:
    """The state stream, as the driver last heard it."""

    connected: bool = False
    lat_deg: float = math.nan
    lon_deg: float = math.nan
    abs_alt_m: float = math.nan
    rel_alt_m: float = 0.0
    velocity_ned: tuple[float, float, float] = (0.0, 0.0, 0.0)
    armed: bool = False
    in_air: bool = False
    landed_state: str = "UNKNOWN"  # ON_GROUND, IN_AIR, TAKING_OFF, LANDING
    flight_mode: str = "UNKNOWN"  # HOLD, MISSION, TAKEOFF, LAND, ...
    mission_current: int = -1
    mission_total: int = -1
    mission_state: int = 0  # MAVLink MISSION_STATE (0: not reported)
    mission_id: int = 0  # PX4: the checksum of the mission it holds (0: not reported)
    progress_seq: int = 0  # bumps on every mission progress sample (MISSION_CURRENT)
    position_seen: bool = False
    air_known: bool = False  # an in-air / landed state has been received
    position_at: float = 0.0  # time.monotonic() of the last position sample
    stream_restarts: dict[str, int] = field(default_factory=dict)
    stream_errors: dict[str, str] = field(default_factory=dict)


class NoAutopilot(RuntimeError):
    """No autopilot (with the wanted system id) appeared on the connection in time."""


class LinkError(RuntimeError):
    """A driver call failed (timeout, link down, busy): the caller retries later."""


class CurrentNotConfirmed(LinkError):
    """The autopilot did not report the wanted current item in time (after bounded resends)."""


class UploadRejected(LinkError):
    def __init__(self, message: str, too_many: bool = False) -> None:
        super().__init__(message)
        self.too_many = too_many


class VehicleDriver(Protocol):
    """What the control logic needs from an autopilot (see the module docstring)."""

    state: DriverState
    #: the horizontal deceleration the vehicle brakes at (m/s²): the agent's hold rule decides
    #: when and where to hold by it
    hold_decel_m_s2: float
    #: below this horizontal speed (m/s) the vehicle stands: the agent reports HOLDING only
    #: then (a driver whose motion is exact says 0)
    still_m_s: float
    #: called after every position sample (the agent's track log); must not block
    on_position: Callable[[], None] | None

    async def open(self, timeout_s: float) -> float:
        """Find the autopilot and start the state stream; returns how long it took (s)."""
        ...

    async def close(self) -> None: ...

    def refresh(self) -> None:
        """Bring ``state`` up to now before the agent reads it: a driver that computes its
        state on demand (the kinematic sim, stepped from event to event); a no-op for one
        whose state stream arrives by itself (MAVSDK)."""
        ...

    async def upload_mission(self, specs: Sequence[RouteItem], current: int = 0
                             ) -> tuple[float, float]:
        """Upload the route, item ``current`` flagged current (the index it flies from),
        read it back and compare; returns (upload s, verify s)."""
        ...

    async def mission_matches(self, specs: Sequence[RouteItem]) -> bool:
        """The autopilot holds exactly this route (downloaded and compared)."""
        ...

    async def upload_fence(self, specs: Sequence[RouteItem]) -> int:
        """Upload the geofence (empty: clear it); returns the item count read back."""
        ...

    async def wait_current(self, seq: int, total: int, timeout_s: float,
                           after: int | None = None) -> bool:
        """Wait until the state stream reports item ``seq`` of a ``total``-item route (a
        progress sample newer than ``after``); False on timeout."""
        ...

    async def set_current(self, seq: int, total: int) -> None:
        """Make ``seq`` the current item and wait until the autopilot says so (bounded, else
        :class:`CurrentNotConfirmed`)."""
        ...

    async def start_mission(self) -> None:
        """Fly (or resume) the route from its current item."""
        ...

    async def arm(self) -> None: ...

    async def goto(self, lat_deg: float, lon_deg: float, abs_alt_m: float) -> None:
        """Hold at this point: fly there and stay."""
        ...

    async def land(self) -> None: ...


@runtime_checkable
class KeepsAgentState(Protocol):
    """A driver that keeps the agent's own state across a restart (with its own state file:
    the kinematic sim's). The agent hands it an opaque JSON-able dict whenever that changes
    (:meth:`persist_agent_state`: written at once, atomically); after ``open`` the agent reads
    back what the last run saved (:attr:`restored_agent_state`; None: nothing). A driver
    without it (PX4 keeps nothing of the agent's) gets the path again from the planner."""

    restored_agent_state: dict[str, Any] | None

    def persist_agent_state(self, data: dict[str, Any]) -> None: ...
