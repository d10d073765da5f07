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
    return route_many(field, [(a, b)], max_rounds=max_rounds)[0]


def route_many(field: ObstacleField, legs: list[tuple[XY, XY]],
               first: list[set[int]] | None = None,
               max_rounds: int = 10_000) -> list[Route | None]:
    """:func:`route` of every leg (``route`` is this on one leg), with the exact tests of all
    legs in one batch per round (on small fields a ``blocking`` call costs mostly its fixed
    numpy overhead). ``first``: the components each leg's straight segment meets (as
    ``route`` finds them), if known already.

    A (segment, component) pair's status does not depend on the other pairs tested with it,
    so testing the union of the legs' components and keeping each segment's own gives every
    leg the tests ``route`` makes."""
    out: list[Route | None] = [None] * len(legs)
    todo: list[int] = []
    for k, (a, b) in enumerate(legs):
        if a == b:
            out[k] = Route((a, b), 0.0)
        else:
            todo.append(k)
    if not todo:
        return out
    if first is None:
        p = np.array([legs[k][0] for k in todo], dtype=np.float64)
        q = np.array([legs[k][1] for k in todo], dtype=np.float64)
        none = np.full(len(todo), -1, dtype=np.intp)
        si, ci = field.blocking(p, q, none, none)
        hits: list[set[int]] = [set() for _ in todo]
        for s_, c_ in zip(si.tolist(), ci.tolist(), strict=True):
            hits[s_].add(c_)
    else:
        hits = [first[k] for k in todo]
    active: dict[int, set[int]] = {}
    for k, comps in zip(todo, hits, strict=True):
        if not comps:
            out[k] = Route(legs[k], math.dist(*legs[k]))
        else:
            active[k] = field.pinch_closure(comps)
    for rounds in range(1, max_rounds + 1):
        if not active:
            return out
        found = _shortest_on_many(field, [(legs[k], sorted(active[k])) for k in active])
        pending = [k for k, f in zip(active, found, strict=True) if f is not None]
        for k, f in zip(list(active), found, strict=True):
            if f is None:  # no path avoids even these components
                del active[k]
        paths = dict(zip(pending, [f for f in found if f is not None], strict=True))
        if not pending:
            return out
        seg_leg = np.concatenate([np.full(len(paths[k][0]) - 1, i, dtype=np.intp)
                                  for i, k in enumerate(pending)])
        p = np.concatenate([paths[k][0][:-1] for k in pending])
        q = np.concatenate([paths[k][0][1:] for k in pending])
        pc = np.concatenate([paths[k][1][:-1] for k in pending])
        qc = np.concatenate([paths[k][1][1:] for k in pending])
        si, ci = field.blocking(p, q, pc, qc)
        hit: list[set[int]] = [set() for _ in pending]
        for s_, c_ in zip(seg_leg.take(si).tolist(), ci.tolist(), strict=True):
            hit[s_].add(c_)
        for i, k in enumerate(pending):
            new = field.pinch_closure(hit[i]) - active[k]
            if not new:
                pts = paths[k][0]
                wps = tuple((float(x), float(y)) for x, y in pts)
                out[k] = Route(wps, polyline_length(wps), len(active[k]), rounds)
                del active[k]
            else:
                active[k] |= new
    raise RuntimeError("lazy visibility graph did not converge")  # pragma: no cover


def _shortest_on_many(field: ObstacleField, jobs: list[tuple[tuple[XY, XY], list[int]]]
                      ) -> list[tuple[FloatArray, IntArray] | None]:
    """Per job ((a, b), active components): the shortest path from a to b on the reduced
    visibility graph of the active components (None: no path), the exact tests of all jobs
    in one ``blocking`` call (each segment keeps only its own job's components)."""
    graphs = [_candidates_on(field, a, b, act) for (a, b), act in jobs]
    comps = sorted({c for _, act in jobs for c in act})
    flag = np.zeros((len(jobs), len(field.components)), dtype=bool)
    for i, (_, act) in enumerate(jobs):
        flag[i, act] = True
    job_of = np.concatenate([np.full(len(g[1]), i, dtype=np.intp)
                             for i, g in enumerate(graphs)])
    p = np.concatenate([g[3] for g in graphs])
    q = np.concatenate([g[4] for g in graphs])
    pc = np.concatenate([g[5] for g in graphs])
    qc = np.concatenate([g[6] for g in graphs])
    si, ci = field.blocking(p, q, pc, qc, np.asarray(comps, dtype=np.intp))
    own = flag[job_of.take(si), ci]
    visible = np.ones(len(p), dtype=bool)
    visible[si[own]] = False
    out: list[tuple[FloatArray, IntArray] | None] = []
    start = 0
    for nodes, iu, ju, *_rest, node_corner in graphs:
        vis = visible[start:start + len(iu)]
        start += len(iu)
        out.append(_path_on(nodes, node_corner, iu[vis], ju[vis]))
    return out


def _candidates_on(field: ObstacleField, a: XY, b: XY, active: list[int]
                   ) -> tuple[FloatArray, IntArray, IntArray, FloatArray, FloatArray, IntArray,
                              IntArray, IntArray]:
    """The nodes of the reduced visibility graph over a, b and the ``active`` components'
    corners, and its tangent candidate edges before the exact test: nodes, iu, ju, p, q,
    pc, qc, node_corner."""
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
    return nodes, iu[ok], ju[ok], p[ok], q[ok], pc[ok], qc[ok], node_corner


def _path_on(nodes: FloatArray, node_corner: IntArray, iu: IntArray,
             ju: IntArray) -> tuple[FloatArray, IntArray] | None:
    w = np.hypot(*(nodes[iu] - nodes[ju]).T)
    path = _dijkstra(len(nodes), iu.tolist(), ju.tolist(), w.tolist(), 0, 1)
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
