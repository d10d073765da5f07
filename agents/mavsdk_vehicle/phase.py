"""The MAVSDK vehicle agent's one state machine: what the agent believes the vehicle is doing.

It replaces the flags the agent had (``_climbing``, ``_holding``, ``_airborne``): each of
those could survive a new path (a path arriving during the climb left ``_climbing`` set and
the hold rule off for the whole flight). Now every behaviour asks the phase, every change goes
through :meth:`Machine.go` (checked against :data:`TRANSITIONS`, logged, reported), and a new
path changes the phase only through the same table.

=========== ==================================================================================
phase       meaning
=========== ==================================================================================
IDLE        on the ground, no mission flown yet (or a takeoff failed: the next path retries)
TAKING_OFF  armed, the mission's ``NAV_TAKEOFF`` is being flown; ends when PX4 has moved past it
            *and* the altitude is reached (verified), or fails (PX4 stayed on the ground)
FLYING      flying the mission (PX4 in Mission mode); the hold rule applies
HOLDING     stopped before a zone (reposition or a mission cut at the hold point)
LANDING     the mission's ``NAV_LAND`` (or PX4's own landing)
LANDED      on the ground after the mission was completed
=========== ==================================================================================
"""

from __future__ import annotations

import enum
import logging
from collections.abc import Callable

log = logging.getLogger("agents.mavsdk_vehicle")


class Phase(enum.Enum):
    IDLE = "idle"
    TAKING_OFF = "taking_off"
    FLYING = "flying"
    HOLDING = "holding"
    LANDING = "landing"
    LANDED = "landed"


P = Phase
#: every allowed change; anything else is a bug (:class:`TransitionError`)
TRANSITIONS: dict[Phase, frozenset[Phase]] = {
    P.IDLE: frozenset({P.TAKING_OFF, P.FLYING, P.HOLDING}),  # FLYING: taken over in the air
    P.TAKING_OFF: frozenset({P.FLYING, P.IDLE}),  # IDLE: the takeoff failed
    P.FLYING: frozenset({P.HOLDING, P.LANDING}),
    P.HOLDING: frozenset({P.FLYING, P.LANDING}),
    P.LANDING: frozenset({P.LANDED, P.FLYING, P.HOLDING}),  # a new path before touch-down
    P.LANDED: frozenset({P.TAKING_OFF}),  # a new mission
}
AIRBORNE = frozenset({P.TAKING_OFF, P.FLYING, P.HOLDING, P.LANDING})


class TransitionError(RuntimeError):
    """A phase change the table does not allow (a bug in the agent)."""


class Machine:
    def __init__(self, report: Callable[[Phase, Phase, str], None] | None = None,
                 start: Phase = Phase.IDLE) -> None:
        self.phase = start
        self._report = report
        self.history: list[tuple[Phase, Phase, str]] = []

    def go(self, to: Phase, why: str) -> None:
        """Change to ``to`` (logged and reported); staying in the same phase is a no-op."""
        old = self.phase
        if to is old:
            return
        if to not in TRANSITIONS[old]:
            raise TransitionError(f"no transition {old.value} -> {to.value} ({why})")
        self.phase = to
        self.history.append((old, to, why))
        log.info("phase %s -> %s: %s", old.value, to.value, why)
        if self._report is not None:
            self._report(old, to, why)

    @property
    def airborne(self) -> bool:
        return self.phase in AIRBORNE
