"""An independent, brute-force reference for ``planner_core`` (slow, simple, obviously right).

Nothing here uses ``planner_core.field`` / ``planner_core.router`` / ``planner_core.ordering``;
only the zones' own geometry (``Zone.inflated`` and ``Zone.applies_at``) is read, because that
*defines* the obstacle. The rules, written out once:

- The obstacle is the union ``U`` of the applicable inflated zones (``shapely.union_all``).
- A *pinch* is a point where two boundary rings of ``U`` meet (two polygons of the union
  touching, or a hole touching its shell). Computed from ring/ring intersections, not from
  vertex bookkeeping.
- With bounds, the outside of the bounds box is one more obstacle (a frame merged into
  ``U``), so a zone flush with the bounds edge leaves no zero-width corridor along it.
- A segment is allowed iff its interior does not meet the interior of ``U``
  (``relate_pattern(seg, U, 'T********')`` is False), its interior does not contain a pinch,
  and it is covered by the bounds box (boundary allowed).
- At a pinch the free space falls into *sectors* (the gaps between the union's edges there). A
  path may bend at a pinch only if it arrives and leaves within one free sector (closed):
  otherwise it would pass between the touching zones.
- The shortest path bends only at vertices of ``U``: Dijkstra over the *full* visibility graph
  on every vertex of every ring of ``U`` (a pinch counted once per free sector; vertices
  outside the bounds left out) plus the two endpoints.
"""

from __future__ import annotations

import heapq
import itertools
import math
from collections.abc import Callable, Iterable, Sequence

import numpy as np
import shapely
from shapely.geometry import LineString, MultiPoint, Point, Polygon
from shapely.geometry.base import BaseGeometry

XY = tuple[float, float]
INTERIOR = "T********"
PINCH_TOL = 1e-9


def _polygons(geom: BaseGeometry) -> list[Polygon]:
    if geom.is_empty:
        return []
    if isinstance(geom, Polygon):
        return [geom]
    out: list[Polygon] = []
    for g in getattr(geom, "geoms", []):
        out.extend(_polygons(g))
    return out


def _points_of(geom: BaseGeometry) -> list[XY]:
    """Every point of a (collection) geometry's point parts, and the ends of line parts."""
    if geom.is_empty:
        return []
    if isinstance(geom, Point):
        return [(geom.x, geom.y)]
    if isinstance(geom, LineString):
        c = list(geom.coords)
        return [tuple(c[0]), tuple(c[-1])]  # type: ignore[list-item]
    out: list[XY] = []
    for g in getattr(geom, "geoms", []):
        out.extend(_points_of(g))
    return out


def union_of(zones: Iterable[object], margin_m: float = 0.0,
             altitude_m: float | None = None) -> BaseGeometry:
    """The union of the applicable zones, each inflated by the margin."""
    shapes = [z.inflated(margin_m) for z in zones  # type: ignore[attr-defined]
              if z.applies_at(altitude_m)]  # type: ignore[attr-defined]
    return shapely.union_all(shapes) if shapes else Polygon()


def pinch_points(union: BaseGeometry) -> BaseGeometry | None:
    """Points where two rings of the union meet (a MultiPoint), or None."""
    rings = [r for p in _polygons(union) for r in (p.exterior, *p.interiors)]
    pts: set[XY] = set()
    for r1, r2 in itertools.combinations(rings, 2):
        if r1.intersects(r2):
            pts.update(_points_of(r1.intersection(r2)))
    return MultiPoint(sorted(pts)) if pts else None


Sector = tuple[XY, XY, XY]  # (pinch point, start direction, end direction), CCW


def _cross(u: XY, v: XY) -> float:
    return u[0] * v[1] - u[1] * v[0]


def in_sector(sector: Sector, d: XY) -> bool:
    """Does direction ``d`` lie in the closed sector (counter-clockwise from start to end)?"""
    _, st, en = sector
    if _cross(st, en) > 0 or (_cross(st, en) == 0 and st[0] * en[0] + st[1] * en[1] > 0):
        return _cross(st, d) >= 0 and _cross(d, en) >= 0  # at most half a turn
    return not (_cross(en, d) > 0 and _cross(d, st) > 0)  # more than half a turn


