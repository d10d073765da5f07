"""The vehicle agent's state machines (``fleet.vehicle.agent``): what the agent believes the
vehicle and its link are doing.

Two explicit machines replace the flags the agent had (``_climbing``, ``_holding``,
``_airborne``, ``_resync_needed``, ``_was_connected``): each state is an enum, each change is
an *event* looked up in a transition table ``(state, event) -> state``. :meth:`Machine.fire`
is the only way to change a state:

- a transition in the table is made and logged (one INFO line: machine, from, event, to, why)
  and reported (the flight machine prints a ``phase`` event on stdout);
- a pair the table maps to the state it is in (a *stay*, e.g. PX4 still landing) changes
  nothing and is not reported;
- a pair the table does not have is **refused**: logged (ERROR), counted in
  :attr:`Machine.refusals` and reported, the state is left as it is; it never raises.

Flight (:class:`Phase`, :data:`TRANSITIONS`):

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

Link (:class:`LinkPhase`, :data:`LINK_TRANSITIONS`): CONNECTING until the autopilot is found,
UP, DOWN while the autopilot is not heard, RESYNC_DUE when it is back and a mission was flown
(the agent downloads the autopilot's mission once and re-uploads the remaining part from the
vehicle's current index if it is not what it uploaded).
"""

from __future__ import annotations

import enum
import logging
from collections.abc import Callable, Mapping
from typing import Generic, TypeVar

log = logging.getLogger("fleet.vehicle.agent")


class Phase(enum.Enum):
    IDLE = "idle"
    TAKING_OFF = "taking_off"
    FLYING = "flying"
    HOLDING = "holding"
    LANDING = "landing"
    LANDED = "landed"


class Event(enum.Enum):
    """What happened to the flight (the agent's decision or what the autopilot reports)."""

    TAKEOFF = "takeoff"  # first path uploaded, armed, mission started
    TAKEOFF_DONE = "takeoff_done"  # past the takeoff item and at altitude
    TAKEOFF_LOW = "takeoff_low"  # the takeoff timed out in the air: the mission goes on
    TAKEOFF_FAILED = "takeoff_failed"  # PX4 stayed on the ground
    TAKE_OVER = "take_over"  # armed and in the air when the agent started (a restart)
    HOLD = "hold"  # reposition or a mission cut at a hold point
    RESUME = "resume"  # a path flown on from the hold
    NEW_PATH = "new_path"  # a path flown before touch-down
    PX4_LANDS = "px4_lands"  # PX4 reports Land mode or a landing
    TOUCHDOWN = "touchdown"  # disarmed on the ground after the mission's last items
    COMPLETE = "complete"  # the mission is complete


P, E = Phase, Event
#: every allowed (phase, event) pair and where it leads; a pair leading to its own phase is
#: a stay (nothing changes); any pair not here is refused
TRANSITIONS: dict[tuple[Phase, Event], Phase] = {
    (P.IDLE, E.TAKEOFF): P.TAKING_OFF,
    (P.IDLE, E.TAKE_OVER): P.FLYING,
    (P.TAKING_OFF, E.TAKEOFF_DONE): P.FLYING,
    (P.TAKING_OFF, E.TAKEOFF_LOW): P.FLYING,
    (P.TAKING_OFF, E.TAKEOFF_FAILED): P.IDLE,
    (P.FLYING, E.HOLD): P.HOLDING,
    (P.FLYING, E.PX4_LANDS): P.LANDING,
    (P.FLYING, E.TOUCHDOWN): P.LANDING,
    (P.HOLDING, E.HOLD): P.HOLDING,  # held already: it stays (a new reason)
    (P.HOLDING, E.RESUME): P.FLYING,
    (P.HOLDING, E.PX4_LANDS): P.LANDING,
    (P.HOLDING, E.TOUCHDOWN): P.LANDING,
    (P.LANDING, E.PX4_LANDS): P.LANDING,
    (P.LANDING, E.TOUCHDOWN): P.LANDING,
    (P.LANDING, E.NEW_PATH): P.FLYING,  # a new path before touch-down
    (P.LANDING, E.HOLD): P.HOLDING,
    (P.LANDING, E.COMPLETE): P.LANDED,
    (P.LANDED, E.TAKEOFF): P.TAKING_OFF,  # a new mission
}
AIRBORNE = frozenset({P.TAKING_OFF, P.FLYING, P.HOLDING, P.LANDING})


