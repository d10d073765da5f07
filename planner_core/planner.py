"""Planning a mission: order the targets, then route every leg exactly.

``plan(problem) -> Plan``. A plan visits, from the start, every reachable target once and ends
at the final point; every leg is the exact Euclidean shortest clear path between its ends.
Infeasibility is reported, never raised: a target inside a zone, outside the bounds or sealed
off is listed in ``unreachable``; a start inside a zone gets the shortest way out (``escape``)
and the plan continues from the exit point; an unreachable final point leaves the plan ending
at the last target, with status ``FINAL_UNREACHABLE``.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import shapely
from shapely.ops import nearest_points

from planner_core import graph as graph_mod
from planner_core import tiny as tiny_mod
from planner_core.errors import InvalidProblemError
from planner_core.field import Bounds, FloatArray, ObstacleField
from planner_core.graph import (
    MAX_GRAPH_CORNERS,
    StopPaths,
    VisibilityGraph,
    graph_fits,
    graph_if_within,
    graph_is_cheap,
    graph_of,
    occluders_of,
    proved_blocked_pairs,
)
from planner_core.horizon import NEAREST_ZONES_WIDE, horizons
from planner_core.ordering import LazyCosts, best_order, nearest_neighbour, paper_cost
from planner_core.router import Route, polyline_length, route, route_many
from planner_core.tiny import node_pairs, tiny_paths
from planner_core.zones import XY, Zone

ORDERINGS = ("best", "paper", "fixed")
#: Bounds on the input that keep memory and time bounded; beyond them a problem is refused
#: with :class:`InvalidProblemError` (a reason, never a hang).
MAX_ZONES = 10_000
MAX_ZONE_VERTICES = 20_000
#: ``best`` reads its costs from the field's graph when at least this many stop pairs are
#: blocked (and ``graph_is_cheap``), else it routes the blocked pairs lazily (measured: on
#: the small family, 10 zones, the graph costs a quarter of the lazy routes).
GRAPH_MIN_BLOCKED_PAIRS = 1


class PlanStatus(enum.Enum):
    """The outcome of planning."""

    EXACT = "exact"  #: every target reached, every leg an exact shortest path
    PARTIAL = "partial"  #: some targets unreachable; the others are planned exactly
    FINAL_UNREACHABLE = "final_unreachable"  #: the final point cannot be reached


def default_kicks(n_targets: int) -> int:
    """ILS effort by size: measured (benchmarks/) to stay within ~2 % of the best known tour."""
    return max(10, 2 * n_targets - 30)


def _point(xy: Sequence[float], what: str) -> XY:
    if len(xy) != 2:
        raise InvalidProblemError(f"{what}: expected [x, y], got {list(xy)!r}")
    x, y = float(xy[0]), float(xy[1])
    if not (math.isfinite(x) and math.isfinite(y)):
        raise InvalidProblemError(f"{what}: coordinates must be finite, got {[x, y]!r}")
    return (x, y)


@dataclass(frozen=True)
class Problem:
    """One UAV's mission in the local metric frame (x east, y north, metres).

    ``ordering``: ``best`` (default), ``paper`` (the paper's greedy estimate) or ``fixed``
    (targets visited in the given order). Only zones that apply at ``altitude_m`` are obstacles
    (None: all). ``kicks`` and ``seed`` set the effort and randomness of ``best``: the result
    is a deterministic function of the problem (no clock, no global random state).
    """

    start: XY
    final: XY
    targets: tuple[XY, ...] = ()
    zones: tuple[Zone, ...] = ()
    bounds: Bounds | None = None
    margin_m: float = 0.0
    altitude_m: float | None = None
    ordering: str = "best"
    seed: int = 0
    kicks: int | None = None  #: ILS kicks for ``best``; None: ``default_kicks(targets)``
    skip: tuple[int, ...] = ()  #: targets already visited (a repaired plan's done targets)

    def __post_init__(self) -> None:
        object.__setattr__(self, "start", _point(self.start, "start"))
        object.__setattr__(self, "final", _point(self.final, "final"))
        object.__setattr__(self, "targets", tuple(
            _point(t, f"targets[{i}]") for i, t in enumerate(self.targets)))
        object.__setattr__(self, "zones", tuple(self.zones))
        if self.ordering not in ORDERINGS:
            raise InvalidProblemError(
                f"ordering: expected one of {', '.join(ORDERINGS)}, got {self.ordering!r}")
        if self.altitude_m is not None and not math.isfinite(self.altitude_m):
            raise InvalidProblemError(f"altitude_m: must be finite, got {self.altitude_m!r}")
        if not (math.isfinite(self.margin_m) and self.margin_m >= 0):
            raise InvalidProblemError(f"margin: must be finite and >= 0, got {self.margin_m!r}")
        if any(not 0 <= t < len(self.targets) for t in self.skip):
            raise InvalidProblemError(f"skip: target index out of range in {list(self.skip)}")
        if len(self.zones) > MAX_ZONES:
            raise InvalidProblemError(
                f"zones: {len(self.zones)} zones, more than the planner's limit of {MAX_ZONES}")
        # vertex counts of every zone at once (GEOS), not a coordinate sequence per zone
        n_verts = (shapely.get_num_coordinates(shapely.get_exterior_ring(
            [z.shape for z in self.zones])) - 1) if self.zones else np.zeros(0, np.intp)
        over = np.flatnonzero(n_verts > MAX_ZONE_VERTICES)
        if len(over):  # the first such zone, as the loop over the zones reported it
            z, nv = self.zones[int(over[0])], int(n_verts[over[0]])
            raise InvalidProblemError(
                f"zone {z.id!r}: {nv} vertices, more than the planner's limit of "
                f"{MAX_ZONE_VERTICES} (simplify it, keeping it a superset)")
        ids = [z.id for z in self.zones]
        if len(set(ids)) != len(ids):
            dup = sorted({i for i in ids if ids.count(i) > 1})
            raise InvalidProblemError(f"zones: duplicate ids {dup}")
        b = self.bounds
        if b is not None:
            vals = (b.xmin, b.ymin, b.xmax, b.ymax)
            if not all(math.isfinite(v) for v in vals) or not (b.xmin < b.xmax and
                                                                 b.ymin < b.ymax):
                raise InvalidProblemError(f"bounds: need finite xmin < xmax, ymin < ymax: {vals}")
            for name, xy in (("start", self.start), ("final", self.final)):
                if not b.covers(xy):
                    raise InvalidProblemError(f"{name} {list(xy)} is outside the bounds {vals}")

    def field(self, base: ObstacleField | None = None) -> ObstacleField:
        """The obstacle field; ``base``: the field before a zone change, updated instead of
        rebuilt (same result, see ``ObstacleField``)."""
        return ObstacleField(self.zones, self.margin_m, self.altitude_m, self.bounds, base)


@dataclass(frozen=True)
class Leg:
    """One leg: from stop ``frm`` to stop ``to`` (target indices; None = start / final)."""

    frm: int | None
    to: int | None
    waypoints: tuple[XY, ...]
    length: float

    @property
    def straight(self) -> bool:
        return len(self.waypoints) == 2


@dataclass(frozen=True)
class RepairReport:
    """Which legs of the repaired plan were kept from the old plan and which were recomputed."""

    kept: tuple[int, ...]
    recomputed: tuple[int, ...]
    reoptimised: tuple[int, ...] = ()  #: recomputed because a removed zone may shorten them
    done_targets: tuple[int, ...] = ()  #: targets already behind the UAV's position


@dataclass(frozen=True)
class Plan:
    """A planned mission. ``legs`` join start, ``order`` (target indices) and final in turn."""

    problem: Problem
    order: tuple[int, ...]
    legs: tuple[Leg, ...]
    unreachable: tuple[int, ...]
    status: PlanStatus
    escape: tuple[XY, ...] | None = None
    report: RepairReport | None = None
    field_cache: ObstacleField | None = field(default=None, compare=False, repr=False)

    @property
    def length(self) -> float:
        esc = math.dist(*self.escape) if self.escape else 0.0
        return esc + sum(leg.length for leg in self.legs)

    @property
    def start_in_zone(self) -> bool:
        return self.escape is not None

    def obstacle_field(self) -> ObstacleField:
        return self.field_cache if self.field_cache is not None else self.problem.field()


def escape_point(fld: ObstacleField, xy: XY) -> XY | None:
    """The nearest free point if ``xy`` is inside a component, else None.

    The nearest boundary point is rounded to double precision, so it may land a hair inside
    the zone; it is then pushed outward (away from ``xy``) by the smallest step that makes it
    free — at most about 1e-6 m more than the true distance.
    """
    ci = fld.containing(xy)
    if ci is None:
        return None
    comp = fld.components[ci]
    near, _ = nearest_points(comp.boundary, shapely.Point(xy))
    ex, ey = float(near.x), float(near.y)
    dx, dy = ex - xy[0], ey - xy[1]
    norm = math.hypot(dx, dy)
    if norm > 0:
        dx, dy = dx / norm, dy / norm
    step = 1e-12 * (1.0 + abs(ex) + abs(ey))
    for _ in range(64):
        if fld.containing((ex, ey)) is None and fld.regions_of((ex, ey)):
            break
        ex, ey = ex + dx * step, ey + dy * step
        step *= 2
    return (ex, ey)


class _Stops:
    """Start, targets and final as node ids ``0..n-1`` (targets), ``n`` (start), ``n+1``.

    Legs come from the lazy router, one at a time, or -- after :meth:`use_graph` -- from the
    field's visibility graph, every pair at once (both exact).
    """

    def __init__(self, fld: ObstacleField, start: XY, targets: tuple[XY, ...], final: XY):
        self.fld = fld
        self.n = len(targets)
        self.xy: list[XY] = [*targets, start, final]
        self.routes: dict[tuple[int, int], Route | None] = {}
        self.paths: StopPaths | None = None
        #: stop id -> its index in ``paths`` (every stop after :meth:`use_graph`)
        self.path_ids: dict[int, int] = {}

    def use_graph(self, blocked_pairs: int, stop_horizons: FloatArray | None = None) -> None:
        """Every stop-to-stop shortest path at once (multi-source Dijkstra on the graph), if
        the graph is cheap enough (``graph_is_cheap``); else the lazy router stays.
        ``stop_horizons``: the stops' horizons, if computed already."""
        if self.paths is None and _graph_cheap(self.fld, blocked_pairs):
            g = _graph_within(self.fld)  # None: far more tests than estimated, stay lazy
            if g is not None:
                self.paths = StopPaths(g, self.xy, stop_horizons)
                self.path_ids = {k: k for k in range(len(self.xy))}

    def use_tiny(self) -> None:
        """Every stop-to-stop shortest path at once on a tiny field (``planner_core.tiny``:
        the same paths as :meth:`use_graph`'s, without horizons, cull or estimate)."""
        self.paths = tiny_paths(self.fld, self.xy)
        self.path_ids = {k: k for k in range(len(self.xy))}

    def use_graph_on(self, ids: Sequence[int]) -> None:
        """Shortest paths among the stops ``ids`` (ascending) only, on the field's graph."""
        if self.paths is None and graph_fits(self.fld) and (
                g := graph_if_within(self.fld)) is not None:  # None: too many tests, lazy
            self.paths = StopPaths(g, [self.xy[i] for i in ids])
            self.path_ids = {stop: k for k, stop in enumerate(ids)}

    def route(self, i: int, j: int) -> Route | None:
        key = (i, j) if i < j else (j, i)
        if key not in self.routes and key[0] in self.path_ids and key[1] in self.path_ids:
            assert self.paths is not None
            wps = self.paths.path(self.path_ids[key[0]], self.path_ids[key[1]])
            self.routes[key] = None if wps is None else Route(wps, polyline_length(wps))
        if key not in self.routes:
            self.routes[key] = route(self.fld, self.xy[key[0]], self.xy[key[1]])
        r = self.routes[key]
        if r is None or key == (i, j):
            return r
        return Route(r.waypoints[::-1], r.length, r.components_used, r.rounds)

    def first_hits(self, pairs: Sequence[tuple[int, int]]) -> dict[tuple[int, int], set[int]]:
        """Per stop pair (as its key, the lower id first): the components its straight
        segment meets, every pair in one ``blocking`` call (as ``route`` finds them)."""
        keys = sorted({(i, j) if i < j else (j, i) for i, j in pairs})
        if not keys:
            return {}
        p = np.array([self.xy[i] for i, _ in keys], dtype=np.float64)
        q = np.array([self.xy[j] for _, j in keys], dtype=np.float64)
        none = np.full(len(keys), -1, dtype=np.intp)
        si, ci = self.fld.blocking(p, q, none, none)
        out: dict[tuple[int, int], set[int]] = {k: set() for k in keys}
        for s_, c_ in zip(si.tolist(), ci.tolist(), strict=True):
            out[keys[s_]].add(c_)
        return out

    def prefetch(self, hits: dict[tuple[int, int], set[int]]) -> None:
        """The lazy routes of these stop pairs (keys of :meth:`first_hits`) not known yet,
        all at once (``route_many``: the same routes as ``route``, fewer numpy calls)."""
        keys = [k for k in hits if k not in self.routes
                and not (k[0] in self.path_ids and k[1] in self.path_ids)]
        if keys:
            legs = [(self.xy[i], self.xy[j]) for i, j in keys]
            for key, r in zip(keys, route_many(self.fld, legs, [hits[k] for k in keys]),
                              strict=True):
                self.routes[key] = r

    def cost(self, i: int, j: int) -> float:
        if self.paths is not None and i in self.path_ids and j in self.path_ids:
            return float(self.paths.dist[self.path_ids[i], self.path_ids[j]])
        r = self.route(i, j)
        return math.inf if r is None else r.length


def _all_pairs(fld: ObstacleField) -> int:
    """An upper bound on the exact tests of the field's graph (and on ``estimated_tests``,
    which counts at most ``n - 1`` candidates per sampled corner): every corner pair."""
    n = len(fld.corner_xy)
    return n * (n - 1) // 2


def _graph_cheap(fld: ObstacleField, blocked_pairs: int) -> bool:
    """``graph_is_cheap``, without sampling the estimate when even every corner pair is
    within its bounds (small fields, mazes: the same answer)."""
    # the bounds read at call time (tests and tuning may change them)
    if fld.visibility is None and graph_fits(fld) and _all_pairs(fld) <= min(
            graph_mod.GRAPH_MAX_TESTS,
            graph_mod.GRAPH_MAX_TESTS_PER_BLOCKED_PAIR * blocked_pairs):
        return True
    return graph_is_cheap(fld, blocked_pairs)


def _graph_within(fld: ObstacleField) -> VisibilityGraph | None:
    """``graph_if_within``; when every corner pair is within its fallback's least bound
    (``GRAPH_FALLBACK_MIN_TESTS``) it cannot fall back, and the graph is built without
    sampling the estimate (fields of at most 256 zones: no horizon widening either way)."""
    if _all_pairs(fld) <= graph_mod.GRAPH_FALLBACK_MIN_TESTS and occluders_of(
            fld).count <= NEAREST_ZONES_WIDE:
        return graph_of(fld)
    return graph_if_within(fld)


def usable_target(fld: ObstacleField, xy: XY) -> bool:
    return fld.in_bounds(xy) and fld.containing(xy) is None


def usable_targets(fld: ObstacleField, pts: Sequence[XY]) -> list[bool]:
    """:func:`usable_target` of every point, the zone test in one vectorised query
    (``inside_any``: the same test as ``containing``)."""
    inside = fld.inside_any(np.asarray(pts, dtype=np.float64).reshape(-1, 2)).tolist()
    return [fld.in_bounds(xy) and not ins for xy, ins in zip(pts, inside, strict=True)]


def plan(problem: Problem) -> Plan:
    """Plan ``problem``: order its targets, route each leg exactly; see the module docstring."""
    fld = problem.field()
    return plan_on(problem, fld)


def plan_on(problem: Problem, fld: ObstacleField) -> Plan:
    """:func:`plan` on an already built obstacle field of the same problem."""
    if not graph_fits(fld):
        raise InvalidProblemError(
            f"zones: their union has {len(fld.corner_xy)} corners, more than the planner's "
            f"limit of {MAX_GRAPH_CORNERS}")
    start = problem.start
    exit_xy = escape_point(fld, start)
    escape = (start, exit_xy) if exit_xy is not None else None
    begin = exit_xy if exit_xy is not None else start
    stops = _Stops(fld, begin, problem.targets, problem.final)
    n = stops.n
    s_id, f_id = n, n + 1
    skip = set(problem.skip)
    *usable, final_ok = usable_targets(fld, [*problem.targets, problem.final])
    unreachable = [i for i in range(n) if i not in skip and not usable[i]]
    candidates = [i for i in range(n) if i not in unreachable and i not in skip]
    # Reachable iff in the same connected piece of free space as the start.
    fld.regions_of_many([begin, *problem.targets, problem.final])  # one query for them all
    home = fld.home_region(begin)
    for t in list(candidates):
        if home not in fld.regions_of(problem.targets[t]):
            candidates.remove(t)
            unreachable.append(t)
    final_ok = final_ok and home in fld.regions_of(problem.final)
    order = _order(problem, fld, stops, candidates, s_id, f_id, final_ok)
    seq = [s_id, *order] + ([f_id] if final_ok else [])
    if problem.ordering != "best":
        _legs_on_graph_if_cheap(fld, stops, seq)
    legs, order, final_ok = chain_legs(stops, seq, unreachable)
    status = (PlanStatus.FINAL_UNREACHABLE if not final_ok else
              PlanStatus.PARTIAL if unreachable else PlanStatus.EXACT)
    return Plan(problem, tuple(order), legs, tuple(sorted(unreachable)), status, escape,
                field_cache=fld)


#: Repair routes on the (incrementally updated) graph when the lazy router's first round
#: would cost more than this (corners^2 x edges / 10^4 of the components it starts on;
#: measured, benchmarks/: a maze's merged walls 175, random fields and dense cities ~0, where
#: one lazy route is cheaper than updating the graph), or when more than
#: ``REPAIR_GRAPH_PINCHED_CORNERS`` corners belong to zones joined by pinches.
REPAIR_GRAPH_MIN_WORK = 50
REPAIR_GRAPH_PINCHED_CORNERS = 200


def _lazy_work(fld: ObstacleField, legs: list[tuple[XY, XY]],
               hit: set[int] | None = None) -> int:
    """The lazy router's first-round work on these legs (see ``REPAIR_GRAPH_MIN_WORK``):
    on the components their straight segments meet (``hit``, if known already), closed
    under pinches; above the threshold whenever many corners belong to pinched zones (a
    detour meeting one pulls in its whole group)."""
    if not legs:
        return 0
    pinched = sum(len(fld.comp_corners[c]) for c, nb in enumerate(fld.pinch_neighbours) if nb)
    if pinched > REPAIR_GRAPH_PINCHED_CORNERS:
        return REPAIR_GRAPH_MIN_WORK + 1
    if hit is None:
        p = np.array([a for a, _ in legs], dtype=np.float64)
        q = np.array([b for _, b in legs], dtype=np.float64)
        none = np.full(len(legs), -1, dtype=np.intp)
        _, comps = fld.blocking(p, q, none, none)
        hit = {int(c) for c in comps}
    closure = fld.pinch_closure(hit)
    corners = sum(len(fld.comp_corners[c]) for c in closure)
    edges = sum(int(fld.comp_edge_count[c]) for c in closure)
    # its first round tests every corner pair against these components' edges
    return corners * corners * edges // 10_000


def _legs_on_graph_if_cheap(fld: ObstacleField, stops: _Stops, seq: list[int]) -> None:
    """``paper`` / ``fixed``: the legs of ``seq`` from the field's graph (every leg at once)
    when the lazy router would start big on them (``_lazy_work``, as repair decides: merged
    maze walls, pinched zones; measured: the maze's legs 5-9x cheaper on the graph, random
    fields and dense cities cheaper lazily); else lazily, leg by leg."""
    if len(seq) < 2 or stops.paths is not None:
        return
    xy = np.array([stops.xy[i] for i in seq], dtype=np.float64)
    blocked = ~fld.clear(xy[:-1], xy[1:])
    legs = [(stops.xy[seq[k]], stops.xy[seq[k + 1]]) for k in np.flatnonzero(blocked)]
    if legs and _lazy_work(fld, legs) > REPAIR_GRAPH_MIN_WORK:
        stops.use_graph_on(sorted(set(seq)))


def chain_legs(stops: _Stops, seq: list[int], unreachable: list[int]
               ) -> tuple[tuple[Leg, ...], list[int], bool]:
    """The legs joining ``seq`` (start first) in turn.

    Stops in one free region always have a route; should one still fail (a numerical corner
    case), that stop is reported unreachable (appended to ``unreachable``) and the chain goes on
    from the previous stop: a status, never a crash. Returns (legs, visited targets, final
    reached).
    """
    n = stops.n
    legs: list[Leg] = []
    order: list[int] = []
    final_ok = False
    cur = seq[0]
    for nxt in seq[1:]:
        r = stops.route(cur, nxt)
        if r is None:
            if nxt < n:
                unreachable.append(nxt)
            continue
        legs.append(Leg(cur if cur < n else None, nxt if nxt < n else None, r.waypoints,
                        r.length))
        if nxt < n:
            order.append(nxt)
        else:
            final_ok = True
        cur = nxt
    return tuple(legs), order, final_ok


def _order(problem: Problem, fld: ObstacleField, stops: _Stops, cand: list[int], s_id: int,
           f_id: int, final_ok: bool) -> list[int]:
    if problem.ordering == "fixed" or len(cand) <= 1:
        return cand
    if problem.ordering == "paper":
        xy = stops.xy
        local = nearest_neighbour(len(cand), lambda u, v: paper_cost(
            fld, xy[cand[u]] if u < len(cand) else xy[s_id], xy[cand[v]]), len(cand))
        return [cand[i] for i in local]
    ids = [*cand, s_id, f_id]
    xy_arr = np.array([stops.xy[i] for i in ids], dtype=np.float64)
    if _tiny(fld, len(stops.xy)):
        stops.use_tiny()
    else:
        _costs_general(fld, stops, ids, xy_arr)
    k = len(cand)
    # with the graph every true cost is known already: the search reads them as a matrix
    full = stops.paths is not None and len(stops.path_ids) == len(stops.xy)
    matrix = stops.paths.dist[np.ix_(ids, ids)] if full and stops.paths is not None else None
    if final_ok:
        costs = LazyCosts(xy_arr, lambda u, v: stops.cost(ids[u], ids[v]), matrix=matrix)
    else:  # the path ends at the last target: the final point costs nothing
        costs = LazyCosts(xy_arr, lambda u, v: 0.0 if k + 1 in (u, v) else stops.cost(
            ids[u], ids[v]), free_node=k + 1, matrix=matrix)
    kicks = problem.kicks if problem.kicks is not None else default_kicks(k)
    local = best_order(costs, k, k, k + 1, kicks, problem.seed)
    return [cand[i] for i in local]


def _tiny(fld: ObstacleField, n_stops: int) -> bool:
    """Does ``best`` take the tiny-field path (``planner_core.tiny``)? A field of few corners
    and stops (``TINY_MAX_PAIRS``) whose graph is neither built nor derivable from a parent's,
    and so small that repair never routes on a graph either (``_lazy_work``'s bound on every
    component at once: the tiny path caches no graph on the field)."""
    if fld.visibility is not None or fld.parent is not None:
        return False
    if node_pairs(fld, n_stops) > tiny_mod.TINY_MAX_PAIRS:  # read at call time (tests)
        return False
    nc, ne = len(fld.corner_xy), int(fld.comp_edge_count.sum())
    return nc <= REPAIR_GRAPH_PINCHED_CORNERS and nc * nc * ne // 10_000 <= REPAIR_GRAPH_MIN_WORK


def _costs_general(fld: ObstacleField, stops: _Stops, ids: list[int],
                   xy_arr: FloatArray) -> None:
    """``best``'s choice between the field's graph and lazy routes, on a field that is not
    tiny."""
    # ``best`` needs the true cost of most pairs: all of them at once from the graph beats
    # one lazy route per blocked pair unless only a few pairs are blocked (benchmarks/).
    # The pairs a horizon proves blocked are a lower bound on the blocked ones: when it
    # already settles the choice for the graph, no pair is tested exactly here (the same
    # choice as with the exact count: the test below only grows with the count).
    hs = horizons(occluders_of(fld), np.asarray(stops.xy, dtype=np.float64))
    proved = proved_blocked_pairs(fld, xy_arr, hs[ids])
    if proved >= GRAPH_MIN_BLOCKED_PAIRS and _graph_cheap(fld, proved):
        stops.use_graph(proved, hs)
    else:
        iu, ju = np.triu_indices(len(ids), k=1)
        blocked = int((~fld.clear(xy_arr[iu], xy_arr[ju])).sum())
        if blocked >= GRAPH_MIN_BLOCKED_PAIRS:
            stops.use_graph(blocked, hs)
