"""Sharing targets among UAVs: obstacle-aware costs and an OR-Tools vehicle-routing model.

Pure (no bus, no clock but the solver's own time limit). Two steps:

1. :func:`obstacle_costs` — the exact obstacle-aware length (metres) between every pair of
   points (targets, UAV starts, UAV finals), ``inf`` if no clear path exists. It is the
   shortest path on the full visibility graph of the points and the zone corners, the same
   length ``planner_core.route`` finds leg by leg: a clear straight pair keeps its Euclidean
   length; the others go through the corners (the field's reduced visibility graph, built
   once per field and cached on it, then one multi-source Dijkstra from every point of a
   blocked pair: ``planner_core.StopPaths``). Points inside a zone or outside the bounds are
   unreachable (``inf``). A field whose union has more corners than the planner's limit
   (``planner_core.graph.MAX_GRAPH_CORNERS``, e.g. 20,000 zones or a 50,000-vertex disc) is
   refused with the planner's reason (``InvalidProblemError``, before any work), as
   ``planner_core.plan`` refuses it: routing its pairs one by one took minutes (no bound).
2. :func:`allocate` — OR-Tools routing: one vehicle per UAV with its own start and end node
   (open routes: the final point need not be the start), a distance dimension capped by each
   UAV's range, a time dimension (flight at the UAV's speed plus the targets' service times)
   capped by its endurance, and an objective: ``makespan`` (the longest mission time, a
   global span cost weighted so that 1 s of it outweighs 10 km of distance, plus the total
   distance as a tie-break) or ``distance`` (the total).
   Each target is a disjunction with a large penalty (higher for a higher priority): the
   solver may leave a target out only when the ranges cannot cover every target.

A re-share passes ``current`` (each UAV's targets now, in order): the search then starts from
that allocation — every kept target where it is, only the others (new targets, those of a lost
UAV, of a forbidden pair) inserted by the balanced cheapest insertion — unless the fresh
balanced seed is strictly cheaper on the objective; the search only ever improves on its
start, so a kept target moves only when moving it is cheaper. Its time limit is then
proportional to the change: ``time_per_moved_s`` per target whose UAV changes between the
current allocation and that start (at least ``min_time_s``, at most ``time_limit_s``).

Every target ends in exactly one place: one UAV's ordered list, or ``unassigned`` with a
reason — ``unreachable`` (no UAV has a clear path to it and on to its final point),
``out_of_range`` (reachable, but no UAV's range or endurance covers even start → target →
final), ``no_capacity`` (each could be served alone, not all together: the solver dropped
the lowest-priority ones).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray
from ortools.constraint_solver import pywrapcp, routing_enums_pb2

from planner_core import InvalidProblemError, ObstacleField, StopPaths, graph_fits, graph_of
from planner_core import graph as graph_mod

XY = tuple[float, float]
FloatArray = NDArray[np.float64]
Objective = Literal["makespan", "distance"]
OBJECTIVES: tuple[str, ...] = ("makespan", "distance")

#: Integer scale of the solver: decimetres and deciseconds.
SCALE = 10
#: Penalty (solver units) of leaving out a target of priority 0; each priority level adds one.
DROP_PENALTY = 10**11
MAKESPAN_WEIGHT = 10_000  #: solver cost of 0.1 s of makespan (0.1 m of distance costs 1)
_BIG = 10**12  # a transit that no allowed vehicle takes (points in different free pieces)


@dataclass(frozen=True)
class UavInput:
    """One UAV as the allocator sees it (local metres; ``None``: unlimited)."""

    id: str
    start: XY
    final: XY
    speed_m_s: float = 10.0
    range_m: float | None = None
    endurance_s: float | None = None


@dataclass(frozen=True)
class TargetInput:
    id: str
    xy: XY
    service_s: float = 0.0
    priority: int = 0  #: >= 0; higher is dropped last when the ranges cannot cover all


@dataclass(frozen=True)
class SearchLimits:
    """How long the solver searches. ``solution_limit`` alone makes the result deterministic
    (tests); ``time_limit_s`` bounds the wall time (services, benchmarks)."""

    time_limit_s: float | None = 2.0
    solution_limit: int | None = None
    metaheuristic: Literal["guided_local_search", "greedy_descent"] = "guided_local_search"
    #: a re-share (``allocate(current=...)``): seconds of search per target that changes UAV,
    #: at least ``min_time_s``, at most ``time_limit_s``
    time_per_moved_s: float = 0.02
    min_time_s: float = 0.05

    def budget_s(self, moved: int) -> float | None:
        """The search's time limit for a re-share that moves ``moved`` targets."""
        if self.time_limit_s is None:
            return None
        return min(self.time_limit_s, max(self.min_time_s, self.time_per_moved_s * moved))