class LinkPhase(enum.Enum):
    CONNECTING = "connecting"
    UP = "up"
    DOWN = "down"
    RESYNC_DUE = "resync_due"


class LinkEvent(enum.Enum):
    OPENED = "opened"  # the autopilot was found
    LOST = "lost"  # MAVSDK says the autopilot is not heard
    BACK = "back"  # heard again, a mission was flown: resync it
    BACK_EMPTY = "back_empty"  # heard again, nothing flown yet: nothing to resync
    RESYNC = "resync"  # the resync ran (once, whatever its outcome: as before the table)


L, LE = LinkPhase, LinkEvent
LINK_TRANSITIONS: dict[tuple[LinkPhase, LinkEvent], LinkPhase] = {
    (L.CONNECTING, LE.OPENED): L.UP,
    (L.UP, LE.LOST): L.DOWN,
    (L.DOWN, LE.BACK): L.RESYNC_DUE,
    (L.DOWN, LE.BACK_EMPTY): L.UP,
    (L.RESYNC_DUE, LE.RESYNC): L.UP,
    (L.RESYNC_DUE, LE.LOST): L.DOWN,
}

S = TypeVar("S", bound=enum.Enum)
V = TypeVar("V", bound=enum.Enum)


class Machine(Generic[S, V]):
    """One state, changed only by :meth:`fire` through ``table`` (see the module docstring).

    ``report(old, event, new, why)`` is called on every transition, ``refused(state, event,
    why)`` on every refusal."""

    def __init__(self, name: str, table: Mapping[tuple[S, V], S], start: S,
                 report: Callable[[S, V, S, str], None] | None = None,
                 refused: Callable[[S, V, str], None] | None = None) -> None:
        self.name = name
        self.table = table
        self.state = start
        self._report = report
        self._refused = refused
        self.history: list[tuple[S, V, S, str]] = []
        self.refusals: list[tuple[S, V, str]] = []

    def can(self, event: V) -> bool:
        return (self.state, event) in self.table

    def fire(self, event: V, why: str) -> bool:
        """Apply ``event``: True if the table has it (a transition or a stay), False if it was
        refused (logged, counted, reported; the state is unchanged)."""
        old = self.state
        new = self.table.get((old, event))
        if new is None:
            self.refusals.append((old, event, why))
            log.error("%s: refused event %s in state %s (%s)", self.name, event.value,
                      old.value, why)
            if self._refused is not None:
                self._refused(old, event, why)
            return False
        if new is old:
            log.debug("%s: %s stays on %s (%s)", self.name, old.value, event.value, why)
            return True
        self.state = new
        self.history.append((old, event, new, why))
        log.info("%s: %s --%s--> %s: %s", self.name, old.value, event.value, new.value, why)
        if self._report is not None:
            self._report(old, event, new, why)
        return True


def flight_machine(report: Callable[[Phase, Event, Phase, str], None] | None = None,
                   refused: Callable[[Phase, Event, str], None] | None = None,
                   start: Phase = Phase.IDLE) -> Machine[Phase, Event]:
    return Machine("phase", TRANSITIONS, start, report, refused)


def link_machine(report: Callable[[LinkPhase, LinkEvent, LinkPhase, str], None] | None = None,
                 refused: Callable[[LinkPhase, LinkEvent, str], None] | None = None
                 ) -> Machine[LinkPhase, LinkEvent]:
    return Machine("link", LINK_TRANSITIONS, LinkPhase.CONNECTING, report, refused)
