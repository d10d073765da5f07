"""The planner agent's separation side: intents in, own path deconflicted, own intent out.

:class:`SeparationAgent` keeps the latest intent of every other UAV of the fleet (newer
``path_revision`` wins), and turns each path the :class:`~agents.planner.core.PlannerCore`
makes into the path actually published plus its 4-D :class:`~fleet.contract.messages.Intent`
(:func:`agents.planner.deconflict.resolve` against every higher-priority intent). A new
higher-priority intent that conflicts with the published one asks for a re-plan from where the
UAV is (``needs_replan``); lower-priority intents never change this UAV's path (no cycles).

Times are the fleet's wall clock (Unix seconds): every process of a fleet shares it. With a
simulation ``time_scale`` (sim seconds per wall second) the model's speeds are scaled so the
intent says when, in wall time, the UAV is where.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime

import planner_core as pc
from agents.planner.deconflict import (
    Flight,
    Resolution,
    _leg_arrivals,
    priority_key,
    resolve,
    trajectory_of,
)
from fleet.contract import messages as wire
from fleet.contract.geodesy import GeodesyError, LocalFrame
from fleet.contract.operating_area import AreaCheck
from planner_core.conformance import conformance
from planner_core.separation import Kinematics, Minima, Trajectory, first_conflict

Clock = Callable[[], float]
log = logging.getLogger("agents.planner")
#: The time buffer is never less than this many wall seconds (at a time scale of 20 the 5 s
#: buffer is 0.25 wall seconds: one late wake-up of a loaded process).
MIN_TIME_BUFFER_WALL_S = 1.0
#: Telemetry samples kept for the conformance of the current intent (at 5 Hz: 2 hours; the
#: oldest go first).
MAX_FLOWN_POINTS = 36_000


def minima_of(m: wire.SeparationMinima) -> Minima:
    return Minima(m.horizontal_m, m.vertical_m, m.time_s)


Point4 = tuple[float, float, float, float]  # (t Unix seconds, x, y local metres, alt m)


def intent_points(intent: wire.Intent, frame: LocalFrame) -> list[Point4]:
    """An intent's vertices in the local frame, times in Unix seconds."""
    t0 = intent.t0.timestamp()
    to_local = frame.to_local
    pts = []
    for lon, lat, alt, dt in intent.vertices:
        x, y = to_local(lon, lat)
        pts.append((t0 + dt, x, y, alt))
    return pts


def intent_trajectory(intent: wire.Intent, frame: LocalFrame) -> Trajectory:
    """An intent's 4-D trajectory in the local frame, times in Unix seconds."""
    return Trajectory.of(intent_points(intent, frame))


def checked_points(intent: wire.Intent, area: AreaCheck) -> tuple[list[Point4] | None,
                                                                  str | None]:
    """``(local vertices, None)`` if ``area`` takes every vertex of ``intent``, else ``(None,
    the area's problem)``: the operating-area check (:meth:`AreaCheck.problem`, a flight point
    per vertex) and the conversion to local metres in one pass, each vertex converted once
    (the check is that conversion and a distance). The problem text is the area check's own."""
    frame, limit = area.frame, area.flight_limit_m
    to_local = frame.to_local
    t0 = intent.t0.timestamp()
    pts = []
    for lon, lat, alt, dt in intent.vertices:
        try:
            x, y = to_local(lon, lat)
        except GeodesyError:
            return None, area.problem(intent) or "vertices: not convertible"
        d = math.hypot(x, y)
        if not (math.isfinite(d) and d <= limit):
            return None, area.problem(intent) or "vertices: outside the flight reach"
        pts.append((t0 + dt, x, y, alt))
    return pts, None


@dataclass
class SeparationStats:
    conflicts_found: int = 0  # resolutions that found at least one conflict
    resolved: dict[str, int] = field(default_factory=dict)  # method -> count
    unresolved: int = 0
    last: wire.IntentResolution | None = None


