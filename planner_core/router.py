"""Leg routing (the paper's Algorithm 2, done right): a lazily grown visibility graph.

To route a leg ``a -> b``: if the straight segment is clear it is the leg. Otherwise take the
obstacle components the segment enters, build the visibility graph over ``a``, ``b`` and their
corners (only edges tangent at both corner ends, the *reduced* visibility graph), and find the
shortest path. If that path is clear against every component it is the exact Euclidean
shortest path: it is optimal among paths that avoid a subset of the obstacles, a lower bound
on the real problem, and it is feasible. If not, add the components it enters and repeat.
Each round adds at least one component, so the loop ends; a graph with no path means the leg
is infeasible (no path avoids even a subset), so the destination is unreachable.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass

import numpy as np

from planner_core.field import FloatArray, IntArray, ObstacleField, _cross
from planner_core.zones import XY


@dataclass(frozen=True)
class Route:
    """A clear polyline from ``waypoints[0]`` to ``waypoints[-1]`` and its length (metres)."""

    waypoints: tuple[XY, ...]
    length: float
    components_used: int = 0
    rounds: int = 0

    @property
    def straight(self) -> bool:
        return len(self.waypoints) == 2


def polyline_length(points: tuple[XY, ...]) -> float:
    return sum(math.dist(points[i], points[i + 1]) for i in range(len(points) - 1))


def _tangent_ok(field: ObstacleField, corner: IntArray, here: FloatArray,
                other: FloatArray) -> IntArray:
    """Keep edges whose line is tangent at the corner end (both neighbours on one side)."""
    if len(field.corner_xy) == 0:
        return np.ones(len(corner), dtype=bool)
    tx, ty = here[:, 0] - other[:, 0], here[:, 1] - other[:, 1]
    safe = np.where(corner >= 0, corner, 0)
    p, n = field.corner_prev[safe], field.corner_next[safe]
    s1 = _cross(tx, ty, p[:, 0] - here[:, 0], p[:, 1] - here[:, 1])
    s2 = _cross(tx, ty, n[:, 0] - here[:, 0], n[:, 1] - here[:, 1])
    # Conservative: only a surely-opposite pair of signs drops the edge.
    big = np.maximum.reduce([np.abs(v) for v in (here[:, 0], here[:, 1], other[:, 0],
                                                   other[:, 1])]) + 1.0
    thr = 1e-9 * big * big
    straddle = ((s1 > thr) & (s2 < -thr)) | ((s1 < -thr) & (s2 > thr))
    return np.asarray((corner < 0) | ~straddle)


def route(field: ObstacleField, a: XY, b: XY, max_rounds: int = 10_000) -> Route | None:
    """The exact Euclidean shortest clear path from ``a`` to ``b``, or None if none exists.

    ``a`` and ``b`` must be outside every component's interior (callers check). Invariants of
    the result: every segment is clear (``ObstacleField.clear``); its length is minimal.
    """
    pa = np.array([a], dtype=np.float64)
    pb = np.array([b], dtype=np.float64)
    minus = np.array([-1], dtype=np.intp)
    if a == b:
        return Route((a, b), 0.0)
    _, comps = field.blocking(pa, pb, minus, minus)
    if len(comps) == 0:
        return Route((a, b), math.dist(a, b))
    active = field.pinch_closure({int(c) for c in comps})
    for rounds in range(1, max_rounds + 1):
        found = _shortest_on(field, a, b, sorted(active))
        if found is None:
            return None
        pts, corners = found
        p, q = pts[:-1], pts[1:]
        _, hit = field.blocking(p, q, corners[:-1], corners[1:])
        new = field.pinch_closure({int(c) for c in hit}) - active
        if not new:
            wps = tuple((float(x), float(y)) for x, y in pts)
            return Route(wps, polyline_length(wps), len(active), rounds)
        active |= new
    raise RuntimeError("lazy visibility graph did not converge")  # pragma: no cover


def _shortest_on(field: ObstacleField, a: XY, b: XY,
                 active: list[int]) -> tuple[FloatArray, IntArray] | None:
    """Shortest path from a to b on the reduced visibility graph of the ``active`` components."""
    corner_ids = np.unique(np.concatenate([field.comp_corners[c] for c in active]))
    cxy = field.corner_xy[corner_ids]
    keep = ~(np.all(cxy == a, axis=1) | np.all(cxy == b, axis=1))
    corner_ids, cxy = corner_ids[keep], cxy[keep]
    nodes = np.vstack([np.array([a, b], dtype=np.float64), cxy])
    node_corner = np.concatenate([np.array([-1, -1], dtype=np.intp), corner_ids])
    n = len(nodes)
    iu, ju = np.triu_indices(n, k=1)
    p, q = nodes[iu], nodes[ju]
    pc, qc = node_corner[iu], node_corner[ju]
    ok = _tangent_ok(field, pc, p, q) & _tangent_ok(field, qc, q, p)
    iu, ju, p, q, pc, qc = iu[ok], ju[ok], p[ok], q[ok], pc[ok], qc[ok]
    seg_blocked, _ = field.blocking(p, q, pc, qc, np.asarray(active, dtype=np.intp))
    visible = np.ones(len(iu), dtype=bool)
    visible[seg_blocked] = False
    iu, ju = iu[visible], ju[visible]
    w = np.hypot(*(nodes[iu] - nodes[ju]).T)
    path = _dijkstra(n, iu.tolist(), ju.tolist(), w.tolist(), 0, 1)
    if path is None:
        return None
    idx = np.asarray(path, dtype=np.intp)
    return nodes[idx], node_corner[idx]


def _dijkstra(n: int, us: list[int], vs: list[int], ws: list[float], src: int,
              dst: int) -> list[int] | None:
    """Shortest path on a small undirected graph (heapq; stops when ``dst`` is settled)."""
    adj: list[list[tuple[int, float]]] = [[] for _ in range(n)]
    for u, v, w in zip(us, vs, ws, strict=True):
        adj[u].append((v, w))
        adj[v].append((u, w))
    dist = [math.inf] * n
    pred = [-1] * n
    dist[src] = 0.0
    heap = [(0.0, src)]
    while heap:
        d, u = heapq.heappop(heap)
        if d > dist[u]:
            continue
        if u == dst:
            path = [dst]
            while path[-1] != src:
                path.append(pred[path[-1]])
            path.reverse()
            return path
        for v, w in adj[u]:
            nd = d + w
            if nd < dist[v]:
                dist[v] = nd
                pred[v] = u
                heapq.heappush(heap, (nd, v))
    return None