def free_sectors(union: BaseGeometry, pinches: BaseGeometry | None) -> list[Sector]:
    """The free sectors at every pinch: between consecutive edge directions around the point,
    those whose bisector (a short segment) does not enter the union."""
    if pinches is None:
        return []
    out: list[Sector] = []
    rings = [list(r.coords)[:-1] for p in _polygons(union) for r in (p.exterior, *p.interiors)]
    for pt in _points_of(pinches):
        dirs: list[XY] = []
        reach = math.inf
        for ring in rings:
            for i, c in enumerate(ring):
                if (float(c[0]), float(c[1])) == pt:
                    for nb in (ring[i - 1], ring[(i + 1) % len(ring)]):
                        d = (float(nb[0]) - pt[0], float(nb[1]) - pt[1])
                        dirs.append(d)
                        reach = min(reach, math.hypot(*d))
        dirs.sort(key=lambda d: math.atan2(d[1], d[0]))
        for i, st in enumerate(dirs):
            en = dirs[(i + 1) % len(dirs)]
            a0, a1 = math.atan2(st[1], st[0]), math.atan2(en[1], en[0])
            mid = a0 + ((a1 - a0) % (2 * math.pi)) / 2
            if (a1 - a0) % (2 * math.pi) == 0:
                continue
            tip = (pt[0] + 0.25 * reach * math.cos(mid), pt[1] + 0.25 * reach * math.sin(mid))
            if not shapely.relate_pattern(LineString([pt, tip]), union, INTERIOR):
                out.append((pt, st, en))
    return out


def bounds_box(bounds: object | None) -> Polygon | None:
    if bounds is None:
        return None
    b = bounds
    return shapely.box(b.xmin, b.ymin, b.xmax, b.ymax)  # type: ignore[attr-defined]


def segments_allowed(p: Sequence[XY], q: Sequence[XY], union: BaseGeometry,
                     pinches: BaseGeometry | None, box: Polygon | None) -> np.ndarray:
    """Per segment p[i]-q[i]: True iff allowed (see the module docstring). Exact (GEOS)."""
    n = len(p)
    ok = np.ones(n, dtype=bool)
    if n == 0:
        return ok
    pa, qa = np.asarray(p, dtype=float), np.asarray(q, dtype=float)
    degenerate = np.all(pa == qa, axis=1)
    idx = np.flatnonzero(~degenerate)
    if len(idx):
        lines = shapely.linestrings(np.stack([pa[idx], qa[idx]], axis=1))
        bad = np.zeros(len(idx), dtype=bool)
        if not union.is_empty:
            bad |= shapely.relate_pattern(lines, union, INTERIOR)
        if pinches is not None:
            bad |= shapely.relate_pattern(lines, pinches, INTERIOR)
            # Vertices the union creates where edges cross are rounded: a segment through
            # such a vertex may miss a pinch on its line by 1e-16 m. Within PINCH_TOL of a
            # pinch (other than at its own ends) counts as through it.
            for pt in _points_of(pinches):
                near = shapely.dwithin(lines, Point(pt), PINCH_TOL)
                at_end = (np.hypot(*(pa[idx] - pt).T) <= PINCH_TOL) | (
                    np.hypot(*(qa[idx] - pt).T) <= PINCH_TOL)
                bad |= near & ~at_end
        if box is not None:
            bad |= ~shapely.covers(box, lines)
        ok[idx] = ~bad
    if box is not None and degenerate.any():
        pts = shapely.points(pa[degenerate])
        ok[degenerate] &= shapely.covers(box, pts)
    if not union.is_empty and degenerate.any():
        pts = shapely.points(pa[degenerate])
        ok[degenerate] &= ~shapely.contains_properly(union, pts)
    return ok


