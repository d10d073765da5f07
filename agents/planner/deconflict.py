"""Strategic deconfliction of one UAV's plan against the intents of higher-priority UAVs.

Pure (no bus, no clock: the start time is an argument). Priority is a total order: a higher
``priority`` first, then the smaller UAV id (:func:`priority_key`). A UAV resolves only against
intents of UAVs *above* it, so the dependency graph is acyclic: the top UAV never changes its
intent for another; once the k UAVs above a UAV have stopped changing, it changes at most once
more. With N UAVs the fleet settles after at most N waves of new intents; no cycles.

:func:`resolve` tries, in a fixed order, every way out and keeps the cheapest (the earliest
landing time, ties by the order tried):

1. ``level``: the same route at another flight level (``alt ± k·V``, within the allowed
   band; the route is re-planned if a zone band applies differently there);
2. ``delay``: a hold at a clear point before the first conflict — on the ground before
   take-off, at the current position, or at the last leg start before the conflict — for the
   shortest wait (in steps of ``delay_step_s``) that clears every higher-priority intent;
3. ``reroute``: the exact repair (``planner_core.repair``) with every conflicting UAV's swept
   area over the conflict window as a temporary zone (bounded rounds). Tried only when level
   and delay cost more than ``reroute_after_s`` and at most two UAVs are in conflict (a
   repair costs far more than a check: this bounds the latency, see docs/benchmarks.md).

Each candidate is accepted only if its whole trajectory is clear of every higher-priority
intent (exact check, :func:`planner_core.separation.conflicts_with`). If none is, a UAV still
on the ground waits until every higher-priority UAV has landed (``ground_wait``), which is
clear by construction. A UAV in the air never flies on into a known conflict: it hovers at a
clear point before the conflict (where it is, or a leg start before the conflict; at its level
or another) until the conflicting UAVs have passed — a delay computed against their whole
intents, not bounded by ``max_delay_s`` (``hold``). Only if no hover point is ever clear does
it say ``unresolved``, and then it holds where it is until every higher-priority UAV near its
route has ended (the conflicts left are those of the hover itself).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace

import shapely
from shapely.geometry import LineString, Point

import planner_core as pc
from planner_core.separation import (
    XY,
    Conflict,
    IntentIndex,
    Kinematics,
    Minima,
    Trajectory,
    TrajectorySet,
    build_trajectory,
    conflicts_with,
    timed_trajectory,
)

METHODS = ("none", "level", "delay", "reroute", "ground_wait", "hold", "unresolved")


def priority_key(priority: int, uav_id: str) -> tuple[int, str]:
    """Smaller sorts first = higher priority (mission priority, then UAV id)."""
    return (-priority, uav_id)


@dataclass(frozen=True)
class Flight:
    """What the trajectory model needs of one UAV besides its plan."""

    t0: float  # when the UAV starts flying the plan (seconds, the fleet's clock)
    alt_m: float  # the mission's flight level (AGL)
    kin: Kinematics
    start_alt_m: float = 0.0  # 0: on the ground at the plan's start
    hover_s: Mapping[int, float] = field(default_factory=dict)  # target index -> hover seconds
    start_speed_m_s: float = 0.0  # in the air: its horizontal speed now (with kin.accel_m_s2)
    min_alt_m: float = 10.0
    max_alt_m: float = 120.0


@dataclass(frozen=True)
class Resolution:
    method: str
    plan: pc.Plan
    alt_m: float
    holds: Mapping[int, float]  # leg index -> seconds waited at that leg's start
    trajectory: Trajectory
    found: Mapping[str, Conflict]  # the conflicts of the unresolved plan
    remaining: Mapping[str, Conflict]  # conflicts left (empty unless ``unresolved``)
    tried: int  # candidates checked

    @property
    def against(self) -> list[str]:
        return sorted(self.found)


def route_of(plan: pc.Plan) -> tuple[list[XY], list[int], dict[int, int]]:
    """Flattened route vertices, the vertex index where each leg starts, and the vertex of
    each target (index into the mission's targets)."""
    pts: list[XY] = []
    leg_start: list[int] = []
    at_target: dict[int, int] = {}
    if plan.escape:
        pts.extend(plan.escape)
    for leg in plan.legs:
        wps = list(leg.waypoints)
        if pts and wps and pts[-1] == wps[0]:
            leg_start.append(len(pts) - 1)
            pts.extend(wps[1:])
        else:
            leg_start.append(len(pts))
            pts.extend(wps)
        if leg.to is not None:
            at_target[leg.to] = len(pts) - 1
    if not pts:
        pts = [plan.problem.start]
    return pts, leg_start, at_target


def trajectory_of(plan: pc.Plan, flight: Flight, alt_m: float | None = None,
                  holds: Mapping[int, float] | None = None) -> Trajectory:
    """The 4-D trajectory of ``plan`` flown as ``flight`` with ``holds`` (leg -> seconds)."""
    pts, leg_start, at_target = route_of(plan)
    hovers = {v: flight.hover_s[t] for t, v in at_target.items() if t in flight.hover_s}
    vertex_holds: dict[int, float] = {}
    for leg, wait in (holds or {}).items():
        if 0 <= leg < len(leg_start) and wait > 0:
            v = leg_start[leg]
            vertex_holds[v] = vertex_holds.get(v, 0.0) + wait
    lands = plan.status is not pc.PlanStatus.FINAL_UNREACHABLE
    return build_trajectory(pts, t0=flight.t0, alt_m=flight.alt_m if alt_m is None else alt_m,
                            kin=flight.kin, start_alt_m=flight.start_alt_m, lands=lands,
                            hovers=hovers, holds=vertex_holds,
                            start_speed_m_s=flight.start_speed_m_s)


def _levels(flight: Flight, minima: Minima, max_steps: int = 3) -> list[float]:
    out: list[float] = []
    step = max(minima.vertical_m, 1.0)
    for k in range(1, max_steps + 1):
        for sign in (1.0, -1.0):
            alt = flight.alt_m + sign * k * step
            if flight.min_alt_m <= alt <= flight.max_alt_m:
                out.append(alt)
    return out


def _plan_at(plan: pc.Plan, alt_m: float, replan: bool = True) -> pc.Plan | None:
    """``plan`` flown at ``alt_m``: the same legs if every zone applies there as it does at the
    plan's level, else a fresh exact plan at that level (None if it reaches less)."""
    p = plan.problem
    here = p.altitude_m
    if here is None or all(z.applies_at(here) == z.applies_at(alt_m) for z in p.zones):
        return plan
    if not replan:
        return None
    new = pc.plan(replace(p, altitude_m=alt_m))
    if len(new.unreachable) > len(plan.unreachable) or (
            new.status is pc.PlanStatus.FINAL_UNREACHABLE
            and plan.status is not pc.PlanStatus.FINAL_UNREACHABLE):
        return None
    return new


def _swept_zone(other: Trajectory, t_lo: float, t_hi: float, radius_m: float,
                name: str) -> pc.Zone | None:
    """The other UAV's horizontal swept area over ``[t_lo, t_hi]``, grown by ``radius_m``
    (the buffer polygon is inscribed in the true disc sweep: grown so it contains it)."""
    pts: list[XY] = []
    for t in sorted({t_lo, t_hi, *[float(t) for t in other.points[:, 0]
                                  if t_lo < t < t_hi]}):
        q = other.at(min(max(t, other.t_start), other.t_end))
        if q is not None:
            pts.append((q[0], q[1]))
    if not pts:
        return None
    geom = LineString(pts) if len(set(pts)) > 1 else Point(pts[0])
    segs = 2  # few corners: the router's visibility graph stays small
    grow = radius_m / math.cos(math.pi / (4 * segs)) + 0.5  # contain the exact disc sweep
    shape = shapely.buffer(geom, grow, quad_segs=segs)
    try:
        return pc.Zone(name, shape)
    except pc.InvalidZoneError:
        return None


def _end(traj: Trajectory) -> float:
    return traj.t_end


def resolve(plan: pc.Plan, flight: Flight, higher: Mapping[str, Trajectory], minima: Minima,
            *, delay_step_s: float | None = None, max_delay_s: float = 600.0,
            reroute_rounds: int = 2, reroute_after_s: float = 60.0) -> Resolution:
    """Resolve ``plan`` against every trajectory of ``higher``; see the module docstring."""
    step = delay_step_s if delay_step_s is not None else max(minima.time_s, 1.0)
    base = trajectory_of(plan, flight)
    index = IntentIndex(higher)  # whole boxes stacked once: each query is one overlap test
    near = index.near(base, minima, any_time=True)  # the same route: level and delay
    near_set = TrajectorySet(near)
    found = near_set.conflicts(base, minima)
    tried = 1
    if not found:
        return Resolution("none", plan, flight.alt_m, {}, base, {}, {}, tried)
    best: Resolution | None = None

    def consider(method: str, cand: pc.Plan, alt: float, holds: Mapping[int, float],
                 traj: Trajectory) -> None:
        nonlocal best
        if best is None or _end(traj) < _end(best.trajectory) - 1e-9:
            best = Resolution(method, cand, alt, dict(holds), traj, found, {}, tried)

    def clear(traj: Trajectory, among: Mapping[str, Trajectory] | None = None) -> bool:
        nonlocal tried
        tried += 1
        pool = near_set if among is None else TrajectorySet(among)
        return not pool.conflicts(traj, minima, stop_at_any=True)

    # 1. another flight level: first the levels where every zone applies as here (the same
    #    route), nearest first; the levels that need a new route only if nothing else works
    levels = _levels(flight, minima)
    same = [alt for alt in levels if _plan_at(plan, alt, replan=False) is plan]
    for alt in same:
        traj = trajectory_of(plan, flight, alt)
        if clear(traj):
            consider("level", plan, alt, {}, traj)
            break  # levels are tried nearest first: the first clear one is the cheapest
    # 2. a delay at a clear point before the first conflict
    first_t = min(c.t_s for c in found.values())
    arrival = _leg_arrivals(plan, flight)
    hold_legs = sorted({0, *[k for k, t in enumerate(arrival) if t < first_t]})
    for leg in reversed(hold_legs[-2:] if len(hold_legs) > 1 else hold_legs):
        for wait in _waits(step, max_delay_s):
            if best is not None and _end(base) + wait >= _end(best.trajectory):
                break  # cannot beat what we have
            traj = trajectory_of(plan, flight, holds={leg: wait})
            if clear(traj):
                consider("delay", plan, flight.alt_m, {leg: wait}, traj)
                break
    # 3. a re-route around the conflicting UAVs' swept volume (exact repair of the legs hit)
    extra: list[pc.Zone] = []
    conflicts = found
    p = plan.problem
    worth = (best is None or _end(best.trajectory) - _end(base) > reroute_after_s) \
        and len(found) <= 2  # around more than two moving UAVs: rarely a clear way
    for rnd in range(reroute_rounds if worth else 0):
        pad = minima.time_s + minima.horizontal_m / max(flight.kin.speed_m_s, 1e-6) + 30.0
        for uid, c in sorted(conflicts.items()):
            z = _swept_zone(higher[uid], c.t_s - pad, c.t_s + pad, minima.horizontal_m,
                            f"sep-{uid}-{rnd}")
            if z is not None:
                extra.append(z)
        if any(z.shape.contains(Point(p.start)) or z.shape.contains(Point(p.final))
               for z in extra):
            break  # the other UAV sweeps where this one starts or ends: no way around
        try:
            cand = pc.repair(plan, pc.ZoneChange(added=tuple(extra), removed=()))
        except pc.PlannerError:
            break
        if len(cand.unreachable) > len(plan.unreachable) or cand.escape \
                or cand.status is not plan.status:
            break
        cand = replace(cand, problem=p, report=None, field_cache=None)
        traj = trajectory_of(cand, flight)
        tried += 1
        conflicts = TrajectorySet(index.near(traj, minima)).conflicts(traj, minima)
        if not conflicts:
            consider("reroute", cand, flight.alt_m, {}, traj)
            break
    if best is None:
        for alt in (a for a in levels if a not in same):
            at_level = _plan_at(plan, alt)
            if at_level is None:
                continue
            traj = trajectory_of(at_level, flight, alt)
            if clear(traj):
                consider("level", at_level, alt, {}, traj)
                break
    if best is not None:
        return replace(best, tried=tried)
    # 4. nothing worked: a UAV on the ground waits for every higher-priority UAV to land
    if flight.start_alt_m <= 0 and higher:
        wait = max(0.0, max(t.t_end for t in higher.values()) + minima.time_s + 1.0 - flight.t0)
        traj = trajectory_of(plan, flight, holds={0: wait})
        if clear(traj, higher):
            return Resolution("ground_wait", plan, flight.alt_m, {0: wait}, traj, found, {},
                              tried)
    # 5. in the air: never fly on into a known conflict, hold until the others have passed
    at = sorted({hold_legs[0], *hold_legs[-2:]})  # where it is, and the last two before
    held = _hold_in_air(plan, flight, near, minima, found, at, [flight.alt_m, *same])
    return replace(held, tried=tried + held.tried)


def _hold_in_air(plan: pc.Plan, flight: Flight, near: Mapping[str, Trajectory],
                 minima: Minima, found: Mapping[str, Conflict], hold_legs: list[int],
                 alts: list[float]) -> Resolution:
    """A hover at a clear point before the first conflict (the current position, or a leg
    start before it; at the flight level, else at another level of the same route) until
    the conflicting UAVs have passed: the departures tried are just after a vertex of a
    conflicting intent, then just after every intent near the route has ended — a delay
    computed against the others' whole intents, unbounded like ``ground_wait``. The first
    clear one (earliest landing) is ``hold``. If even hovering is never clear (a
    higher-priority UAV flies through every hover point), the UAV still holds where it is
    until all of them have ended (``unresolved``, with the conflicts left): it does not fly
    on into a conflict it knows of."""
    pool = TrajectorySet(near)
    after = minima.time_s + 1.0
    last = max((t.t_end for t in near.values()), default=flight.t0) + after
    departures = sorted({last, *[float(t) + after for u in found
                                 for t in near[u].points[:, 0] if float(t) + after < last]})
    best: Resolution | None = None
    tried = 0
    for alt in alts:
        arrivals = _leg_arrivals(plan, flight, alt)
        for leg in reversed([k for k in hold_legs if k < len(arrivals)]):  # no legs: none
            for dep in departures:
                wait = dep - arrivals[leg]
                if wait <= 0:
                    continue
                traj = trajectory_of(plan, flight, alt, holds={leg: wait})
                if best is not None and _end(traj) >= _end(best.trajectory) - 1e-9:
                    break  # later departures only land later
                tried += 1
                if not pool.conflicts(traj, minima, stop_at_any=True):
                    best = Resolution("hold", plan, alt, {leg: wait}, traj, found, {}, tried)
                    break
    if best is not None:
        return replace(best, tried=tried)
    arrivals = _leg_arrivals(plan, flight)
    if not arrivals:  # a plan without legs (it only lands where it is): nothing to hold at
        base = trajectory_of(plan, flight)
        return Resolution("unresolved", plan, flight.alt_m, {}, base, found,
                          pool.conflicts(base, minima) or found, tried + 1)
    wait = max(last - arrivals[0], 0.0)
    traj = trajectory_of(plan, flight, holds={0: wait})
    left = pool.conflicts(traj, minima)
    return Resolution("unresolved", plan, flight.alt_m, {0: wait}, traj, found, left or found,
                      tried + 1)


def _waits(step: float, max_s: float) -> list[float]:
    """The delays tried: every ``step`` up to 12 steps, then growing by half each time."""
    out: list[float] = []
    w = step
    while w <= max_s:
        out.append(w)
        w = w + step if len(out) < 12 else w * 1.5
    return out


def _leg_arrivals(plan: pc.Plan, flight: Flight, alt_m: float | None = None) -> list[float]:
    """The time each leg starts in the unresolved trajectory (without holds), flown at
    ``alt_m`` (default: the flight's level; the climb takes longer or shorter)."""
    pts, leg_start, at_target = route_of(plan)
    hovers = {v: flight.hover_s[t] for t, v in at_target.items() if t in flight.hover_s}
    alt = flight.alt_m if alt_m is None else alt_m
    _, times = timed_trajectory(pts, t0=flight.t0, alt_m=alt, kin=flight.kin,
                                start_alt_m=flight.start_alt_m, hovers=hovers,
                                start_speed_m_s=flight.start_speed_m_s)
    return [times[v] for v in leg_start]


def all_clear(trajectories: Mapping[str, Trajectory], minima: Minima) -> list[tuple[str, str]]:
    """Every pair (a, b), a < b, whose trajectories conflict (empty: all separated)."""
    ids = sorted(trajectories)
    out = []
    for i, a in enumerate(ids):
        for b in ids[i + 1:]:
            if conflicts_with(trajectories[a], {b: trajectories[b]}, minima):
                out.append((a, b))
    return out


def resolve_fleet(plans: Mapping[str, tuple[pc.Plan, Flight, int]], minima: Minima,
                  ) -> dict[str, Resolution]:
    """Resolve a whole fleet in priority order (what the planners do in turn on the bus)."""
    out: dict[str, Resolution] = {}
    order = sorted(plans, key=lambda u: priority_key(plans[u][2], u))
    for uid in order:
        plan, flight, _ = plans[uid]
        higher = {u: out[u].trajectory for u in out}
        out[uid] = resolve(plan, flight, higher, minima)
    return out
