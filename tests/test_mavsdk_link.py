"""The agent's MAVSDK link against the emulated autopilot (a real process, real MAVSDK on both
sides): the bounded set-current, the current item flagged on upload, supervised streams."""

from __future__ import annotations

import asyncio
import time
from pathlib import Path

import pytest

from agents.mavsdk_vehicle.link import CurrentNotConfirmed, Link
from fleet.vehicle import mission as pl
from fleet.vehicle.rules import flatten
from tests.conftest import FRAME, Processes
from tests.test_mavsdk_plan import path_through
from tests.test_mavsdk_vehicle_e2e import free_udp_port, start_autopilot


def _mission() -> pl.MissionPlan:
    path = path_through([(0.0, 0.0), (100.0, 0.0), (200.0, 0.0)], {})
    return pl.build_mission(flatten(path, FRAME.to_local), 0, 30.0, 10.0, set())


def test_set_current_is_bounded_and_a_navigation_item_is_confirmed(
        processes: Processes, tmp_path: Path) -> None:
    port = free_udp_port()
    start_autopilot(processes, port, tmp_path / "autopilot.log")

    async def run() -> tuple[float, float]:
        link = Link(f"udpin://127.0.0.1:{port}", 1)
        await link.open(30.0)
        try:
            assert link.hold_decel_m_s2 == 4.0  # the emulator's default MPC_ACC_HOR
            m = _mission()
            await link.upload_mission(m.specs, m.start)
            total = len(m.specs)
            # flagged on upload: PX4 (and the emulator) take it as the current item
            # (the state in the message: this failed once in CI, not reproduced since)
            assert await link.wait_current(m.start, total, 5.0, after=0), link.state
            # a DO_ item is never reported current: given up after the bounded tries
            t0 = time.monotonic()
            with pytest.raises(CurrentNotConfirmed):
                await link.set_current(0, total)
            gave_up_s = time.monotonic() - t0
            # the valid twin: a navigation item is confirmed
            t1 = time.monotonic()
            await link.set_current(2, total)
            return gave_up_s, time.monotonic() - t1
        finally:
            await link.close()

    gave_up_s, confirmed_s = asyncio.run(run())
    assert gave_up_s < 5.0 and confirmed_s < 2.0


@pytest.mark.parametrize(("served", "counted"), [(2.5, 2.5), (6.0, 4.0)])
def test_the_hold_rule_counts_on_the_autopilots_braking(
        processes: Processes, tmp_path: Path, served: float, counted: float) -> None:
    """PX4's MPC_ACC_HOR, read at open: a softer braking is taken as it is, a harder one no
    further than the 4 m/s² PX4 SIH was seen to brake at (the default twin is above)."""
    port = free_udp_port()
    start_autopilot(processes, port, tmp_path / "autopilot.log", "--brake-m-s2", str(served))

    async def run() -> float:
        link = Link(f"udpin://127.0.0.1:{port}", 1)
        await link.open(30.0)
        try:
            return link.hold_decel_m_s2
        finally:
            await link.close()

    assert asyncio.run(run()) == counted


def test_the_item_flagged_on_upload_stays_current(processes: Processes, tmp_path: Path) -> None:
    """MAVSDK's mission server fires "item 0 is current" after every incoming mission; the
    emulator took it as a set-current and flew from item 0 (PX4 keeps the flagged item)."""
    port = free_udp_port()
    start_autopilot(processes, port, tmp_path / "autopilot.log")

    async def run() -> None:
        link = Link(f"udpin://127.0.0.1:{port}", 1)
        await link.open(30.0)
        try:
            m = _mission()
            total = len(m.specs)
            flagged = m.start + 1  # a waypoint after the first: item 0's echo must not win
            await link.upload_mission(m.specs, flagged)
            assert await link.wait_current(flagged, total, 5.0, after=0)
            await asyncio.sleep(1.0)  # the echo has come by now; the 2 Hz report goes on
            assert await link.wait_current(flagged, total, 3.0)
            # the valid twin: a set-current is still taken
            await link.set_current(m.start, total)
            assert await link.wait_current(m.start, total, 3.0)
        finally:
            await link.close()

    asyncio.run(run())


def test_a_failing_stream_is_restarted_and_counted() -> None:
    link = Link("udpin://127.0.0.1:9", None)
    calls: list[int] = []

    async def flaky() -> None:
        calls.append(1)
        if len(calls) < 3:
            raise RuntimeError("stream broke")
        await asyncio.sleep(10)

    async def run() -> None:
        task = asyncio.create_task(link._supervised("armed", flaky))
        deadline = time.monotonic() + 5
        while len(calls) < 3 and time.monotonic() < deadline:
            await asyncio.sleep(0.05)
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)

    asyncio.run(run())
    assert len(calls) == 3  # restarted twice, then it kept running
    assert link.state.stream_restarts == {"armed": 2}
    assert "stream broke" in link.state.stream_errors["armed"]