def leg_clear(waypoints: Sequence[XY], union: BaseGeometry, pinches: BaseGeometry | None,
              bounds: object | None) -> bool:
    """Exact check of a polyline: every segment allowed, and any bend at a pinch point made
    within one free sector there (else it passes between the two touching zones)."""
    wps = [tuple(map(float, w)) for w in waypoints]
    if len(wps) < 2:
        return True
    if pinches is not None and len(wps) > 2:
        sectors = free_sectors(union, pinches)
        pinch_pts = set(_points_of(pinches))
        for i in range(1, len(wps) - 1):
            w = wps[i]
            if w not in pinch_pts:
                continue
            back = (wps[i - 1][0] - w[0], wps[i - 1][1] - w[1])
            ahead = (wps[i + 1][0] - w[0], wps[i + 1][1] - w[1])
            if not any(sc[0] == w and in_sector(sc, back) and in_sector(sc, ahead)
                       for sc in sectors):
                return False  # it turns from one free sector into another: between the zones
    return bool(segments_allowed(wps[:-1], wps[1:], union, pinches, bounds_box(bounds)).all())


def polyline_length(points: Sequence[XY]) -> float:
    return sum(math.dist(points[i], points[i + 1]) for i in range(len(points) - 1))


class ReferenceField:
    """The union, its pinches and the full vertex-vertex visibility graph (computed once)."""

    def __init__(self, zones: Sequence[object], margin_m: float = 0.0,
                 altitude_m: float | None = None, bounds: object | None = None) -> None:
        self.union = union_of(zones, margin_m, altitude_m)
        if bounds is not None:
            # Outside the bounds is an obstacle too (field.py's contract): a zone flush with
            # the bounds edge leaves no zero-width corridor along it, as two touching zones.
            b = bounds
            w = (b.xmax - b.xmin) + (b.ymax - b.ymin)  # type: ignore[attr-defined]
            inner = shapely.box(b.xmin, b.ymin, b.xmax, b.ymax)  # type: ignore[attr-defined]
            outer = shapely.box(b.xmin - w, b.ymin - w, b.xmax + w,  # type: ignore[attr-defined]
                                b.ymax + w)  # type: ignore[attr-defined]
            self.union = shapely.union_all([self.union, outer.difference(inner)])
        self.pinches = pinch_points(self.union)
        self.bounds = bounds
        self.box = bounds_box(bounds)
        pinch_set = set(_points_of(self.pinches)) if self.pinches is not None else set()
        verts: list[XY] = []
        seen: set[XY] = set()
        for poly in _polygons(self.union):
            for ring in (poly.exterior, *poly.interiors):
                for c in list(ring.coords)[:-1]:
                    xy = (float(c[0]), float(c[1]))
                    if xy in seen or xy in pinch_set:
                        continue
                    if self.box is not None and not self.box.covers(Point(xy)):
                        continue
                    seen.add(xy)
                    verts.append(xy)
        # one node per free sector of every pinch (in the bounds)
        self.node_sector: list[Sector | None] = [None] * len(verts)
        for sc in free_sectors(self.union, self.pinches):
            if self.box is None or self.box.covers(Point(sc[0])):
                verts.append(sc[0])
                self.node_sector.append(sc)
        self.vertices = verts
        self.adj: list[list[tuple[int, float]]] = [[] for _ in verts]
        iu, ju = np.triu_indices(len(verts), k=1)
        keep = [k for k in range(len(iu)) if verts[iu[k]] != verts[ju[k]]]
        iu, ju = iu[keep], ju[keep]
        if len(iu):
            ok = self.allowed([verts[i] for i in iu], [verts[j] for j in ju])
            for i, j in zip(iu[ok], ju[ok], strict=True):
                if not (self.leaves(int(i), verts[j]) and self.leaves(int(j), verts[i])):
                    continue
                w = math.dist(verts[i], verts[j])
                self.adj[i].append((int(j), w))
                self.adj[j].append((int(i), w))

    def leaves(self, node: int, towards: XY) -> bool:
        """May a segment leave vertex node ``node`` towards ``towards`` (its sector, if any)?"""
        sc = self.node_sector[node]
        if sc is None:
            return True
        p = sc[0]
        return in_sector(sc, (towards[0] - p[0], towards[1] - p[1]))

    def allowed(self, p: Sequence[XY], q: Sequence[XY]) -> np.ndarray:
        return segments_allowed(p, q, self.union, self.pinches, self.box)

    def segment_clear(self, a: XY, b: XY) -> bool:
        return bool(self.allowed([a], [b])[0])

    def leg_clear(self, waypoints: Sequence[XY]) -> bool:
        return leg_clear(waypoints, self.union, self.pinches, self.bounds)

    def free_point(self, xy: XY) -> bool:
        """In bounds and not in the union's interior."""
        pt = Point(xy)
        if self.box is not None and not self.box.covers(pt):
            return False
        return self.union.is_empty or not shapely.contains_properly(self.union, pt)

    def shortest(self, a: XY, b: XY) -> float:
        """Length of the Euclidean shortest allowed path from a to b (inf if there is none)."""
        a, b = (float(a[0]), float(a[1])), (float(b[0]), float(b[1]))
        if not (self.free_point(a) and self.free_point(b)):
            return math.inf
        if a == b:
            return 0.0
        if self.segment_clear(a, b):
            return math.dist(a, b)
        n = len(self.vertices)
        # node ids: 0..n-1 vertices, n = a, n+1 = b
        others = [v for v in self.vertices]
        ok_a = self.allowed([a] * n, others) if n else np.zeros(0, bool)
        ok_b = self.allowed([b] * n, others) if n else np.zeros(0, bool)
        for i in range(n):
            ok_a[i] &= others[i] != a and self.leaves(i, a)
            ok_b[i] &= others[i] != b and self.leaves(i, b)
        dist = {n: 0.0}
        heap: list[tuple[float, int]] = [(0.0, n)]
        done: set[int] = set()
        while heap:
            d, u = heapq.heappop(heap)
            if u in done:
                continue
            done.add(u)
            if u == n + 1:
                return d
            if u == n:
                nbrs = [(i, math.dist(a, self.vertices[i])) for i in range(n) if ok_a[i]]
            else:
                nbrs = list(self.adj[u])
                if ok_b[u]:
                    nbrs.append((n + 1, math.dist(self.vertices[u], b)))
            for v, w in nbrs:
                nd = d + w
                if nd < dist.get(v, math.inf):
                    dist[v] = nd
                    heapq.heappush(heap, (nd, v))
        return math.inf


