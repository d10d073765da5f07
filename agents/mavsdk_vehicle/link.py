"""The MAVSDK driver (``fleet.vehicle.driver.VehicleDriver``): one autopilot over MAVLink
(``mavsdk`` 4.1.0, ``mavsdk.asyncio``). The only module of the agent that imports ``mavsdk``.

:class:`Link` finds the autopilot (by system id when several share a port), keeps the latest
telemetry (position, velocity, armed, landed state, flight mode, mission progress, connection)
from MAVSDK subscriptions, and wraps the few calls the agent makes, with clear errors:
:class:`NoAutopilot` (none in time), :class:`UploadRejected` (the autopilot said no; ``too_many``
when it has too few slots), :class:`CurrentNotConfirmed` (a set-current the autopilot did not
confirm in time: re-upload), :class:`LinkError` (anything else: retry later).

Every telemetry stream runs under a supervisor: a stream that fails or ends is logged, counted
(``State.stream_restarts``) and restarted, and a position stream silent for
``POSITION_STALE_S`` while the link is up is restarted too, so a dead stream never freezes the
state while ``connected`` stays True.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import time
from collections.abc import Awaitable, Callable, Sequence
from typing import Any

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.geofence import GeofenceAsync
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk.plugins.action import ActionError
from mavsdk.plugins.geofence import GeofenceError
from mavsdk.plugins.mavlink_direct import MavlinkDirectError, MavlinkMessage
from mavsdk.plugins.mission_raw import MissionItem, MissionRawError, MissionRawResult

from fleet.vehicle import waits
from fleet.vehicle.driver import DEFAULT_HOLD_DECEL_M_S2, DEFAULT_STILL_M_S
from fleet.vehicle.driver import CurrentNotConfirmed as CurrentNotConfirmed
from fleet.vehicle.driver import DriverState as DriverState
from fleet.vehicle.driver import LinkError as LinkError
from fleet.vehicle.driver import NoAutopilot as NoAutopilot
from fleet.vehicle.driver import RouteItem as Spec
from fleet.vehicle.driver import UploadRejected as UploadRejected

log = logging.getLogger("agents.mavsdk_vehicle.link")


State = DriverState


#: a position stream silent for this long while the link is up is restarted
POSITION_STALE_S = 3.0
#: a set-current is resent this often, at most this many times, then given up
SET_CURRENT_WAIT_S = 0.7
SET_CURRENT_TRIES = 3


def _items(specs: Sequence[Spec], current: int = 0) -> list[MissionItem]:
    return [MissionItem(seq=i, frame=s.frame, command=s.command, current=1 if i == current else 0,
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
        #: the horizontal braking the hold rule counts on: PX4's ``MPC_ACC_HOR`` as read at
        #: :meth:`open`, never more than ``DEFAULT_HOLD_DECEL_M_S2`` (what PX4 SIH was seen to
        #: brake at on a reposition: its jerk limit makes a larger value optimistic)
        self.hold_decel_m_s2 = DEFAULT_HOLD_DECEL_M_S2
        self.still_m_s = DEFAULT_STILL_M_S
        self.url = url
        self.sysid = sysid
        self.state = State()
        #: called after every position sample (the agent's track log); must not block
        self.on_position: Callable[[], None] | None = None
        self._mavsdk: Mavsdk | None = None
        self._system: Any = None
        self._tasks: list[asyncio.Task[None]] = []
        self.target_sysid = sysid or 1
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
                self.target_sysid = int(await system.get_system_id())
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
        watchers: dict[str, Callable[[], Awaitable[None]]] = {
            "connection": self._watch_connection, "position": self._watch_position,
            "velocity": self._watch_velocity, "armed": self._watch_armed,
            "in_air": self._watch_in_air, "landed": self._watch_landed,
            "flight_mode": self._watch_mode, "mission_current": self._watch_progress,
        }
        for name, watch in watchers.items():
            self._tasks.append(asyncio.create_task(self._supervised(name, watch)))
        with contextlib.suppress(Exception):
            await asyncio.wait_for(self.telemetry.set_rate_position(10.0), 2.0)
        await self._read_braking()
        return time.monotonic() - t0

    async def _read_braking(self) -> None:
        """``hold_decel_m_s2`` from PX4's ``MPC_ACC_HOR`` (its braking in auto modes), capped
        at ``DEFAULT_HOLD_DECEL_M_S2``; the default if the autopilot does not answer."""
        try:
            value = float(await asyncio.wait_for(
                ParamAsync(self._system).get_param_float("MPC_ACC_HOR"), 5.0))
        except Exception as error:  # ParamError, a timeout: not fatal, the default is kept
            log.warning("MPC_ACC_HOR not read (%s): the hold rule counts on %g m/s² braking",
                        error or type(error).__name__, self.hold_decel_m_s2)
            return
        if not math.isfinite(value) or value <= 0:
            log.warning("MPC_ACC_HOR is %r: the hold rule counts on %g m/s² braking", value,
                        self.hold_decel_m_s2)
            return
        self.hold_decel_m_s2 = min(value, DEFAULT_HOLD_DECEL_M_S2)
        log.info("braking from MPC_ACC_HOR %g m/s²: the hold rule counts on %g", value,
                 self.hold_decel_m_s2)

    def refresh(self) -> None:
        """Nothing to do: MAVSDK's streams update ``state`` as samples arrive."""

    async def close(self) -> None:
        for task in self._tasks:
            task.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)
        self._tasks.clear()
        if self._mavsdk is not None:
            self._mavsdk.destroy()
            self._mavsdk = None

    # --- telemetry ------------------------------------------------------------------------
    async def _supervised(self, name: str, watch: Callable[[], Awaitable[None]]) -> None:
        """Run one stream forever: restart it when it fails, ends, or (position) goes silent."""
        while True:
            task = asyncio.ensure_future(watch())
            try:
                while not task.done():
                    await asyncio.wait({task}, timeout=1.0)
                    s = self.state
                    if name == "position" and s.connected and s.position_at and \
                            time.monotonic() - s.position_at > POSITION_STALE_S:
                        task.cancel()
                        await asyncio.gather(task, return_exceptions=True)
                        s.position_at = time.monotonic()  # one restart per silence
                        raise TimeoutError(f"no position for {POSITION_STALE_S:g} s")
                error = task.exception()
                why = f"{type(error).__name__}: {error}" if error else "the stream ended"
            except asyncio.CancelledError:
                task.cancel()
                await asyncio.gather(task, return_exceptions=True)
                raise
            except TimeoutError as stale:
                why = str(stale)
            self.state.stream_restarts[name] = self.state.stream_restarts.get(name, 0) + 1
            self.state.stream_errors[name] = why[:300]
            log.warning("telemetry stream %s failed (%s): restarting", name, why)
            await asyncio.sleep(0.5)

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
            s.position_at = time.monotonic()
            if self.on_position is not None:
                try:
                    self.on_position()  # the agent's exact track log: every sample
                except Exception as error:  # a bug there must not stop the position stream
                    log.error("position hook failed: %s", error, exc_info=error)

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

    async def upload_mission(self, specs: Sequence[Spec], current: int = 0
                             ) -> tuple[float, float]:
        """Upload (item ``current`` flagged current: PX4 takes it as its current index), then
        download and compare; returns (upload s, verify s)."""
        assert self.mission is not None
        t0 = time.monotonic()
        await self._call("mission upload",
                         self.mission.upload_mission(_items(specs, current)), 30.0)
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

    async def wait_current(self, seq: int, total: int, timeout_s: float,
                           after: int | None = None) -> bool:
        """Wait until the autopilot reports ``seq`` of a ``total``-item mission (a
        MISSION_CURRENT sample newer than ``after``); False on timeout."""
        return await waits.wait_current(self.state, seq, total, timeout_s, after)

    async def set_current(self, seq: int, total: int) -> None:
        """Make ``seq`` (a navigation item: PX4 never reports a DO_ item as current) the
        current item, and wait for the autopilot to say so. Bounded: ``SET_CURRENT_TRIES``
        MISSION_SET_CURRENT messages ``SET_CURRENT_WAIT_S`` apart, then
        :class:`CurrentNotConfirmed`. Not ``MissionRaw.set_current_mission_item``: MAVSDK
        resends it once a second until confirmed, forever, and PX4 restarts the item on each."""
        assert self.direct is not None
        mark = self.state.progress_seq
        for _ in range(SET_CURRENT_TRIES):
            try:
                await asyncio.wait_for(self.direct.send_message(MavlinkMessage(
                    message_name="MISSION_SET_CURRENT", system_id=0, component_id=0,
                    target_system_id=self.target_sysid, target_component_id=1,
                    fields_json=json.dumps({"target_system": self.target_sysid,
                                            "target_component": 1, "seq": seq}))), 5.0)
            except (MavlinkDirectError, TimeoutError) as error:
                raise LinkError(f"set current item: {error}") from error
            if await self.wait_current(seq, total, SET_CURRENT_WAIT_S, after=mark):
                return
        raise CurrentNotConfirmed(f"the autopilot did not confirm item {seq} of {total} as "
                                  f"current after {SET_CURRENT_TRIES} tries")

    async def start_mission(self) -> None:
        assert self.mission is not None
        await self._call("start mission", self.mission.start_mission())

    async def arm(self) -> None:
        assert self.action is not None
        await self._call("arm", self.action.arm())

    async def goto(self, lat_deg: float, lon_deg: float, abs_alt_m: float) -> None:
        """DO_REPOSITION: PX4 switches to Hold and flies to (and stays at) this point."""
        assert self.action is not None
        await self._call("reposition (hold)",
                         self.action.goto_location(lat_deg, lon_deg, abs_alt_m, math.nan))

    async def land(self) -> None:
        assert self.action is not None
        await self._call("land", self.action.land())
