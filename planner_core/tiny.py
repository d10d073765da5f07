"""The tiny-field path: every stop-to-stop shortest path of a small field in one exact call.

On a field of a few zones the general path's machinery (convex occluders, horizons, the
corner tree, the sampled estimate) costs more than the exact tests it saves: there are only
a few hundred pairs to test. Here every pair that may lie on a shortest path -- corner to
corner (tangent at both ends), stop to corner (tangent at the corner), stop to stop -- goes to
one :meth:`ObstacleField.blocking` call, and one multi-source Dijkstra gives every leg
(:meth:`StopPaths.from_visible`).

The answer is the general path's: the horizons there only drop pairs that are blocked and
the tangency tests are the same decisive ones (``graph._surely_not_tangent``), so the graph's
edges, the visible stop-corner pairs and the clear straight pairs are the same sets, tested by
the same exact predicate (a (segment, component) status does not depend on the other pairs
of a call). ``tests/test_planner_tiny.py`` compares the two on random fields with touching
zones and pinches.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from planner_core.field import FloatArray, IntArray, ObstacleField, take_rows
from planner_core.graph import StopPaths, _surely_not_tangent
from planner_core.zones import XY

#: A field takes the tiny path when its corners and stops make at most this many node pairs
#: (measured, ``bench_planner --tiny-sweep``, docs/benchmarks.md session 9: random fields of
#: 5-20 zones (300-2,850 pairs) plan 1.1-1.9x faster on it; from 25 zones (84 corners) the
#: repair bound in ``planner._tiny`` keeps the general path, where both cost the same).
TINY_MAX_PAIRS = 3_000


def node_pairs(fld: ObstacleField, n_stops: int) -> int:
    """How many node pairs (corners and stops) the tiny path would consider, at most."""
    m = len(fld.corner_xy) + n_stops
    return m * (m - 1) // 2


def _distinct(a: FloatArray, b: FloatArray) -> IntArray:
    """The rows where the points ``a`` and ``b`` differ."""
    return np.flatnonzero((a[:, 0] != b[:, 0]) | (a[:, 1] != b[:, 1]))


def tiny_paths(fld: ObstacleField, stops: Sequence[XY]) -> StopPaths:
    """Exact shortest paths between every pair of ``stops`` on ``fld`` (as
    ``StopPaths(graph_of(fld), stops)``), with one ``blocking`` call for every pair."""
    cxy = fld.corner_xy
    nc = len(cxy)
    sxy = np.asarray(stops, dtype=np.float64).reshape(-1, 2)
    s = len(sxy)
    # corner - corner, i < j, tangent at both ends
    ci, cj = (x.astype(np.intp) for x in np.triu_indices(nc, k=1))
    a, b = take_rows(cxy, ci), take_rows(cxy, cj)
    keep = _distinct(a, b)
    ci, cj, a, b = ci[keep], cj[keep], a[keep], b[keep]
    keep = np.flatnonzero(~_surely_not_tangent(fld, ci, a, b)
                          & ~_surely_not_tangent(fld, cj, b, a))
    ci, cj, a, b = ci[keep], cj[keep], a[keep], b[keep]
    # stop - stop, i < j
    si, sj = (x.astype(np.intp) for x in np.triu_indices(s, k=1))
    keep = _distinct(sxy[si], sxy[sj])
    si, sj = si[keep], sj[keep]
    # stop - corner, tangent at the corner
    pi = np.repeat(np.arange(s, dtype=np.intp), nc)
    pc = np.tile(np.arange(nc, dtype=np.intp), s)
    sa, sb = take_rows(sxy, pi), take_rows(cxy, pc)
    keep = _distinct(sa, sb)
    pi, pc, sa, sb = pi[keep], pc[keep], sa[keep], sb[keep]
    keep = np.flatnonzero(~_surely_not_tangent(fld, pc, sb, sa))
    pi, pc, sa, sb = pi[keep], pc[keep], sa[keep], sb[keep]
    # every segment in one exact call: corner pairs, stop pairs, stop-corner pairs
    n1, n2 = len(ci), len(ci) + len(si)
    none = np.full(len(si) + len(pi), -1, dtype=np.intp)
    p = np.concatenate([a, sxy[si], sa]).reshape(-1, 2)
    q = np.concatenate([b, sxy[sj], sb]).reshape(-1, 2)
    blocked, _ = fld.blocking(p, q, np.concatenate([ci, none]),
                              np.concatenate([cj, none[:len(si)], pc]))
    ok = np.ones(len(p), dtype=bool)
    ok[blocked] = False
    e = np.stack([ci[ok[:n1]], cj[ok[:n1]]], axis=1).reshape(-1, 2)
    w = np.hypot(*(cxy[e[:, 0]] - cxy[e[:, 1]]).T) if len(e) else np.zeros(0)
    vis = ok[n2:]
    return StopPaths.from_visible(fld, stops, e, w, si[ok[n1:n2]], sj[ok[n1:n2]], pi[vis],
                                  pc[vis])