class SeparationAgent:
    """One UAV's deconfliction (see the module docstring)."""

    def __init__(self, fleet: str, uav_id: str, frame: LocalFrame, minima: wire.SeparationMinima,
                 *, climb_rate_m_s: float = 3.0, accel_m_s2: float = 4.0,
                 time_scale: float = 1.0,
                 max_alt_m: float = 120.0, min_alt_m: float = 10.0,
                 wall_clock: Clock = time.time, perf_clock: Clock = time.perf_counter) -> None:
        self.fleet = fleet
        self.uav_id = uav_id
        self.frame = frame
        self.wire_minima = minima
        self.climb_rate_m_s = climb_rate_m_s
        #: the vehicle's along-track acceleration and braking (the simulated vehicle's default
        #: ``--max-accel-m-s2``): intents follow its trapezoidal speed profile
        self.accel_m_s2 = accel_m_s2
        self.time_scale = time_scale
        self.max_alt_m = max_alt_m
        self.min_alt_m = min_alt_m
        self._wall = wall_clock
        self._perf = perf_clock
        self.others: dict[str, tuple[wire.Intent, Trajectory]] = {}
        self.alt_m = 0.0
        self.speed_m_s = 0.0  # horizontal, simulated m/s, from telemetry
        self.intent: wire.Intent | None = None
        self.trajectory: Trajectory | None = None
        self.priority = 0
        self.stats = SeparationStats()
        self._flown: list[tuple[float, float, float, float]] = []  # (t, x, y, alt) since intent

    # --- inputs -----------------------------------------------------------------------------
    @property
    def minima(self) -> Minima:
        m = minima_of(self.wire_minima)
        return Minima(m.horizontal_m, m.vertical_m,
                      max(m.time_s / self.time_scale, MIN_TIME_BUFFER_WALL_S))

    def on_telemetry(self, t: wire.Telemetry) -> None:
        self.alt_m = t.alt_m
        self.speed_m_s = math.hypot(t.velocity_m_s[0], t.velocity_m_s[1])
        traj = self.trajectory
        at = t.time.timestamp()
        if traj is not None and at >= traj.t_start and (not self._flown
                                                         or at > self._flown[-1][0]):
            x, y = self.frame.to_local(*t.position)
            self._flown.append((at, x, y, t.alt_m))
            if len(self._flown) > MAX_FLOWN_POINTS:
                del self._flown[: len(self._flown) - MAX_FLOWN_POINTS]

    def conformance(self) -> wire.IntentConformance | None:
        """The telemetry received since the current intent began vs that intent (exact on
        the piecewise-linear track through the samples; None before two samples)."""
        if self.trajectory is None or self.intent is None or len(self._flown) < 2:
            return None
        got = conformance(Trajectory.of(self._flown), self.trajectory)
        if got is None:
            return None
        return wire.IntentConformance(
            path_revision=self.intent.path_revision, horizontal_m=round(got.horizontal_m, 3),
            time_s=round(got.time_s * self.time_scale, 3), at_time_m=round(got.at_time_m, 3),
            vertical_m=round(got.vertical_m, 3), flown_s=round(got.flown_s * self.time_scale, 3))

    def on_intent(self, intent: wire.Intent, points: list[Point4] | None = None) -> bool:
        """Store another UAV's intent; True if it is above this UAV and conflicts with the
        intent this UAV published (the planner should re-plan and resolve again).

        ``points``: its vertices already in this agent's frame (:func:`checked_points`), so
        they are not converted again."""
        if intent.fleet != self.fleet or intent.uav_id == self.uav_id:
            return False
        held = self.others.get(intent.uav_id)
        if held is not None and held[0].path_revision >= intent.path_revision:
            return False
        traj = Trajectory.of(points if points is not None
                             else intent_points(intent, self.frame))
        self.others[intent.uav_id] = (intent, traj)
        if not self._above(intent) or self.trajectory is None:
            return False
        return first_conflict(self.trajectory, traj, self.minima) is not None

    def _above(self, intent: wire.Intent) -> bool:
        return priority_key(intent.priority, intent.uav_id) < priority_key(self.priority,
                                                                           self.uav_id)

    def higher(self) -> dict[str, Trajectory]:
        now = self._wall()
        return {u: traj for u, (i, traj) in self.others.items()
                if self._above(i) and traj.t_end >= now}

    # --- the resolution ---------------------------------------------------------------------
    def flight(self, mission: wire.Mission, flying: bool, t0: float) -> Flight:
        scale = self.time_scale
        hover = {i: t.task.duration_s / scale for i, t in enumerate(mission.targets)
                 if t.task.type == "hover"}
        return Flight(t0=t0, alt_m=mission.altitude_m,
                      kin=Kinematics(mission.speed_m_s * scale, self.climb_rate_m_s * scale,
                                     self.accel_m_s2 * scale * scale),
                      start_alt_m=self.alt_m if flying else 0.0, hover_s=hover,
                      start_speed_m_s=self.speed_m_s * scale if flying else 0.0,
                      min_alt_m=self.min_alt_m,
                      max_alt_m=max(self.max_alt_m, mission.altitude_m))

    def apply(self, path: wire.Path, plan: pc.Plan, mission: wire.Mission,
              flying: bool) -> tuple[wire.Path, wire.Intent]:
        """The path to publish for ``path`` (made from ``plan``) and its intent."""
        self.priority = mission.priority
        t_start = self._perf()
        t0 = self._wall()
        flight = self.flight(mission, flying, t0)
        higher = self.higher()
        try:
            res = resolve(plan, flight, higher, self.minima)
        except Exception:  # a bug must not take the planner down (it restarts, and again)
            log.exception("deconfliction failed: publishing the path unresolved")
            base = trajectory_of(plan, flight)
            res = Resolution("unresolved", plan, flight.alt_m, {}, base, {}, {}, 0)
        ms = (self._perf() - t_start) * 1e3
        path = self._resolved_path(path, res, flight, mission)
        base_end = trajectory_of(plan, flight).t_end
        info = wire.IntentResolution(
            method=res.method,  # type: ignore[arg-type]
            against=res.against, remaining=sorted(res.remaining),
            delay_s=sum(res.holds.values()) * self.time_scale,
            extra_s=(res.trajectory.t_end - base_end) * self.time_scale,
            known_intents=len(higher), compute_ms=ms)
        self._count(info)
        self.trajectory = res.trajectory
        self.intent = self._intent(path, res.trajectory, mission, info)
        self._flown = []  # conformance is to the new intent from here on
        return path, self.intent

    def _count(self, info: wire.IntentResolution) -> None:
        st = self.stats
        st.last = info
        if info.against:
            st.conflicts_found += 1
            if info.method == "unresolved":
                st.unresolved += 1
            else:
                st.resolved[info.method] = st.resolved.get(info.method, 0) + 1

    def _resolved_path(self, path: wire.Path, res: Resolution, flight: Flight,
                       mission: wire.Mission) -> wire.Path:
        update: dict[str, object] = {}
        if res.method in ("level", "reroute"):
            update.update(_wire_plan(res.plan, mission, self.frame))
        if res.method in ("level", "reroute") or res.alt_m != path.altitude_m:
            update["altitude_m"] = res.alt_m  # a ``hold`` may be at another level too
        if res.holds:
            arrivals = _leg_arrivals(res.plan, flight, res.alt_m)
            holds = []
            done = 0.0
            for leg in sorted(res.holds):
                wait = res.holds[leg]
                until = arrivals[leg] + done + wait
                done += wait
                holds.append(wire.PathHold(leg=leg, wait_s=wait * self.time_scale,
                                           until=datetime.fromtimestamp(until, UTC)))
            update["holds"] = holds
        return path.model_copy(update=update) if update else path

    def _intent(self, path: wire.Path, traj: Trajectory, mission: wire.Mission,
                info: wire.IntentResolution) -> wire.Intent:
        t0 = traj.t_start
        to_ll = self.frame.to_wgs84
        verts = []
        for t, x, y, z in traj.points:
            lon, lat = to_ll(float(x), float(y))
            verts.append((lon, lat, float(z), float(t) - t0))
        return wire.Intent(fleet=self.fleet, uav_id=self.uav_id, mission_id=mission.mission_id,
                           path_revision=path.path_revision, map_revision=path.map_revision,
                           priority=mission.priority, t0=datetime.fromtimestamp(t0, UTC),
                           vertices=verts, minima=self.wire_minima, resolution=info)


def _wire_plan(plan: pc.Plan, m: wire.Mission, frame: LocalFrame) -> dict[str, object]:
    """The path fields that depend on the plan (as ``PlannerCore`` writes them)."""
    to_ll = frame.to_wgs84

    def ident(i: int | None) -> str | None:
        return None if i is None else m.targets[i].id

    legs = [wire.PathLeg(from_target=ident(leg.frm), to_target=ident(leg.to),
                         waypoints=[to_ll(*p) for p in (leg.waypoints if len(leg.waypoints) >= 2
                                                        else (leg.waypoints[0],) * 2)],
                         length_m=leg.length) for leg in plan.legs]
    return {"legs": legs, "targets": [m.targets[i] for i in plan.order],
            "unreachable": [m.targets[i].id for i in plan.unreachable],
            "length_m": plan.length,
            "final_reachable": plan.status is not pc.PlanStatus.FINAL_UNREACHABLE}