def paper_cost(zones: Sequence[object], margin_m: float, altitude_m: float | None,
               a: XY, b: XY) -> float:
    """The paper's estimate: straight length + width + height of each zone's bbox entered."""
    cost = math.dist(a, b)
    if a == b:
        return cost
    line = LineString([a, b])
    for z in zones:
        if not z.applies_at(altitude_m):  # type: ignore[attr-defined]
            continue
        shape = z.inflated(margin_m)  # type: ignore[attr-defined]
        if shapely.relate_pattern(line, shape, INTERIOR):
            xmin, ymin, xmax, ymax = shape.bounds
            cost += (xmax - xmin) + (ymax - ymin)
    return cost


def greedy_order(start: XY, targets: Sequence[XY], candidates: Sequence[int],
                 cost: Callable[[XY, XY], float]) -> list[int]:
    """Nearest neighbour from ``start`` over ``candidates`` (ties: smallest target index)."""
    left = sorted(candidates)
    cur = start
    seq: list[int] = []
    while left:
        nxt = min(left, key=lambda t: (cost(cur, targets[t]), t))
        seq.append(nxt)
        left.remove(nxt)
        cur = targets[nxt]
    return seq


def tour_length(ref: ReferenceField, start: XY, targets: Sequence[XY], order: Sequence[int],
                final: XY | None) -> float:
    stops = [start, *(targets[t] for t in order)] + ([final] if final is not None else [])
    return sum(ref.shortest(stops[i], stops[i + 1]) for i in range(len(stops) - 1))