#: What a route's length is: ``planned`` (finite), ``unreachable`` (a leg has no clear path in
#: the costs, so no length: the planner agent decides, e.g. escaping a zone first), ``idle``.
RouteStatus = Literal["planned", "unreachable", "idle"]


@dataclass(frozen=True)
class UavRoute:
    uav_id: str
    targets: tuple[str, ...]
    length_m: float
    time_s: float

    @property
    def status(self) -> RouteStatus:
        if not (math.isfinite(self.length_m) and math.isfinite(self.time_s)):
            return "unreachable"
        return "planned" if self.targets else "idle"


@dataclass(frozen=True)
class Allocation:
    routes: dict[str, UavRoute]
    unassigned: dict[str, str]  #: target id -> reason (see the module docstring)
    objective: str
    solve_s: float
    status: str = "ok"
    notes: tuple[str, ...] = field(default=())
    #: targets whose UAV the search's start changed from ``current`` (a re-share), and the
    #: time limit that gave the search (None: no time limit, or not a re-share)
    moved: int = 0
    budget_s: float | None = None

    @property
    def makespan_s(self) -> float:
        return max((r.time_s for r in self.routes.values()), default=0.0)

    @property
    def total_m(self) -> float:
        return sum(r.length_m for r in self.routes.values())

    def assigned(self) -> dict[str, str]:
        """target id -> UAV id."""
        return {t: u for u, r in self.routes.items() for t in r.targets}


# --- costs ---------------------------------------------------------------------------------


def obstacle_costs(fld: ObstacleField, points: Sequence[XY]) -> FloatArray:
    """The exact obstacle-aware length between every pair of ``points`` (``inf``: no path).

    Raises :class:`InvalidProblemError` (nothing computed) when the field has more corners
    than the planner's limit: the planner refuses such a field too."""
    if not graph_fits(fld):
        raise InvalidProblemError(
            f"zones: their union has {len(fld.corner_xy)} corners, more than the planner's "
            f"limit of {graph_mod.MAX_GRAPH_CORNERS}")
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    n = len(pts)
    usable = ~fld.inside_any(pts)
    if fld.bounds is not None:
        b = fld.bounds
        usable &= ((pts[:, 0] >= b.xmin) & (pts[:, 0] <= b.xmax) & (pts[:, 1] >= b.ymin)
                   & (pts[:, 1] <= b.ymax))
    out = np.full((n, n), math.inf)
    use = np.flatnonzero(usable)
    # The field's visibility graph (built once per field, cached on it), then one
    # multi-source Dijkstra from every distinct usable point (a UAV on the ground starts
    # and ends on its pad: one point), straight pairs included.
    distinct, back = np.unique(pts[use], axis=0, return_inverse=True)
    back = back.reshape(-1)
    paths = StopPaths(graph_of(fld), [(float(x), float(y)) for x, y in distinct])
    out[np.ix_(use, use)] = paths.dist[np.ix_(back, back)]
    sym: FloatArray = np.minimum(out, out.T)
    out = sym
    np.fill_diagonal(out, np.where(usable, 0.0, math.inf))
    return out


def points_of(uavs: Sequence[UavInput], targets: Sequence[TargetInput]) -> list[XY]:
    """The cost matrix's points: targets, then every UAV's start, then every UAV's final."""
    return [*(t.xy for t in targets), *(u.start for u in uavs), *(u.final for u in uavs)]


# --- the allocation ------------------------------------------------------------------------


