"""The fake driver itself (``fleet.vehicle.fake.FakeDriver``), in process, no bus: it flies a
route the way a MAVLink autopilot does, and each fault switch does what it says, each with its
valid twin (the same call with the switch off)."""

from __future__ import annotations

import asyncio
import math

import pytest

from fleet.contract.geodesy import LocalFrame
from fleet.vehicle.driver import (
    CMD_DO_CHANGE_SPEED,
    CMD_NAV_LAND,
    CMD_NAV_TAKEOFF,
    CMD_NAV_WAYPOINT,
    FRAME_GLOBAL_RELATIVE_ALT_INT,
    FRAME_MISSION,
    LinkError,
    RouteItem,
    UploadRejected,
    VehicleDriver,
)
from fleet.vehicle.fake import FakeDriver, Faults

HOME = (11.0, 48.0)
FRAME = LocalFrame.at(HOME)


def item(command: int, xy: tuple[float, float] | None = None, z: float = 10.0,
         **params: float) -> RouteItem:
    if xy is None:
        return RouteItem(command, FRAME_MISSION, **params)  # type: ignore[arg-type]
    lon, lat = FRAME.to_wgs84(*xy)
    return RouteItem(command, FRAME_GLOBAL_RELATIVE_ALT_INT, round(lat * 1e7), round(lon * 1e7),
                     z, **params)  # type: ignore[arg-type]


ROUTE = [item(CMD_NAV_TAKEOFF, (0.0, 0.0)), item(CMD_DO_CHANGE_SPEED, param2=20.0),
         item(CMD_NAV_WAYPOINT, (40.0, 0.0)), item(CMD_NAV_WAYPOINT, (40.0, 40.0)),
         item(CMD_NAV_LAND, (40.0, 40.0), z=0.0)]


async def until(predicate: object, timeout_s: float = 20.0) -> None:
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    while not predicate():  # type: ignore[operator]
        assert loop.time() < deadline, "timed out"
        await asyncio.sleep(0.02)


def here(d: FakeDriver) -> tuple[float, float]:
    return FRAME.to_local(d.state.lon_deg, d.state.lat_deg)


def test_it_is_a_vehicle_driver() -> None:
    driver: VehicleDriver = FakeDriver(HOME)  # mypy checks the protocol here
    assert driver.state.connected is False


def test_it_flies_a_route_and_lands() -> None:
    async def run() -> None:
        d = FakeDriver(HOME, time_scale=5.0)
        await d.open(1.0)
        await d.upload_mission(ROUTE, 0)
        assert d.state.mission_current == 0 and d.state.mission_total == len(ROUTE)
        with pytest.raises(LinkError):  # not armed: refused (twin: armed, below)
            await d.start_mission()
        await d.arm()
        await d.start_mission()
        await until(lambda: d.state.in_air)
        await until(lambda: d.state.mission_current == 2)  # DO_CHANGE_SPEED never current
        await until(lambda: not d.state.armed and not d.state.in_air)
        assert d.state.mission_current == len(ROUTE) - 1
        assert math.dist(here(d), (40.0, 40.0)) < 0.02 and d.speed_m_s == 20.0
        assert d.state.landed_state == "ON_GROUND"
        await d.close()
    asyncio.run(run())


def test_upload_faults_with_their_twins() -> None:
    async def run() -> None:
        d = FakeDriver(HOME, faults=Faults(reject_uploads=1, upload_timeouts=1,
                                           upload_timeout_s=0.05, max_items=4))
        await d.open(1.0)
        with pytest.raises(LinkError, match="no answer"):
            await d.upload_mission(ROUTE[:3])
        with pytest.raises(UploadRejected) as rejected:
            await d.upload_mission(ROUTE[:3])
        assert not rejected.value.too_many
        with pytest.raises(UploadRejected) as too_long:
            await d.upload_mission(ROUTE)
        assert too_long.value.too_many
        assert d.items == []  # nothing taken
        await d.upload_mission(ROUTE[:4])  # the twin: short enough, no fault left
        assert await d.mission_matches(ROUTE[:4]) and not await d.mission_matches(ROUTE)
        await d.close()
    asyncio.run(run())


def test_link_loss_stops_the_stream_and_fails_commands_until_it_is_back() -> None:
    async def run() -> None:
        d = FakeDriver(HOME, time_scale=5.0)
        await d.open(1.0)
        await d.upload_mission(ROUTE, 0)
        await d.arm()
        await d.start_mission()
        await until(lambda: d.state.mission_current >= 2)
        d.lose_link()
        seen = d.state.position_at
        await asyncio.sleep(0.3)
        assert not d.state.connected and d.state.position_at == seen
        with pytest.raises(LinkError, match="link is down"):
            await d.goto(0.0, 0.0, 0.0)
        assert d.alt_m > 0  # it flies on by itself
        d.restore_link()
        await until(lambda: d.state.position_at > seen)
        assert await d.mission_matches(ROUTE)  # the twin: intact, commands work again
        d.lose_link()
        d.restore_link(mission_lost=True)
        assert not await d.mission_matches(ROUTE) and d.state.flight_mode == "HOLD"
        await d.close()
    asyncio.run(run())


def test_a_failed_stream_is_counted_as_restarts_while_the_link_is_up() -> None:
    async def run() -> None:
        d = FakeDriver(HOME, time_scale=1.0)
        await d.open(1.0)
        await until(lambda: d.state.position_seen)
        d.fail_stream()
        await until(lambda: d.state.stream_restarts.get("position", 0) >= 1, 10)
        assert d.state.connected
        seen = d.state.position_at
        d.restore_stream()  # the twin: samples again
        await until(lambda: d.state.position_at > seen)
        await d.close()
    asyncio.run(run())


def test_the_driver_interface_is_pure() -> None:
    """``fleet.vehicle.driver``: typing, dataclasses and math only (no bus, no MAVSDK, no
    asyncio loop of its own); the fake adds asyncio and the geodesy of the contract."""
    from pathlib import Path

    import fleet.vehicle.driver as driver_module
    import fleet.vehicle.fake as fake_module
    from tests.test_architecture import imported_roots

    assert imported_roots(Path(driver_module.__file__)) <= {
        "__future__", "math", "collections", "dataclasses", "typing"}
    assert imported_roots(Path(fake_module.__file__)) <= {
        "__future__", "asyncio", "contextlib", "math", "time", "collections", "dataclasses",
        "typing", "fleet"}


def test_the_agent_control_logic_knows_only_the_interface() -> None:
    """``fleet/vehicle/agent.py`` never imports the MAVSDK driver (``link``) or
    ``mavsdk``: the driver is given to it (``__main__`` builds MAVSDK's)."""
    from pathlib import Path

    import fleet.vehicle.agent as node_module
    from tests.test_architecture import imported_modules, imported_roots

    path = Path(node_module.__file__)
    assert "mavsdk" not in imported_roots(path)
    assert "agents.mavsdk_vehicle.link" not in imported_modules(path)
    assert "fleet.vehicle.driver" in imported_modules(path)  # the checker sees the import