def brute_force_order(ref: ReferenceField, start: XY, targets: Sequence[XY],
                      candidates: Sequence[int], final: XY) -> tuple[float, tuple[int, ...]]:
    """The optimal open path start -> all candidates -> final, by enumerating permutations."""
    cand = list(candidates)
    pts = {**{t: targets[t] for t in cand}, -1: start, -2: final}
    cost: dict[tuple[int, int], float] = {}
    for u, v in itertools.combinations(pts, 2):
        cost[(u, v)] = cost[(v, u)] = ref.shortest(pts[u], pts[v])
    best = (math.inf, tuple(cand))
    for perm in itertools.permutations(cand):
        seq = (-1, *perm, -2)
        total = sum(cost[(seq[i], seq[i + 1])] for i in range(len(seq) - 1))
        if total < best[0]:
            best = (total, perm)
    return best


def stop_xy(problem: object, begin: XY, stop: int | None, first: bool) -> XY:
    """Where a leg end is: a target, the start (or its exit point) or the final point."""
    if stop is not None:
        return problem.targets[stop]  # type: ignore[attr-defined,no-any-return]
    return begin if first else problem.final  # type: ignore[attr-defined,no-any-return]


def check_plan(plan: object, ref: ReferenceField | None = None, tol: float = 1e-6) -> None:
    """Assert every documented invariant of a plan against the reference (raises on failure)."""
    pb = plan.problem  # type: ignore[attr-defined]
    if ref is None:
        ref = ReferenceField(pb.zones, pb.margin_m, pb.altitude_m, pb.bounds)
    begin = plan.escape[1] if plan.escape else pb.start  # type: ignore[attr-defined]
    if plan.escape:  # type: ignore[attr-defined]
        assert plan.escape[0] == pb.start  # type: ignore[attr-defined]
        assert not ref.free_point(pb.start), "escape from a free start"
        box = ref.box if ref.box is not None else shapely.box(-1e9, -1e9, 1e9, 1e9)
        free = box.difference(ref.union)
        # the exit is a computed point on an edge: rounding may put it 1e-16 m inside
        assert shapely.distance(Point(begin), free) <= 1e-9, f"exit point {begin} not free"
        nearest = shapely.distance(Point(pb.start), free)
        assert abs(math.dist(pb.start, begin) - nearest) <= 1e-9 * max(1.0, nearest), (
            f"exit {begin} is {math.dist(pb.start, begin)} away, nearest free point {nearest}")
    else:
        assert ref.free_point(pb.start), "start inside a zone without an escape"
    legs = plan.legs  # type: ignore[attr-defined]
    order = list(plan.order)  # type: ignore[attr-defined]
    unreachable = set(plan.unreachable)  # type: ignore[attr-defined]
    skip = set(pb.skip)
    n = len(pb.targets)
    assert sorted([*order, *unreachable, *skip]) == list(range(n)), (order, unreachable, skip)
    final_d = ref.shortest(begin, pb.final)
    final_ok = math.isfinite(final_d)
    want = ["FINAL_UNREACHABLE" if not final_ok else "PARTIAL" if unreachable else "EXACT"]
    assert [plan.status.name] == want, (plan.status, want)  # type: ignore[attr-defined]
    for t in range(n):
        if t in skip:
            continue
        reach = math.isfinite(ref.shortest(begin, pb.targets[t]))
        assert reach == (t not in unreachable), f"target {t}: reference reachable={reach}"
    stops: list[int | None] = [None, *order] + ([None] if final_ok else [])
    assert len(legs) == len(stops) - 1, (len(legs), stops)
    for k, leg in enumerate(legs):
        assert (leg.frm, leg.to) == (stops[k], stops[k + 1]), (k, leg.frm, leg.to)
        a = stop_xy(pb, begin, leg.frm, k == 0)
        b = stop_xy(pb, begin, leg.to, False)
        wps = leg.waypoints
        assert wps[0] == a and wps[-1] == b, (k, wps, a, b)
        assert abs(leg.length - polyline_length(wps)) <= 1e-9 * max(1.0, leg.length), k
        assert ref.leg_clear(wps), f"leg {k} is not clear: {wps}"
        best = ref.shortest(a, b)
        assert abs(leg.length - best) <= tol * max(1.0, best), (k, leg.length, best, wps)
        if ref.segment_clear(a, b):
            assert len(wps) == 2, f"leg {k}: clear straight leg was bent: {wps}"
