"""Waits on a driver's state stream, shared by every driver (MAVSDK's ``Link``, the fake)."""

from __future__ import annotations

import asyncio
import time

from fleet.vehicle.driver import DriverState

#: How often a wait looks at the state again (seconds).
POLL_S = 0.01


async def wait_current(state: DriverState, seq: int, total: int, timeout_s: float,
                       after: int | None = None) -> bool:
    """Wait until ``state`` (updated in place by the driver's stream) reports item ``seq`` of
    a ``total``-item mission in a progress sample newer than ``after`` (default: the samples
    so far); False on timeout."""
    after = state.progress_seq if after is None else after
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if (state.progress_seq > after and state.mission_total == total
                and state.mission_current == seq):
            return True
        await asyncio.sleep(POLL_S)
    return False