def _capacity(limit: float | None, scale: float) -> int:
    return _BIG if limit is None else max(0, math.floor(limit * scale + 0.5))


def allocate(uavs: Sequence[UavInput], targets: Sequence[TargetInput], costs: FloatArray,
             objective: str = "makespan", limits: SearchLimits | None = None,
             forbidden: frozenset[tuple[str, str]] = frozenset(),
             clock: Callable[[], float] = time.perf_counter,
             current: Mapping[str, Sequence[str]] | None = None) -> Allocation:
    """Share ``targets`` among ``uavs``; ``costs`` is over :func:`points_of` (metres, inf).

    ``current``: UAV id -> its targets now, in order (a re-share: warm start and a time
    budget proportional to the change, see the module docstring)."""
    if objective not in OBJECTIVES:
        raise ValueError(f"objective: expected one of {', '.join(OBJECTIVES)}, got {objective!r}")
    limits = limits or SearchLimits()
    t0 = clock()
    n, m = len(targets), len(uavs)
    if costs.shape != (n + 2 * m, n + 2 * m):
        raise ValueError(f"costs: expected shape {(n + 2 * m,) * 2}, got {costs.shape}")
    ids = [t.id for t in targets]
    if len(set(ids)) != n:
        raise ValueError("targets: duplicate ids")
    if len({u.id for u in uavs}) != m:
        raise ValueError("uavs: duplicate ids")
    s_of = [n + k for k in range(m)]
    f_of = [n + m + k for k in range(m)]
    notes: list[str] = []
    usable_uav = []
    for k, u in enumerate(uavs):
        home = costs[s_of[k], f_of[k]]
        if not math.isfinite(home):
            notes.append(f"{u.id}: its final point cannot be reached from its start")
        elif u.range_m is not None and home > u.range_m:
            notes.append(f"{u.id}: start to final ({home:.0f} m) exceeds its range")
        else:
            usable_uav.append(k)
    allowed: dict[int, list[int]] = {}
    unassigned: dict[str, str] = {}
    for i, t in enumerate(targets):
        reach, fits = [], []
        for k in usable_uav:
            u = uavs[k]
            there, back = costs[s_of[k], i], costs[i, f_of[k]]
            if not (math.isfinite(there) and math.isfinite(back)) or (u.id, t.id) in forbidden:
                continue
            reach.append(k)
            trip = there + back
            trip_s = trip / u.speed_m_s + t.service_s
            if (u.range_m is None or trip <= u.range_m) and (
                    u.endurance_s is None or trip_s <= u.endurance_s):
                fits.append(k)
        if not reach:
            unassigned[t.id] = "unreachable"
        elif not fits:
            unassigned[t.id] = "out_of_range"
        else:
            allowed[i] = fits
    routes = {u.id: UavRoute(u.id, (), _len(costs, [s_of[k], f_of[k]]),
                             _len(costs, [s_of[k], f_of[k]]) / u.speed_m_s)
              if k in usable_uav else UavRoute(u.id, (), 0.0, 0.0)
              for k, u in enumerate(uavs)}
    if not allowed:
        return Allocation(routes, unassigned, objective, clock() - t0, "ok", tuple(notes))
    model_costs = costs.copy()
    for k in range(m):
        if k not in usable_uav:  # an unusable UAV stays home: its empty route costs nothing
            model_costs[s_of[k], f_of[k]] = 0.0
    seed: list[list[int]] | None = None
    moved, budget = 0, limits.time_limit_s
    if current is not None:
        seed, moved = _warm_seed(uavs, targets, model_costs, allowed, objective, current)
        budget = limits.budget_s(moved)
    elif objective == "makespan":
        seed = _balanced_seed(uavs, targets, model_costs, allowed)
    solved, budget = _solve(uavs, targets, model_costs, objective, limits, allowed, seed,
                            budget)
    if solved is None and budget != limits.time_limit_s:
        # the re-share's short budget found nothing (its seed refused by the solver's integer
        # units, say): search again as a first allocation would, never publish empty missions
        # because a budget was small
        solved, budget = _solve(uavs, targets, model_costs, objective, limits, allowed, None,
                                limits.time_limit_s)
    if solved is None:
        for i in allowed:
            unassigned[targets[i].id] = "no_solution"
        return Allocation(routes, unassigned, objective, clock() - t0, "no_solution",
                          tuple(notes), moved, budget)
    for k, order in solved.items():
        u = uavs[k]
        seq = [s_of[k], *order, f_of[k]]
        length = _len(costs, seq)
        service = sum(targets[i].service_s for i in order)
        routes[u.id] = UavRoute(u.id, tuple(targets[i].id for i in order), length,
                                length / u.speed_m_s + service)
    served = {i for order in solved.values() for i in order}
    for i in allowed:
        if i not in served:
            unassigned[targets[i].id] = "no_capacity"
    return Allocation(routes, unassigned, objective, clock() - t0, "ok", tuple(notes), moved,
                      budget)


