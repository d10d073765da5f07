"""Repair (the paper's Algorithm 3): keep every still-valid leg, recompute only the others.

``repair(plan, change, position=None)`` applies a zone change (zones added, replaced or removed)
and returns a new plan with a :class:`RepairReport`. The rules, each an invariant:

- A leg that is still clear is kept, byte for byte, when no zone was removed near it: adding
  obstacles can only lengthen paths, so a clear shortest path stays a shortest path.
- A leg that now enters a zone is recomputed with the lazy router (exact).
- A kept-clear leg that a removed (or replaced) zone may have bent is re-optimised: a shorter
  path must pass through the removed zone, and all points of such a path lie in the ellipse
  with foci at the leg's ends and major axis the leg's length; a removed zone that meets
  (a polygon containing) that ellipse triggers the re-route. Straight legs are never touched.
- With ``position`` the remaining plan starts there: targets of legs already flown are done;
  if the position is on the current leg (within ``ON_LEG_M``), the rest of that leg's polyline
  is kept (a sub-path of a shortest path is a shortest path), otherwise that leg is recomputed.
- The visiting order is kept (``reorder=False``); targets that become unreachable are dropped
  and their neighbours joined by one recomputed leg; targets that become reachable again are
  inserted where they add the least length.

Repairing with an empty change returns the same legs (all kept): repair is idempotent.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import shapely
from shapely.geometry import Polygon

from planner_core.errors import InvalidProblemError
from planner_core.field import ObstacleField
from planner_core.graph import VisibilityGraph, _meets_boxes
from planner_core.planner import (
    REPAIR_GRAPH_MIN_WORK,
    Leg,
    Plan,
    PlanStatus,
    Problem,
    RepairReport,
    _lazy_work,
    _Stops,
    chain_legs,
    escape_point,
    plan_on,
    usable_targets,
)
from planner_core.router import polyline_length
from planner_core.zones import XY, Zone

ELLIPSE_SIDES = 32
#: ``_still_clear`` tests the old legs' segments against the added zones alone first (exact),
#: and only those that meet one against the new components; False: every segment near an
#: added zone's box against the components (the tests' reference)
MEET_ADDED_FIRST = True
#: A position within this distance of its leg counts as on it (the rest of the leg is kept).
ON_LEG_M = 1e-6


@dataclass(frozen=True)
class ZoneChange:
    """Zones added or replaced (matched by id) and zone ids removed. Unknown ids are ignored."""

    added: tuple[Zone, ...] = ()
    removed: tuple[str, ...] = ()

    def apply(self, zones: tuple[Zone, ...]) -> tuple[tuple[Zone, ...], list[Zone]]:
        """The new zone tuple, and the old zones that were removed or changed."""
        by_id = {z.id: z for z in zones}
        gone: list[Zone] = []
        for zid in self.removed:
            if zid in by_id:
                gone.append(by_id.pop(zid))
        for z in self.added:
            old = by_id.get(z.id)
            if old is not None and old != z:
                gone.append(old)
            by_id[z.id] = z
        return tuple(by_id.values()), gone


def ellipse_hull(a: XY, b: XY, length: float) -> Polygon:
    """A polygon containing every point x with |a - x| + |x - b| <= length."""
    c = math.dist(a, b) / 2
    major = max(length / 2, c) * (1 + 1e-9) + 1e-9
    minor = math.sqrt(max(major * major - c * c, 0.0)) + 1e-9
    grow = 1 / math.cos(math.pi / ELLIPSE_SIDES)  # circumscribed polygon
    ang = math.atan2(b[1] - a[1], b[0] - a[0])
    cx, cy = (a[0] + b[0]) / 2, (a[1] + b[1]) / 2
    ts = np.linspace(0, 2 * math.pi, ELLIPSE_SIDES, endpoint=False)
    ex, ey = major * grow * np.cos(ts), minor * grow * np.sin(ts)
    xs = cx + ex * math.cos(ang) - ey * math.sin(ang)
    ys = cy + ex * math.sin(ang) + ey * math.cos(ang)
    return Polygon(np.column_stack([xs, ys]))


#: The stop pairs (lower id first) of the legs, per leg, and which legs are recomputed
#: whatever the test (no old leg, or a removed zone may shorten it): see ``_still_clear``.
LegAsk = tuple[_Stops, list[tuple[int, int]], list[bool]]


def _still_clear(fld: ObstacleField, legs: list[Leg | None], problem: Problem,
                 added: list[Polygon], ask: LegAsk | None = None
                 ) -> tuple[list[bool], dict[tuple[int, int], set[int]] | None]:
    """Which old legs are clear in the new field, in one vectorised test.

    The old legs were clear before the change; removals only free space, so only the new
    components that meet an added zone can block them, and only where the union changed:
    inside the added zones' closed bounding boxes (the invariant ``graph.updated`` relies on
    too). A segment that may meet such a box (``_meets_boxes``, conservative) is tested
    exactly against those components; the others keep their status, clear.

    ``ask`` (stops, each leg's stop pair, legs recomputed anyway): when the test is made, the
    straight segments of the legs that may be recomputed (those, and the legs that may be
    blocked) go into the same ``blocking`` call, against every component; returned is then
    the components each meets (``_Stops.first_hits``'s answer: a (segment, component) status
    does not depend on the other pairs of a call), else None.
    """
    comps = sorted({int(c) for shape in added for c in fld.tree.query(shape)})
    segs = [(k, a, b) for k, leg in enumerate(legs) if leg is not None
            for a, b in zip(leg.waypoints[:-1], leg.waypoints[1:], strict=True)]
    # A bend at a point where two zones now touch would pass between them.
    ok = [leg is not None and not any(w in fld.pinch_set for w in leg.waypoints[1:-1])
          for leg in legs]
    if not segs or not comps:
        return ok, None
    p = np.array([s[1] for s in segs], dtype=np.float64)
    q = np.array([s[2] for s in segs], dtype=np.float64)
    boxes = np.array([shape.bounds for shape in added], dtype=np.float64).reshape(-1, 4)
    slack = 1e-9 * (1.0 + np.abs(boxes).max(axis=1, initial=0.0))  # as graph.updated's
    near = np.flatnonzero(_meets_boxes(p, q, boxes + np.stack([-slack, -slack, slack, slack],
                                                              axis=1)))
    if len(near) == 0:
        return ok, None
    # the exact test against the added zones alone: a segment that meets none of them
    # (closed) is still clear, since the new union's interior lies in the old one's and the
    # added zones, and a new pinch point lies in an added zone (GEOS's robust predicate)
    if MEET_ADDED_FIRST:
        lines = shapely.linestrings(np.stack([p[near], q[near]], axis=1))
        meets = np.zeros(len(near), dtype=bool)
        for shape in added:
            meets |= shapely.intersects(lines, shape)
        near = near[meets]
        if len(near) == 0:
            return ok, None
    segs = [segs[int(i)] for i in near]
    p, q = p[near], q[near]
    keys: list[tuple[int, int]] = []
    if ask is not None:
        stops, leg_keys, anyway = ask
        near_legs = {s[0] for s in segs}
        keys = sorted({leg_keys[k] for k in range(len(legs))
                       if anyway[k] or not ok[k] or k in near_legs})
        p = np.vstack([p, np.array([stops.xy[i] for i, _ in keys]).reshape(-1, 2)])
        q = np.vstack([q, np.array([stops.xy[j] for _, j in keys]).reshape(-1, 2)])
    none = np.full(len(p), -1, dtype=np.intp)
    seg_i, comp_i = fld.blocking(p, q, none, none,
                                 None if ask is not None else np.asarray(comps, dtype=np.intp))
    hits: dict[tuple[int, int], set[int]] = {k: set() for k in keys}
    mine = set(comps)
    for i, c in zip(seg_i.tolist(), comp_i.tolist(), strict=True):
        if i >= len(segs):
            hits[keys[i - len(segs)]].add(c)
        elif c in mine:  # the old segments: only the components the change touched
            ok[segs[i][0]] = False
    return ok, (hits if ask is not None else None)


def _remaining_leg(leg: Leg, position: XY) -> Leg:
    """``leg`` from ``position`` on: the position, then the waypoints past its nearest point."""
    line = shapely.LineString(leg.waypoints) if len(set(leg.waypoints)) > 1 else None
    along = line.project(shapely.Point(position)) if line is not None else 0.0
    acc = 0.0
    rest: list[XY] = [position]
    for i in range(len(leg.waypoints) - 1):
        acc += math.dist(leg.waypoints[i], leg.waypoints[i + 1])
        if acc > along + 1e-12:
            rest.extend(leg.waypoints[i + 1:])
            break
    else:
        rest.append(leg.waypoints[-1])
    if len(rest) > 2 and rest[0] == rest[1]:
        rest.pop(0)
    wps = tuple(rest)
    return Leg(None, leg.to, wps, polyline_length(wps))


def _nearest_leg(plan: Plan, position: XY) -> int:
    pt = shapely.Point(position)
    dists = [shapely.LineString(leg.waypoints).distance(pt) if len(set(leg.waypoints)) > 1
             else pt.distance(shapely.Point(leg.waypoints[0])) for leg in plan.legs]
    return int(np.argmin(dists))


def repair(plan: Plan, change: ZoneChange, position: XY | None = None, leg: int | None = None,
           reorder: bool = False) -> Plan:
    """Repair ``plan`` after ``change``; see the module docstring for the invariants.

    ``position`` is the UAV's current position, on leg ``leg`` (default: the nearest leg).
    The report's indices refer to the legs of the returned plan.
    """
    old = plan.problem
    if position is not None:
        position = (float(position[0]), float(position[1]))
        if not all(math.isfinite(c) for c in position):
            raise InvalidProblemError(f"position: coordinates must be finite, got {position!r}")
    zones, gone = change.apply(old.zones)
    old_legs = list(plan.legs)
    done: list[int] = list(old.skip)
    start = old.start
    if leg is not None and not 0 <= leg < len(plan.legs):
        raise InvalidProblemError(f"leg: {leg} is not a leg of this plan (it has "
                                  f"{len(plan.legs)})")
    if position is not None and not plan.legs:
        start = position  # nothing was flown yet: the plan starts again from here
    elif position is not None:
        k = _nearest_leg(plan, position) if leg is None else leg
        for prior in old_legs[:k]:
            if prior.to is not None:
                done.append(prior.to)
        current = old_legs[k]
        on_leg = len(set(current.waypoints)) > 1 and shapely.LineString(
            current.waypoints).distance(shapely.Point(position)) <= ON_LEG_M
        # Off the leg, the rest of the old polyline is not a shortest path from here: the
        # current leg is then recomputed (an empty leg forces that).
        rest = _remaining_leg(current, position) if on_leg else Leg(None, current.to, (), 0.0)
        old_legs = [rest, *old_legs[k + 1:]]
        start = position
    problem = replace(old, start=start, zones=zones, skip=tuple(sorted(set(done))))
    fld = problem.field(base=plan.field_cache)  # the union updated, not rebuilt
    if plan.field_cache is not None and plan.field_cache.visibility is not None:
        # the new field's graph, when needed, is derived from the old one: only the edges
        # near the changed zones are tested again (planner_core.graph.updated)
        changed = [z for z in (*gone, *change.added) if z.applies_at(problem.altitude_m)]
        added_only = not any(z.applies_at(problem.altitude_m) for z in gone)
        fld.parent = (plan.field_cache,
                      tuple(z.inflated(problem.margin_m).bounds for z in changed), added_only)
    if reorder:
        fresh = plan_on(problem, fld)
        return _with_report(fresh, old_legs)
    added = [z for z in change.added if z.applies_at(problem.altitude_m)]
    return _repair_in_order(problem, fld, old_legs, gone, added, plan)


def _repair_in_order(problem: Problem, fld: ObstacleField, old_legs: list[Leg],
                     gone: list[Zone], added: list[Zone], plan: Plan) -> Plan:
    exit_xy = escape_point(fld, problem.start)
    begin = exit_xy if exit_xy is not None else problem.start
    escape = (problem.start, exit_xy) if exit_xy is not None else None
    stops = _Stops(fld, begin, problem.targets, problem.final)
    n = stops.n
    s_id, f_id = n, n + 1
    fld.regions_of_many([begin, *problem.targets, problem.final])  # one query for them all
    home = fld.home_region(begin)
    skip = set(problem.skip)

    *usable, final_ok = usable_targets(fld, [*problem.targets, problem.final])

    def ok(t: int) -> bool:
        return usable[t] and home in fld.regions_of(problem.targets[t])

    order = [t for t in plan.order if t not in skip and ok(t)]
    final_ok = final_ok and home in fld.regions_of(problem.final)
    back = [t for t in plan.unreachable if t not in skip and ok(t)]
    for t in back:  # cheapest insertion on true costs
        seq = [s_id, *order] + ([f_id] if final_ok else [])
        if len(seq) == 1:
            order.append(t)
            continue
        best = min(range(len(seq) - 1), key=lambda i: stops.cost(seq[i], t) + stops.cost(
            t, seq[i + 1]) - stops.cost(seq[i], seq[i + 1]))
        order.insert(best, t)
    unreachable = sorted(t for t in range(n) if t not in skip and t not in order)
    seq = [s_id, *order] + ([f_id] if final_ok else [])
    # Seed the stop router with the old legs that are still valid.
    start_moved = not old_legs or not old_legs[0].waypoints or old_legs[0].waypoints[0] != begin
    kept: list[int] = []
    legs: list[Leg] = []
    recomputed: list[int] = []
    reopt: list[int] = []
    old_by_pair = {(lg.frm, lg.to): lg for lg in old_legs}
    removed_shapes = [z.inflated(problem.margin_m) for z in gone
                      if z.applies_at(problem.altitude_m)]
    change_shapes = [z.inflated(problem.margin_m) for z in added]
    pairs = [(seq[k] if seq[k] < n else None, seq[k + 1] if seq[k + 1] < n else None)
             for k in range(len(seq) - 1)]
    candidates = [old_by_pair.get(pair) for pair in pairs]
    if start_moved and candidates:
        candidates[0] = None
    # kept only if still clear: an old leg, and straight or not bent by a removed zone
    bent_ok = [prev is not None and (prev.straight or not any(
        shapely.intersects(ellipse_hull(prev.waypoints[0], prev.waypoints[-1], prev.length), s)
        for s in removed_shapes)) for prev in candidates]
    leg_keys = [(min(seq[k], seq[k + 1]), max(seq[k], seq[k + 1])) for k in range(len(pairs))]
    still_clear, asked = _still_clear(fld, candidates, problem, change_shapes,
                                      (stops, leg_keys, [not b for b in bent_ok]))
    if candidates and candidates[0] is not None and not any(
            candidates[0] is lg for lg in plan.legs):
        # the rest of a leg from a position within ON_LEG_M of it (may start off the old
        # path): test it all; an old leg was clear and _still_clear tested it where it changed
        first = np.asarray(candidates[0].waypoints, dtype=np.float64)
        still_clear[0] = still_clear[0] and bool(fld.clear(first[:-1], first[1:]).all())
    keep = [still_clear[k] and bent_ok[k] for k in range(len(pairs))]
    redo_legs = [k for k in range(len(pairs)) if not keep[k]]
    redo = sorted({seq[x] for k in redo_legs for x in (k, k + 1)})
    # the components each leg to recompute meets, all in one test (the router's first step),
    # asked with the old legs' test when it was made (a rest of a leg from a position may
    # fail its own test after it: then asked again)
    redo_keys = sorted({leg_keys[k] for k in redo_legs})
    if asked is not None and all(key in asked for key in redo_keys):
        hits = {key: asked[key] for key in redo_keys}
    else:
        hits = stops.first_hits([(seq[k], seq[k + 1]) for k in redo_legs])
    if (redo and fld.parent is not None and isinstance(fld.parent[0].visibility,
                                                       VisibilityGraph)
            and _lazy_work(fld, [(stops.xy[seq[k]], stops.xy[seq[k + 1]])
                                 for k in redo_legs], set().union(*hits.values()))
            > REPAIR_GRAPH_MIN_WORK):
        # the old plan's field had its graph, and the lazy router would start on much
        # (zones joined by pinches, a maze's walls): derive the new graph (only the edges
        # near the change are tested) and route the legs to recompute on it, all at once
        stops.use_graph_on(redo)
    stops.prefetch(hits)  # the others lazily, every leg's exact tests in one batch a round
    for k, (frm, to) in enumerate(pairs):
        prev = candidates[k]
        if keep[k] and prev is not None:
            kept.append(k)
            legs.append(prev)
            continue
        if prev is not None and still_clear[k]:
            reopt.append(k)
        r = stops.route(seq[k], seq[k + 1])
        if r is None:  # a numerical corner case: chain the stops afresh (statuses, no crash)
            lost: list[int] = []
            fresh, order, final_ok = chain_legs(stops, seq, lost)
            unreachable = sorted({*unreachable, *lost})
            legs, kept, reopt, recomputed = list(fresh), [], [], list(range(len(fresh)))
            break
        legs.append(Leg(frm, to, r.waypoints, r.length))
        recomputed.append(k)
    status = (PlanStatus.FINAL_UNREACHABLE if not final_ok else
              PlanStatus.PARTIAL if unreachable else PlanStatus.EXACT)
    report = RepairReport(tuple(kept), tuple(recomputed), tuple(reopt), tuple(sorted(skip)))
    return Plan(problem, tuple(order), tuple(legs), tuple(unreachable), status, escape,
                report, field_cache=fld)


def _with_report(fresh: Plan, old_legs: list[Leg]) -> Plan:
    """A re-ordered plan, reporting as kept the legs identical to an old one."""
    olds = {(lg.frm, lg.to, lg.waypoints) for lg in old_legs}
    kept = tuple(k for k, lg in enumerate(fresh.legs) if (lg.frm, lg.to, lg.waypoints) in olds)
    rec = tuple(k for k in range(len(fresh.legs)) if k not in kept)
    report = RepairReport(kept, rec, (), fresh.problem.skip)
    return replace(fresh, report=report)
