"""The fault switches of a simulated vehicle process (``python -m sim_agents.vehicle``: the
shared vehicle agent flying the kinematic driver, ``sim_agents.vehicle.driver``):

- ``--fault-drop-telemetry F`` / ``--fault-delay-s S`` / ``--fault-seed N``
  (:class:`TelemetryFaults`): drop the fraction F of the telemetry samples (drawn from a
  ``random.Random(N)``), publish the others S wall seconds late; the status queryable still
  answers with the latest sample at once;
- ``--fault-crash-after-s S`` (:class:`CrashAfter`): after S wall seconds in the air, flush what
  must survive (the track log, the state file), wait ``CRASH_FLUSH_S`` for what was already
  published to leave the process, and exit at once with code 70 (``ExitCode.CRASH_INJECTED``):
  a kill, to test the restart from the state file.

Pure bookkeeping: the caller gives the times (``time.monotonic()``) and the ``put``.
"""

from __future__ import annotations

import logging
import os
import random
import time
from collections import deque
from collections.abc import Callable

from fleet.contract.errors import ExitCode

log = logging.getLogger("fleet.vehicle.fault_injection")
#: how long an injected crash waits for what was already published to leave the process
CRASH_FLUSH_S = 0.25
CRASH_EXIT_CODE = int(ExitCode.CRASH_INJECTED)


class TelemetryFaults:
    """Drop and delay telemetry samples (module docstring); inactive with the defaults."""

    def __init__(self, seed: int = 0, drop: float = 0.0, delay_s: float = 0.0) -> None:
        self.drop = drop
        self.delay_s = delay_s
        self._rng = random.Random(seed)
        self._delayed: deque[tuple[float, bytes]] = deque()

    def send(self, payload: bytes, now: float, put: Callable[[bytes], object]) -> bool:
        """Publish ``payload`` now (True), drop it, or keep it for ``delay_s`` (False)."""
        if self.drop > 0 and self._rng.random() < self.drop:
            return False
        if self.delay_s > 0:
            self._delayed.append((now + self.delay_s, payload))
            return False
        put(payload)
        return True

    def release(self, now: float, put: Callable[[bytes], object]) -> int:
        """Publish the delayed samples that are due; returns how many."""
        sent = 0
        while self._delayed and self._delayed[0][0] <= now:
            put(self._delayed.popleft()[1])
            sent += 1
        return sent

    def next_due(self) -> float | None:
        """When the next delayed sample is due (None: none is waiting)."""
        return self._delayed[0][0] if self._delayed else None


class CrashAfter:
    """Exit with code 70 after ``limit_s`` wall seconds in the air (``None``: never)."""

    def __init__(self, limit_s: float | None,
                 exit_now: Callable[[int], None] = os._exit) -> None:
        self.limit_s = limit_s
        self.airborne_since: float | None = None
        self._exit_now = exit_now

    def deadline(self) -> float | None:
        """When it crashes (None: not armed, or not in the air yet)."""
        if self.limit_s is None or self.airborne_since is None:
            return None
        return self.airborne_since + self.limit_s

    def check(self, airborne: bool, now: float, flush: Callable[[], None]) -> None:
        """The clock starts the first time it is in the air; at the limit: ``flush``, wait
        ``CRASH_FLUSH_S``, exit (module docstring)."""
        if not airborne:
            return
        if self.airborne_since is None:
            self.airborne_since = now
        limit = self.limit_s
        if limit is not None and now - self.airborne_since >= limit:
            log.error("fault injection: crashing after %.1f s in the air", limit)
            flush()
            # what was already published leaves the process first: the fault tests the
            # restart from the state file, not Zenoh's send queue (a put just before an
            # os._exit can be lost; CI once lost a target_reached that way — a real kill at
            # that instant loses it too, and the restart's replay publishes it again)
            time.sleep(CRASH_FLUSH_S)
            self._exit_now(CRASH_EXIT_CODE)