def _len(costs: FloatArray, seq: Sequence[int]) -> float:
    return float(sum(costs[seq[k], seq[k + 1]] for k in range(len(seq) - 1)))


def _solve(uavs: Sequence[UavInput], targets: Sequence[TargetInput], costs: FloatArray,
           objective: str, limits: SearchLimits, allowed: dict[int, list[int]],
           seed: list[list[int]] | None, time_limit_s: float | None
           ) -> tuple[dict[int, list[int]] | None, float | None]:
    """The solver's routes (None: no solution) and the time limit it searched with."""
    n, m = len(targets), len(uavs)
    nodes = n + 2 * m
    manager = pywrapcp.RoutingIndexManager(nodes, m, [n + k for k in range(m)],
                                           [n + m + k for k in range(m)])
    model = pywrapcp.RoutingModel(manager)
    finite = np.isfinite(costs)
    dist = np.where(finite, np.rint(np.where(finite, costs, 0.0) * SCALE), _BIG)
    dist_i = dist.astype(np.int64)
    dist_cb = model.RegisterTransitMatrix(dist_i.tolist())
    model.SetArcCostEvaluatorOfAllVehicles(dist_cb)
    model.AddDimensionWithVehicleCapacity(
        dist_cb, 0, [_capacity(u.range_m, SCALE) for u in uavs], True, "distance")
    service = np.zeros(nodes)
    service[:n] = [t.service_s for t in targets]
    time_cbs: dict[float, int] = {}
    per_vehicle = []
    for u in uavs:
        if u.speed_m_s not in time_cbs:
            secs = np.where(finite, np.where(finite, costs, 0.0) / u.speed_m_s, 0.0)
            tm = np.rint((secs + service[:, None]) * SCALE)
            tm = np.where(finite, tm, _BIG).astype(np.int64)
            time_cbs[u.speed_m_s] = model.RegisterTransitMatrix(tm.tolist())
        per_vehicle.append(time_cbs[u.speed_m_s])
    model.AddDimensionWithVehicleTransitAndCapacity(
        per_vehicle, 0, [_capacity(u.endurance_s, SCALE) for u in uavs], True, "time")
    if objective == "makespan":
        # 1 s of makespan outweighs 10 km of total distance: the distance only breaks ties.
        model.GetDimensionOrDie("time").SetGlobalSpanCostCoefficient(MAKESPAN_WEIGHT)
    for i in range(n):
        index = manager.NodeToIndex(i)
        if i not in allowed:
            model.AddDisjunction([index], 0)
            model.VehicleVar(index).SetValues([-1])
            continue
        if len(allowed[i]) < m:  # -1: the target may be left out (its disjunction)
            model.VehicleVar(index).SetValues([-1, *allowed[i]])
        model.AddDisjunction([index], DROP_PENALTY * (1 + max(0, targets[i].priority)))
    params = pywrapcp.DefaultRoutingSearchParameters()
    params.first_solution_strategy = (
        routing_enums_pb2.FirstSolutionStrategy.PARALLEL_CHEAPEST_INSERTION)
    params.local_search_metaheuristic = (
        routing_enums_pb2.LocalSearchMetaheuristic.GUIDED_LOCAL_SEARCH
        if limits.metaheuristic == "guided_local_search"
        else routing_enums_pb2.LocalSearchMetaheuristic.GREEDY_DESCENT)
    if time_limit_s is not None:
        params.time_limit.FromMilliseconds(max(1, int(time_limit_s * 1000)))
    if limits.solution_limit is not None:
        params.solution_limit = limits.solution_limit
    # For the makespan, insertion and local moves alone leave UAVs idle (moving one target to
    # an idle UAV never shortens the longest route): the caller starts from a balanced seed.
    initial = model.ReadAssignmentFromRoutes(seed, True) if seed is not None else None
    if seed is not None and initial is None and limits.time_limit_s is not None:
        # the seed breaks a limit in the solver's units (decimetres, deciseconds: _fits checks
        # metres): a search from scratch, given the whole time a first allocation gets
        time_limit_s = limits.time_limit_s
        params.time_limit.FromMilliseconds(max(1, int(time_limit_s * 1000)))
    solution = (model.SolveFromAssignmentWithParameters(initial, params)
                if initial is not None else model.SolveWithParameters(params))
    if solution is None:
        return None, time_limit_s
    out: dict[int, list[int]] = {}
    for k in range(m):
        order: list[int] = []
        index = model.Start(k)
        while not model.IsEnd(index):
            node = manager.IndexToNode(index)
            if node < n:
                order.append(node)
            index = solution.Value(model.NextVar(index))
        out[k] = order
    return out, time_limit_s


