"""The MAVSDK side of the vehicle agent: one autopilot over MAVLink (``mavsdk`` 4.1.0,
``mavsdk.asyncio``). The only module of the agent that imports ``mavsdk``.

:class:`Link` finds the autopilot (by system id when several share a port), keeps the latest
telemetry (position, velocity, armed, landed state, flight mode, mission progress, connection)
from MAVSDK subscriptions, and wraps the few calls the agent makes, with clear errors:
:class:`NoAutopilot` (none in time), :class:`UploadRejected` (the autopilot said no; ``too_many``
when it has too few slots), :class:`LinkError` (anything else: retry later).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.geofence import GeofenceAsync
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk.plugins.action import ActionError
from mavsdk.plugins.geofence import GeofenceError
from mavsdk.plugins.mission_raw import MissionItem, MissionRawError, MissionRawResult

from agents.mavsdk_vehicle.plan import Spec

log = logging.getLogger("agents.mavsdk_vehicle.link")


class NoAutopilot(RuntimeError):
    """No autopilot (with the wanted system id) appeared on the connection in time."""


class LinkError(RuntimeError):
    """A MAVSDK call failed (timeout, link down, busy): the caller retries later."""


class UploadRejected(LinkError):
    def __init__(self, message: str, too_many: bool = False) -> None:
        super().__init__(message)
        self.too_many = too_many


@dataclass
class State:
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
    progress_seq: int = 0  # bumps on every MISSION_CURRENT
    position_seen: bool = False
    air_known: bool = False  # an in-air / landed state has been received


def _items(specs: Sequence[Spec]) -> list[MissionItem]:
    return [MissionItem(seq=i, frame=s.frame, command=s.command, current=1 if i == 0 else 0,
                        autocontinue=1, param1=s.param1, param2=s.param2, param3=s.param3,
                        param4=s.param4, x=s.x, y=s.y, z=s.z, mission_type=s.mission_type)
            for i, s in enumerate(specs)]


def _key(item: Any) -> tuple[int, int, int, int, float, float, float, float]:
    def f32(v: float) -> float:
        return 0.0 if math.isnan(v) else round(float(v), 3)
    return (int(item.command), int(item.frame), int(item.x), int(item.y), f32(item.z),
            f32(item.param1), f32(item.param2), f32(item.param3))


class Link:
    def __init__(self, url: str, sysid: int | None = None) -> None:
        self.url = url
        self.sysid = sysid
        self.state = State()
        self._mavsdk: Mavsdk | None = None
        self._system: Any = None
        self._tasks: list[asyncio.Task[None]] = []
        self.mission: MissionRawAsync | None = None
        self.action: ActionAsync | None = None
        self.telemetry: TelemetryAsync | None = None
        self.geofence: GeofenceAsync | None = None
        self.direct: MavlinkDirectAsync | None = None

    # --- connecting -----------------------------------------------------------------------
    async def open(self, timeout_s: float) -> float:
        """Listen on the URL and wait for the autopilot; returns how long it took (s)."""
        t0 = time.monotonic()
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        self._mavsdk = mavsdk = Mavsdk(config)
        try:
            await mavsdk.add_any_connection(self.url)
        except Exception as error:
            raise LinkError(f"cannot open {self.url}: {error}") from error
        deadline = t0 + timeout_s
        while time.monotonic() < deadline:
            for system in await mavsdk.get_systems():
                if not await system.has_autopilot():
                    continue
                if self.sysid is not None and await system.get_system_id() != self.sysid:
                    continue
                self._system = system
                break
            if self._system is not None:
                break
            await asyncio.sleep(0.1)
        if self._system is None:
            which = f"with system id {self.sysid} " if self.sysid is not None else ""
            raise NoAutopilot(f"no autopilot {which}on {self.url} within {timeout_s:g} s "
                              "(is PX4 / the emulator running and sending to this port?)")
        self.mission = MissionRawAsync(self._system)
        self.action = ActionAsync(self._system)
        self.telemetry = TelemetryAsync(self._system)
        self.geofence = GeofenceAsync(self._system)
        self.direct = MavlinkDirectAsync(self._system)
        self.state.connected = True
        for coro in (self._watch_connection(), self._watch_position(), self._watch_velocity(),
                     self._watch_armed(), self._watch_in_air(), self._watch_landed(),
                     self._watch_mode(), self._watch_progress()):
            self._tasks.append(asyncio.create_task(coro))
        with contextlib.suppress(Exception):
            await asyncio.wait_for(self.telemetry.set_rate_position(10.0), 2.0)
        return time.monotonic() - t0

    async def close(self) -> None:
        for task in self._tasks:
            task.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)
        self._tasks.clear()
        if self._mavsdk is not None:
            self._mavsdk.destroy()
            self._mavsdk = None

    # --- telemetry ------------------------------------------------------------------------
    async def _watch_connection(self) -> None:
        async for connected in self._system.is_connected_state():
            if bool(connected) != self.state.connected:
                log.warning("autopilot link %s", "up" if connected else "lost")
            self.state.connected = bool(connected)

    async def _watch_position(self) -> None:
        assert self.telemetry is not None
        async for p in self.telemetry.subscribe_position():
            s = self.state
            s.lat_deg, s.lon_deg = float(p.latitude_deg), float(p.longitude_deg)
            s.abs_alt_m, s.rel_alt_m = float(p.absolute_altitude_m), float(p.relative_altitude_m)
            s.position_seen = math.isfinite(s.lat_deg) and math.isfinite(s.lon_deg)

    async def _watch_velocity(self) -> None:
        assert self.telemetry is not None
        async for v in self.telemetry.subscribe_velocity_ned():
            self.state.velocity_ned = (float(v.north_m_s), float(v.east_m_s), float(v.down_m_s))

    async def _watch_armed(self) -> None:
        assert self.telemetry is not None
        async for armed in self.telemetry.subscribe_armed():
            self.state.armed = bool(armed)

    async def _watch_in_air(self) -> None:
        assert self.telemetry is not None
        async for in_air in self.telemetry.subscribe_in_air():
            self.state.in_air = bool(in_air)
            self.state.air_known = True

    async def _watch_landed(self) -> None:
        assert self.telemetry is not None
        async for landed in self.telemetry.subscribe_landed_state():
            self.state.landed_state = getattr(landed, "name", str(landed))

    async def _watch_mode(self) -> None:
        assert self.telemetry is not None
        async for mode in self.telemetry.subscribe_flight_mode():
            self.state.flight_mode = getattr(mode, "name", str(mode))

    async def _watch_progress(self) -> None:
        """MISSION_CURRENT as the autopilot sends it (seq, total, mission_state, mission_id).

        Not ``MissionRaw.subscribe_mission_progress``: in MAVSDK 4.1.0 its ``total`` is the item
        count of the client's last upload of any type, so a geofence upload makes it wrong."""
        assert self.direct is not None
        async for msg in self.direct.subscribe_message("MISSION_CURRENT"):
            try:
                f = json.loads(msg.fields_json)
                self.state.mission_current = int(f["seq"])
                self.state.mission_total = int(f.get("total") or -1)
                self.state.mission_state = int(f.get("mission_state") or 0)
                self.state.mission_id = int(f.get("mission_id") or 0)
            except (ValueError, KeyError, TypeError):
                continue
            self.state.progress_seq += 1

    # --- calls ----------------------------------------------------------------------------
    async def _call(self, what: str, coro: Any, timeout_s: float = 10.0) -> Any:
        try:
            return await asyncio.wait_for(coro, timeout_s)
        except MissionRawError as error:
            result = error.result
            if result in (MissionRawResult.TOO_MANY_MISSION_ITEMS,):
                raise UploadRejected(f"{what}: {result.name}", too_many=True) from error
            if result in (MissionRawResult.DENIED, MissionRawResult.INVALID_ARGUMENT,
                          MissionRawResult.UNSUPPORTED, MissionRawResult.INVALID_SEQUENCE,
                          MissionRawResult.CURRENT_INVALID,
                          MissionRawResult.MISSION_TYPE_NOT_CONSISTENT):
                raise UploadRejected(f"{what}: {result.name}") from error
            raise LinkError(f"{what}: {result.name}") from error
        except (ActionError, GeofenceError) as error:
            raise LinkError(f"{what}: {error}") from error
        except TimeoutError as error:
            raise LinkError(f"{what}: no answer within {timeout_s:g} s") from error

    async def upload_mission(self, specs: Sequence[Spec]) -> tuple[float, float]:
        """Upload, then download and compare; returns (upload s, verify s)."""
        assert self.mission is not None
        t0 = time.monotonic()
        await self._call("mission upload", self.mission.upload_mission(_items(specs)), 30.0)
        t1 = time.monotonic()
        held = await self._call("mission download", self.mission.download_mission(), 30.0)
        if [_key(i) for i in held] != [s.key() for s in specs]:
            raise LinkError(f"the autopilot holds another mission ({len(held)} items) than "
                            f"the {len(specs)} uploaded")
        return t1 - t0, time.monotonic() - t1

    async def mission_matches(self, specs: Sequence[Spec]) -> bool:
        assert self.mission is not None
        held = await self._call("mission download", self.mission.download_mission(), 30.0)
        return [_key(i) for i in held] == [s.key() for s in specs]

    async def upload_fence(self, specs: Sequence[Spec]) -> int:
        """Upload the geofence (empty: clear it); returns the item count read back."""
        assert self.mission is not None
        if not specs:
            assert self.geofence is not None
            await self._call("geofence clear", self.geofence.clear_geofence(), 30.0)
            return 0
        await self._call("geofence upload", self.mission.upload_geofence(_items(specs)), 30.0)
        held = await self._call("geofence download", self.mission.download_geofence(), 30.0)
        if len(held) != len(specs):
            raise LinkError(f"the autopilot holds {len(held)} fence items, not {len(specs)}")
        return len(held)

    async def set_current(self, seq: int, total: int | None = None) -> None:
        """Set the current item; ``total``: the mission's length, to take as known until the
        autopilot's next MISSION_CURRENT (the last sample may be of the previous mission)."""
        assert self.mission is not None
        await self._call("set current item", self.mission.set_current_mission_item(seq))
        if total is not None:
            self.state.mission_current, self.state.mission_total = seq, total

    async def start_mission(self) -> None:
        assert self.mission is not None
        await self._call("start mission", self.mission.start_mission())

    async def arm(self) -> None:
        assert self.action is not None
        await self._call("arm", self.action.arm())

    async def takeoff(self, altitude_m: float) -> None:
        assert self.action is not None
        await self._call("set takeoff altitude", self.action.set_takeoff_altitude(altitude_m))
        await self._call("takeoff", self.action.takeoff())

    async def goto(self, lat_deg: float, lon_deg: float, abs_alt_m: float) -> None:
        """DO_REPOSITION: PX4 switches to Hold and flies to (and stays at) this point."""
        assert self.action is not None
        await self._call("reposition (hold)",
                         self.action.goto_location(lat_deg, lon_deg, abs_alt_m, math.nan))

    async def land(self) -> None:
        assert self.action is not None
        await self._call("land", self.action.land())
