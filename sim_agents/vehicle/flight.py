"""The simulated vehicle's flight: a state machine over the kinematics (pure: time is dt).

States (``messages.VehicleState``): ``idle`` on the ground with nothing to fly → ``climbing``
vertically to the path's altitude at its position → ``en-route`` along its route → ``at-target``
(hovering ``duration_s`` at a hover target; a pass target is ticked off when passed) →
``en-route`` ... → ``landing`` (vertical descent at the end of a route that ends at the final
point) → ``landed``. ``holding``: stopped where safety told it to stop (or at the end of a route
whose final point is unreachable, or with no route it may join) until told otherwise.

Events (returned by :meth:`Flight.step`, one per occurrence): ``target_reached``,
``mission_complete``, ``holding``, ``resumed`` (``escaping`` is the node's, it knows the map).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Any

from fleet.contract.messages import VehicleState
from fleet.vehicle.rules import XY, Stop
from sim_agents.vehicle.kinematics import Limits, advance, time_to, vertical
from sim_agents.vehicle.route import Route

_EPS_M = 1e-9
AIRBORNE = frozenset({VehicleState.CLIMBING, VehicleState.EN_ROUTE, VehicleState.AT_TARGET,
                      VehicleState.HOLDING, VehicleState.LANDING})


@dataclass(frozen=True)
class Event:
    event: str  # target_reached | mission_complete | holding | resumed
    target_id: str | None = None
    detail: str = ""


@dataclass
class Flight:
    """One vehicle's flight state. ``s``: arc length along ``route`` (local metres)."""

    limits: Limits
    position: XY
    alt_m: float = 0.0
    state: VehicleState = VehicleState.IDLE
    route: Route | None = None
    s: float = 0.0
    speed_m_s: float = 0.0
    vz_m_s: float = 0.0
    mission_id: str | None = None
    path_revision: int = 0
    targets_done: list[str] = field(default_factory=list)
    hover_target: str | None = None
    hover_left_s: float = 0.0
    hold_reason: str = ""

    # --- inputs -----------------------------------------------------------------------------
    @property
    def airborne(self) -> bool:
        return self.state in AIRBORNE

    def new_mission(self, mission_id: str) -> None:
        """A path of another mission arrived: forget the old mission's progress."""
        self.mission_id = mission_id
        self.targets_done = []
        self.hover_target = None
        self.hover_left_s = 0.0
        if self.state is VehicleState.AT_TARGET:
            self.state = VehicleState.EN_ROUTE

    def set_route(self, route: Route) -> None:
        """Fly ``route`` from now on (it starts at the current position; see ``route.join``)."""
        self.route = route
        self.s = 0.0
        self.mission_id = route.mission_id
        self.path_revision = route.path_revision
        if self.state in (VehicleState.IDLE, VehicleState.LANDED):
            self.state = VehicleState.CLIMBING
        elif self.state is VehicleState.LANDING and (route.line.length > 0 or self.pending()
                                                     or not route.lands):
            self.state = VehicleState.CLIMBING  # somewhere else to go: climb back
        self.position = route.line.points[0]

    def hold_without_route(self, reason: str) -> None:
        """No route can be joined safely: stop where it is (brakes at once) and hold."""
        self.route = None
        self.hold_reason = reason
        if self.airborne and self.state not in (VehicleState.CLIMBING, VehicleState.LANDING):
            self.state = VehicleState.HOLDING

    # --- derived ----------------------------------------------------------------------------
    def pending(self) -> list[Stop]:
        if self.route is None:
            return []
        return [st for st in self.route.stops if st.target_id not in self.targets_done]

    @property
    def next_target(self) -> str | None:
        if self.state is VehicleState.AT_TARGET and self.hover_target is not None:
            return self.hover_target
        ahead = self.pending()
        return ahead[0].target_id if ahead else None

    @property
    def leg_index(self) -> int | None:
        return self.route.leg_at(self.s) if self.route is not None else None

    def velocity(self) -> tuple[float, float, float]:
        if self.route is None or self.speed_m_s == 0.0:
            return (0.0, 0.0, self.vz_m_s)
        ux, uy = self.route.line.direction(self.s)
        return (self.speed_m_s * ux, self.speed_m_s * uy, self.vz_m_s)

    # --- the step ---------------------------------------------------------------------------
    def step(self, dt_s: float, hold_s: float | None = None, hold_reason: str = "") -> list[Event]:
        """Advance by ``dt_s`` simulated seconds; ``hold_s``: safety's stop point (arc length)."""
        events: list[Event] = []
        st = self.state
        route = self.route
        self.vz_m_s = 0.0
        if dt_s <= 0:
            return events
        if route is None or st in (VehicleState.IDLE, VehicleState.LANDED):
            if st is VehicleState.HOLDING or (route is None and self.airborne):
                self.speed_m_s = 0.0  # no route: stands still (no line to brake along)
            return events
        if st is VehicleState.CLIMBING:
            self.speed_m_s = 0.0
            self.alt_m, self.vz_m_s = vertical(self.alt_m, route.altitude_m,
                                               self.limits.climb_rate_m_s, dt_s)
            if self.alt_m == route.altitude_m:
                self.state = VehicleState.EN_ROUTE
            return events
        if st is VehicleState.LANDING:
            self.speed_m_s = 0.0
            self.alt_m, self.vz_m_s = vertical(self.alt_m, 0.0, self.limits.climb_rate_m_s, dt_s)
            if self.alt_m <= 0.0:
                self.alt_m = 0.0
                self.state = VehicleState.LANDED
                events.append(Event("mission_complete"))
            return events
        if st is VehicleState.AT_TARGET:
            self.speed_m_s = 0.0
            self.hover_left_s -= dt_s
            if self.hover_left_s <= 0:
                events.extend(self._target_done())
                self.state = VehicleState.EN_ROUTE
            return events
        # en-route or holding: along the route
        self.alt_m, self.vz_m_s = vertical(self.alt_m, route.altitude_m,
                                           self.limits.climb_rate_m_s, dt_s)
        events.extend(self._arrivals())  # targets at the current point (e.g. the route start)
        if self._hovering():
            return events
        line = route.line
        hover = next((p for p in self.pending() if p.hover_s is not None), None)
        stop_s = line.length
        if hover is not None:
            stop_s = min(stop_s, line.cum[hover.vertex])
        binding_hold = hold_s is not None and hold_s < stop_s - _EPS_M
        if binding_hold:
            assert hold_s is not None
            stop_s = max(hold_s, self.s)
        v_max = min(self.limits.max_speed_m_s, route.speed_m_s)
        speed, moved = advance(self.speed_m_s, stop_s - self.s, dt_s, v_max,
                               self.limits.max_accel_m_s2)
        self.speed_m_s = speed
        self.s = stop_s if moved >= stop_s - self.s else self.s + moved
        self.position = line.at(self.s)
        events.extend(self._arrivals())
        if self._hovering():
            return events
        stopped = speed == 0.0 and self.s >= stop_s - _EPS_M
        if stopped and binding_hold:
            if self.state is not VehicleState.HOLDING or self.hold_reason != hold_reason:
                events.append(Event("holding", detail=hold_reason[:512]))
            self.state = VehicleState.HOLDING
            self.hold_reason = hold_reason
        elif stopped and self.s >= line.length - _EPS_M and not self.pending():
            if route.lands:
                self.state = VehicleState.LANDING
            elif self.state is not VehicleState.HOLDING:
                self.state = VehicleState.HOLDING
                self.hold_reason = "end of a path that does not reach the final point"
                events.append(Event("holding", detail=self.hold_reason))
        elif self.state is VehicleState.HOLDING and moved > 0:
            self.state = VehicleState.EN_ROUTE
            events.append(Event("resumed", detail=self.hold_reason[:512]))
            self.hold_reason = ""
        return events

    def next_event_s(self, hold_s: float | None = None,
                     hold_reason: str = "") -> float | None:
        """Simulated seconds until the next moment :meth:`step` must run for the outcome to be
        exact (a climb or landing ends, a hover ends, a path vertex or the stop point ahead is
        reached), given the same ``hold_s`` and ``hold_reason``; None: nothing happens until an
        input changes.

        Between two such moments the motion is one exact kinematic profile along one straight
        segment, so a caller that steps only then (and whenever it needs the position) flies the
        same track as one stepping every few milliseconds."""
        st, route = self.state, self.route
        if route is None or st in (VehicleState.IDLE, VehicleState.LANDED):
            return None
        rate = self.limits.climb_rate_m_s
        if st is VehicleState.CLIMBING:
            return abs(route.altitude_m - self.alt_m) / rate
        if st is VehicleState.LANDING:
            return max(self.alt_m, 0.0) / rate
        if st is VehicleState.AT_TARGET:
            return max(self.hover_left_s, 0.0)
        t_alt = abs(route.altitude_m - self.alt_m) / rate if self.alt_m != route.altitude_m \
            else math.inf
        line = route.line
        if any(line.cum[p.vertex] <= self.s + _EPS_M for p in self.pending()):
            return 0.0  # a target at the current point: the next step ticks it off
        hover = next((p for p in self.pending() if p.hover_s is not None), None)
        stop_s = line.length
        if hover is not None:
            stop_s = min(stop_s, line.cum[hover.vertex])
        if hold_s is not None and hold_s < stop_s - _EPS_M:
            stop_s = max(hold_s, self.s)
        if self.s >= stop_s - _EPS_M:  # standing on the stop point (or arriving there)
            binding = hold_s is not None and stop_s < (line.length if hover is None
                                                        else line.cum[hover.vertex]) - _EPS_M
            if self.speed_m_s > 0.0:
                return 0.0
            if binding:
                settled = self.state is VehicleState.HOLDING and self.hold_reason == hold_reason
            elif self.s >= line.length - _EPS_M and not self.pending():
                settled = not route.lands and self.state is VehicleState.HOLDING
            else:
                settled = True
            if not settled:
                return 0.0  # the next step changes the state
            return t_alt if math.isfinite(t_alt) else None
        next_vertex = next((c for c in line.cum if c > self.s + _EPS_M), line.length)
        v_max = min(self.limits.max_speed_m_s, route.speed_m_s)
        t = time_to(self.speed_m_s, stop_s - self.s, min(next_vertex, stop_s) - self.s, v_max,
                    self.limits.max_accel_m_s2)
        t = min(t, t_alt)
        return t if math.isfinite(t) else None

    def _hovering(self) -> bool:
        return self.state is VehicleState.AT_TARGET

    def _arrivals(self) -> list[Event]:
        """Tick off the targets at or behind the current point; start a hover if one is due."""
        events: list[Event] = []
        route = self.route
        if route is None:
            return events
        for stop in self.pending():
            if route.line.cum[stop.vertex] > self.s + _EPS_M:
                break
            if stop.hover_s is None:
                self.targets_done.append(stop.target_id)
                events.append(Event("target_reached", stop.target_id))
                continue
            self.speed_m_s = 0.0
            self.hover_target = stop.target_id
            self.hover_left_s = stop.hover_s
            if stop.hover_s <= 0:
                events.extend(self._target_done())
                continue
            self.state = VehicleState.AT_TARGET
            break
        return events

    def _target_done(self) -> list[Event]:
        target = self.hover_target
        self.hover_target = None
        self.hover_left_s = 0.0
        if target is None or target in self.targets_done:
            return []
        self.targets_done.append(target)
        return [Event("target_reached", target)]

    # --- persistence ------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        head, tail = self._halves()
        return {**head, "route": self.route.to_dict() if self.route is not None else None,
                **tail}

    def to_json(self, route_json: str) -> str:
        """``json.dumps(self.to_dict())``, the route's part given serialised (``route_json``:
        ``json.dumps`` of ``self.route.to_dict()`` or of None; a caller keeps it per route, the
        bulk of the text, instead of serialising the same polyline at every write)."""
        head, tail = self._halves()
        return f"{json.dumps(head)[:-1]}, \"route\": {route_json}, {json.dumps(tail)[1:]}"

    def _halves(self) -> tuple[dict[str, Any], dict[str, Any]]:
        """``to_dict`` without its route: the fields before it and after it, in order."""
        head = {"position": list(self.position), "alt_m": self.alt_m, "state": self.state.value}
        tail = {
            "s": self.s,
            "segment": self.route.line.segment(self.s) if self.route is not None else None,
            "speed_m_s": self.speed_m_s, "mission_id": self.mission_id,
            "path_revision": self.path_revision, "targets_done": list(self.targets_done),
            "hover_target": self.hover_target, "hover_left_s": self.hover_left_s,
            "hold_reason": self.hold_reason,
        }
        return head, tail

    @classmethod
    def from_dict(cls, limits: Limits, d: dict[str, Any]) -> Flight:
        route = Route.from_dict(d["route"]) if d.get("route") is not None else None
        flight = cls(limits, (float(d["position"][0]), float(d["position"][1])),
                     float(d["alt_m"]), VehicleState(d["state"]), route, float(d["s"]),
                     float(d["speed_m_s"]), 0.0, d.get("mission_id"), int(d["path_revision"]),
                     [str(t) for t in d["targets_done"]], d.get("hover_target"),
                     float(d["hover_left_s"]), str(d.get("hold_reason", "")))
        if route is not None and not math.isclose(math.dist(route.line.at(flight.s),
                                                            flight.position), 0.0,
                                                  abs_tol=1e-3):
            raise ValueError("stored position is not on the stored route")
        return flight