def _balanced_seed(uavs: Sequence[UavInput], targets: Sequence[TargetInput],
                   costs: FloatArray, allowed: dict[int, list[int]],
                   kept: list[list[int]] | None = None) -> list[list[int]]:
    """Cheapest insertion that minimises the longest mission first, then the added time.

    Targets far from every start go first (they decide the makespan); a target goes to the
    UAV and position whose mission time after insertion is smallest, within range and
    endurance. A target that fits nowhere is left to the solver. ``kept``: each UAV's
    targets already in place (feasible routes); only the others are inserted.
    """
    n, m = len(targets), len(uavs)
    seqs = [[n + k, *(kept[k] if kept is not None else ()), n + m + k] for k in range(m)]
    arrays = [np.asarray(seq, dtype=np.intp) for seq in seqs]
    length = np.array([_len(costs, seqs[k]) for k in range(m)])
    busy = np.array([length[k] / u.speed_m_s + sum(targets[i].service_s for i in seqs[k][1:-1])
                     for k, u in enumerate(uavs)])
    speed = np.array([u.speed_m_s for u in uavs])
    range_m = np.array([math.inf if u.range_m is None else u.range_m for u in uavs])
    endurance = np.array([math.inf if u.endurance_s is None else u.endurance_s for u in uavs])
    placed = {i for seq in seqs for i in seq[1:-1]}
    near = {i: min(costs[n + k, i] for k in ks) for i, ks in allowed.items()}
    for i in sorted((i for i in allowed if i not in placed), key=lambda i: (-near[i], i)):
        # every allowed UAV's cheapest insertion of i at once: its edges side by side
        ks = np.asarray(allowed[i], dtype=np.intp)
        parts = [arrays[k] for k in ks]
        sizes = np.array([len(q) - 1 for q in parts])
        offsets = np.concatenate([[0], np.cumsum(sizes)[:-1]])
        a = np.concatenate([q[:-1] for q in parts])
        b = np.concatenate([q[1:] for q in parts])
        delta = costs[a, i] + costs[i, b] - costs[a, b]
        d = np.minimum.reduceat(delta, offsets)
        where = np.where(delta == np.repeat(d, sizes), np.arange(len(delta)), len(delta))
        pos = np.minimum.reduceat(where, offsets) - offsets  # the first cheapest edge
        new_t = busy[ks] + d / speed[ks] + targets[i].service_s
        ok = np.isfinite(d) & (length[ks] + d <= range_m[ks]) & (new_t <= endurance[ks])
        if not ok.any():
            continue
        c = np.flatnonzero(ok)
        best = c[np.lexsort((pos[c], ks[c], d[c] / speed[ks[c]], new_t[c]))[0]]
        k, at = int(ks[best]), int(pos[best])
        seqs[k].insert(at + 1, i)
        arrays[k] = np.asarray(seqs[k], dtype=np.intp)
        length[k] += float(costs[seqs[k][at], i] + costs[i, seqs[k][at + 2]]
                           - costs[seqs[k][at], seqs[k][at + 2]])
        busy[k] = new_t[best]
    return [seq[1:-1] for seq in seqs]


