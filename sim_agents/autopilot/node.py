"""The emulated autopilot: a :class:`~sim_agents.autopilot.model.Vehicle` behind MAVSDK's server
plugins, so that a real MAVSDK client (``agents.mavsdk_vehicle``) can fly it as it flies PX4.

Built from one MAVSDK server component (an ``AUTOPILOT`` configuration with the given system
id, component 1) and its plugins:

- ``MissionRawServer``: mission and geofence uploads and downloads (told apart by
  ``mission_type``), set current item (``MISSION_SET_CURRENT``, also watched as a raw message:
  the server's callback skips a seq equal to the one it believes current);
- ``TelemetryServer``: ``GLOBAL_POSITION_INT`` (position, velocity) and ``EXTENDED_SYS_STATE``
  (landed state);
- ``ActionServer``: arm / disarm, takeoff, and ``DO_SET_MODE`` to MISSION (what
  ``mission_raw.start_mission()`` sends);
- ``ParamServer``: ``MIS_TAKEOFF_ALT`` (``action.set_takeoff_altitude``), ``MPC_XY_CRUISE``,
  ``NAV_ACC_RAD``;
- ``MavlinkDirectServer`` for what those lack (the gaps of MAVSDK 4.1.0):

  * no handler for ``NAV_LAND`` (21), ``DO_REPOSITION`` (192, ``action.goto_location``) or
    ``DO_CHANGE_SPEED`` (178, ``action.set_current_speed``): taken with ``subscribe_command``
    and answered with our own ``COMMAND_ACK``;
  * no HOLD mode: the ActionServer denies ``DO_SET_MODE`` AUTO/LOITER (``action.hold()``) before
    any other handler can answer. The emulator enters HOLD itself on ``DO_REPOSITION`` (as PX4
    does: reposition = hold at that point), after takeoff and at the end of a mission, and tells
    the ActionServer with ``set_flight_mode_internal(HOLD)`` so the heartbeat says so. A client
    that calls ``action.hold()`` gets COMMAND_DENIED here (documented in docs/px4.md); the
    vehicle agent holds with ``goto_location`` instead, which works on PX4 too;
  * home altitude mis-scaled by ``TelemetryServer.publish_home`` (the client reads 0 m AMSL):
    ``HOME_POSITION`` is sent by us (altitude in mm, as MAVLink says) and ``publish_home`` is
    never called;
  * armed state / mode refreshed only by the 1 Hz heartbeat: on every change we also send a
    ``HEARTBEAT`` at once (same fields as MAVSDK's own: ``base_mode`` armed + custom mode,
    ``custom_mode`` in PX4's encoding), so the client sees it within milliseconds;
  * ``MISSION_CURRENT`` (2 Hz and on change: seq, total, mission_state) and
    ``MISSION_ITEM_REACHED`` are sent by us: ``MissionRawServer.set_current_item_complete``
    reports as ``total`` the item count of the last upload of *any* type, so after a geofence
    upload the client's mission progress would say e.g. 1/4 for a 6-item mission.

``SIGUSR1`` drops the link for ``link_outage_s`` wall seconds (the connection is removed, then
added again): the vehicle keeps flying, as a real one does when the radio link drops.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import signal
import time
from dataclasses import dataclass
from typing import Any

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action_server import ActionServerAsync
from mavsdk.asyncio.plugins.mavlink_direct_server import MavlinkDirectServerAsync
from mavsdk.asyncio.plugins.mission_raw_server import MissionRawServerAsync
from mavsdk.asyncio.plugins.param_server import ParamServerAsync
from mavsdk.asyncio.plugins.telemetry_server import TelemetryServerAsync
from mavsdk.plugins.action_server import AllowableFlightModes, FlightMode
from mavsdk.plugins.mavlink_direct_server import MavlinkMessage
from mavsdk.plugins.telemetry_server import (
    Heading,
    LandedState,
    Position,
    VelocityNed,
    VtolState,
)

from fleet.contract.geodesy import LocalFrame
from sim_agents.autopilot.model import BRAKE_M_S2, FRAMES_RELATIVE, QUIRKS, Item, Vehicle
from sim_agents.autopilot.relay import MissionCount, Relay, mission_count, udpout_address

log = logging.getLogger("sim_agents.autopilot")

CMD_NAV_LAND = 21
CMD_NAV_TAKEOFF = 22
CMD_DO_REPOSITION = 192
CMD_DO_CHANGE_SPEED = 178
MAV_RESULT_ACCEPTED = 0
MAV_RESULT_DENIED = 2
MISSION_TYPE_MISSION = 0
MISSION_TYPE_FENCE = 1
MAV_MISSION_ERROR = 1
MISSION_RESULT_SUCCESS = 1  # MissionRawServer.Result.SUCCESS
#: PX4 custom modes (main << 16 | sub << 24) and the ActionServer's names for them
PX4_MODES: dict[str, tuple[int, FlightMode]] = {
    "ready": ((4 << 16) | (1 << 24), FlightMode.READY),
    "takeoff": ((4 << 16) | (2 << 24), FlightMode.TAKEOFF),
    "hold": ((4 << 16) | (3 << 24), FlightMode.HOLD),
    "mission": ((4 << 16) | (4 << 24), FlightMode.MISSION),
    "land": ((4 << 16) | (6 << 24), FlightMode.LAND),
}


@dataclass(frozen=True)
class Options:
    uav_id: str
    connect: str
    sysid: int = 1
    home: tuple[float, float] = (8.545594, 47.397742)  # PX4 SITL's default home (lon, lat)
    home_amsl_m: float = 488.0
    time_scale: float = 1.0
    speed_m_s: float = 10.0
    climb_rate_m_s: float = 3.0
    loop_hz: float = 50.0
    position_hz: float = 10.0
    link_outage_s: float = 5.0
    quirks: frozenset[str] = QUIRKS  # the PX4 behaviours emulated (model.QUIRKS)
    brake_m_s2: float = BRAKE_M_S2  # a hold's braking, served as MPC_ACC_HOR


class Autopilot:
    def __init__(self, options: Options) -> None:
        self.opt = options
        self.frame = LocalFrame.at(options.home)
        self.vehicle = Vehicle(speed_m_s=options.speed_m_s,
                               climb_rate_m_s=options.climb_rate_m_s, quirks=options.quirks,
                               brake_m_s2=options.brake_m_s2)
        self.fence: list[Any] = []
        self._mavsdk: Mavsdk | None = None
        self._conn: Any = None
        self._tasks: list[asyncio.Task[None]] = []
        self._last_state: tuple[bool, str] = (False, "ready")
        self._last_current: tuple[int, int] = (-1, -1)
        self._link_down_until = 0.0
        self._takeoff_param7: float | None = None
        #: fault ``set_current_lost_once`` (model.FAULTS): armed until the first mission
        #: uploaded in the air, then deaf to set-currents until the next upload
        self._lose_current = "set_current_lost_once" in options.quirks
        self._deaf_to_current = False
        #: fault ``fence_busy_once``: armed until one geofence upload was refused
        self._fence_busy = "fence_busy_once" in options.quirks
        self._url = options.connect  # what MAVSDK connects to (the relay's, with that fault)

    # --- setup ----------------------------------------------------------------------------
    async def run(self, stop: asyncio.Event, ready: Any = None) -> None:
        config = Configuration.create_with_component_type(ComponentType.AUTOPILOT)
        config.system_id = self.opt.sysid
        self._mavsdk = mavsdk = Mavsdk(config)
        relay = None
        if "fence_busy_once" in self.opt.quirks:  # MAVSDK behind the relay (see relay.py)
            relay = Relay(udpout_address(self.opt.connect), self._refuse)
            self._url = await relay.start()
        try:
            sc = await mavsdk.server_component()
            self.mission = MissionRawServerAsync(sc)
            self.telemetry = TelemetryServerAsync(sc)
            self.direct = MavlinkDirectServerAsync(sc)
            self.params = ParamServerAsync(sc)
            self.action = ActionServerAsync(sc)
            await self.params.provide_param_float("MIS_TAKEOFF_ALT", 2.5)
            await self.params.provide_param_float("MPC_XY_CRUISE", float(self.opt.speed_m_s))
            await self.params.provide_param_float("NAV_ACC_RAD", 2.0)
            await self.params.provide_param_float("MPC_ACC_HOR", float(self.opt.brake_m_s2))
            await self.action.set_armable(True, True)
            await self.action.set_disarmable(True, True)
            await self.action.set_allow_takeoff(True)
            await self.action.set_allowable_flight_modes(
                AllowableFlightModes(True, True, True, True, True, True, True))
            await self.action.set_flight_mode_internal(FlightMode.READY)
            for coro in (self._on_incoming(), self._on_arm(),
                         self._on_takeoff(), self._on_mode(), self._on_command_long(),
                         self._on_set_current_message(),
                         self._on_command(CMD_NAV_LAND), self._on_command(CMD_DO_REPOSITION),
                         self._on_command(CMD_DO_CHANGE_SPEED), self._on_params()):
                self._tasks.append(asyncio.create_task(coro))
            # Heard only once every subscription is in place: connected first, a client could
            # upload before `_on_incoming` listened, and the mission was stored by the server
            # but never flown (the CI flake of test_mavsdk_link.py: no "mission:" line at all).
            await asyncio.sleep(0.05)
            self._conn = await mavsdk.add_any_connection(self._url)
            loop = asyncio.get_running_loop()
            loop.add_signal_handler(signal.SIGUSR1, self._drop_link)
            if ready is not None:
                ready()
            await self._loop(stop)
        finally:
            for task in self._tasks:
                task.cancel()
            await asyncio.gather(*self._tasks, return_exceptions=True)
            mavsdk.destroy()
            if relay is not None:
                relay.close()

    def _drop_link(self) -> None:
        self._link_down_until = time.monotonic() + self.opt.link_outage_s
        self._tasks.append(asyncio.create_task(self._outage()))

    async def _outage(self) -> None:
        mavsdk = self._mavsdk
        assert mavsdk is not None
        log.warning("link down for %.1f s", self.opt.link_outage_s)
        if self._conn is not None:
            await mavsdk.remove_connection(self._conn)
            self._conn = None
        await asyncio.sleep(self.opt.link_outage_s)
        self._conn = await mavsdk.add_any_connection(self._url)
        log.warning("link up again")

    # --- inputs ---------------------------------------------------------------------------
    def _to_item(self, raw: Any) -> Item:
        lat, lon = raw.x / 1e7, raw.y / 1e7
        has_xy = not (raw.x == 0 and raw.y == 0)
        xy = self.frame.to_local(lon, lat) if has_xy else None
        alt = float(raw.z) if raw.frame in FRAMES_RELATIVE else float(raw.z) - \
            self.opt.home_amsl_m
        return Item(int(raw.seq), int(raw.command), xy, alt, float(raw.param1),
                    float(raw.param2))

    async def _on_incoming(self) -> None:
        async for result, plan in self.mission.subscribe_incoming_mission():
            items = list(plan.mission_items)
            if int(result) != MISSION_RESULT_SUCCESS:  # e.g. a transfer the client gave up
                log.info("an upload failed (result %s, %d items): ignored", result, len(items))
                continue
            if items and items[0].mission_type == MISSION_TYPE_FENCE:
                self.fence = items
                log.info("geofence: %d items", len(items))
                continue
            if items and items[0].mission_type != MISSION_TYPE_MISSION:
                continue
            flagged = [int(i.seq) for i in items if int(i.current) == 1]
            if self._deaf_to_current:
                self._deaf_to_current = False
                log.warning("fault set_current_lost_once: over, set-currents are taken again")
            elif self._lose_current and not self.vehicle.landed:
                self._lose_current = False
                self._deaf_to_current = True
                log.warning("fault set_current_lost_once: item %s flagged current ignored, and "
                            "every set-current until the next upload", flagged)
                flagged = []
            self.vehicle.set_items([self._to_item(i) for i in items],
                                   flagged[0] if flagged else None)
            log.info("mission: %d items, current %d (result %s)", len(items),
                     self.vehicle.current, result)

    async def _on_set_current_message(self) -> None:
        """MISSION_SET_CURRENT as received, the only source of a set-current.

        Not ``MissionRawServer.subscribe_current_item_changed``: its callback skips a seq equal
        to what the server believes current (it does not follow our progress), and the server
        fires it with item 0 after every incoming mission (``set_current_seq(0)`` in MAVSDK's
        mission_raw_server_impl.cpp). Taken as a set-current, that echo reset the item flagged
        current on upload to 0 whenever it was heard after the upload: real PX4 keeps the
        flagged item (test_mavsdk_link.py)."""
        async for msg in self.direct.subscribe_message("MISSION_SET_CURRENT"):
            seq = int(json.loads(msg.fields_json).get("seq", -1))
            if self._deaf_to_current:
                log.warning("fault set_current_lost_once: MISSION_SET_CURRENT %d ignored", seq)
                continue
            if self.vehicle.current != seq and self.vehicle.set_current(seq):
                log.info("current item set to %d (MISSION_SET_CURRENT)", seq)
                await self._mission_current()

    def _refuse(self, datagram: bytes) -> bool:
        """Fault ``fence_busy_once`` (the relay asks for each datagram from the client): the
        first geofence MISSION_COUNT never reaches the MissionRawServer; it is answered as
        PX4 answers one while it re-checks its mission ("IGN MISSION_COUNT: Busy"):
        ``MISSION_ACK`` ``MAV_MISSION_ERROR``, a failed upload for the client."""
        count = mission_count(datagram) if self._fence_busy else None
        if count is None or count.mission_type != MISSION_TYPE_FENCE:
            return False
        self._fence_busy = False
        log.warning("fault fence_busy_once: geofence upload of %d items refused (busy)",
                    count.count)
        self._tasks.append(asyncio.create_task(self._busy(count)))
        return True

    async def _busy(self, count: MissionCount) -> None:
        await self._send("STATUSTEXT", {"severity": 2, "text": "IGN MISSION_COUNT: Busy",
                                        "id": 0, "chunk_seq": 0})
        await self._send("MISSION_ACK", {
            "target_system": count.sysid, "target_component": count.compid,
            "type": MAV_MISSION_ERROR, "mission_type": MISSION_TYPE_FENCE, "opaque_id": 0},
            count.sysid, count.compid)

    async def _on_arm(self) -> None:
        async for _result, arm in self.action.subscribe_arm_disarm():
            self.vehicle.arm(bool(arm.arm))
            log.info("armed" if self.vehicle.armed else "disarmed")

    async def _on_takeoff(self) -> None:
        """As PX4: the takeoff command's param7 is an AMSL altitude (NaN: ``MIS_TAKEOFF_ALT``
        above home). MAVSDK's client puts its ``set_takeoff_altitude`` (a *relative* value)
        in param7 for an autopilot it does not know as PX4: at a home above that altitude the
        takeoff is refused and the vehicle stays on the ground (then disarms)."""
        async for _result, _takeoff in self.action.subscribe_takeoff():
            await asyncio.sleep(0.05)  # let the COMMAND_LONG watcher see the same command
            param7 = self._takeoff_param7
            if param7 is None or not math.isfinite(param7):
                try:
                    alt = float(await self.params.retrieve_param_float("MIS_TAKEOFF_ALT"))
                except Exception:  # a missing parameter is not fatal: keep the last value
                    alt = self.vehicle.takeoff_alt_m
            elif "takeoff_amsl" in self.opt.quirks or param7 > self.opt.home_amsl_m - 1.0:
                alt = param7 - self.opt.home_amsl_m  # AMSL (always, as PX4)
            else:
                alt = param7  # without the quirk: a value below home taken as relative
            if self.vehicle.takeoff(alt):
                log.info("takeoff to %.1f m", self.vehicle.takeoff_alt_m)
            else:
                log.warning("takeoff refused (param7 %s): %s", param7, self.vehicle.refused)

    async def _on_command_long(self) -> None:
        """Watch (not handle) NAV_TAKEOFF: the ActionServer tells no altitude; MAVSDK's client
        puts ``set_takeoff_altitude`` in param7 for a non-PX4 autopilot, PX4 uses the param."""
        async for msg in self.direct.subscribe_message("COMMAND_LONG"):
            fields = json.loads(msg.fields_json)
            if fields.get("command") == CMD_NAV_TAKEOFF:
                log.debug("NAV_TAKEOFF %s", fields)
                self._takeoff_param7 = fields.get("param7")

    async def _on_mode(self) -> None:
        async for result, mode in self.action.subscribe_flight_mode_change():
            if int(result) != 1:  # ActionServerResult.SUCCESS
                log.info("flight mode %s refused by the ActionServer (%s)", mode, result)
                continue
            if mode == FlightMode.MISSION:
                self.vehicle.start_mission()
                log.info("mission mode from item %d", self.vehicle.current)

    async def _on_params(self) -> None:
        async for param in self.params.subscribe_changed_param_float():
            if param.name == "MPC_XY_CRUISE" and param.value > 0:
                self.vehicle.speed_m_s = float(param.value)
            elif param.name == "MPC_ACC_HOR" and param.value > 0:
                self.vehicle.brake_m_s2 = float(param.value)

    async def _on_command(self, command: int) -> None:
        async for msg in self.direct.subscribe_command(command):
            fields = json.loads(msg.fields_json)
            result = self._apply_command(command, msg.message_name, fields)
            await self._send("COMMAND_ACK", {
                "command": command, "result": result, "progress": 0, "result_param2": 0,
                "target_system": msg.system_id, "target_component": msg.component_id,
            }, msg.system_id, msg.component_id)

    def _apply_command(self, command: int, kind: str, f: dict[str, Any]) -> int:
        v = self.vehicle
        if command == CMD_NAV_LAND:
            if not v.armed:
                return MAV_RESULT_DENIED
            v.land()
            return MAV_RESULT_ACCEPTED
        if command == CMD_DO_CHANGE_SPEED:
            speed = f.get("param2")
            if speed is not None and speed > 0:
                v.speed_m_s = float(speed)
            return MAV_RESULT_ACCEPTED
        if command == CMD_DO_REPOSITION:
            if not v.armed or v.landed:
                return MAV_RESULT_DENIED
            if kind == "COMMAND_INT":
                lat, lon = f.get("x", 0) / 1e7, f.get("y", 0) / 1e7
            else:
                lat, lon = f.get("param5") or 0.0, f.get("param6") or 0.0
            alt = f.get("z") if kind == "COMMAND_INT" else f.get("param7")
            xy = self.frame.to_local(lon, lat) if (lat or lon) else None
            rel = None if alt is None or not math.isfinite(alt) else alt - self.opt.home_amsl_m
            v.hold(xy, rel, brake=True)
            log.info("reposition to %s at %s m: holding", xy, rel)
            return MAV_RESULT_ACCEPTED
        return MAV_RESULT_DENIED

    # --- outputs --------------------------------------------------------------------------
    async def _send(self, name: str, fields: dict[str, Any], target_sys: int = 0,
                    target_comp: int = 0) -> None:
        if time.monotonic() < self._link_down_until:
            return
        message = MavlinkMessage(message_name=name, system_id=self.opt.sysid, component_id=1,
                                 target_system_id=target_sys, target_component_id=target_comp,
                                 fields_json=json.dumps(fields))
        try:
            await self.direct.send_message(message)
        except Exception as error:  # a send on a dropped link: the next one retries
            log.debug("send %s failed: %s", name, error)

    async def _heartbeat_now(self) -> None:
        v = self.vehicle
        custom, mode = PX4_MODES[v.mode]
        await self.action.set_armed_state(v.armed)
        await self.action.set_flight_mode_internal(mode)
        await self._send("HEARTBEAT", {
            "type": 0, "autopilot": 0, "base_mode": (128 if v.armed else 0) | 1,
            "custom_mode": custom, "system_status": 4 if v.armed else 3, "mavlink_version": 3,
        })

    def _mission_state(self) -> int:
        v = self.vehicle
        if not v.items:
            return 1  # MISSION_STATE_NO_MISSION
        if v.mission_finished:
            return 5  # COMPLETE
        if v.mode == "mission":
            return 3  # ACTIVE
        return 4 if v.armed else 2  # PAUSED / NOT_STARTED

    async def _mission_current(self) -> None:
        v = self.vehicle
        seq = min(v.current, max(len(v.items) - 1, 0))
        await self._send("MISSION_CURRENT", {
            "seq": seq, "total": len(v.items), "mission_state": self._mission_state(),
            "mission_mode": 1 if v.mode == "mission" else 0, "mission_id": 0, "fence_id": 0,
            "rally_points_id": 0,
        })

    async def _publish_position(self) -> None:
        v = self.vehicle
        lon, lat = self.frame.to_wgs84(*v.xy)
        east, north, up = v.velocity
        heading = math.degrees(math.atan2(east, north)) % 360 if (east or north) else 0.0
        await self.telemetry.publish_position(
            Position(lat, lon, self.opt.home_amsl_m + v.alt_m, v.alt_m),
            VelocityNed(north, east, -up), Heading(heading))

    async def _publish_slow(self) -> None:
        v = self.vehicle
        if v.landed:
            landed = LandedState.ON_GROUND
        elif v.mode == "takeoff":
            landed = LandedState.TAKING_OFF
        elif v.mode == "land" or (v.mode == "mission" and v.current < len(v.items)
                                  and v.items[v.current].command == CMD_NAV_LAND
                                  and v.velocity[2] < 0):
            landed = LandedState.LANDING
        else:
            landed = LandedState.IN_AIR
        await self.telemetry.publish_extended_sys_state(VtolState.MC, landed)
        lon, lat = self.opt.home
        await self._send("HOME_POSITION", {
            "latitude": round(lat * 1e7), "longitude": round(lon * 1e7),
            "altitude": round(self.opt.home_amsl_m * 1000), "x": 0.0, "y": 0.0, "z": 0.0,
            "q": [1.0, 0.0, 0.0, 0.0], "approach_x": 0.0, "approach_y": 0.0,
            "approach_z": 0.0, "time_usec": 0,
        })
        await self._mission_current()

    # --- the loop -------------------------------------------------------------------------
    async def _loop(self, stop: asyncio.Event) -> None:
        period = 1.0 / self.opt.loop_hz
        last = time.monotonic()
        next_pos = next_slow = last
        while not stop.is_set():
            now = time.monotonic()
            dt = min(now - last, 0.25) * self.opt.time_scale
            last = now
            was_finished = self.vehicle.mission_finished
            done = self.vehicle.step(dt)
            for seq in done:
                # not MissionRawServer.set_current_item_complete(): its MISSION_CURRENT counts
                # the items of the last upload of any type (a geofence upload breaks "total")
                await self._send("MISSION_ITEM_REACHED", {"seq": seq})
            if done:
                log.info("items done %s, current %d", done, self.vehicle.current)
            if self.vehicle.mission_finished and not was_finished:
                log.info("mission finished")
            state = (self.vehicle.armed, self.vehicle.mode)
            if state != self._last_state:
                self._last_state = state
                log.info("state: %s %s", "armed" if state[0] else "disarmed", state[1])
                await self._heartbeat_now()
            current = (self.vehicle.current, len(self.vehicle.items))
            if current != self._last_current:
                self._last_current = current
                await self._mission_current()
            if now >= next_pos:
                next_pos = max(next_pos + 1.0 / self.opt.position_hz, now)
                await self._publish_position()
            if now >= next_slow:
                next_slow = max(next_slow + 0.5, now)
                await self._publish_slow()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), timeout=max(0.0, period -
                                                               (time.monotonic() - now)))