def _fits(u: UavInput, length_m: float, time_s: float) -> bool:
    return math.isfinite(length_m) and (u.range_m is None or length_m <= u.range_m) and (
        u.endurance_s is None or time_s <= u.endurance_s)


def _seed_cost(uavs: Sequence[UavInput], targets: Sequence[TargetInput], costs: FloatArray,
               allowed: dict[int, list[int]], objective: str, seqs: list[list[int]]) -> float:
    """The solver's objective for a seed (its units: decimetres, deciseconds, penalties)."""
    n, m = len(targets), len(uavs)
    served = {i for seq in seqs for i in seq}
    total, span = 0.0, 0.0
    for k, u in enumerate(uavs):
        full = [n + k, *seqs[k], n + m + k]
        length = _len(costs, full)
        total += length * SCALE
        span = max(span, (length / u.speed_m_s + sum(targets[i].service_s for i in seqs[k]))
                   * SCALE)
    drops = sum(DROP_PENALTY * (1 + max(0, targets[i].priority)) for i in allowed
                if i not in served)
    return total + drops + (MAKESPAN_WEIGHT * span if objective == "makespan" else 0.0)


def _warm_seed(uavs: Sequence[UavInput], targets: Sequence[TargetInput], costs: FloatArray,
               allowed: dict[int, list[int]], objective: str,
               current: Mapping[str, Sequence[str]]) -> tuple[list[list[int]], int]:
    """The re-share's start and how many targets it gives another UAV than ``current``.

    Each UAV keeps its current targets that it may still serve, in their order, cut at the
    first one its range or endurance left no longer covers; the rest are inserted
    (:func:`_balanced_seed`). The fresh balanced seed replaces it only if strictly cheaper."""
    n, m = len(targets), len(uavs)
    index = {t.id: i for i, t in enumerate(targets)}
    owner: dict[int, int] = {}
    kept: list[list[int]] = []
    for k, u in enumerate(uavs):
        mine = [index[t] for t in current.get(u.id, ()) if t in index]
        mine = [i for i in dict.fromkeys(mine) if k in allowed.get(i, ()) and i not in owner]
        while mine:
            seq = [n + k, *mine, n + m + k]
            length = _len(costs, seq)
            if _fits(u, length, length / u.speed_m_s
                     + sum(targets[i].service_s for i in mine)):
                break
            mine.pop()
        kept.append(mine)
        owner.update((i, k) for i in mine)
    before = {index[t]: k for k, u in enumerate(uavs) for t in current.get(u.id, ())
              if t in index}
    warm = _balanced_seed(uavs, targets, costs, allowed, kept)
    fresh = _balanced_seed(uavs, targets, costs, allowed)
    seed = warm if (_seed_cost(uavs, targets, costs, allowed, objective, warm)
                    <= _seed_cost(uavs, targets, costs, allowed, objective, fresh)) else fresh
    after = {i: k for k, seq in enumerate(seed) for i in seq}
    # a target the seed left out (a lost UAV's, placed nowhere by the insertion) counts as
    # moved too: the search must get the time to place it
    moved = sum(1 for i in set(before) | set(after) | set(allowed)
                if before.get(i) != after.get(i) or i not in after)
    return seed, moved


def allocate_in_field(uavs: Sequence[UavInput], targets: Sequence[TargetInput],
                      fld: ObstacleField, objective: str = "makespan",
                      limits: SearchLimits | None = None,
                      forbidden: frozenset[tuple[str, str]] = frozenset(),
                      current: Mapping[str, Sequence[str]] | None = None) -> Allocation:
    """:func:`allocate` with the exact obstacle-aware costs of ``fld``."""
    costs = obstacle_costs(fld, points_of(uavs, targets))
    return allocate(uavs, targets, costs, objective, limits, forbidden, current=current)
